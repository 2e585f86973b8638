"""Shared by every test directory: this folder is on ``sys.path`` (pytest puts a conftest's
folder there), so test modules import helpers such as ``bad_input_cells`` by name."""
