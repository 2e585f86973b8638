"""How perception is scored: ``metrics`` (pose errors, box IoU, the nOCS-style table),
``segmentation_metrics`` (instance precision, recall, IoU against true labels), ``paired``
(differences of two methods on the same items, with intervals) and ``latency`` (the
estimator's timing for ``flowgrasp bench``). Imports nothing at package import time."""
