"""Numpy geometry below every other package: rigid transforms (``geometry.rigid``)."""
