"""Training the pose estimator: ``data`` (the shards of rendered objects and their
loading), ``train`` (the ``flowgrasp train`` command: its config, loop and checkpoints) and
``validation`` (a quick pose check on a few validation objects during training).
Imports nothing at package import time."""
