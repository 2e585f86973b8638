"""The frame side of perception: an RGB-D frame in (``capture``: the frame type, read and
written by ``capture_io`` in the ``capture_layout`` naming), the table plane (``plane``), and
the frame's objects found without any truth (``segmentation``, grouping by ``regions``,
``creases`` or the learned ``boundary`` and ``centres``; ``depth_filter``: a sensor's flying
pixels), and ``overlay``: poses drawn over a capture. Imports nothing at package import time."""
