"""The ``held`` sequence end to end: the arm lifts and carries an object in view of the
fixed camera, and the trackers (`flowgrasp track` on the exported files, eval-track's
``track`` column) follow it in the hand, the fingers hiding part of it."""

from __future__ import annotations

import json

import numpy as np
from test_pushed_sequence import _follow

from flowgrasp import cli
from flowgrasp.eval.eval_track import EvalTrackConfig, run

FRAMES = 12


def test_a_held_object_is_carried_and_its_track_follows_it(tmp_path):
    seq, out = tmp_path / "held", tmp_path / "track.json"
    argv = f"export-capture --seed 3 --num-objects 3 --out {seq} --sequence {FRAMES}"
    assert cli.main([*argv.split(), "--sequence-kind", "held", "--rate", "2"]) == 0
    meta = json.loads((seq / "meta.json").read_text())["provenance"]
    assert meta["sequence_kind"] == "held" and "robot_pixels" in meta
    held = meta["moved_by_robot"]
    gt = json.loads((seq / "gt.json").read_text())
    centres = [
        np.asarray(o["T_cam_obj"])[:3, 3]
        for frame in gt["frames"]
        for o in frame["objects"]
        if o["id"] == held
    ]
    # Measured: 15.5 cm (up 12, then across) in the camera's frame, the camera still.
    assert len(centres) == FRAMES and 100 * np.linalg.norm(centres[-1] - centres[0]) > 10.0
    assert cli.main(["track", "--capture-seq", str(seq), "--json", str(out)]) == 0
    tracks, errors = _follow(json.loads(out.read_text()), gt, held)
    # Measured: one track in every frame, at most 1.6 degrees and 1.3 cm off (the fingers
    # over its top), bounds a track left where it was grasped would exceed.
    assert len(errors) >= FRAMES - 2 and len(set(tracks)) == 1, (tracks, errors)
    rot, trans = np.array([e[0] for e in errors]), np.array([e[1] for e in errors])
    assert rot.max() < 10.0 and trans.max() < 3.0, errors


def test_eval_track_plays_a_held_sequence_and_names_the_object_carried(tmp_path):
    out = tmp_path / "track.json"
    cfg = EvalTrackConfig(
        sequences=1, frames=FRAMES, kind="held", rate=2.0, objects=3, seed=3, json=out
    )
    assert run(cfg) == 0
    records = [json.loads(line) for line in out.with_suffix(".records.jsonl").open()]
    (track,) = [r for r in records if r["column"] == "track"]
    held = track["moved_by_robot"]
    scored = [o for f in track["frames"] for o in f["objects"] if o["body"] == held]
    # The box carried in the hand, scored against its simulated pose; measured: found in
    # every frame, at most 1.2 cm off.
    assert len(scored) >= FRAMES - 2, scored
    assert max(o["trans_cm"] for o in scored) < 3.0, scored


def test_a_scene_nothing_can_be_held_in_is_recorded_as_skipped(tmp_path):
    # Scene 10 of kind single is one bowl, 10.7 cm across: too wide for the open hand from
    # above; scene 9's can (5.3 cm) is carried.
    out = tmp_path / "track.json"
    cfg = EvalTrackConfig(sequences=2, frames=3, kind="held", scene="single", seed=9, json=out)
    assert run(cfg) == 0
    records = [json.loads(line) for line in out.with_suffix(".records.jsonl").open()]
    skipped = [r for r in records if r["seed"] == 10]
    assert len(skipped) == 4 and all(r["frames"] == [] for r in skipped)
    assert all("can be grasped from above" in r["skipped"] for r in skipped)
    assert all(len(r["frames"]) == 3 and "skipped" not in r for r in records if r["seed"] == 9)
    report = json.loads(out.read_text())["columns"]
    assert all(c["skipped_sequences"] == 1 and c["sequences"] == 2 for c in report.values())
