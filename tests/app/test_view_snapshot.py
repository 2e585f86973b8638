"""The viewer's data and pure helpers: snapshot validation, glyph geometry, panel text."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import trimesh

from flowgrasp.view import glyphs
from flowgrasp.view.panel import instance_label, render_panel
from flowgrasp.view.snapshot import (
    PANDA_JOINT_NAMES,
    UNKNOWN_CATEGORY,
    CameraView,
    GraspCandidates,
    InstanceView,
    ObjectView,
    Panel,
    PointCloud,
    PoseCandidates,
    PoseError,
    RobotView,
    SlideView,
    Snapshot,
)

CUBE = trimesh.creation.box((0.1, 0.1, 0.1))


def _pose(t=(0.5, 0.0, 0.05)) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


def _object(name="cube_0", **changes) -> ObjectView:
    fields = dict(
        name=name,
        category="box",
        mesh_vertices=CUBE.vertices,
        mesh_faces=CUBE.faces,
        T_world_obj=_pose(),
    )
    return ObjectView(**{**fields, **changes})


def _candidates(M=4, **changes) -> PoseCandidates:
    fields = dict(
        object_name="cube_0",
        samples_T_world_obj=np.repeat(_pose()[None], M, axis=0),
        log_likelihoods=np.linspace(-3.0, 0.0, M),
        T_world_fused=_pose(),
        size=[0.1, 0.1, 0.1],
    )
    return PoseCandidates(**{**fields, **changes})


def _instance(id=1, **changes) -> InstanceView:
    fields = dict(
        id=id,
        category="box",
        confidence=0.97,
        points_world=np.zeros((5, 3)),
        color=glyphs.instance_color(id),
    )
    return InstanceView(**{**fields, **changes})


def _grasps(G=3, **changes) -> GraspCandidates:
    fields = dict(
        T_world_grasp=np.repeat(np.eye(4)[None], G, axis=0),
        widths=np.full(G, 0.05),
        scores=np.linspace(0.1, 0.9, G),
        chosen=G - 1,
    )
    return GraspCandidates(**{**fields, **changes})


def test_a_valid_snapshot_keeps_converted_arrays():
    obj = _object(mesh_vertices=CUBE.vertices.astype(np.float32).tolist())
    snapshot = Snapshot(objects=(obj,), poses=(_candidates(),), grasps=_grasps(), target="cube_0")
    assert obj.mesh_vertices.dtype == np.float64 and obj.mesh_faces.dtype == np.int32
    assert snapshot.pose_of("cube_0") is snapshot.poses[0]
    assert snapshot.pose_of("other") is None


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (
            lambda: _object(mesh_vertices=np.zeros((8, 2))),
            r"mesh_vertices: expected shape \(\*, 3\)",
        ),
        (lambda: _object(mesh_faces=CUBE.faces.astype(float)), "integer indices"),
        (lambda: _object(mesh_faces=CUBE.faces + 100), "index out of range"),
        (lambda: _object(T_world_obj=np.eye(3)), r"T_world_obj: expected shape \(4, 4\)"),
        (lambda: _object(T_world_obj=np.diag([2.0, 1, 1, 1])), "not a proper rotation"),
        (lambda: _object(T_world_obj=np.diag([-1.0, 1, 1, 1])), "not a proper rotation"),
        (lambda: _object(color=(300, 0, 0)), "RGB triple"),
        (lambda: PointCloud(np.zeros((5, 3)), np.zeros((5, 3))), "dtype uint8"),
        (lambda: PointCloud(np.zeros((5, 3)), np.zeros((4, 3), np.uint8)), r"\(5, 3\)"),
        (lambda: PointCloud(np.full((2, 3), np.nan), np.zeros((2, 3), np.uint8)), "NaN"),
        (lambda: _candidates(log_likelihoods=np.zeros(3)), r"log_likelihoods: .*\(4,\)"),
        (lambda: _candidates(size=[0.1, 0.0, 0.1]), "positive"),
        (lambda: _candidates(samples_T_world_obj=np.eye(4)), r"\(\*, 4, 4\)"),
        (lambda: _grasps(chosen=3), r"chosen: 3 is not in \[0, 3\)"),
        (lambda: _grasps(widths=np.zeros(2)), "widths"),
        (lambda: RobotView(joint_positions=np.zeros(7)), r"joint_positions: .*\(9,\)"),
        (lambda: CameraView(T_world_cam=np.eye(4), fx=0.0, fy=1.0, width=4, height=3), "positive"),
        (lambda: Snapshot(objects=(_object(), _object())), "duplicate object names"),
        (lambda: Snapshot(objects=(_object(),), target="mug_9"), "'mug_9' is not one of"),
        (lambda: Snapshot(poses=(_candidates(),)), "'cube_0' is not one of"),
        (lambda: _instance(id=0), r"InstanceView 0\.id: expected an integer >= 1"),
        (lambda: _instance(id=True), r"\.id: expected an integer"),
        (lambda: _instance(category=""), r"InstanceView 1\.category"),
        (lambda: _instance(true_category=UNKNOWN_CATEGORY), r"true_category: expected a known"),
        (lambda: _instance(confidence=1.2), r"confidence: expected a probability"),
        (lambda: _instance(points_world=np.zeros((5, 2))), r"points_world: .*\(\*, 3\)"),
        (lambda: _instance(color=(0, 0, 256)), r"InstanceView 1\.color: expected an RGB"),
        (lambda: Snapshot(instances=(_instance(), _instance())), "duplicate instance ids"),
        (
            lambda: Snapshot(instances=(_instance(object_name="mug_9"),)),
            r"object_name: 'mug_9' is not one of the objects",
        ),
        (
            lambda: Snapshot(
                objects=(_object(),),
                instances=(_instance(object_name="cube_0"), _instance(2, object_name="cube_0")),
            ),
            "an object is matched twice",
        ),
        (
            lambda: Snapshot(
                objects=(_object(),),
                instances=(_instance(object_name="cube_0", true_category="can"),),
            ),
            r"true_category: 'can', but its object 'cube_0' is a 'box'",
        ),
        (
            lambda: Snapshot(objects=(_object(name="instance_1"),), instances=(_instance(),)),
            r"its name 'instance_1' is an object's name",
        ),
        (
            lambda: Snapshot(
                instances=(_instance(),), poses=(_candidates(object_name="instance_2"),)
            ),
            r"'instance_2' is not one of the objects or instances \['instance_1'\]",
        ),
        (
            # A matched instance goes by its object's name, not its own.
            lambda: Snapshot(
                objects=(_object(),),
                instances=(_instance(object_name="cube_0"),),
                poses=(_candidates(object_name="instance_1"),),
            ),
            "'instance_1' is not one of",
        ),
    ],
)
def test_bad_inputs_fail_with_the_field_named(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_unmatched_instances_carry_their_own_pose_distributions_and_targets():
    matched = _instance(1, object_name="cube_0", true_category="box")
    stray = _instance(4, category="can", confidence=0.55)
    snapshot = Snapshot(
        objects=(_object(),),
        instances=(matched, stray),
        poses=(_candidates(), _candidates(object_name="instance_4")),
        target="instance_4",
    )
    assert (matched.name, stray.name) == ("cube_0", "instance_4")
    assert snapshot.pose_of("instance_4") is snapshot.poses[1]
    assert snapshot.instance_of("cube_0") is matched and snapshot.instance_of("x") is None
    assert _instance(confidence=1.0 + 1e-7).confidence == 1.0


def test_instance_labels_show_category_confidence_and_the_truth():
    assert instance_label(_instance()) == "box 0.97"
    assert instance_label(_instance(true_category="box")) == "box 0.97 \u2713"
    wrong = _instance(confidence=0.62, true_category="can")
    assert wrong.wrong and instance_label(wrong) == "box 0.62 \u2717 (truly can)"
    unknown = _instance(category=UNKNOWN_CATEGORY, confidence=0.41, true_category="bowl")
    assert not unknown.known and not unknown.wrong
    assert instance_label(unknown) == "unknown (best 0.41, truly bowl)"
    assert instance_label(_instance(category=UNKNOWN_CATEGORY, confidence=0.41)) == (
        "unknown (best 0.41)"
    )


def test_the_view_names_the_perceptions_unknown_category():
    from perception.category.head import UNKNOWN

    assert UNKNOWN == UNKNOWN_CATEGORY


def test_instance_palette_is_deterministic_and_distinct():
    colors = [glyphs.instance_color(i) for i in range(1, len(glyphs.INSTANCE_PALETTE) + 1)]
    assert len(set(colors)) == len(colors)
    assert glyphs.instance_color(1 + len(colors)) == colors[0]
    # Every mask colour stays clear of the score colours and the highlights.
    others = np.array(
        [
            *glyphs.colormap(np.linspace(0.0, 1.0, 33)),
            glyphs.CHOSEN_GRASP_RGB,
            glyphs.FUSED_POSE_RGB,
            glyphs.TRUE_POSE_RGB,
            glyphs.WRONG_CATEGORY_RGB,
        ],
        dtype=int,
    )
    for color in colors:
        assert np.abs(others - np.array(color)).max(axis=1).min() >= 40, color


def test_robot_view_from_arm_splits_the_width_between_the_fingers():
    robot = RobotView.from_arm(q_arm=np.arange(7.0), finger_width=0.06)
    assert np.allclose(robot.joint_positions, [0, 1, 2, 3, 4, 5, 6, 0.03, 0.03])
    with pytest.raises(ValueError, match="joint_positions"):
        RobotView.from_arm(q_arm=np.zeros(6), finger_width=0.0)


def test_a_bad_last_row_is_refused():
    T = _pose()
    T[3, 0] = 1.0
    with pytest.raises(ValueError, match=r"last row"):
        _object(T_world_obj=T)


def test_box_edges_join_corners_along_one_axis():
    size = np.array([0.1, 0.2, 0.3])
    edges = glyphs.box_edges(size)
    assert edges.shape == (12, 2, 3)
    assert np.allclose(np.abs(edges), size / 2)
    lengths = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    assert sorted(np.round(lengths, 6)) == sorted(np.repeat(size, 4))


def test_gripper_outline_opens_to_its_width_and_points_back_along_minus_z():
    edges = glyphs.gripper_edges(np.array([0.04, 0.08]))
    assert edges.shape == (2, 4, 2, 3)
    tips = edges[:, :2, 0]
    assert np.allclose(tips[:, :, 1], [[0.02, -0.02], [0.04, -0.04]])
    assert np.allclose(tips[:, :, [0, 2]], 0.0)
    assert np.all(edges[..., 2] <= 0.0)


def test_a_slide_is_an_arrow_from_the_press_to_the_drag_end():
    slide = SlideView(contact_world=[0.5, -0.1, 0.03], end_world=[0.5, -0.4, 0.03])
    assert slide.distance == pytest.approx(0.3)
    arrow = glyphs.arrow_segments(slide.contact_world, slide.end_world)
    assert arrow.shape == (3, 2, 3)
    np.testing.assert_allclose(arrow[0], [slide.contact_world, slide.end_world])
    for barb in arrow[1:]:
        np.testing.assert_allclose(barb[0], slide.end_world)
        back = barb[1] - barb[0]
        assert np.linalg.norm(back) == pytest.approx(0.03)
        cos = back @ np.array([0.0, 1.0, 0.0]) / np.linalg.norm(back)
        assert cos == pytest.approx(np.cos(np.pi / 6)), "30 deg off the shaft, pointing back"
    with pytest.raises(ValueError, match="SlideView.end_world"):
        SlideView(contact_world=[0.5, -0.1, 0.03], end_world=[0.5, -0.4])


def test_posed_segments_apply_each_pose_to_its_glyph():
    T = np.repeat(np.eye(4)[None], 2, axis=0)
    T[1, :3, 3] = [1.0, 2.0, 3.0]
    T[1, :3, :3] = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])[:3, :3]
    segments = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    out = glyphs.posed_segments(T, segments)
    assert out.shape == (2, 2, 3)
    assert np.allclose(out[0], segments[0])
    assert np.allclose(out[1], [[1.0, 2.0, 3.0], [1.0, 3.0, 3.0]])


def test_colormap_runs_from_dark_purple_to_yellow():
    colors = glyphs.colormap(np.array([5.0, -1.0, 2.0]))
    assert colors.dtype == np.uint8 and colors.shape == (3, 3)
    assert tuple(colors[1]) == (68, 1, 84) and tuple(colors[0]) == (253, 231, 37)
    assert np.all(glyphs.colormap(np.ones(4)) == glyphs.colormap(np.ones(4))[0])
    assert glyphs.colormap(np.zeros(0)).shape == (0, 3)
    with_nan = glyphs.colormap(np.array([0.0, np.nan, 1.0]))
    assert tuple(with_nan[1]) == tuple(glyphs.colormap(np.ones(1))[0])


def test_missing_log_likelihoods_are_allowed_and_said():
    pose = _candidates(log_likelihoods=np.full(4, np.nan))
    snapshot = Snapshot(objects=(_object(),), poses=(pose,), target="cube_0")
    text = render_panel(snapshot, selected="cube_0", url="u", port=1, status="", num_clients=0)
    assert "no log-likelihoods computed" in text


def test_segment_colors_repeat_each_glyph_colour():
    colors = glyphs.segment_colors(np.array([[1, 2, 3], [4, 5, 6]]), 3)
    assert colors.shape == (6, 2, 3)
    assert np.all(colors[:3] == [1, 2, 3]) and np.all(colors[3:] == [4, 5, 6])


def test_panel_reports_port_errors_scores_timings_and_outcome():
    panel = Panel(
        stage="done",
        pose_errors={"cube_0": PoseError(rotation_deg=2.5, translation_cm=0.75)},
        timings_ms={"perception": 120.0},
        outcome="success",
        success=True,
    )
    snapshot = Snapshot(
        objects=(_object(),), poses=(_candidates(),), grasps=_grasps(), target="cube_0", panel=panel
    )
    text = render_panel(
        snapshot,
        selected="cube_0",
        url="http://127.0.0.1:8081",
        port=8081,
        status="ok",
        num_clients=2,
    )
    for expected in (
        "(port 8081)",
        "2 browsers",
        "4 candidates",
        "2.5 deg, 0.75 cm",
        "chosen #2: robustness 0.90",
        "perception 120 ms",
        "\u2714 success",
    ):
        assert expected in text


def test_panel_lists_the_instances_with_their_marks_and_the_perception():
    objects = (_object(), _object(name="can_1", category="can"))
    instances = (
        _instance(1, object_name="cube_0", true_category="box"),
        _instance(2, confidence=0.62, object_name="can_1", true_category="can"),
        _instance(3, category=UNKNOWN_CATEGORY, confidence=0.41),
    )
    snapshot = Snapshot(
        objects=objects, instances=instances, panel=Panel(stage="perception", perception="oracle")
    )
    text = render_panel(snapshot, selected=None, url="u", port=1, status="", num_clients=1)
    for expected in (
        "**Instances** (oracle perception): 3 found, 1 \u2717 wrong category, 1 unknown",
        "#1 box 0.97 \u2713 · cube_0",
        "#2 box 0.62 \u2717 (truly can) · can_1",
        "#3 unknown (best 0.41) · matches no object",
    ):
        assert expected in text
    none = Snapshot(panel=Panel(perception="predicted"))
    text = render_panel(none, selected=None, url="u", port=1, status="", num_clients=1)
    assert "**Instances** (predicted perception): none found" in text


def test_panel_of_an_empty_snapshot_says_what_is_missing():
    text = render_panel(
        Snapshot(), selected=None, url="http://h:1", port=1, status="idle", num_clients=1
    )
    assert "no estimate yet" in text and "not planned yet" in text and "1 browser." in text


def test_panda_configuration_maps_nine_joints_onto_the_urdf():
    from flowgrasp.view.robot import load_panda, panda_configuration

    urdf = load_panda()
    q = np.arange(9, dtype=float) / 10
    cfg = panda_configuration(urdf, q)
    assert list(urdf.actuated_joint_names) == list(PANDA_JOINT_NAMES[:8])
    assert np.allclose(cfg[:7], q[:7]) and np.isclose(cfg[7], 0.75)
    for mesh in urdf.scene.geometry.values():
        assert mesh.visual.material.baseColorTexture is None
        assert mesh.visual.material.metallicFactor == 0.0


def test_the_ui_never_imports_pybullet_and_the_package_is_light():
    code = (
        "import sys, flowgrasp.view; assert 'viser' not in sys.modules; "
        "import flowgrasp.view.app; assert 'pybullet' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
