"""The viewer without a browser: its worker, panel, export and ``run``, on synthetic data."""

from __future__ import annotations

import socket
import threading

import pytest
from test_view_synthetic import SyntheticController

from flowgrasp.view import ViewConfig, run
from flowgrasp.view.snapshot import Snapshot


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


def test_prepare_runs_scene_perception_and_plan_in_the_worker(app):
    app.prepare()
    app.wait_idle()
    assert app.last_error is None
    assert app._controller.calls == ["new_scene", "run_perception", "plan"]
    assert app.snapshot.grasps is not None
    assert app.controls.selected.value == app.snapshot.target
    assert "Pose error" in app.controls.panel.content
    assert "chosen #" in app.controls.panel.content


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
