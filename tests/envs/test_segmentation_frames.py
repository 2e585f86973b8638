"""Segmentation of rendered tabletop frames (noisy depth, as the pipeline sees them).

Ground truth: the simulator's body ids of the objects, mapped to 1..K; the table and the
robot are background, and the robot's pixels are passed as ``ignore`` as the pipeline does.
Development instances and seeds only (held-out episode seeds start at 1,000,000).
"""

from __future__ import annotations

import numpy as np
import pytest

from envs.camera import CameraIntrinsics, ViewpointSampler, look_at, render
from envs.categories import CATEGORY_NAMES, instance_seed, make_instance
from envs.scene import TABLE_TOP_Z, SceneConfig, TabletopScene
from envs.sensor import DEFAULT_SENSOR, make_depth_model
from geometry.rigid import apply, invert, make_T, rot_z
from perception.evaluation.segmentation_metrics import instance_metrics, match_instances
from perception.frames.regions import chromaticity
from perception.frames.segmentation import SegmentationConfig, segment

INTRINSICS = CameraIntrinsics()


@pytest.fixture(scope="module")
def scene(cache_dir):
    with TabletopScene(
        None, config=SceneConfig(split="test", max_objects=6), cache_dir=cache_dir
    ) as s:
        yield s


def _frame(scene, T_world_cam, seed, sensor_name=DEFAULT_SENSOR):
    """(color, noisy depth, gt labels 1..K in scene.objects order, robot mask), the depth
    through the pipeline's sensor model unless ``sensor_name`` names another."""
    frame = render(scene.client, INTRINSICS, T_world_cam)
    sensor = make_depth_model(sensor_name)
    depth = sensor.apply(frame.depth, np.random.default_rng([seed, 13]), intrinsics=INTRINSICS)
    gt = np.zeros(frame.seg.shape, np.int32)
    for k, obj in enumerate(scene.objects, start=1):
        gt[frame.seg == obj.body_id] = k
    return frame.rgb, depth, gt, frame.seg == scene.panda.body_id


def _segment(color, depth, T_world_cam, robot):
    return segment(color, depth, INTRINSICS.K, T_world_cam=T_world_cam, ignore=robot)


def _place_upright(scene, instances, xs, ys):
    scene.reset(None)
    for inst, x, y in zip(instances, xs, ys):
        scene.add_object(inst, make_T(np.eye(3), [x, y, TABLE_TOP_Z + inst.size[2] / 2 + 5e-4]))


def _clutter_frame(scene, seed: int):
    """Five settled test-split objects drawn from ``seed``, seen from the pipeline's first
    viewpoint: (T_world_cam, (color, depth, truth, robot mask))."""
    rng = np.random.default_rng([seed, 7])
    picks = [CATEGORY_NAMES[int(rng.integers(len(CATEGORY_NAMES)))] for _ in range(5)]
    instances = [make_instance(c, instance_seed("test", int(rng.integers(100)))) for c in picks]
    scene.reset(seed, instances=instances)
    T_world_cam = ViewpointSampler().sample(np.random.default_rng([seed, 11, 0]))
    return T_world_cam, _frame(scene, T_world_cam, seed)


def test_clutter_objects_are_found(scene):
    # Five settled test-split objects per scene, seen from the pipeline's viewpoints.
    for seed in (21, 22, 23):
        T_world_cam, (color, depth, gt, robot) = _clutter_frame(scene, seed)
        seg = _segment(color, depth, T_world_cam, robot)
        m = instance_metrics(seg.labels, gt)
        assert m["num_gt"] >= 4, "the view should show most of the clutter"
        assert m["recall"] >= 0.8 and m["precision"] >= 0.8, (seed, m)
        assert not seg.labels[robot].any()


def test_the_tables_noise_through_the_stereo_model_is_no_object(scene):
    # Frames where correlated blobs of the table's noise passed the fixed 6 mm height: the
    # height bar follows the table's measured noise (``noise_sigmas``), so none does.
    spurious_at_fixed_height = 0
    for seed in (26, 38, 40):
        T_world_cam, (color, depth, gt, robot) = _clutter_frame(scene, seed)
        m = instance_metrics(_segment(color, depth, T_world_cam, robot).labels, gt)
        assert m["precision"] == 1.0 and m["recall"] >= 0.8, (seed, m)
        fixed = segment(
            color,
            depth,
            INTRINSICS.K,
            T_world_cam=T_world_cam,
            ignore=robot,
            config=SegmentationConfig(noise_sigmas=0.0),
        )
        spurious_at_fixed_height += len(fixed.instances) - m["num_gt"]
    assert spurious_at_fixed_height >= 3


def test_touching_objects_are_separated(scene):
    # A box against a can, faces in contact along y; their colours differ (checked).
    box = make_instance("box", instance_seed("test", 3))
    can = make_instance("can", instance_seed("test", 5))
    y_box = -0.5 * box.size[1]
    _place_upright(scene, [box, can], [0.5, 0.5], [y_box, 0.5 * can.size[1]])
    T_world_cam = look_at([0.95, 0.25, 0.45], [0.5, 0.0, 0.03])
    color, depth, gt, robot = _frame(scene, T_world_cam, 1)
    chroma = chromaticity(color)
    assert np.abs(chroma[gt == 1].mean(0) - chroma[gt == 2].mean(0)).sum() > 0.1
    padded = np.pad(gt == 1, 1)
    grown = padded[:-2, 1:-1] | padded[2:, 1:-1] | padded[1:-1, :-2] | padded[1:-1, 2:]
    assert (grown & (gt == 2)).sum() >= 10, "the two should touch in the image too"
    m = instance_metrics(_segment(color, depth, T_world_cam, robot).labels, gt)
    assert m["true_positives"] == 2 and m["num_pred"] == 2 and min(m["matched_iou"]) > 0.8
    assert m["under_segmented"] == 0


def _handle_pixels(scene, obj, T_world_cam, depth) -> np.ndarray:
    """(H, W) bool: the mug's pixels further from its axis than its wall (the handle)."""
    frame_seg = render(scene.client, INTRINSICS, T_world_cam).seg
    v, u = np.nonzero((frame_seg == obj.body_id) & (depth > 0))
    K = INTRINSICS.K
    z = depth[v, u].astype(float)
    points_cam = np.column_stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
    T_obj_cam = invert(invert(T_world_cam) @ scene.T_world_obj(obj.body_id))
    q = apply(T_obj_cam, points_cam)
    params = obj.instance.params
    # The generator's axis, in the canonical (bbox-centred) frame: the body's far side
    # bounds the bbox at -x.
    axis_x = -0.5 * obj.size[0] + params["radius"] * (1 + params["flare"])
    height = np.clip((q[:, 2] + 0.5 * obj.size[2]) / params["height"], 0, 1)
    wall = params["radius"] * (1 + params["flare"] * height)
    handle = (np.hypot(q[:, 0] - axis_x, q[:, 1]) > wall + 0.002) & (q[:, 0] > axis_x)
    out = np.zeros(depth.shape, bool)
    out[v[handle], u[handle]] = True
    return out


def _share_with_body(labels, gt, handle) -> float:
    """Share of the handle's pixels in the label holding most of the mug's other pixels."""
    ids, counts = np.unique(labels[(gt == 1) & ~handle], return_counts=True)
    body = ids[np.argmax(np.where(ids == 0, 0, counts))]
    return float((labels[handle] == body).mean()) if body > 0 else 0.0


def _mugs_with_a_wide_handle(count: int) -> list[int]:
    """Test-stream mug indices whose handle reaches out at least 2.5 cm (a small ear-shaped
    handle hides behind the body from this view)."""
    out = []
    for index in range(100):
        params = make_instance("mug", instance_seed("test", index)).params
        if params["handle_reach"] >= 0.025 and params["handle_style"] in ("c", "d"):
            out.append(index)
    return out[:count]


@pytest.mark.parametrize("sensor_name", [DEFAULT_SENSOR, "simple"])
@pytest.mark.parametrize("index", _mugs_with_a_wide_handle(3))
def test_a_mug_keeps_its_handle(scene, index, sensor_name):
    mug = make_instance("mug", instance_seed("test", index))
    _place_upright(scene, [mug], [0.5], [0.0])
    # From behind and to the side of the handle (which points along +x), 45 deg up: the
    # handle peeks out past the body and the inside shows.
    T_world_cam = look_at([0.288, 0.367, 0.464], [0.5, 0.0, 0.04])
    color, depth, gt, robot = _frame(scene, T_world_cam, index, sensor_name)
    handle = _handle_pixels(scene, scene.objects[0], T_world_cam, depth)
    assert handle.sum() >= 30, "the handle should be in view"
    if sensor_name == "simple":
        # That model drops half the pixels at depth edges, which cuts the handle from the
        # body in the image: the colour merge has to join them again. Through the stereo
        # model, as with exact depth, those pixels stay and the handle is often attached
        # already; either way the result below must hold.
        unmerged = segment(
            color,
            depth,
            INTRINSICS.K,
            T_world_cam=T_world_cam,
            ignore=robot,
            config=SegmentationConfig(merge_colour=-1.0),
        )
        share = _share_with_body(unmerged.labels, gt, handle)
        assert share < 0.5, "the handle should look apart"
    seg = _segment(color, depth, T_world_cam, robot)
    pairs = match_instances(seg.labels, gt, iou_threshold=0.8).pairs
    assert len(seg.instances) == 1 and len(pairs) == 1
    assert _share_with_body(seg.labels, gt, handle) >= 0.8


@pytest.mark.parametrize("grouping", ["colour", "creases", "boundary", "votes"])
@pytest.mark.parametrize("sigma", [2.0, 4.0, 8.0])
@pytest.mark.parametrize("shade", ["dark", "bright"])
def test_a_cameras_colour_noise_does_not_break_objects_apart(scene, sigma, shade, grouping):
    # Three boxes apart; a camera's colour noise (sigma in 8-bit levels, Gaussian per channel
    # and pixel) made 11 or 0 instances of the dark ones and 14 of the bright ones at 8
    # before the colour links allowed for the noise measured on the frame.
    from envs.categories import box_instance

    rgbas = {
        "dark": [(0.15, 0.1, 0.08, 1), (0.08, 0.14, 0.1, 1), (0.1, 0.1, 0.16, 1)],
        "bright": [(0.8, 0.5, 0.2, 1), (0.2, 0.6, 0.3, 1), (0.3, 0.4, 0.8, 1)],
    }[shade]
    boxes = [box_instance((0.12, 0.08, 0.06), rgba=rgba) for rgba in rgbas]
    _place_upright(scene, boxes, [0.45, 0.55, 0.5], [-0.12, 0.0, 0.12])
    T_world_cam = look_at([0.95, 0.25, 0.45], [0.5, 0.0, 0.03])
    color, depth, gt, robot = _frame(scene, T_world_cam, 1)
    noise = np.random.default_rng(int(sigma)).normal(0.0, sigma, color.shape)
    noisy = np.clip(color + noise, 0, 255).astype(np.uint8)
    config = SegmentationConfig(grouping=grouping)
    seg = segment(noisy, depth, INTRINSICS.K, T_world_cam=T_world_cam, ignore=robot, config=config)
    m = instance_metrics(seg.labels, gt)
    assert m["num_gt"] == 3 and m["num_pred"] == 3, m
    assert m["recall"] == 1.0 and m["precision"] == 1.0 and min(m["matched_iou"]) > 0.85, m


CREASES = SegmentationConfig(grouping="creases")
BOUNDARY = SegmentationConfig(grouping="boundary")
VOTES = SegmentationConfig(grouping="votes")


def _painted_frame(scene, T_world_cam, seed, weights):
    """``_frame`` with every object's pattern of ``weights`` painted on and a camera's colour
    noise (the realistic camera's 'indoor' level)."""
    from envs.appearance import CameraModel, paint
    from envs.colour_sensor import ColourNoise

    frame = render(scene.client, INTRINSICS, T_world_cam)
    rgb = paint(frame, scene, CameraModel(pattern_weights=weights), np.random.default_rng(seed))
    color, depth, gt, robot = _frame(scene, T_world_cam, seed)
    return ColourNoise.indoor().apply(rgb, np.random.default_rng(seed + 1)), depth, gt, robot


VIEWS = (
    look_at([0.95, 0.25, 0.45], [0.5, 0.0, 0.03]),
    look_at([0.5, -0.45, 0.6], [0.5, 0.0, 0.03]),
    look_at([0.85, -0.3, 0.7], [0.5, 0.0, 0.03]),
)


@pytest.mark.parametrize("kind", ["label", "stripes", "print"])
@pytest.mark.parametrize("config", [CREASES, BOUNDARY, VOTES], ids=["creases", "boundary", "votes"])
def test_a_printed_box_is_one_object_by_its_creases_and_pieces_by_its_colours(scene, kind, config):
    from envs.categories import box_instance

    weights = {"label": (0, 1, 0, 0), "stripes": (0, 0, 1, 0), "print": (0, 0, 0, 1)}[kind]
    box = box_instance((0.12, 0.1, 0.08), rgba=(0.3, 0.55, 0.75, 1))
    scene.reset(None)
    scene.add_object(box, make_T(rot_z(0.3), [0.5, 0.0, TABLE_TOP_Z + 0.04 + 5e-4]))
    split = 0
    for seed, T_world_cam in enumerate(VIEWS):
        color, depth, gt, robot = _painted_frame(scene, T_world_cam, seed, weights)
        by_creases = segment(
            color, depth, INTRINSICS.K, T_world_cam=T_world_cam, ignore=robot, config=config
        )
        m = instance_metrics(by_creases.labels, gt)
        assert m["num_pred"] == 1 and m["true_positives"] == 1, (seed, m)
        assert min(m["matched_iou"]) > 0.9
        split += len(_segment(color, depth, T_world_cam, robot).instances) > 1
    assert split >= 2, "colour links alone should cut the pattern into pieces"


@pytest.mark.parametrize("config", [CREASES, BOUNDARY, VOTES], ids=["creases", "boundary", "votes"])
def test_touching_cans_of_one_colour_are_two_objects_by_their_crease(scene, config):
    import dataclasses

    blue = (0.3, 0.55, 0.75, 1)
    cans = [
        dataclasses.replace(make_instance("can", instance_seed("test", i)), rgba=blue)
        for i in (1, 2)
    ]
    radii = [0.5 * c.size[0] for c in cans]
    _place_upright(scene, cans, [0.5, 0.5], [-radii[0], radii[1]])
    merged_by_colour = 0
    for seed, T_world_cam in enumerate(VIEWS):
        color, depth, gt, robot = _painted_frame(scene, T_world_cam, seed, (1, 0, 0, 0))
        by_creases = segment(
            color, depth, INTRINSICS.K, T_world_cam=T_world_cam, ignore=robot, config=config
        )
        m = instance_metrics(by_creases.labels, gt)
        assert m["num_gt"] == 2 and m["num_pred"] == 2 and m["true_positives"] == 2, (seed, m)
        merged_by_colour += len(_segment(color, depth, T_world_cam, robot).instances) < 2
    assert merged_by_colour == len(VIEWS)


def test_a_learned_boundary_separates_a_cup_and_a_can_the_creases_merge(scene):
    # One colour, one label pattern, touching side by side: their surfaces meet with no
    # crease the depth noise leaves visible, so the creases take them for one object from
    # every view; the boundary network sees where the cup ends.
    import dataclasses

    green = (0.3, 0.7, 0.35, 1)
    pair = [
        dataclasses.replace(make_instance(c, instance_seed("test", i)), rgba=green)
        for c, i in (("cup", 3), ("can", 13))
    ]
    _place_upright(scene, pair, [0.5, 0.5], [-pair[0].size[1] / 2, pair[1].size[1] / 2])
    scene.settle()
    for seed, T_world_cam in enumerate(VIEWS):
        color, depth, gt, robot = _painted_frame(scene, T_world_cam, seed, (0, 1, 0, 0))
        found = {
            name: instance_metrics(
                segment(
                    color, depth, INTRINSICS.K, T_world_cam=T_world_cam, ignore=robot, config=c
                ).labels,
                gt,
            )
            for name, c in (("creases", CREASES), ("boundary", BOUNDARY), ("votes", VOTES))
        }
        assert found["creases"]["num_pred"] == 1, (seed, found)
        for learned in ("boundary", "votes"):
            assert found[learned]["num_pred"] == 2, (seed, learned, found)
            assert found[learned]["true_positives"] == 2, (seed, learned, found)
