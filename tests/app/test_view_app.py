"""The viewer without a browser: its worker, panel, export and ``run``, on synthetic data."""

from __future__ import annotations

import dataclasses
import socket
import threading

import numpy as np
import pytest
from test_view_synthetic import SyntheticController

from flowgrasp.view import ViewConfig, glyphs, run
from flowgrasp.view.masks import LABEL_LIFT, TOWARDS_CAMERA, label_anchor
from flowgrasp.view.panel import instance_label
from flowgrasp.view.snapshot import InstanceView, Panel, PoseCandidates, SlideView, Snapshot


@pytest.fixture
def app():
    from flowgrasp.view.app import ViewerApp

    with ViewerApp(SyntheticController(execute_steps=5), cfg=ViewConfig(port=8311)) as viewer:
        yield viewer


def test_port_is_the_one_served_and_printed(app):
    assert app.server.get_host() == "127.0.0.1"
    assert app.url.endswith(f":{app.port}")
    assert f"port {app.port}" in app.controls.panel.content


def test_a_taken_port_moves_the_server_and_the_page_says_where():
    from flowgrasp.view.app import ViewerApp

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with ViewerApp(cfg=ViewConfig(port=port)) as viewer:
            assert viewer.port != port
            assert f"(port {viewer.port})" in viewer.controls.panel.content
            assert all(button.disabled for button in viewer.controls.actions)


def test_the_last_port_taken_is_an_error_not_a_hang():
    # viser stepped from a taken 65535 to 65536, its thread died and the command waited
    # forever (view, pick --view and estimate --view all build a ViewerApp).
    from flowgrasp.view.app import ViewerApp

    outcome: list[BaseException | None] = []

    def build() -> None:
        try:
            ViewerApp(cfg=ViewConfig(port=65535)).close()
            outcome.append(None)
        except ValueError as err:
            outcome.append(err)

    with socket.socket() as taken:
        taken.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            taken.bind(("127.0.0.1", 65535))
            taken.listen()
        except OSError:
            pass  # something else holds it already: the port is taken either way
        worker = threading.Thread(target=build, daemon=True)
        worker.start()
        worker.join(timeout=30)
    assert not worker.is_alive(), "the viewer waited forever for a port above 65535"
    assert isinstance(outcome[0], ValueError)
    assert "port 65535 is taken" in str(outcome[0]) and "give a free --port" in str(outcome[0])


def test_prepare_runs_scene_perception_and_plan_in_the_worker(app):
    app.prepare()
    app.wait_idle()
    assert app.last_error is None
    assert app._controller.calls == ["new_scene", "run_perception", "plan"]
    assert app.snapshot.grasps is not None
    assert app.controls.selected.value == app.snapshot.target
    assert "Pose error" in app.controls.panel.content
    assert "chosen #" in app.controls.panel.content


def test_the_scene_kind_reaches_the_controller():
    from flowgrasp.view.app import ViewerApp

    cfg = ViewConfig(port=8313, scene="pile", objects=5)
    with ViewerApp(SyntheticController(), cfg=cfg) as viewer:
        assert viewer.controls.kind.value == "pile"
        assert set(viewer.controls.kind.options) == {"auto", "single", "clutter", "packed", "pile"}
        viewer.prepare()
        viewer.wait_idle()
        viewer.controls.kind.value = "packed"
        viewer.submit("scene", lambda: viewer._new_scene(1, None, 6, viewer.controls.kind.value))
        viewer.wait_idle()
        assert viewer.last_error is None
        assert viewer._controller.kinds == ["pile", "packed"]
    with pytest.raises(ValueError, match="unknown scene kind"):
        ViewConfig(scene="heap")


@pytest.mark.slow
def test_the_pick_controller_builds_a_pile():
    from flowgrasp.pick_controller import PickController
    from flowgrasp.pipeline import Pipeline, PipelineConfig

    controller = PickController(Pipeline(PipelineConfig(perception="oracle", estimator="oracle")))
    snapshot = controller.new_scene(seed=2, category=None, num_objects=5, kind="pile")
    assert len(snapshot.objects) == 5
    scene = controller.scene
    ups = [scene.T_world_obj(o.body_id)[2, 2] for o in scene.objects]
    assert min(ups) < 0.9  # dropped in a heap: not all of them stand upright


def test_a_call_while_busy_is_refused(app):
    gate = threading.Event()

    def slow() -> Snapshot:
        gate.wait(5.0)
        return Snapshot()

    assert app.submit("slow", slow) is not None
    assert app.submit("second", Snapshot) is None
    gate.set()
    app.wait_idle()
    assert all(not button.disabled for button in app.controls.actions)


def test_a_failing_call_is_reported_and_the_server_keeps_going(app):
    def broken() -> Snapshot:
        raise RuntimeError("simulated failure")

    app.submit("broken", broken)
    app.wait_idle()
    assert isinstance(app.last_error, RuntimeError)
    assert "simulated failure" in app.controls.panel.content
    app.submit("scene", lambda: app._controller.new_scene(seed=1, category="can", num_objects=1))
    app.wait_idle()
    assert app.last_error is None and len(app.snapshot.objects) == 1


def test_execute_streams_steps_and_shows_the_outcome(app):
    app.prepare()
    app.wait_idle()
    app.submit("execute", lambda: app._controller.execute(on_step=app._on_step))
    app.wait_idle()
    assert app._controller.steps_done == 5
    assert app.snapshot.panel.outcome == "success"
    assert "**Outcome:** \u2714 success" in app.controls.panel.content


def test_export_writes_a_standalone_page(app, tmp_path):
    app.prepare()
    app.wait_idle()
    page = app.export_html(tmp_path / "scene.html").read_text()
    assert page.startswith("<!doctype html>") and "__VISER_EMBED_DATA__" in page


def test_run_without_serving_exports_and_exits(tmp_path):
    out = tmp_path / "ready.html"
    cfg = ViewConfig(port=8321, export=out, serve=False, objects=2)
    assert run(cfg, controller_factory=lambda _: SyntheticController()) == 0
    assert out.stat().st_size > 100_000


def test_run_without_a_pipeline_controller_says_so(monkeypatch):
    import flowgrasp.view as view

    monkeypatch.setattr(view, "_DEFAULT_CONTROLLER", "flowgrasp._no_such_controller")
    with pytest.raises(RuntimeError, match="controller"):
        view.run(ViewConfig(serve=False))


def _perceived_instances(num_objects: int = 3) -> Snapshot:
    controller = SyntheticController(instances=True)
    controller.new_scene(seed=3, category=None, num_objects=num_objects)
    return controller.run_perception(num_candidates=8)


def test_each_instance_is_drawn_in_its_palette_colour_with_its_label(app):
    snapshot = _perceived_instances()
    app.show(snapshot)
    scene = app.server.scene
    camera = snapshot.camera.T_world_cam[:3, 3]
    for inst in snapshot.instances:
        cloud = scene.get_handle_by_name(f"/instances/{inst.id}")
        assert np.array_equal(cloud.colors, glyphs.instance_color(inst.id))
        assert len(cloud.points) == len(inst.points_world) > 0
        # Drawn a little in front of the RGB points, towards the camera that saw them.
        seen = np.linalg.norm(inst.points_world - camera, axis=1)
        drawn = np.linalg.norm(cloud.points.astype(float) - camera, axis=1)
        assert np.allclose(drawn, seen - TOWARDS_CAMERA, atol=1e-4)
        label = scene.get_handle_by_name(f"/categories/{inst.id}/label")
        assert label.text == instance_label(inst)
        assert f"{inst.confidence:.2f}" in label.text
        assert np.allclose(label.position, label_anchor(inst) + [0, 0, LABEL_LIFT], atol=1e-3)
        ball = scene.get_handle_by_name(f"/categories/{inst.id}/wrong")
        assert (ball is not None) == inst.wrong
    right, wrong, unknown = snapshot.instances
    assert scene.get_handle_by_name("/categories/1/label").text.startswith(f"{right.category} ")
    assert scene.get_handle_by_name("/categories/2/label").text == (
        f"{wrong.category} 0.62 \u2717 (truly {wrong.true_category})"
    )
    assert scene.get_handle_by_name("/categories/3/label").text.startswith("unknown (best 0.41")
    panel = app.controls.panel.content
    assert "**Instances** (predicted perception): 3 found, 1 \u2717 wrong category" in panel
    assert f"#2 {instance_label(wrong)} · {wrong.object_name}" in panel

    app.show(dataclasses.replace(snapshot, instances=()))
    assert scene.get_handle_by_name("/instances/1") is None
    assert scene.get_handle_by_name("/categories/2/wrong") is None


def test_the_instance_layers_toggle_apart_from_the_rgb_cloud(app):
    app.show(_perceived_instances())
    checkboxes = app.controls.layers
    assert {"points", "instances", "categories"} <= set(checkboxes)
    frames = app._layers.frames
    assert frames["instances"].visible and frames["categories"].visible
    app._layers.set_visible("instances", False)
    assert not frames["instances"].visible and frames["points"].visible
    assert app.server.scene.get_handle_by_name("/instances/1") is not None


def test_an_unmatched_instance_offers_its_candidates_and_anchors_the_outcome(app):
    snapshot = _perceived_instances(num_objects=1)
    stray = InstanceView(
        id=7,
        category="can",
        confidence=0.8,
        points_world=np.array([[0.4, 0.2, 0.0], [0.4, 0.2, 0.1]]),
        color=glyphs.instance_color(7),
    )
    pose = snapshot.poses[0]
    stray_pose = PoseCandidates(
        "instance_7", pose.samples_T_world_obj, pose.log_likelihoods, pose.T_world_fused, pose.size
    )
    app.show(
        dataclasses.replace(
            snapshot,
            instances=(*snapshot.instances, stray),
            poses=(pose, stray_pose),
            target="instance_7",
            panel=Panel(outcome="success", success=True),
        )
    )
    assert tuple(app.controls.selected.options) == (pose.object_name, "instance_7")
    assert app.controls.selected.value == "instance_7"
    assert "**Pose** of instance_7" in app.controls.panel.content
    assert "#7 can 0.80 · matches no object" in app.controls.panel.content
    outcome = app.server.scene.get_handle_by_name("/outcome/label")
    assert np.allclose(outcome.position, [0.4, 0.2, 0.25])


def test_view_config_refuses_an_unknown_perception():
    assert ViewConfig(perception="oracle").perception == "oracle"
    with pytest.raises(ValueError, match="unknown perception 'truth'"):
        ViewConfig(perception="truth")


def test_a_slide_is_drawn_with_its_distance_and_goes_with_its_layer(app):
    snapshot = _perceived_instances(num_objects=1)
    slide = SlideView(contact_world=[0.5, -0.1, 0.03], end_world=[0.5, -0.4, 0.03])
    app.show(dataclasses.replace(snapshot, slide=slide))
    label = app.server.scene.get_handle_by_name("/slide/label")
    assert label.text == "slide 0.30 m"
    assert np.allclose(label.position, [0.5, -0.1, 0.08])
    arrow = app.server.scene.get_handle_by_name("/slide/arrow")
    assert np.allclose(np.asarray(arrow.points)[0], [slide.contact_world, slide.end_world])
    app.show(snapshot)  # no slide any more: its glyphs are gone
    assert app.server.scene.get_handle_by_name("/slide/arrow") is None
