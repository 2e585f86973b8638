"""The category head: ``head`` (the classifier on the frozen pose encoder and its
out-of-distribution score; ``UNKNOWN``), ``train`` (fitting and calibrating it, the
``train-category`` recipe) and ``evaluation`` (accuracy, calibration, unknown-shape
rejection). Imports nothing at package import time."""
