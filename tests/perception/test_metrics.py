"""Pose metrics against hand-computed cases, a Monte Carlo IoU and the protocol's rules."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from perception.evaluation.metrics import (
    METRIC_KEYS,
    ObjectScore,
    aggregate,
    box_iou,
    geodesic_angle,
    markdown_table,
    rotation_error,
    score_object,
    summary_table,
    symmetric_box_iou,
)
from perception.symmetry import Symmetry

CAN = Symmetry.continuous(flip=True)
BOTTLE = Symmetry.continuous(flip=False)
BOX = Symmetry.box()
MUG = Symmetry.none()


def _pose(rotvec=(0.0, 0.0, 0.0), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _rot(axis: str, degrees: float) -> np.ndarray:
    return Rotation.from_euler(axis, degrees, degrees=True).as_matrix()


def _monte_carlo_iou(T_a, size_a, T_b, size_b, rng, n=200_000) -> float:
    """IoU from points drawn uniformly inside box a, tested against box b."""
    local = rng.uniform(-0.5, 0.5, size=(n, 3)) * size_a
    world = local @ T_a[:3, :3].T + T_a[:3, 3]
    in_b = np.all(np.abs((world - T_b[:3, 3]) @ T_b[:3, :3]) <= size_b / 2, axis=1)
    inter = np.prod(size_a) * in_b.mean()
    return inter / (np.prod(size_a) + np.prod(size_b) - inter)


# -- IoU ------------------------------------------------------------------------------------------
SIZE = np.array([0.2, 0.1, 0.05])


def test_identical_boxes_have_iou_one():
    T = _pose((0.3, -1.2, 0.7), (0.1, -0.2, 0.6))
    assert box_iou(T, SIZE, T, SIZE) == pytest.approx(1.0, abs=1e-12)


def test_box_shifted_by_half_its_length_gives_one_third():
    T_b = _pose(t=(0.1, 0.0, 0.0))
    assert box_iou(np.eye(4), SIZE, T_b, SIZE) == pytest.approx(1 / 3, abs=1e-12)


def test_rotated_rectangle_cross_gives_one_third():
    # Rotated 90 deg about z, a 0.2 x 0.1 footprint overlaps the original in a 0.1 x 0.1 one.
    T_b = _pose((0.0, 0.0, np.pi / 2))
    assert box_iou(np.eye(4), SIZE, T_b, SIZE) == pytest.approx(1 / 3, abs=1e-12)


def test_contained_box_gives_volume_ratio():
    T_b = _pose((0.1, 0.2, 0.3), (0.01, 0.0, 0.0))
    small = np.array([0.05, 0.04, 0.02])
    assert box_iou(np.eye(4), SIZE, T_b, small) == pytest.approx(np.prod(small) / np.prod(SIZE))


@pytest.mark.parametrize(
    "t",
    [
        (0.5, 0.0, 0.0),  # far apart
        (0.2, 0.0, 0.0),  # face contact
        (0.2, 0.1, 0.0),  # edge contact
        (0.2, 0.1, 0.05),  # corner contact
        (0.2 + 1e-9, 0.0, 0.0),  # a hair apart
    ],
)
def test_disjoint_or_touching_boxes_give_zero(t):
    assert box_iou(np.eye(4), SIZE, _pose(t=t), SIZE) == 0.0


def test_rotated_boxes_match_monte_carlo():
    rng = np.random.default_rng(0)
    for _ in range(5):
        size_a, size_b = rng.uniform(0.05, 0.2, size=(2, 3))
        T_a = _pose(Rotation.random(random_state=rng).as_rotvec(), rng.normal(0, 0.02, 3))
        T_b = _pose(Rotation.random(random_state=rng).as_rotvec(), rng.normal(0, 0.02, 3))
        exact = box_iou(T_a, size_a, T_b, size_b)
        assert exact > 0.05  # the cases must overlap to test anything
        assert exact == pytest.approx(_monte_carlo_iou(T_a, size_a, T_b, size_b, rng), abs=0.01)


def test_rejects_non_positive_extents():
    with pytest.raises(ValueError, match="positive"):
        box_iou(np.eye(4), SIZE, np.eye(4), np.array([0.1, 0.0, 0.1]))


_box_args = st.tuples(
    st.lists(st.floats(-np.pi, np.pi), min_size=3, max_size=3),
    st.lists(st.floats(-0.05, 0.05), min_size=3, max_size=3),
    st.lists(st.floats(0.01, 0.2), min_size=3, max_size=3),
)


@settings(max_examples=40, deadline=None)
@given(a=_box_args, b=_box_args, common=_box_args)
def test_iou_is_symmetric_bounded_and_rigid_invariant(a, b, common):
    T_a, s_a = _pose(a[0], a[1]), np.array(a[2])
    T_b, s_b = _pose(b[0], b[1]), np.array(b[2])
    T_c = _pose(common[0], common[1])
    iou = box_iou(T_a, s_a, T_b, s_b)
    assert 0.0 <= iou <= 1.0
    assert box_iou(T_b, s_b, T_a, s_a) == pytest.approx(iou, abs=1e-9)
    assert box_iou(T_c @ T_a, s_a, T_c @ T_b, s_b) == pytest.approx(iou, abs=1e-9)


def test_symmetric_iou_aligns_a_can_rotated_about_its_axis():
    size = np.array([0.07, 0.07, 0.12])
    T_pred = _pose((0.0, 0.0, np.radians(37.0)))
    assert box_iou(np.eye(4), size, T_pred, size) < 0.9
    assert symmetric_box_iou(np.eye(4), size, T_pred, size, CAN) == pytest.approx(1.0)
    assert symmetric_box_iou(np.eye(4), size, T_pred, size, MUG) < 0.9


def test_symmetric_iou_uses_the_discrete_group():
    # A box group that includes a quarter turn about z makes the rotated box match.
    square = Symmetry.discrete([np.eye(3), _rot("z", 90), _rot("z", 180), _rot("z", 270)])
    T_pred = _pose((0.0, 0.0, np.pi / 2))
    assert symmetric_box_iou(np.eye(4), SIZE, T_pred, SIZE, square) == pytest.approx(1.0)
    assert symmetric_box_iou(np.eye(4), SIZE, T_pred, SIZE, BOX) == pytest.approx(1 / 3)


# -- rotation errors ----------------------------------------------------------------------------
def _err_deg(R_pred, symmetry, R_true=None) -> float:
    R_true = np.eye(3) if R_true is None else R_true
    return np.degrees(rotation_error(R_true, R_pred, symmetry))


def test_can_rotated_about_its_axis_has_zero_error():
    assert _err_deg(_rot("z", 73.0), CAN) == pytest.approx(0.0, abs=1e-6)


def test_mug_rotated_90_about_z_has_90():
    assert _err_deg(_rot("z", 90.0), MUG) == pytest.approx(90.0)


def test_box_rotated_180_about_z_has_zero_error_and_90_has_90():
    assert _err_deg(_rot("z", 180.0), BOX) == pytest.approx(0.0, abs=1e-6)
    assert _err_deg(_rot("z", 90.0), BOX) == pytest.approx(90.0)


def test_flipped_can_has_zero_error_and_flipped_bottle_180():
    flip = _rot("x", 180.0)
    assert _err_deg(flip, CAN) == pytest.approx(0.0, abs=1e-6)
    assert _err_deg(flip, BOTTLE) == pytest.approx(180.0)


def test_axis_error_is_the_tilt_of_the_axis():
    R_true = Rotation.random(random_state=3).as_matrix()
    R_pred = R_true @ _rot("z", 50.0) @ _rot("x", 7.0)
    assert _err_deg(R_pred, BOTTLE, R_true) == pytest.approx(7.0)
    assert _err_deg(R_true @ _rot("x", 173.0), CAN, R_true) == pytest.approx(7.0)


def test_geodesic_angle_is_accurate_near_zero_and_pi():
    assert geodesic_angle(np.eye(3), _rot("y", 1e-7)) == pytest.approx(np.radians(1e-7), rel=1e-6)
    near_pi = Rotation.from_rotvec([0.0, np.pi - 1e-7, 0.0]).as_matrix()
    assert geodesic_angle(np.eye(3), near_pi) == pytest.approx(np.pi - 1e-7, abs=1e-9)


def test_rotation_error_matches_the_estimators_symmetry_ops():
    torch = pytest.importorskip("torch")
    from perception.symmetry_ops import symmetric_rotation_error

    rng = np.random.default_rng(1)
    R_true = Rotation.random(20, random_state=rng).as_matrix()
    R_pred = Rotation.random(20, random_state=rng).as_matrix()
    for sym in (MUG, BOX, CAN, BOTTLE):
        ours = [rotation_error(a, b, sym) for a, b in zip(R_true, R_pred)]
        theirs = symmetric_rotation_error(
            torch.from_numpy(R_pred), torch.from_numpy(R_true), symmetry=sym
        )
        np.testing.assert_allclose(ours, theirs.numpy(), atol=1e-6)


# -- per-object scores --------------------------------------------------------------------------
def test_perfect_prediction_scores_perfectly():
    T = _pose((0.4, 0.1, -0.3), (0.05, 0.02, 0.7))
    s = score_object(
        category="box",
        T_cam_obj_true=T,
        size_true=SIZE,
        T_cam_obj_pred=T,
        size_pred=SIZE,
        symmetry=BOX,
    )
    assert s.iou == pytest.approx(1.0)
    assert (s.rotation_error_rad, s.translation_error_m, s.size_error_m) == (0.0, 0.0, 0.0)


def test_errors_of_a_shifted_rescaled_prediction():
    T_pred = _pose(t=(0.03, 0.0, 0.04))
    s = score_object(
        category="box",
        T_cam_obj_true=np.eye(4),
        size_true=SIZE,
        T_cam_obj_pred=T_pred,
        size_pred=SIZE * np.array([1.1, 1.0, 0.7]),
        symmetry=BOX,
    )
    assert s.translation_error_m == pytest.approx(0.05)
    assert s.size_error_m == pytest.approx((0.02 + 0.0 + 0.015) / 3)
    assert s.size_error_rel == pytest.approx((0.1 + 0.0 + 0.3) / 3)


def test_nocs_mug_convention_treats_a_hidden_handle_as_symmetric():
    args = dict(
        category="mug",
        T_cam_obj_true=np.eye(4),
        size_true=np.array([0.12, 0.09, 0.1]),
        T_cam_obj_pred=_pose((0.0, 0.0, np.pi / 2)),
        size_pred=np.array([0.12, 0.09, 0.1]),
        symmetry=MUG,
    )
    strict = score_object(**args, handle_visible=False)
    nocs = score_object(**args, handle_visible=False, nocs_mug_convention=True)
    seen = score_object(**args, handle_visible=True, nocs_mug_convention=True)
    assert np.degrees(strict.rotation_error_rad) == pytest.approx(90.0)
    assert np.degrees(seen.rotation_error_rad) == pytest.approx(90.0)
    assert nocs.rotation_error_rad == pytest.approx(0.0, abs=1e-9)
    assert nocs.iou == pytest.approx(1.0) and strict.iou < 0.7


# -- aggregation and tables ---------------------------------------------------------------------
def _score(category, deg, cm, iou=0.8) -> ObjectScore:
    return ObjectScore(category, iou, np.radians(deg), cm / 100, 0.01, 0.1)


def test_thresholds_count_an_object_inclusively():
    summary = aggregate([_score("can", 4.0, 1.5)])["mean"]
    assert summary["5deg2cm"] == 100.0 and summary["iou75"] == 100.0
    summary = aggregate([_score("can", 6.0, 1.5)])["mean"]
    assert summary["5deg2cm"] == 0.0 and summary["10deg2cm"] == 100.0
    summary = aggregate([_score("can", 5.0, 2.0, iou=0.5)])["mean"]
    assert summary["5deg2cm"] == 100.0 and summary["iou50"] == 100.0 and summary["iou75"] == 0.0
    assert aggregate([_score("can", 3.0, 2.5)])["mean"]["5deg2cm"] == 0.0


def test_mean_is_over_categories_not_objects():
    scores = [_score("can", 1.0, 1.0)] * 3 + [_score("mug", 20.0, 1.0)]
    summary = aggregate(scores)
    assert summary["num_objects"] == 4
    assert summary["per_category"]["can"]["5deg2cm"] == 100.0
    assert summary["per_category"]["can"]["num_objects"] == 3
    assert summary["per_category"]["mug"]["5deg2cm"] == 0.0
    assert summary["mean"]["5deg2cm"] == 50.0
    assert summary["mean"]["rot_err_deg"] == pytest.approx((1.0 + 20.0) / 2)
    assert summary["mean"]["trans_err_cm"] == pytest.approx(1.0)
    assert summary["mean"]["size_err_cm"] == pytest.approx(1.0)
    assert summary["mean"]["size_err_pct"] == pytest.approx(10.0)
    assert set(summary["mean"]) == set(METRIC_KEYS)
    assert json.loads(json.dumps(summary)) == summary


def test_aggregate_rejects_an_empty_list():
    with pytest.raises(ValueError):
        aggregate([])


def test_markdown_tables():
    summary = aggregate([_score("can", 1.0, 1.0), _score("mug", 20.0, 1.0)])
    lines = summary_table(summary).strip().splitlines()
    assert lines[0] == "| metric | can | mug | mean |"
    assert len(lines) == 2 + len(METRIC_KEYS)
    assert "| 5deg2cm | 100.0 | 0.0 | 50.0 |" in lines
    compare = markdown_table(
        {"ours": summary["mean"], "icp": {"iou25": 12.345}}, metrics=("iou25", "5deg2cm")
    )
    assert compare.splitlines()[2:] == ["| IoU25 | 100.0 | 12.3 |", "| 5deg2cm | 50.0 | - |"]


def test_iou_of_poses_stored_in_float32_is_exact():
    # Poses that went through float32 are rigid only to ~1e-7: the box must still be whole.
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    Q, _ = np.linalg.qr(A)
    Q *= np.sign(np.linalg.det(Q))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Q, [0.1, -0.05, 0.7]
    T32 = T.astype(np.float32)
    size = np.array([0.061, 0.061, 0.119], dtype=np.float32)
    assert box_iou(T32, size, T32, size) == pytest.approx(1.0, abs=1e-6)
    shifted = T.copy()
    shifted[:3, 3] += 0.002 * Q[:, 0]
    expected = (0.061 - 0.002) / (0.061 + 0.002)
    assert box_iou(T32, size, shifted.astype(np.float32), size) == pytest.approx(expected, abs=1e-4)
