"""Capture sequences on disk: a round trip, the camera poses of meta.json, and every bad
folder answered by a one-line CaptureError that names the file or the frame numbers.

``MATRIX`` (the bad-input rows) has the shape ``tests/write_bad_input_doc.py`` reads.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from bad_input_cells import Cell, params

from perception.frames.capture import Capture, CaptureError, Intrinsics
from perception.frames.capture_io import write_png
from perception.frames.capture_sequence import read_capture_sequence, write_capture_sequence

H, W = 24, 32


def _frames(n: int = 3, *, poses: bool = True) -> list[Capture]:
    """``n`` 32x24 frames of a plane 0.6-0.8 m away, an instance moving right, a camera
    turning about z."""
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        mask = np.zeros((H, W), np.int32)
        mask[5:15, 3 + 2 * k : 12 + 2 * k] = 1
        c, s = np.cos(0.1 * k), np.sin(0.1 * k)
        T = np.array([[c, -s, 0, 0.1 * k], [s, c, 0, 0], [0, 0, 1, 0.7], [0, 0, 0, 1.0]])
        out.append(
            Capture(
                color=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                depth=rng.uniform(0.6, 0.8, (H, W)).astype(np.float32),
                intrinsics=Intrinsics(fx=30.0, fy=30.0, cx=15.5, cy=11.5, width=W, height=H),
                T_world_cam=T if poses else None,
                mask=mask,
                categories={1: "mug"},
            )
        )
    return out


@pytest.mark.parametrize("depth_format", ["png", "npy"])
def test_write_read_round_trip(tmp_path, depth_format):
    frames = _frames()
    gt = {"frames": [{"frame": 5 + k, "objects": []} for k in range(3)]}
    write_capture_sequence(tmp_path, frames, first=5, depth_format=depth_format, gt=gt)
    assert sorted(p.name for p in tmp_path.iterdir())[:3] == [
        "000005_categories.json",
        "000005_color.png",
        f"000005_depth.{depth_format}",
    ]
    back = read_capture_sequence(tmp_path)
    assert back.numbers == [5, 6, 7] and len(back) == 3
    for a, b in zip(frames, back, strict=True):
        np.testing.assert_array_equal(b.color, a.color)
        assert np.abs(b.depth.astype(float) - a.depth).max() <= (
            5e-4 + 1e-6 if depth_format == "png" else 0.0
        )
        np.testing.assert_array_equal(b.mask, a.mask)
        assert b.categories == a.categories and b.intrinsics == a.intrinsics
        np.testing.assert_allclose(b.T_world_cam, a.T_world_cam, atol=1e-12)
    assert back[1].source.endswith("000006")
    assert json.loads((tmp_path / "gt.json").read_text()) == gt


def test_a_camera_that_stays_or_is_unknown(tmp_path):
    write_capture_sequence(tmp_path / "a", _frames(2, poses=False))
    assert all(f.T_world_cam is None for f in read_capture_sequence(tmp_path / "a"))
    meta = json.loads((tmp_path / "a" / "meta.json").read_text())
    T = _frames(1)[0].T_world_cam
    (tmp_path / "a" / "meta.json").write_text(json.dumps(meta | {"T_world_cam": T.tolist()}))
    for frame in read_capture_sequence(tmp_path / "a"):
        np.testing.assert_allclose(frame.T_world_cam, T)


def test_write_refuses_mixed_frames_and_an_existing_sequence(tmp_path):
    frames = _frames(2)
    with pytest.raises(ValueError, match="frame 1 has no camera pose while others have one"):
        write_capture_sequence(tmp_path, [frames[0], replace(frames[1], T_world_cam=None)])
    other = Intrinsics(fx=31.0, fy=30.0, cx=15.5, cy=11.5, width=W, height=H)
    with pytest.raises(ValueError, match="frame 1 has other intrinsics than frame 0"):
        write_capture_sequence(tmp_path, [frames[0], replace(frames[1], intrinsics=other)])
    write_capture_sequence(tmp_path, frames)
    with pytest.raises(FileExistsError, match="already holds a sequence"):
        write_capture_sequence(tmp_path, frames)
    (tmp_path / "notes.txt").write_text("kept")
    write_capture_sequence(tmp_path, frames[:1], overwrite=True)
    assert len(read_capture_sequence(tmp_path)) == 1
    assert (tmp_path / "notes.txt").read_text() == "kept"


def _written(tmp_path):
    write_capture_sequence(tmp_path / "seq", _frames())
    return tmp_path / "seq"


def _meta(directory, **changes):
    meta = json.loads((directory / "meta.json").read_text())
    meta.update(changes)
    (directory / "meta.json").write_text(json.dumps(meta))
    return directory


def _rename(directory, old, new):
    (directory / old).rename(directory / new)
    return directory


def _empty(d):
    for p in d.iterdir():
        p.unlink()
    return d


def _drop(d, name):
    (d / name).unlink()
    return d


def _no_number(d):
    for path in d.glob("000001_*"):
        path.unlink()
    return d


def _resized(d):
    write_png(d / "000002_color.png", np.zeros((H // 2, W // 2, 3), np.uint8))
    write_png(d / "000002_depth.png", np.full((H // 2, W // 2), 700, np.uint16))
    (d / "000002_mask.png").unlink()
    (d / "000002_categories.json").unlink()
    return d


def _file(d):
    return d / "000000_color.png"


def _per_frame_meta(d):
    (d / "000001_meta.json").write_text((d / "meta.json").read_text())
    return d


def _garbled(d):
    (d / "000002_depth.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    return d


def _poses_missing(d):
    meta = json.loads((d / "meta.json").read_text())
    del meta["camera_poses"]["000001"]
    (d / "meta.json").write_text(json.dumps(meta))
    return d


def _poses_both(d):
    return _meta(d, T_world_cam=np.eye(4).tolist())


def _pose_bad(d):
    meta = json.loads((d / "meta.json").read_text())
    meta["camera_poses"]["000002"] = (2 * np.eye(4)).tolist()
    (d / "meta.json").write_text(json.dumps(meta))
    return d


READ = [
    Cell("missing", "a folder that does not exist", "CaptureError", "no such capture seq", None),
    Cell("empty", "an empty folder", "CaptureError", "no frames; a sequence holds", _empty),
    Cell(
        "file",
        "a frame's file instead of its folder",
        "CaptureError",
        "not a folder; a capture sequence is a folder of",
        _file,
    ),
    Cell(
        "no-meta",
        "frames without meta.json",
        "CaptureError",
        "missing meta.json (the intrinsics and depth scale every frame shares)",
        lambda d: _drop(d, "meta.json"),
    ),
    Cell(
        "no-depth",
        "a frame without its depth",
        "CaptureError",
        "missing depth: 000001_depth.png or 000001_depth.npy or 000001_depth.exr "
        "(found: 000001_categories.json, 000001_color.png",
        lambda d: _drop(d, "000001_depth.png"),
    ),
    Cell(
        "no-color",
        "a frame without its colour",
        "CaptureError",
        "missing color: 000002_color.png",
        lambda d: _drop(d, "000002_color.png"),
    ),
    Cell(
        "gap",
        "a frame number missing in the run (000000, 000002)",
        "CaptureError",
        "frames 0 to 2 lack 1 number(s) (1); number the frames consecutively",
        _no_number,
    ),
    Cell(
        "two-spellings",
        "one frame numbered two ways (000001_color.png, 1_depth.png)",
        "CaptureError",
        "frame 1 is numbered both 000001 and 1; give every file of a frame the same number",
        lambda d: _rename(d, "000001_depth.png", "1_depth.png"),
    ),
    Cell(
        "per-frame-meta",
        "a meta.json per frame",
        "CaptureError",
        "a sequence's frames share one meta.json",
        _per_frame_meta,
    ),
    Cell(
        "size",
        "a frame of another size than meta.json's intrinsics",
        "CaptureError",
        "intrinsics are for 32x24 images but",
        _resized,
    ),
    Cell(
        "garbled",
        "a frame's depth PNG that is not a PNG",
        "CaptureError",
        "000002_depth.png: cannot be decoded as an image",
        _garbled,
    ),
    Cell(
        "poses-missing",
        "camera_poses that leave out a frame",
        "CaptureError",
        "camera_poses lack frames [1]; give one pose per frame",
        _poses_missing,
    ),
    Cell(
        "poses-both",
        "camera_poses and T_world_cam both in meta.json",
        "CaptureError",
        "holds both T_world_cam (one camera pose for every frame) and camera_poses",
        _poses_both,
    ),
    Cell(
        "pose-not-rigid",
        "a frame's camera pose that is not a rigid transform",
        "CaptureError",
        "camera_poses[000002]: T_world_cam is not a rigid transform",
        _pose_bad,
    ),
]


@pytest.mark.parametrize("cell", params(READ))
def test_read_capture_sequence_refuses(tmp_path, cell):
    directory = _written(tmp_path)
    path = tmp_path / "nope" if cell.case is None else cell.case(directory)
    with pytest.raises(CaptureError) as err:
        read_capture_sequence(path)
    assert cell.message in str(err.value)
    assert "\n" not in str(err.value)


MATRIX = [
    (
        "perception.frames.capture_sequence.read_capture_sequence",
        "test_read_capture_sequence_refuses",
        READ,
    )
]
