"""The row type of the bad-input matrices (``tests/*/test_bad_input_*.py``) and their
parametrisation: one test per row, a strict xfail where ``xfail`` names a missing check.
``tests/write_bad_input_doc.py`` renders the same rows into docs/bad_input.md."""

from __future__ import annotations

from typing import Any, NamedTuple

import pytest


class Cell(NamedTuple):
    id: str
    given: str
    """The bad input, in words."""
    response: str
    """What is expected: an exception's name, or the CLI's kind of answer."""
    message: str
    """A fragment the message (or stderr) must contain: the doc's example."""
    case: Any
    """What the test function needs to build the input."""
    xfail: str | None = None
    """Why this row is not handled yet (the owner's missing check), or None."""


def params(cells: list[Cell]) -> list:
    """``pytest.param`` per cell, with its id, strict-xfail when the cell says so."""
    return [
        pytest.param(
            c, id=c.id, marks=[pytest.mark.xfail(strict=True, reason=c.xfail)] if c.xfail else []
        )
        for c in cells
    ]
