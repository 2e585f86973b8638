"""`flowgrasp place`: a pick, then the object set down upright at a target, planned from
what the robot perceived and judged against the truth afterwards."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from flowgrasp.place import PlaceTaskConfig, place_target, run


def test_a_seeded_place_sets_the_object_down_where_asked(tmp_path):
    out = tmp_path / "place.json"
    assert run(PlaceTaskConfig(seed=9, json=out)) == 0
    result = json.loads(out.read_text())
    assert result["pick"]["outcome"] == "SUCCESS", result["pick"]
    place = result["place"]
    assert place["outcome"] == "PLACED", place
    assert place["distance_m"] <= 0.02 and place["angle_deg"] <= 10.0
    assert place["contact"]  # the guarded descent stopped on the wrist sensor


def test_the_default_target_moves_the_object_and_fixes_the_yaw_that_matters():
    start = np.array([0.5, 0.0])
    mug, can = place_target(4, "mug", start), place_target(4, "can", start)
    assert np.linalg.norm(np.array(mug.xy) - start) >= 0.12
    assert mug.yaw is not None and can.yaw is None
    assert place_target(4, "mug", start, any_yaw=True).yaw is None
    given = place_target(4, "can", start, x=0.4, y=-0.2, yaw_deg=90.0)
    assert given.xy == (0.4, -0.2) and given.yaw == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"x": 0.4}, "--x and --y together"),
        ({"x": 0.4, "y": float("nan")}, "--y must be a finite number"),
        ({"yaw_deg": 10.0, "any_yaw": True}, "give one"),
        ({"category": "teapot"}, "teapot"),
    ],
)
def test_a_target_that_is_no_target_is_one_clear_error(options, message):
    with pytest.raises(ValueError, match=message):
        PlaceTaskConfig(**options)


@pytest.mark.parametrize(
    ("seed", "category", "planner"),
    [
        (101, "bowl", "oracle"),  # placed from the pose it was planned with, not the lifted one
        (123, "cup", "robust"),  # a rim pinch let go of as wide as the cup allows
    ],
)
def test_a_place_lets_go_of_the_object_where_it_was_meant_to_land(
    seed, category, planner, tmp_path
):
    out = tmp_path / "place.json"
    assert run(PlaceTaskConfig(seed=seed, category=category, planner=planner, json=out)) == 0
    place = json.loads(out.read_text())["place"]
    assert place["outcome"] == "PLACED", place
    assert place["distance_m"] <= 0.02 and place["angle_deg"] <= 10.0


def test_a_look_in_the_hand_finds_the_held_object_and_says_how_far_it_moved(tmp_path):
    out = tmp_path / "place.json"
    assert run(PlaceTaskConfig(seed=106, category="mug", in_hand_look=True, json=out)) == 0
    look = json.loads(out.read_text())["place"]["in_hand_look"]
    assert look["taken"] and look["used"], look
    assert 0.0 <= look["moved_cm"] < 5.0 and 0.0 <= look["turned_deg"] < 30.0, look
    plain = tmp_path / "plain.json"
    assert run(PlaceTaskConfig(seed=106, category="mug", json=plain)) == 0
    assert json.loads(plain.read_text())["place"]["in_hand_look"] == {"taken": False}
