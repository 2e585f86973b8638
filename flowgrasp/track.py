"""`flowgrasp track --capture-seq DIR`: every object of an RGB-D capture sequence, tracked.

No simulator: the sequence is read by ``perception.frames.capture_sequence`` (its layout and
checks are there; every frame is read and checked before the model loads). Each frame is
segmented and classified as `flowgrasp estimate` does a capture's (``perception.frame.
find_instances``; the sequence's masks are not read), or with ``--use-mask`` its instances
are each frame's own ``NNNNNN_mask.png`` (and its categories, where its
``NNNNNN_categories.json`` names them; every frame must have a mask), and its known objects
are tracked
(``perception.multi_track.MultiTracker.learned``): an instance continues the track of its
category nearest it (in the world frame when meta.json gives the camera's poses, else in
the camera's), warm-started from that track's last estimate; any other starts a track, and
a track lost on its points or its likelihood starts again from noise.

Writes JSON (stdout, or ``--json``): ``frames``, one per frame, each with its ``objects``
(``track_id``, the instance ``id`` and its ``category`` and ``category_confidence``,
``T_cam_obj`` (4x4), ``size`` (3, m), ``num_points``, ``started``, ``restarted``, and
``T_world_obj`` when the camera's pose is known), the instances that were not tracked
(``untracked``: unknown, or too few points, with the reason) and ``timing_ms`` (segment,
classify, track, total); and a ``summary``: frames, tracks started, restarts, objects a
frame, the median frame's and the median tracking step's milliseconds and frames a second.
``--overlay DIR`` draws each frame's tracks (``perception.frames.overlay``: boxes, axes,
masks tinted, each track in its colour and labelled ``#track_id category``) into
``DIR/NNNNNN.png`` and up to eight frames into ``DIR/strip.png``.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from flowgrasp.options import (
    DeviceOptions,
    FrameOptions,
    TrackOptions,
    check_output_file,
    check_seed,
)

STRIP_FRAMES = 8
"""Most frames ``strip.png`` shows, evenly spaced over the sequence."""


@dataclass(frozen=True)
class TrackCaptureConfig(FrameOptions, TrackOptions, DeviceOptions):
    """Options of `flowgrasp track`: the estimator's and the segmenter's
    (``flowgrasp.options.FrameOptions``; its ``--num-candidates`` are those of a track's
    start from noise, when it begins or is lost), the tracker's (``TrackOptions``), where
    the networks run (``DeviceOptions``) and these."""

    capture_seq: Path = field(kw_only=True)
    """Capture sequence folder: 000000_color.png, 000000_depth.png (or .npy / .exr), ...,
    one meta.json (intrinsics, depth scale, optionally camera_poses)."""
    json: Path | None = None
    """Write the result here (default: print it)."""
    overlay: Path | None = None
    """Draw each frame's tracks into this folder (NNNNNN.png, and strip.png)."""
    use_mask: bool = False
    """Take each frame's instances (and the categories its categories.json names) from its
    own NNNNNN_mask.png instead of segmenting it (an explicit choice, as `flowgrasp estimate
    --use-mask`; every frame needs a mask, and the output says which was used)."""
    seed: int = 0
    """Seeds the classification's subsampling and the tracker's draws."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_tracking()
        check_seed(self.seed)
        if self.json is not None and Path(self.json).is_dir():
            raise ValueError(f"--json {self.json} is a directory; give a file name")
        check_output_file(self.json, flag="--json")
        if self.overlay is not None:
            overlay = Path(self.overlay)
            if overlay.exists() and not overlay.is_dir():
                raise ValueError(f"--overlay {overlay} is a file; give a folder for the images")
            check_output_file(overlay / "strip.png", flag="--overlay")


def track_sequence(cfg: TrackCaptureConfig):
    """(the sequence, one record per frame, each frame's (H, W) int32 pixels' track id + 1
    (0: no track), the tracker) of ``cfg.capture_seq``."""
    import torch

    from perception.device import resolve_device
    from perception.estimator import PoseEstimator
    from perception.frames.capture_sequence import read_capture_sequence
    from perception.multi_track import MultiTracker

    device = resolve_device(cfg.device)
    sequence = read_capture_sequence(cfg.capture_seq)
    if cfg.use_mask:
        _check_masks(sequence)
    estimator = PoseEstimator.from_checkpoint(cfg.checkpoint, device=device)
    if cfg.use_mask:
        _check_categories(sequence, estimator)
    config = replace(cfg.track_config(), reinit_candidates=cfg.num_candidates)
    tracker = MultiTracker.learned(estimator, config, gate=cfg.gate)
    generator = torch.Generator().manual_seed(cfg.seed)
    records, labels = [], []
    for number, frame in zip(sequence.numbers, sequence, strict=True):
        record, tracks = _track_frame(cfg, estimator, tracker, number, frame, generator)
        records.append(record)
        labels.append(tracks)
    return sequence, records, labels, tracker


def _check_masks(sequence) -> None:
    """Refuse ``--use-mask`` on a sequence with a frame that has no mask (a CaptureError
    naming the first such frame)."""
    from perception.frames.capture_sequence import CaptureError, frame_prefix

    missing = [n for n, f in zip(sequence.numbers, sequence, strict=True) if f.mask is None]
    if not missing:
        return
    first = f"{frame_prefix(missing[0])}mask.png"
    which = (
        "no frame has a mask"
        if len(missing) == len(sequence)
        else f"{len(missing)} of {len(sequence)} frames have no mask"
    )
    raise CaptureError(
        f"{sequence.source}: --use-mask, but {which} (first: {first}); give every frame its "
        "mask, or leave out --use-mask to segment the frames"
    )


def _check_categories(sequence, estimator) -> None:
    """Refuse a frame's categories.json that names a category the model does not know."""
    from perception.category.head import UNKNOWN

    for frame in sequence:
        for i, name in (frame.categories or {}).items():
            if name not in (*estimator.categories, UNKNOWN):
                where = frame.files.get("categories", frame.source)
                raise ValueError(
                    f"{where}: instance {i} is {name!r}, a category this model does not know "
                    f"(it knows {', '.join(estimator.categories)}); leave it out to have the "
                    "category head classify it"
                )


def _track_frame(cfg, estimator, tracker, number: int, frame, generator):
    """(one frame's record (see the module docstring), its pixels' track id + 1)."""
    from perception.frame import FrameObject, estimable, find_instances, no_pose_reason
    from perception.frames.segmentation import SegmentationConfig

    start = time.perf_counter()
    _, found, timing = find_instances(
        estimator,
        frame if cfg.use_mask else replace(frame, mask=None, categories=None),
        config=SegmentationConfig(grouping=cfg.segmenter),
        generator=generator,
    )
    known, untracked = [], []
    for i, mask, points, category, confidence in found:
        obj = FrameObject(i, category, confidence, len(points), None)
        if estimable(obj, estimator):
            known.append((i, mask, points, category, confidence))
        else:
            untracked.append(
                {
                    "id": i,
                    "category": category,
                    "num_points": len(points),
                    "reason": no_pose_reason(obj),
                }
            )
    tick = time.perf_counter()
    tracked = tracker.step(
        [(points, category) for _, _, points, category, _ in known],
        frame.T_world_cam,
        generator=generator,
    )
    timing["track"] = 1e3 * (time.perf_counter() - tick)
    timing["total"] = 1e3 * (time.perf_counter() - start)
    labels = np.zeros(frame.depth.shape, dtype=np.int32)
    objects = []
    for (i, mask, points, category, confidence), t in zip(known, tracked, strict=True):
        labels[mask] = t.track_id + 1  # the overlay's colours: track k in colour k + 1
        entry = {
            "track_id": t.track_id,
            "id": i,
            "category": category,
            "category_confidence": round(float(confidence), 4),
            "T_cam_obj": t.estimate.T_cam_obj.tolist(),
            "size": t.estimate.size.tolist(),
            "num_points": len(points),
            "started": t.started,
            "restarted": t.restarted,
        }
        if frame.T_world_cam is not None:
            entry["T_world_obj"] = t.estimate.transformed(frame.T_world_cam).T_world_obj.tolist()
        objects.append(entry)
    record = {
        "frame": number,
        "objects": objects,
        "untracked": untracked,
        "timing_ms": {k: round(v, 2) for k, v in timing.items()},
    }
    return record, labels


def summary(records: list[dict], tracker) -> dict:
    """The run's counts and speed: the median frame (segmentation, classification and
    tracking) and the median tracking step after the first frame (which starts every
    track from noise)."""
    total = [r["timing_ms"]["total"] for r in records]
    steps = [r["timing_ms"]["track"] for r in records[1:] if r["objects"]]
    median = statistics.median(total) if total else None
    return {
        "frames": len(records),
        "tracks_started": tracker.started,
        "restarts": tracker.restarts,
        "objects_per_frame": round(float(np.mean([len(r["objects"]) for r in records])), 3),
        "median_frame_ms": None if median is None else round(median, 2),
        "fps": None if not median else round(1000.0 / median, 2),
        "median_track_ms": round(statistics.median(steps), 2) if steps else None,
    }


def result_json(cfg: TrackCaptureConfig, sequence, records: list[dict], tracker) -> dict:
    """The output schema (see the module docstring)."""
    named = sum(len(f.categories or {}) for f in sequence) if cfg.use_mask else 0
    if not named:
        categories = "predicted"
    elif all(f.categories and len(f.categories) == _instances(f) for f in sequence):
        categories = "capture"
    else:  # some frames' categories.json name some instances, the head the rest
        categories = "capture where named, predicted for the rest"
    return {
        "capture_seq": sequence.source,
        "instances": "capture masks" if cfg.use_mask else f"segmented ({cfg.segmenter})",
        "categories": categories,
        "camera_poses": "given" if sequence[0].T_world_cam is not None else "unknown",
        "depth_units": sequence[0].depth_units,
        "frames": records,
        "summary": summary(records, tracker),
    }


def _instances(frame) -> int:
    """How many instances a frame's mask holds (0 = background)."""
    return int(np.count_nonzero(np.unique(frame.mask)))


def write_overlays(folder: Path, sequence, records: list[dict], labels: list) -> list[Path]:
    """Each frame's tracks drawn over its colour (its pixels tinted by ``labels``, track id
    + 1) into ``folder / NNNNNN.png``, and up to
    :data:`STRIP_FRAMES` of them, evenly spaced, into ``folder / strip.png``; returns the
    files."""
    from perception.frames.capture_sequence import frame_prefix
    from perception.frames.overlay import draw_overlay, image_strip, save_png

    images, paths = [], []
    for frame, record, tracks in zip(sequence, records, labels, strict=True):
        drawn = [
            {
                "id": o["track_id"] + 1,
                "label": f"#{o['track_id']} {o['category']}",
                "T_cam_obj": o["T_cam_obj"],
                "size": o["size"],
            }
            for o in record["objects"]
        ]
        images.append(draw_overlay(frame, drawn, labels=tracks))
        paths.append(save_png(folder / f"{frame_prefix(record['frame'])[:-1]}.png", images[-1]))
    shown = np.unique(np.linspace(0, len(images) - 1, min(STRIP_FRAMES, len(images))).round())
    strip = image_strip(
        [images[int(k)] for k in shown],
        titles=[f"frame {records[int(k)]['frame']}" for k in shown],
    )
    paths.append(save_png(folder / "strip.png", strip))
    return paths


def run(cfg: TrackCaptureConfig) -> int:
    sequence, records, labels, tracker = track_sequence(cfg)
    payload = result_json(cfg, sequence, records, tracker)
    text = json.dumps(payload, indent=2)
    # The JSON alone on stdout when it is printed there.
    said = sys.stderr if cfg.json is None else sys.stdout
    if cfg.json is None:
        print(text)
    else:
        cfg.json.parent.mkdir(parents=True, exist_ok=True)
        cfg.json.write_text(text + "\n")
        s = payload["summary"]
        print(
            f"{s['frames']} frames: {s['tracks_started']} track(s) started, {s['restarts']} "
            f"restart(s), {s['fps']} frames a second; wrote {cfg.json}"
        )
    if cfg.overlay is not None:
        paths = write_overlays(Path(cfg.overlay), sequence, records, labels)
        print(f"wrote {len(paths) - 1} overlays and {paths[-1]}", file=said)
    return 0
