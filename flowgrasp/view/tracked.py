"""What the web UI draws of a tracking sequence: each frame's scene and its tracks.

A :class:`TrackedFrame` is one frame of a sequence: the :class:`Snapshot` of the scene at
that frame (objects at their poses there, the camera, the observed points) and one
:class:`TrackView` per tracked object, each with its fused pose, its candidates and, where
the truth knows which object it is, that object's true pose at that frame (evaluation
only: the tracker never reads it). A :class:`TrackedSequence` holds every frame, tracked
before it is shown, so the frame slider only chooses what to draw.

Shapes: M pose candidates of a track at a frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flowgrasp.view.snapshot import Snapshot, _array, _rgb, _set, _transforms


@dataclass(frozen=True)
class TrackView:
    """One track at one frame, in the world frame."""

    track_id: int
    """The track's number, from 0 in the order tracks began (also picks its colour)."""
    category: str
    # Named like PoseCandidates': frame names keep their capital T.
    samples_T_world_obj: np.ndarray  # noqa: N815
    """(M, 4, 4) this frame's pose candidates."""
    T_world_fused: np.ndarray
    """(4, 4) this frame's fused pose."""
    size: np.ndarray
    """(3,) estimated bounding-box extents (x, y, z), metres."""
    color: tuple[int, int, int]
    started: bool = False
    """Whether the track began at this frame."""
    restarted: bool = False
    """Whether the track was lost at this frame and estimated again from noise."""
    object_name: str | None = None
    """Evaluation only: the object of the snapshot it truly is, if it matches one."""
    T_world_true: np.ndarray | None = None
    """Evaluation only: (4, 4) that object's true pose at this frame."""

    @property
    def label(self) -> str:
        """'#<track id> <category>', as the track overlays label it."""
        return f"#{self.track_id} {self.category}"

    def __post_init__(self) -> None:
        where = f"TrackView {self.track_id!r}"
        tid = self.track_id
        if isinstance(tid, bool) or not isinstance(tid, int | np.integer) or tid < 0:
            raise ValueError(f"{where}.track_id: expected an integer >= 0")
        _set(self, "track_id", int(tid))
        if not isinstance(self.category, str) or not self.category:
            raise ValueError(f"{where}.category: expected a category name, got {self.category!r}")
        samples = _transforms(self.samples_T_world_obj, (None,), f"{where}.samples_T_world_obj")
        _set(self, "samples_T_world_obj", samples)
        _set(self, "T_world_fused", _transforms(self.T_world_fused, (), f"{where}.T_world_fused"))
        size = _array(self.size, (3,), f"{where}.size")
        if np.any(size <= 0):
            raise ValueError(f"{where}.size: extents must be positive, got {size}")
        _set(self, "size", size)
        _set(self, "color", _rgb(self.color, f"{where}.color"))
        if (self.object_name is None) != (self.T_world_true is None):
            raise ValueError(f"{where}: the true pose goes with the object it truly is")
        if self.T_world_true is not None:
            _set(self, "T_world_true", _transforms(self.T_world_true, (), f"{where}.T_world_true"))


@dataclass(frozen=True)
class TrackedFrame:
    """Frame ``index`` of a sequence: its scene and its tracks."""

    index: int
    snapshot: Snapshot
    tracks: tuple[TrackView, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.snapshot, Snapshot):
            raise TypeError(f"TrackedFrame.snapshot: expected a Snapshot, got {self.snapshot!r}")
        _set(self, "tracks", tuple(self.tracks))
        ids = [t.track_id for t in self.tracks]
        if len(set(ids)) != len(ids):
            raise ValueError(f"TrackedFrame {self.index}: a track is twice in {ids}")
        names = {o.name for o in self.snapshot.objects}
        matched = [t.object_name for t in self.tracks if t.object_name is not None]
        if len(set(matched)) != len(matched):
            raise ValueError(f"TrackedFrame {self.index}: an object is matched twice: {matched}")
        stray = sorted(set(matched) - names)
        if stray:
            raise ValueError(f"TrackedFrame {self.index}: {stray} are not objects of its scene")

    def track(self, track_id: int) -> TrackView | None:
        """The track numbered ``track_id``, if it has an instance in this frame."""
        return next((t for t in self.tracks if t.track_id == track_id), None)


@dataclass(frozen=True)
class TrackedSequence:
    """Every frame of a tracked sequence, in order."""

    frames: tuple[TrackedFrame, ...]
    kind: str
    """The motion, e.g. 'turntable', 'orbit', 'slide', 'occluder', 'pushed', 'held'
    (``envs.sequences``)."""
    notes: dict[str, str] = field(default_factory=dict)
    """Further key -> value lines for the panel (rate, tracks started, restarts, ...)."""

    def __post_init__(self) -> None:
        _set(self, "frames", tuple(self.frames))
        if not self.frames:
            raise ValueError("TrackedSequence: a sequence needs at least one frame")
        if [f.index for f in self.frames] != list(range(len(self.frames))):
            raise ValueError("TrackedSequence.frames: expected frames 0, 1, ... in order")
        _set(self, "notes", dict(self.notes))


def track_lines(frame: TrackedFrame, sequence: TrackedSequence) -> list[str]:
    """The panel's lines of a frame: which frame of which sequence, then one per track
    (its label, the object it truly is and its error there)."""
    lines = [
        f"**Frame** {frame.index + 1} of {len(sequence.frames)} ({sequence.kind}): "
        f"{len(frame.tracks)} track{'s' if len(frame.tracks) != 1 else ''}"
    ]
    errors = frame.snapshot.panel.pose_errors
    for t in frame.tracks:
        line = t.label
        if t.object_name is not None:
            line += f" · {t.object_name}"
            error = errors.get(t.object_name)
            if error is not None:
                line += f": {error.rotation_deg:.1f} deg, {error.translation_cm:.2f} cm"
        if t.started or t.restarted:
            line += " (started)" if t.started else " (restarted)"
        lines.append(line)
    lines.extend(f"{k}: {v}" for k, v in sequence.notes.items())
    return lines
