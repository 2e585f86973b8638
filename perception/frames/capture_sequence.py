"""RGB-D capture sequences: a folder of numbered frames that share one ``meta.json``.

``read_capture_sequence(path)`` validates the whole folder at the boundary and returns one
``CaptureSequence`` (its frames, each a ``perception.frames.capture.Capture``); the writer
writes the same layout. The folder holds, for frames numbered consecutively from any first
number (``000000``, ``000001``, ...; zero-padded alike):

- ``NNNNNN_color.png`` and ``NNNNNN_depth.png`` (or ``.npy`` / ``.exr``), optionally
  ``NNNNNN_mask.png`` and ``NNNNNN_categories.json``: each file as in a single capture
  (``perception.frames.capture``: units, encodings, checks);
- one ``meta.json`` for every frame: the intrinsics and the depth scale as a capture's, and
  the camera, either ``camera_poses`` (``{"000000": 4 x 4 T_world_cam, ...}``, every frame
  named: a moving camera), or one ``T_world_cam`` (a camera that stays), or neither (its
  pose unknown); other keys (provenance) are ignored, and so is a ``gt.json`` beside it.

The reader holds every frame in memory (a 640 x 480 frame: about 2 MB). Every frame must be
the intrinsics' size. A frame file of an unknown role, a frame without
its colour or depth, a number missing in the run or spelled two ways, and a per-frame
``meta.json`` are refused with a ``CaptureError`` that names the file or the numbers.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.frames import capture_io
from perception.frames.capture import (
    Capture,
    capture_from_files,
    check_writable,
    meta_of,
    write_frame_files,
)
from perception.frames.capture_io import CaptureError
from perception.frames.capture_layout import (
    FRAME_FILE,
    camera_poses,
    parse_meta,
    sequence_files,
)

__all__ = [
    "CaptureError",
    "CaptureSequence",
    "frame_prefix",
    "read_capture_sequence",
    "write_capture_sequence",
]

DIGITS = 6
"""Zero padding of the frame numbers the writer writes."""


def frame_prefix(number: int) -> str:
    """The file-name prefix the writer gives frame ``number``: ``'000003_'``."""
    return f"{number:0{DIGITS}d}_"


@dataclass
class CaptureSequence:
    """The frames of a capture sequence, in order; ``numbers[k]`` is ``frames[k]``'s number."""

    frames: list[Capture]
    numbers: list[int]
    source: str = ""
    """The folder it was read from (for messages)."""

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[Capture]:
        return iter(self.frames)

    def __getitem__(self, k: int) -> Capture:
        return self.frames[k]


def read_capture_sequence(path: str | Path) -> CaptureSequence:
    """Read every frame of the sequence folder ``path`` (see the module docstring); a
    CaptureError naming the file and the fix for anything it cannot use."""
    path = Path(path)
    meta_path, files = sequence_files(path)
    data = capture_io.read_json(meta_path)
    meta = parse_meta(data, meta_path)
    numbers = [n for n, _ in files]
    poses = camera_poses(data, meta_path, numbers)
    frames = []
    for number, frame_files in files:
        frame_meta = dataclasses.replace(meta, T_world_cam=poses[number])
        prefix = frame_files["color"].name.split("_", 1)[0]
        frame_files = frame_files | {"meta": meta_path}
        frames.append(capture_from_files(frame_files, frame_meta, source=str(path / prefix)))
    return CaptureSequence(frames=frames, numbers=numbers, source=str(path))


def write_capture_sequence(
    directory: str | Path,
    frames: Sequence[Capture],
    *,
    first: int = 0,
    depth_format: str = "png",
    gt: dict | None = None,
    extra_meta: dict | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``frames`` as a sequence numbered from ``first`` into ``directory``; returns it.

    Every frame must share the first's intrinsics; their camera poses are written as
    ``camera_poses`` when every frame has one (a frame without one among frames with one is
    refused). ``depth_format``, ``gt`` (``gt.json``), ``extra_meta`` (more keys for
    ``meta.json``) and ``overwrite`` (replace the sequence files already there, leaving
    other files alone; else FileExistsError) are ``write_capture``'s.
    """
    frames = list(frames)
    if not frames:
        raise ValueError("a capture sequence needs at least one frame")
    if isinstance(first, bool) or not isinstance(first, int) or first < 0:
        raise ValueError(f"first must be a frame number >= 0, got {first!r}")
    for frame in frames:
        check_writable(frame, depth_format)
    intrinsics = frames[0].intrinsics
    for k, frame in enumerate(frames):
        if frame.intrinsics != intrinsics:
            raise ValueError(
                f"frame {first + k} has other intrinsics than frame {first}; a sequence "
                "shares one camera"
            )
    known = [f.T_world_cam is not None for f in frames]
    if any(known) and not all(known):
        raise ValueError(
            f"frame {first + known.index(False)} has no camera pose while others have one"
        )
    directory = Path(directory)
    existing = _sequence_files_in(directory)
    if existing and not overwrite:
        shown = ", ".join(p.name for p in existing[:4]) + (", ..." if len(existing) > 4 else "")
        raise FileExistsError(f"{directory} already holds a sequence ({shown}); pass overwrite")
    meta = meta_of(intrinsics, depth_format)
    if all(known):
        meta["camera_poses"] = {
            frame_prefix(first + k)[:-1]: np.asarray(f.T_world_cam, dtype=float).tolist()
            for k, f in enumerate(frames)
        }
    clash = sorted(set(extra_meta or {}) & set(meta))
    if clash:
        raise ValueError(f"extra_meta may not redefine {clash}")
    for path in existing:
        path.unlink()
    directory.mkdir(parents=True, exist_ok=True)
    for k, frame in enumerate(frames):
        write_frame_files(
            directory, frame, depth_format=depth_format, prefix=frame_prefix(first + k)
        )
    (directory / "meta.json").write_text(json.dumps(meta | (extra_meta or {}), indent=2))
    if gt is not None:
        (directory / "gt.json").write_text(json.dumps(gt, indent=2))
    return directory


def _sequence_files_in(directory: Path) -> list[Path]:
    """The files of a sequence already in ``directory``: its frames, meta.json, gt.json."""
    if not directory.is_dir():
        return []
    return sorted(
        p
        for p in directory.iterdir()
        if p.is_file() and (p.name in ("meta.json", "gt.json") or FRAME_FILE.match(p.name))
    )
