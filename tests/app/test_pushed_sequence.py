"""The ``pushed`` sequence end to end: the arm pushes an object in view of the fixed
camera, the exported frames hold its truth and no depth on the arm, and the trackers
(`flowgrasp track` on the files, eval-track's ``track`` column) follow the object."""

from __future__ import annotations

import json

import numpy as np

from flowgrasp import cli
from flowgrasp.eval.eval_track import EvalTrackConfig, run
from perception.evaluation.metrics import rotation_error
from perception.frames.capture_sequence import read_capture_sequence
from perception.symmetry import Symmetry

FRAMES = 8


def test_a_pushed_object_moves_and_its_track_follows_it(tmp_path):
    seq, out = tmp_path / "pushed", tmp_path / "track.json"
    argv = f"export-capture --seed 4 --num-objects 3 --out {seq} --sequence {FRAMES}"
    assert cli.main([*argv.split(), "--sequence-kind", "pushed", "--rate", "2"]) == 0
    meta = json.loads((seq / "meta.json").read_text())["provenance"]
    assert meta["sequence_kind"] == "pushed" and "robot_pixels" in meta
    pushed = meta["moved_by_robot"]
    gt = json.loads((seq / "gt.json").read_text())
    frames = read_capture_sequence(seq)
    centres = [
        np.asarray(f.T_world_cam) @ np.asarray(o["T_cam_obj"])
        for f, t in zip(frames, gt["frames"], strict=True)
        for o in t["objects"]
        if o["id"] == pushed
    ]
    assert len(centres) == FRAMES
    # Measured: 11 cm over the sequence, the others still (the camera stays too).
    moved = 100 * np.linalg.norm(centres[-1][:3, 3] - centres[0][:3, 3])
    assert moved > 5.0, moved
    still = [
        100 * np.linalg.norm(np.subtract(a["T_cam_obj"], b["T_cam_obj"])[:3, 3])
        for a, b in zip(gt["frames"][0]["objects"], gt["frames"][-1]["objects"], strict=True)
        if a["id"] != pushed
    ]
    assert max(still) < 1.0, still
    # The arm is in view: its pixels have no depth, where frame 0 (the arm behind the
    # object, raised) had some.
    holes = [int((f.depth == 0).sum()) for f in frames]
    assert holes[-1] > holes[0] + 1000, holes
    assert cli.main(["track", "--capture-seq", str(seq), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    tracks, errors = _follow(result, gt, pushed)
    # Tracked in most frames, by one track, within bounds the push exceeds (measured:
    # under 3.5 degrees and 0.6 cm), so a track left behind at its first pose would fail
    # them. Measured: 5 of 8 frames; in the other 3 the fingers right behind the cup split
    # it from the segmentation (issue 18's held-object segmentation). On the 1.2 m wide
    # table before the 0.9 m one it was 7 of 8: the frames differ where the table's edge
    # comes into view.
    assert len(errors) >= FRAMES - 3 and len(set(tracks)) == 1, (tracks, errors)
    rot, trans = np.array([e[0] for e in errors]), np.array([e[1] for e in errors])
    assert rot.max() < 10.0 and trans.max() < 2.0, errors


def _follow(result: dict, gt: dict, instance: int, gate_cm: float = 5.0):
    """(the track ids, (rotation deg, translation cm) errors) of the frames where a track's
    centre lies within ``gate_cm`` of true object ``instance``'s."""
    tracks, errors = [], []
    for frame, truth in zip(result["frames"], gt["frames"], strict=True):
        (o,) = [o for o in truth["objects"] if o["id"] == instance]
        T = np.asarray(o["T_cam_obj"])
        near = [
            e
            for e in frame["objects"]
            if 100 * np.linalg.norm(np.asarray(e["T_cam_obj"])[:3, 3] - T[:3, 3]) < gate_cm
        ]
        if not near:
            continue
        (e,) = near
        E = np.asarray(e["T_cam_obj"])
        rot = rotation_error(T[:3, :3], E[:3, :3], Symmetry.from_dict(o["symmetry"]))
        tracks.append(e["track_id"])
        errors.append((float(np.degrees(rot)), 100 * float(np.linalg.norm(E[:3, 3] - T[:3, 3]))))
    return tracks, errors


def test_eval_track_plays_a_pushed_sequence(tmp_path):
    out = tmp_path / "track.json"
    cfg = EvalTrackConfig(
        sequences=1, frames=FRAMES, kind="pushed", rate=2.0, scene="single", seed=3, json=out
    )
    assert run(cfg) == 0
    report = json.loads(out.read_text())
    assert report["settings"]["track"]["kind"] == "pushed"
    records = [json.loads(line) for line in out.with_suffix(".records.jsonl").open()]
    (track,) = [r for r in records if r["column"] == "track"]
    scored = [o for f in track["frames"] for o in f["objects"]]
    # The can, scored against its simulated pose (the fingers reach it at frame 3 and push
    # it 2 cm a frame); measured: found in 7 frames of 8 (frame 6 none: the fingers beside
    # it), at most 0.5 cm and 6.6 degrees off.
    assert len(scored) >= FRAMES - 2 and {o["category"] for o in scored} == {"can"}
    assert max(o["trans_cm"] for o in scored[1:]) < 2.0, scored
    assert report["columns"]["track"]["mean"]["10deg5cm"] >= 0.8
