"""Segmentation of synthetic frames (a plane and boxes, ray-cast in numpy) and its metrics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from perception.evaluation.segmentation_metrics import (
    LabelledFrame,
    aggregate,
    evaluate_frames,
    instance_metrics,
    match_instances,
)
from perception.frames.segmentation import SegmentationConfig, segment

H, W = 240, 320
K = np.array([[290.0, 0.0, 160.0], [0.0, 290.0, 119.0], [0.0, 0.0, 1.0]])
TABLE_RGB = (158, 128, 97)


def _look_at(eye, target) -> np.ndarray:
    """(4, 4) T_world_cam, OpenCV axes, image up towards world +z."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, np.cross(forward, right), forward])
    T[:3, 3] = eye
    return T


T_WORLD_CAM = _look_at([0.0, -0.6, 0.55], [0.0, 0.0, 0.03])


def _render(boxes, *, T_world_cam=T_WORLD_CAM, table=True, noise=0.0, dropout=0.0, seed=0):
    """Ray-cast axis-aligned world boxes ``(lo, hi, rgb)`` on the table z = 0 (|x|, |y| <
    0.5 m). Returns (color, depth, gt): shading by face, so that one box shows several
    brightnesses; gt labels 1..len(boxes) in order, 0 for the table and for nothing."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:H, 0:W]
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((H, W))], -1)
    R, eye = T_world_cam[:3, :3], T_world_cam[:3, 3]
    rays = rays_cam @ R.T  # world direction per pixel, scaled so that camera z = 1
    best = np.full((H, W), np.inf)
    color = np.zeros((H, W, 3))
    gt = np.zeros((H, W), np.int32)
    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    if table:
        t = -eye[2] / np.where(np.abs(rays[..., 2]) > 1e-9, rays[..., 2], 1e-9)
        hit = rays[..., :2] * t[..., None] + eye[:2]
        on = (t > 0) & (np.abs(hit) < 0.5).all(-1)
        best[on] = t[on]
        color[on] = np.array(TABLE_RGB) * (0.6 + 0.4 * light[2])
    safe = np.where(np.abs(rays) > 1e-12, rays, 1e-12)
    for k, (lo, hi, rgb) in enumerate(boxes, start=1):
        t1, t2 = (np.asarray(lo) - eye) / safe, (np.asarray(hi) - eye) / safe
        near, far = np.minimum(t1, t2), np.maximum(t1, t2)
        t_in, t_out = near.max(-1), far.min(-1)
        hit = (t_in <= t_out) & (t_in > 0) & (t_in < best)
        axis = near.argmax(-1)
        normal = np.zeros((H, W, 3))
        np.put_along_axis(
            normal, axis[..., None], -np.sign(np.take_along_axis(rays, axis[..., None], -1)), -1
        )
        shade = 0.45 + 0.55 * np.clip(normal @ light, 0, 1)
        best[hit], gt[hit] = t_in[hit], k
        color[hit] = np.asarray(rgb, float) * shade[hit, None]
    depth = np.where(np.isfinite(best), best, 0.0)  # t along a z = 1 ray is the depth
    if noise:
        depth = np.where(depth > 0, depth + noise * depth**2 * rng.standard_normal((H, W)), 0)
    if dropout:
        depth[rng.random((H, W)) < dropout] = 0.0
    return np.clip(color, 0, 255).astype(np.uint8), depth.astype(np.float32), gt


def _box(cx, cy, sx, sy, sz, rgb):
    return ((cx - sx / 2, cy - sy / 2, 0.0), (cx + sx / 2, cy + sy / 2, sz), rgb)


THREE = [
    _box(-0.12, 0.0, 0.06, 0.05, 0.08, (200, 40, 40)),
    _box(0.0, 0.05, 0.05, 0.05, 0.04, (40, 160, 60)),
    _box(0.13, -0.02, 0.04, 0.08, 0.12, (50, 70, 200)),
]


@pytest.mark.parametrize("with_pose", [True, False])
def test_boxes_on_a_plane_are_found(with_pose):
    color, depth, gt = _render(THREE, noise=0.0015, dropout=0.01, seed=1)
    seg = segment(color, depth, K, T_world_cam=T_WORLD_CAM if with_pose else None)
    m = instance_metrics(seg.labels, gt)
    assert seg.reason == ""
    assert m["num_pred"] == 3 and m["true_positives"] == 3 and min(m["matched_iou"]) > 0.9
    # The plane is the table: its normal is world up seen from the camera, and the camera
    # is 0.55 m above it.
    up_cam = T_WORLD_CAM[2, :3]  # world +z in camera coordinates
    assert seg.plane_cam[:3] @ up_cam > 0.999 and abs(seg.plane_cam[3] - 0.55) < 0.005
    for inst in seg.instances:
        v, u = np.nonzero(inst.mask)
        assert inst.points_cam.dtype == np.float64 and len(inst.points_cam) == len(v)
        np.testing.assert_allclose(inst.points_cam[:, 2], depth[v, u], rtol=1e-6)
        np.testing.assert_array_equal(inst.colors, color[v, u])
        assert (seg.labels[inst.mask] == inst.id).all() and (depth[inst.mask] > 0).all()
    assert "total" in seg.timing_ms


def test_touching_boxes_of_different_colour_are_separated():
    # Same height, faces in contact: no depth jump between the tops, only colour.
    boxes = [
        _box(-0.03, 0.0, 0.06, 0.06, 0.05, (200, 60, 40)),
        _box(0.03, 0.0, 0.06, 0.06, 0.05, (40, 90, 200)),
    ]
    color, depth, gt = _render(boxes, noise=0.0015, seed=2)
    m = instance_metrics(segment(color, depth, K, T_world_cam=T_WORLD_CAM).labels, gt)
    assert m["num_pred"] == 2 and m["true_positives"] == 2 and min(m["matched_iou"]) > 0.9
    assert m["under_segmented"] == 0


def test_same_colour_fragment_joins_its_neighbour_but_not_a_distant_twin():
    rgb = (180, 60, 160)
    body = _box(-0.05, 0.0, 0.08, 0.08, 0.08, rgb)
    handle = _box(0.006, -0.03, 0.012, 0.02, 0.04, rgb)  # 1 cm off: apart in the image
    twin = _box(0.15, 0.0, 0.02, 0.02, 0.04, rgb)  # the same colour, 10 cm off
    color, depth, gt = _render([body, handle, twin], seed=3)
    seg = segment(color, depth, K, T_world_cam=T_WORLD_CAM)
    assert len(seg.instances) == 2
    assert len(np.unique(seg.labels[gt == 1])) == 1
    assert np.unique(seg.labels[gt == 2]).tolist() == np.unique(seg.labels[gt == 1]).tolist()
    assert np.unique(seg.labels[gt == 3]) != np.unique(seg.labels[gt == 1])


def test_an_object_cut_in_two_by_an_occluder_stays_one():
    long_box = _box(0.0, 0.08, 0.24, 0.04, 0.05, (60, 150, 70))
    post = _box(0.0, -0.05, 0.03, 0.03, 0.2, (200, 50, 50))  # in front, taller: cuts the view
    color, depth, gt = _render([long_box, post], seed=4)
    assert ndimage.label(gt == 1)[1] == 2  # the long box shows as two pieces
    seg = segment(color, depth, K, T_world_cam=T_WORLD_CAM)
    m = instance_metrics(seg.labels, gt)
    assert m["num_pred"] == 2 and m["true_positives"] == 2 and m["over_segmented"] == 0


def test_an_empty_table_gives_no_instance_and_says_why():
    color, depth, _ = _render([], noise=0.0015, seed=5)
    seg = segment(color, depth, K, T_world_cam=T_WORLD_CAM)
    assert seg.instances == [] and not seg.labels.any()
    assert seg.reason == "nothing above the table" and seg.plane_cam is not None


def test_no_horizontal_plane_gives_no_instance_and_says_why():
    # Looking straight at a wall: a plane, but not the table's orientation.
    color, depth, _ = _render([], table=False)
    depth[:] = 0.8
    seg = segment(color, depth, K, T_world_cam=T_WORLD_CAM)
    assert seg.instances == [] and seg.plane_cam is None
    assert seg.reason.startswith("no table plane")
    # Scattered points hold no plane at all.
    rng = np.random.default_rng(6)
    scattered = rng.uniform(0.4, 2.0, (H, W)).astype(np.float32)
    seg = segment(color, scattered, K)
    assert seg.instances == [] and seg.reason.startswith("no table plane")


def test_ignored_pixels_are_never_part_of_an_instance():
    color, depth, gt = _render(THREE, seed=7)
    ignore = gt == 3  # e.g. the robot's own body, and the left half of box 1
    v, u = np.nonzero(gt == 1)
    ignore[v[u < np.median(u)], u[u < np.median(u)]] = True
    seg = segment(color, depth, K, T_world_cam=T_WORLD_CAM, ignore=ignore)
    assert not seg.labels[ignore].any()
    assert len(seg.instances) == 2  # box 3 is gone, box 1 keeps its visible half
    assert not seg.labels[gt == 3].any() and seg.labels[gt == 1].any()
    seg = segment(color, depth, K, ignore=np.ones((H, W), bool))
    assert seg.instances == [] and seg.reason.startswith("no valid depth")


def test_a_region_taller_than_any_object_is_dropped():
    # The view shows the pole up to ~0.33 m: above max_height, not its lower part alone.
    pole = _box(0.1, 0.05, 0.03, 0.03, 0.6, (200, 200, 200))
    color, depth, gt = _render([THREE[0], pole], seed=8)
    seg = segment(
        color, depth, K, T_world_cam=T_WORLD_CAM, config=SegmentationConfig(max_height=0.25)
    )
    assert len(seg.instances) == 1 and not seg.labels[gt == 2].any()
    assert len(segment(color, depth, K, T_world_cam=T_WORLD_CAM).instances) == 2
    color, depth, _ = _render([pole], seed=8)
    seg = segment(color, depth, K, config=SegmentationConfig(max_height=0.25))
    assert seg.instances == [] and "looks like an object" in seg.reason


def test_segmentation_is_deterministic():
    color, depth, _ = _render(THREE, noise=0.0015, dropout=0.01, seed=9)
    a = segment(color, depth, K, T_world_cam=T_WORLD_CAM)
    b = segment(color, depth, K, T_world_cam=T_WORLD_CAM)
    np.testing.assert_array_equal(a.labels, b.labels)


def test_min_pixels_drops_small_instances():
    color, depth, gt = _render(THREE, seed=10)
    sizes = sorted(int((gt == k).sum()) for k in (1, 2, 3))
    seg = segment(color, depth, K, config=SegmentationConfig(min_pixels=sizes[0] + 50))
    assert len(seg.instances) == 2


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(depth=np.zeros((H, W, 1), np.float32)), "depth must be"),
        (dict(depth=np.ones((H, W), np.uint16)), "millimetres"),
        (dict(color=np.zeros((H, W, 3), np.float32)), "color must be"),
        (dict(color=np.zeros((H + 1, W, 3), np.uint8)), "color must be"),
        (dict(K=np.eye(4)), "K must be"),
        (dict(ignore=np.zeros((H, W), np.uint8)), "ignore must be"),
        (dict(T_world_cam=np.diag([2.0, 1.0, 1.0, 1.0])), "rigid"),
    ],
)
def test_malformed_input_is_refused(change, message):
    color, depth, _ = _render(THREE)
    args = dict(color=color, depth=depth, K=K, T_world_cam=None, ignore=None) | change
    with pytest.raises(ValueError, match=message):
        segment(args.pop("color"), args.pop("depth"), args.pop("K"), **args)


def test_bad_depth_values_are_refused():
    color, depth, _ = _render(THREE)
    for bad, message in [
        (np.where(depth > 0.7, np.nan, depth), "NaN or inf"),
        (np.where(depth > 0.7, np.inf, depth), "NaN or inf"),
        (-depth, ">= 0"),
        (np.zeros_like(depth), "no valid reading"),
        (depth * 1000.0, "millimetres"),
    ]:
        with pytest.raises(ValueError, match=message):
            segment(color, bad.astype(np.float32), K)


# -- metrics -----------------------------------------------------------------------------


def _squares() -> np.ndarray:
    gt = np.zeros((40, 60), np.int32)
    gt[5:15, 5:15] = 1
    gt[5:15, 25:35] = 2
    gt[20:35, 40:55] = 3
    return gt


def test_metrics_of_a_perfect_prediction_with_other_ids():
    gt = _squares()
    pred = np.select([gt == 1, gt == 2, gt == 3], [7, 3, 5], 0)
    m = instance_metrics(pred, gt)
    assert (m["precision"], m["recall"], m["mean_iou"]) == (1.0, 1.0, 1.0)
    assert m["over_segmented"] == m["under_segmented"] == 0
    assert sorted((p, g) for p, g, _ in match_instances(pred, gt).pairs) == [(3, 2), (5, 3), (7, 1)]


def test_metrics_of_a_split_object():
    gt = _squares()
    pred = gt.copy()
    pred[5:15, 11:15] = 9  # object 1 cut 60 / 40
    m = instance_metrics(pred, gt)
    assert m["num_pred"] == 4 and m["true_positives"] == 3
    assert m["precision"] == 0.75 and m["recall"] == 1.0
    assert m["over_segmented"] == 1 and m["under_segmented"] == 0
    assert m["best_iou"][0] == pytest.approx(0.6)


def test_metrics_of_merged_objects():
    gt = _squares()
    pred = np.where(gt > 0, 1, 0)
    pred[gt == 3] = 2
    m = instance_metrics(pred, gt)
    assert m["under_segmented"] == 1 and m["over_segmented"] == 0
    # The merged instance has IoU exactly 0.5 with each of its two: one matches (inclusive).
    assert m["true_positives"] == 2 and m["recall"] == pytest.approx(2 / 3)
    assert instance_metrics(pred, gt, iou_threshold=0.51)["true_positives"] == 1


def test_metrics_of_missed_objects():
    gt = _squares()
    m = instance_metrics(np.zeros_like(gt), gt)
    assert m["recall"] == 0.0 and m["precision"] == 1.0 and m["mean_iou"] is None
    assert m["best_iou"] == [0.0, 0.0, 0.0]
    pred = np.where(gt == 2, 4, 0)
    m = instance_metrics(pred, gt)
    assert m["recall"] == pytest.approx(1 / 3) and m["precision"] == 1.0


def test_aggregate_counts_over_frames():
    gt = _squares()
    frames = [instance_metrics(gt, gt), instance_metrics(np.zeros_like(gt), gt)]
    total = aggregate(frames)
    assert total["num_gt"] == 6 and total["true_positives"] == 3
    assert total["recall"] == 0.5 and total["precision"] == 1.0 and total["mean_iou"] == 1.0


def test_evaluate_frames_scores_the_segmentation():
    color, depth, gt = _render(THREE, noise=0.0015, seed=11)
    result = evaluate_frames([LabelledFrame(color, depth, K, gt, T_WORLD_CAM)])
    assert result["recall"] == 1.0 and result["precision"] == 1.0
    assert len(result["per_frame"]) == 1 and result["median_ms"] > 0


def test_the_colour_noise_is_measured_on_the_frame():
    from perception.frames.regions import colour_noise

    rng = np.random.default_rng(0)
    grey = np.full((120, 160, 3), 90, np.uint8)
    assert colour_noise(grey) == 0.0
    for sigma in (2.0, 4.0, 8.0):
        noisy = np.clip(grey + rng.normal(0.0, sigma, grey.shape), 0, 255).astype(np.uint8)
        assert colour_noise(noisy) == pytest.approx(sigma, rel=0.15)
