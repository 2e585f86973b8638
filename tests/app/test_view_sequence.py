"""A tracked sequence in the UI: its snapshot types, the pick controller's tracks of a short
simulated sequence, and the viewer's frame slider and play button over them."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
from test_view_synthetic import TURN_DEG, SyntheticController, ready_snapshot

from flowgrasp.view import ViewConfig, glyphs
from flowgrasp.view.snapshot import ObjectView, Snapshot
from flowgrasp.view.tracked import TrackedFrame, TrackedSequence, TrackView, track_lines
from flowgrasp.view.tracks import label_position, track_nodes

FRAMES = 3


def _track(track_id: int = 0, **changes) -> TrackView:
    values = dict(
        track_id=track_id,
        category="can",
        samples_T_world_obj=np.repeat(np.eye(4)[None], 2, axis=0),
        T_world_fused=np.eye(4),
        size=[0.07, 0.07, 0.12],
        color=glyphs.track_color(track_id),
    )
    return TrackView(**{**values, **changes})


def _scene(*names: str) -> Snapshot:
    return Snapshot(
        objects=tuple(
            ObjectView(name, "can", np.zeros((3, 3)), [[0, 1, 2]], np.eye(4)) for name in names
        )
    )


def _object(frame: TrackedFrame, name: str) -> ObjectView:
    return next(o for o in frame.snapshot.objects if o.name == name)


def _track_of(frame: TrackedFrame, name: str) -> TrackView:
    return next(t for t in frame.tracks if t.object_name == name)


def test_a_track_view_checks_its_parts():
    track = _track(3)
    assert track.label == "#3 can" and track.color == glyphs.track_color(3)
    with pytest.raises(ValueError, match="track_id: expected an integer >= 0"):
        _track(-1)
    with pytest.raises(ValueError, match=r"samples_T_world_obj: expected shape \(\*, 4, 4\)"):
        _track(samples_T_world_obj=np.eye(4))
    with pytest.raises(ValueError, match="extents must be positive"):
        _track(size=[0.0, 0.1, 0.1])
    with pytest.raises(ValueError, match="the true pose goes with the object"):
        _track(T_world_true=np.eye(4))


def test_a_tracked_frame_matches_each_object_once_and_a_sequence_is_in_order():
    scene = _scene("can_0", "can_1")
    frame = TrackedFrame(0, scene, (_track(0, object_name="can_0", T_world_true=np.eye(4)),))
    assert frame.track(0) is frame.tracks[0] and frame.track(1) is None
    with pytest.raises(ValueError, match="a track is twice"):
        TrackedFrame(0, scene, (_track(0), _track(0)))
    with pytest.raises(ValueError, match="an object is matched twice"):
        TrackedFrame(
            0,
            scene,
            tuple(_track(k, object_name="can_0", T_world_true=np.eye(4)) for k in (0, 1)),
        )
    with pytest.raises(ValueError, match=r"\['mug_9'\] are not objects of its scene"):
        TrackedFrame(0, scene, (_track(0, object_name="mug_9", T_world_true=np.eye(4)),))
    with pytest.raises(ValueError, match="frames 0, 1, ... in order"):
        TrackedSequence((frame, frame), "turntable")
    with pytest.raises(ValueError, match="at least one frame"):
        TrackedSequence((), "turntable")


def test_the_panel_lines_name_the_frame_and_each_track():
    controller = SyntheticController()
    ready_snapshot(controller)
    sequence = controller.track_sequence(kind="orbit", frames=FRAMES)
    lines = track_lines(sequence.frames[1], sequence)
    assert lines[0] == f"**Frame** 2 of {FRAMES} (orbit): 2 tracks"
    assert lines[1].startswith("#0 can · can_0") and lines[2].startswith("#1 box · box_1")
    assert "motion: orbit (synthetic)" in lines
    assert "(started)" in track_lines(sequence.frames[0], sequence)[1]


@pytest.fixture(scope="module")
def played():
    """A 3-frame turntable sequence of three objects on the pick controller (predicted
    perception, the shipped model, few candidates), once per module."""
    from flowgrasp.pick_controller import make_controller

    cfg = ViewConfig(seed=4, objects=3, num_candidates=10, track_candidates=8, rate=6.0)
    controller = make_controller(cfg)
    start = controller.new_scene(seed=4, category=None, num_objects=3)
    sequence = controller.track_sequence(kind="turntable", frames=FRAMES)
    return controller, start, sequence


def test_the_pick_controller_tracks_every_object_through_the_sequence(played):
    controller, start, sequence = played
    assert [f.index for f in sequence.frames] == list(range(FRAMES))
    names = [o.name for o in start.objects]
    for frame in sequence.frames:
        # One track per object, each the object's own all along (the truth for display).
        assert sorted(t.object_name for t in frame.tracks) == sorted(names)
        assert sorted(t.track_id for t in frame.tracks) == list(range(len(names)))
        for track in frame.tracks:
            assert track.T_world_true is not None
            assert track.color == glyphs.track_color(track.track_id)
            truth = frame.snapshot.objects[names.index(track.object_name)].T_world_obj
            assert np.allclose(track.T_world_true, truth)
            assert np.linalg.norm(track.T_world_fused[:3, 3] - truth[:3, 3]) < 0.03
            error = frame.snapshot.panel.pose_errors[track.object_name]
            assert error.translation_cm < 3.0
        assert frame.snapshot.camera is not None and frame.snapshot.point_cloud is not None
        assert frame.snapshot.instances == () and frame.snapshot.poses == ()
    first, last = sequence.frames[0], sequence.frames[-1]
    assert all(t.started for t in first.tracks) and not any(t.started for t in last.tracks)
    # A track's first frame is drawn from noise at the start's budget, then warm-started.
    assert {len(t.samples_T_world_obj) for t in last.tracks} == {8}
    for name in names:
        before, after = (_object(f, name).T_world_obj for f in (first, last))
        cos = (np.trace(before[:3, :3].T @ after[:3, :3]) - 1) / 2
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))) == pytest.approx(6.0 * (FRAMES - 1))
        fused = [_track_of(f, name).T_world_fused for f in (first, last)]
        assert not np.allclose(fused[0], fused[1])  # the track moved with its object
    # The scene is left at frame 0, as it was.
    for obj, before in zip(controller.scene.objects, start.objects):
        assert np.allclose(controller.scene.T_world_obj(obj.body_id), before.T_world_obj, atol=1e-6)
    assert sequence.notes["tracks"] == "3 started, 0 restart(s)"


def test_the_ui_tracks_are_eval_tracks(played):
    # The same sequence, perception draws and tracker generators: the errors of eval-track's
    # track column, frame by frame.
    from flowgrasp.eval.eval_track import EvalTrackConfig, run_sequence

    controller, _, sequence = played
    cfg = EvalTrackConfig(frames=FRAMES, kind="turntable", rate=6.0, track_candidates=8, seed=4)
    record = run_sequence(controller.pipeline, cfg, 4)["track"]
    for frame, scored in zip(sequence.frames, record["frames"], strict=True):
        ours = sorted(
            (name.rsplit("_", 1)[0], e.rotation_deg, e.translation_cm)
            for name, e in frame.snapshot.panel.pose_errors.items()
        )
        theirs = sorted((o["category"], o["rot_deg"], o["trans_cm"]) for o in scored["objects"])
        assert [x[0] for x in ours] == [x[0] for x in theirs]
        assert np.allclose([x[1:] for x in ours], [x[1:] for x in theirs], atol=1e-3)


@pytest.fixture
def app():
    from flowgrasp.view.app import ViewerApp

    with ViewerApp(SyntheticController(), cfg=ViewConfig(port=8331, frames=FRAMES)) as viewer:
        yield viewer


def _loaded(app) -> TrackedSequence:
    app.prepare()
    app.wait_idle()
    app.controls.sequence_kind.value = "slide"
    app.submit("sequence", lambda: app._track(app.controls.sequence_kind.value, FRAMES))
    app.wait_idle()
    assert app.last_error is None, app.last_error
    return app.sequence


def test_the_viewer_draws_each_tracks_pose_candidates_label_and_truth(app):
    sequence = _loaded(app)
    assert app._controller.calls[-1] == "track_sequence"
    assert sequence.kind == "slide" and app.frame is sequence.frames[0]
    scene = app.server.scene
    slider = app.controls.frame
    assert not slider.disabled and slider.max == FRAMES - 1 and slider.value == 0
    assert not app.controls.play.disabled
    seen = {}
    for index in range(FRAMES):
        slider.value = index  # as a browser's move: its callback draws the frame
        frame = sequence.frames[index]
        assert app.frame is frame and app.snapshot is frame.snapshot
        for track in frame.tracks:
            nodes = track_nodes(track.track_id)
            candidates = scene.get_handle_by_name(nodes["candidates"])
            assert len(candidates.points) == 12 * len(track.samples_T_world_obj)
            assert np.array_equal(
                np.unique(candidates.colors.reshape(-1, 3), axis=0), [track.color]
            )
            fused = scene.get_handle_by_name(nodes["fused"])
            expect = glyphs.posed_segments(track.T_world_fused[None], glyphs.box_edges(track.size))
            assert np.allclose(fused.points, expect, atol=1e-5)
            label = scene.get_handle_by_name(nodes["label"])
            assert label.text == track.label
            assert np.allclose(label.position, label_position(track), atol=1e-5)
            truth = scene.get_handle_by_name(nodes["truth"])
            expect = glyphs.posed_segments(track.T_world_true[None], glyphs.box_edges(track.size))
            assert np.allclose(truth.points, expect, atol=1e-5)
            seen.setdefault(track.track_id, []).append(np.asarray(truth.points).copy())
            mesh = scene.get_handle_by_name(f"/objects/{track.object_name}")
            assert np.allclose(mesh.position, track.T_world_true[:3, 3], atol=1e-5)
        panel = app.controls.panel.content
        assert f"**Frame** {index + 1} of {FRAMES} (slide)" in panel
        assert "#0 can · can_0" in panel
        # A frame's poses are its tracks': no stale estimate, plan or instances beside them.
        assert "**Pose:**" not in panel and "**Grasps:**" not in panel
    for drawn in seen.values():  # the slider moved every track's truth
        assert not np.allclose(drawn[0], drawn[-1])
    turned = np.deg2rad(TURN_DEG * (FRAMES - 1))
    first, last = (
        sequence.frames[0].tracks[0].T_world_true,
        sequence.frames[-1].tracks[0].T_world_true,
    )
    assert np.isclose(np.trace(first[:3, :3].T @ last[:3, :3]), 1 + 2 * np.cos(turned))


def test_play_steps_through_the_frames_and_a_new_scene_ends_the_sequence(app):
    sequence = _loaded(app)
    app.play()
    assert app.playing and app.controls.play.label == "Pause"
    deadline = time.monotonic() + 10.0
    shown = set()
    while len(shown) < FRAMES and time.monotonic() < deadline:
        shown.add(app.frame.index)
        time.sleep(0.05)
    assert shown == set(range(FRAMES)), shown
    app.play(False)
    assert not app.playing and app.controls.play.label == "Play"
    still = app.frame
    time.sleep(0.6)
    assert app.frame is still
    app.play()
    app.submit("scene", lambda: app._new_scene(2, None, 2))
    app.wait_idle()
    assert app.sequence is None and app.frame is None and not app.playing
    assert app.controls.frame.disabled and app.controls.play.disabled
    assert app.server.scene.get_handle_by_name(track_nodes(0)["label"]) is None
    assert "**Frame**" not in app.controls.panel.content
    assert sequence.frames[0].snapshot.objects  # what was shown is untouched


def test_the_ready_scene_plays_the_configured_sequence():
    from flowgrasp.view.app import ViewerApp

    cfg = ViewConfig(port=8333, sequence_kind="occluder", frames=2)
    with ViewerApp(SyntheticController(), cfg=cfg) as viewer:
        assert viewer.controls.sequence_kind.value == "occluder"
        assert viewer.controls.frames.value == 2
        viewer.prepare()
        viewer.wait_idle()
        assert viewer.last_error is None
        assert viewer._controller.calls == ["new_scene", "run_perception", "plan", "track_sequence"]
        assert viewer.sequence.kind == "occluder" and len(viewer.sequence.frames) == 2
        assert viewer.frame is viewer.sequence.frames[0]


def test_view_config_checks_the_sequence_options():
    cfg = ViewConfig(sequence_kind="orbit", frames=4, rate=5.0, gate=0.05, steps=2)
    assert (cfg.sequence_kind, cfg.frames, cfg.rate) == ("orbit", 4, 5.0)
    assert cfg.track_config().steps == 2
    with pytest.raises(ValueError, match="unknown sequence_kind 'spin'"):
        ViewConfig(sequence_kind="spin")
    with pytest.raises(ValueError, match="--frames must be an integer in 1-200, got 0"):
        ViewConfig(frames=0)
    with pytest.raises(ValueError, match="--rate must be > 0"):
        ViewConfig(rate=0.0)
    with pytest.raises(ValueError, match="--gate must be > 0"):
        ViewConfig(gate=0.0)
    with pytest.raises(ValueError, match="tracked by the learned estimator"):
        ViewConfig(sequence_kind="orbit", estimator="icp")


def test_the_sequence_kinds_spelled_out_are_the_simulations():
    import typing

    from envs.sequences import SEQUENCE_KINDS
    from flowgrasp.options import SequenceKindName

    assert typing.get_args(SequenceKindName) == SEQUENCE_KINDS


def test_a_plain_snapshot_over_a_frame_leaves_no_tracks(app):
    _loaded(app)
    frame = app.frame
    app.show(dataclasses.replace(frame.snapshot))
    assert app.sequence is None
    assert app.server.scene.get_handle_by_name(track_nodes(0)["candidates"]) is None
