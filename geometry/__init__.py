"""Numpy geometry below every other package: rigid transforms (``geometry.rigid``) and the
pinhole camera's deprojection (``geometry.pinhole``)."""
