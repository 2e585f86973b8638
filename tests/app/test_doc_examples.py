"""The docs' example outputs are what their commands print today."""

from __future__ import annotations

from pathlib import Path

import pytest

from flowgrasp.doc_examples import differences, find_examples, prompt, run_example

README = Path(__file__).resolve().parents[2] / "README.md"

SHOWN = (
    "pick 1: mug    pose error 0.4 deg, 0.18 cm | grasp rim (robustness 1.00) | SUCCESS"
    " | ms: render 40 estimate 66 plan 278 execute 614\n"
)


def test_timings_are_not_compared_but_everything_else_is():
    slower = SHOWN.replace("render 40 estimate 66", "render 400 estimate 6600")
    assert differences(SHOWN, slower) == []
    assert differences(SHOWN, SHOWN.replace("0.18 cm", "0.25 cm")) == []  # within 0.15
    assert differences(SHOWN, SHOWN.replace("0.4 deg", "13.6 deg"))
    assert differences(SHOWN, SHOWN.replace("mug ", "can "))
    assert differences(SHOWN, SHOWN.replace("SUCCESS", "SLIPPED"))
    assert differences(SHOWN, SHOWN + "picked 1 of 1 object(s)\n")


def test_readme_marks_the_main_jobs_example():
    examples = find_examples(README)
    assert [e.args for e in examples] == [("pick", "--seed", "2", "--objects", "4")]
    assert examples[0].shown.splitlines()[0] == prompt(examples[0].args)


@pytest.mark.slow
@pytest.mark.parametrize("example", find_examples(README), ids=lambda e: " ".join(e.args))
def test_readme_example_output_is_current(example):
    diffs = differences(example.shown, run_example(example.args))
    assert not diffs, "stale: `python -m flowgrasp.doc_examples --write README.md`\n" + "\n".join(
        diffs
    )
