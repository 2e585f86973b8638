"""`flowgrasp track --capture-seq DIR`: every object of an exported sequence keeps one track,
whose poses follow the truth; and the options it refuses."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from flowgrasp import cli
from flowgrasp.track import TrackCaptureConfig
from perception.evaluation.metrics import rotation_error
from perception.frames.capture_sequence import read_capture_sequence
from perception.symmetry import Symmetry

OBJECTS, FRAMES = 3, 4
"""The ``capture_sequence`` fixture's: two cups and a box."""


def _errors(result: dict, gt: dict) -> list[tuple[int, int, float, float]]:
    """(true object id, its track, rotation error deg, translation error cm) per object and
    frame: each true object matched to the nearest tracked centre."""
    out = []
    for frame, truth in zip(result["frames"], gt["frames"], strict=True):
        for o in truth["objects"]:
            T = np.asarray(o["T_cam_obj"])
            nearest = min(
                frame["objects"],
                key=lambda e: np.linalg.norm(np.asarray(e["T_cam_obj"])[:3, 3] - T[:3, 3]),
            )
            E = np.asarray(nearest["T_cam_obj"])
            rot = rotation_error(T[:3, :3], E[:3, :3], Symmetry.from_dict(o["symmetry"]))
            trans = 100 * np.linalg.norm(E[:3, 3] - T[:3, 3])
            out.append((o["id"], nearest["track_id"], float(np.degrees(rot)), float(trans)))
    return out


def test_track_follows_every_object_of_the_sequence(capture_sequence, tmp_path, capsys):
    out, overlay = tmp_path / "track.json", tmp_path / "overlay"
    argv = ["track", "--capture-seq", str(capture_sequence), "--json", str(out)]
    assert cli.main([*argv, "--overlay", str(overlay)]) == 0
    assert "3 track(s) started, 0 restart(s)" in capsys.readouterr().out
    result = json.loads(out.read_text())
    gt = json.loads((capture_sequence / "gt.json").read_text())
    summary = result["summary"]
    assert summary["frames"] == FRAMES and summary["tracks_started"] == OBJECTS
    assert summary["restarts"] == 0 and summary["objects_per_frame"] == OBJECTS
    assert summary["fps"] > 0 and summary["median_track_ms"] > 0
    assert result["camera_poses"] == "given" and result["instances"] == "segmented (creases)"
    first, *rest = result["frames"]
    assert all(o["started"] for o in first["objects"])
    assert not any(o["started"] or o["restarted"] for f in rest for o in f["objects"])
    assert set(first["timing_ms"]) == {"segment", "classify", "track", "total"}
    errors = _errors(result, gt)
    # Each object keeps one track of its own through the sequence.
    tracks = {i: {t for j, t, _, _ in errors if j == i} for i in (1, 2, 3)}
    assert all(len(t) == 1 for t in tracks.values()) and len(set.union(*tracks.values())) == 3
    # Measured: at most 2.1 degrees and 1.0 cm. The objects move farther than these bounds
    # over the sequence, so a tracker that kept its first poses would fail them.
    rot, trans = np.array([e[2] for e in errors]), np.array([e[3] for e in errors])
    assert rot.max() < 10.0 and trans.max() < 2.0, errors
    assert np.median(rot) < 5.0 and np.median(trans) < 1.0, errors
    moved = [
        np.linalg.norm(np.subtract(a["T_cam_obj"], b["T_cam_obj"])[:3, 3]) * 100
        for a, b in zip(gt["frames"][0]["objects"], gt["frames"][-1]["objects"], strict=True)
    ]
    assert max(moved) > 2.0, moved
    T = np.asarray(rest[-1]["objects"][0]["T_world_obj"])
    T_world_cam = read_capture_sequence(capture_sequence)[FRAMES - 1].T_world_cam
    np.testing.assert_allclose(T, T_world_cam @ np.asarray(rest[-1]["objects"][0]["T_cam_obj"]))
    written = sorted(p.name for p in overlay.iterdir())
    assert written == [f"{f:06d}.png" for f in range(FRAMES)] + ["strip.png"]


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"track_candidates": 0}, "--track-candidates must be an integer >= 1, got 0"),
        ({"gate": 0.0}, "--gate must be > 0 m, got 0.0"),
        ({"start": 1.0}, r"start must be in \(0, 1\), got 1.0"),
        ({"seed": -1}, "--seed must be an integer in 0-"),
    ],
)
def test_track_refuses(fields, message, tmp_path):
    with pytest.raises(ValueError, match=message):
        TrackCaptureConfig(capture_seq=tmp_path, **fields)


def test_a_camera_circling_still_objects_keeps_their_tracks_still_in_the_world(tmp_path):
    seq, out = tmp_path / "orbit", tmp_path / "orbit.json"
    argv = f"export-capture --seed 4 --num-objects 3 --out {seq} --sequence 4"
    assert cli.main([*argv.split(), "--sequence-kind", "orbit", "--rate", "8"]) == 0
    assert cli.main(["track", "--capture-seq", str(seq), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["summary"]["tracks_started"] == OBJECTS and result["summary"]["restarts"] == 0
    # The camera moves 8 degrees about the objects a frame (several cm at their distance);
    # the objects do not, and neither do their tracked centres in the world frame.
    centres = {}
    for frame in result["frames"]:
        for o in frame["objects"]:
            centres.setdefault(o["track_id"], []).append(np.asarray(o["T_world_obj"])[:3, 3])
    assert sorted(centres) == [0, 1, 2] and all(len(c) == FRAMES for c in centres.values())
    for track, c in centres.items():
        spread = 100 * np.linalg.norm(np.asarray(c) - c[0], axis=1).max()
        assert spread < 1.5, (track, spread)
    camera = [np.asarray(f.T_world_cam)[:3, 3] for f in read_capture_sequence(seq)]
    assert 100 * np.linalg.norm(camera[-1] - camera[0]) > 10.0


def test_a_sequence_without_camera_poses_is_tracked_in_the_cameras_frame(
    capture_sequence, tmp_path
):
    # The turntable's camera stays: without its poses the tracks are the same objects.
    seq, out = tmp_path / "seq", tmp_path / "track.json"
    shutil.copytree(capture_sequence, seq)
    meta = json.loads((seq / "meta.json").read_text())
    del meta["camera_poses"]
    (seq / "meta.json").write_text(json.dumps(meta))
    assert cli.main(["track", "--capture-seq", str(seq), "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["camera_poses"] == "unknown"
    assert result["summary"]["tracks_started"] == OBJECTS and result["summary"]["restarts"] == 0
    assert not any("T_world_obj" in o for f in result["frames"] for o in f["objects"])
    errors = _errors(result, json.loads((seq / "gt.json").read_text()))
    assert max(e[2] for e in errors) < 10.0 and max(e[3] for e in errors) < 2.0, errors


def _masks(seq) -> list:
    return sorted(seq.glob("*_mask.png"))


def test_use_mask_tracks_the_instances_of_each_frames_own_mask(capture_sequence, tmp_path):
    from PIL import Image

    # The sequence's masks with object 2 left out of every frame: tracked from the masks,
    # it has no track (segmenting would find it); the other two keep theirs.
    seq, out = tmp_path / "seq", tmp_path / "track.json"
    shutil.copytree(capture_sequence, seq)
    for path in _masks(seq):
        mask = np.asarray(Image.open(path))
        Image.fromarray(np.where(mask == 2, 0, mask).astype(mask.dtype)).save(path)
        names = path.with_name(path.name.replace("mask.png", "categories.json"))
        kept = {k: v for k, v in json.loads(names.read_text()).items() if k != "2"}
        names.write_text(json.dumps(kept))
    assert len(_masks(seq)) == FRAMES
    argv = ["track", "--capture-seq", str(seq), "--json", str(out), "--use-mask"]
    assert cli.main(argv) == 0
    result = json.loads(out.read_text())
    assert result["instances"] == "capture masks" and result["categories"] == "capture"
    assert result["summary"]["tracks_started"] == 2 and result["summary"]["restarts"] == 0
    for frame in result["frames"]:
        assert sorted(o["id"] for o in frame["objects"]) == [1, 3]
        assert all(o["category_confidence"] == 1.0 for o in frame["objects"])
    gt = json.loads((seq / "gt.json").read_text())
    for frame in gt["frames"]:
        frame["objects"] = [o for o in frame["objects"] if o["id"] != 2]
    errors = _errors(result, gt)
    assert max(e[2] for e in errors) < 10.0 and max(e[3] for e in errors) < 2.0, errors


def test_use_mask_refuses_a_frame_without_its_mask(capture_sequence, tmp_path, capsys):
    seq = tmp_path / "seq"
    shutil.copytree(capture_sequence, seq)
    mask = _masks(seq)[2]
    mask.unlink()
    mask.with_name(mask.name.replace("mask.png", "categories.json")).unlink()
    argv = ["track", "--capture-seq", str(seq), "--use-mask"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "--use-mask, but 1 of 4 frames have no mask (first: 000002_mask.png)" in err, err
    # Without --use-mask the masks are not read, so the missing one does not matter.
    assert cli.main(["track", "--capture-seq", str(seq), "--json", str(tmp_path / "t.json")]) == 0
