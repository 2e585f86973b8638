"""Shared fixtures for the simulation tests."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory):
    """A private object-mesh cache for the test session."""
    return tmp_path_factory.mktemp("objects")
