"""Options of ``flowgrasp view``, and the free port a web UI listens on."""

from __future__ import annotations

import socket
from dataclasses import dataclass
from pathlib import Path
from typing import get_args

from flowgrasp.options import (
    PipelineOptions,
    SequenceKindName,
    TrackOptions,
    check_port,
    check_scene_options,
    check_seed,
)

SCENE_KINDS = ("single", "clutter", "packed", "pile")
"""``envs.placement.SCENE_KINDS``, spelled out so the options load no simulation code."""
UI_MAX_CANDIDATES = 200
"""The top of the web UI's candidates slider."""
SEQUENCE_KINDS: tuple[str, ...] = get_args(SequenceKindName)
"""The motions a tracking sequence plays (``envs.sequences``)."""
UI_MAX_FRAMES = 200
"""The most frames of a sequence the web UI tracks (all of them before the first is shown)."""
AUTO_KIND = "auto"
"""Scene kind from the object count: single for one object, clutter for more."""


def scene_kind(kind: str | None, objects: int) -> str:
    """The scene kind to build: ``kind`` itself, or (None / 'auto') single or clutter."""
    if kind in (None, AUTO_KIND):
        return "single" if objects == 1 else "clutter"
    if kind not in SCENE_KINDS:
        raise ValueError(f"unknown scene kind {kind!r}; expected one of {SCENE_KINDS}")
    return kind


def free_port(host: str, port: int) -> int:
    """The first port from ``port`` up to 65535 that this machine can listen on at ``host``.

    viser moves past a taken port by itself, but past 65535 its server thread dies of an
    OverflowError and the command waits for it forever; choosing the port here turns "every
    port from N up is taken" into an error. ``host`` must pass ``flowgrasp.options.check_host``.
    """
    family, kind, _, _, address = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)[0]
    for candidate in range(port, 65536):
        with socket.socket(family, kind) as probe:
            # As the server binds (asyncio sets SO_REUSEADDR): a port another socket only
            # lingers on in TIME_WAIT is free, one it listens on is not.
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                probe.bind((address[0], candidate))
            except OSError:
                continue
        return candidate
    raise ValueError(
        f"port {port} is taken on {host!r}, and so is every port above it up to 65535: "
        "give a free --port (e.g. 8080)"
    )


@dataclass(frozen=True)
class ViewConfig(PipelineOptions, TrackOptions):
    """Serve the viser web UI on a ready scene (perception and grasp planning already run),
    with the pipeline's options (``flowgrasp.options.PipelineOptions``; the panel's
    candidates slider starts at ``num_candidates``), the tracker's (``TrackOptions``: what
    the panel's "Track sequence" runs with) and these."""

    host: str = "127.0.0.1"
    """Interface to bind: this computer only by default; 0.0.0.0 opens the UI to the network."""
    port: int = 8080
    """Port to try first; if taken, the next free one is used (the page prints which)."""
    seed: int = 0
    """Seed of the first scene."""
    category: str | None = None
    """Category of the objects of the first scene; None mixes categories."""
    objects: int = 3
    """Number of objects in the first scene."""
    scene: str | None = None
    """Kind of the first scene: 'single', 'clutter', 'packed' (upright and tight) or 'pile'
    (dropped in a heap); None: single for one object, clutter for more."""
    export: Path | None = None
    """If set, also write the ready scene to this standalone HTML file."""
    export_dir: Path = Path("runs/view")
    """Folder where the page's Export button writes standalone HTML files."""
    serve: bool = True
    """Serve until interrupted; --no-serve exits once the scene is ready (and exported)."""
    sequence_kind: SequenceKindName | None = None
    """If set, the ready scene then plays and tracks a sequence of this motion
    (``envs.sequences``: 'turntable', 'orbit', 'slide', 'occluder', 'pushed' or 'held'), as
    eval-track plays its seed's, shown frame by frame; the panel's "Track sequence" starts
    from it too."""
    frames: int = 10
    """Frames of a sequence."""
    rate: float = 3.0
    """A sequence's speed: degrees a frame (turntable, orbit, occluder) or centimetres a
    frame (slide, and the arm's hand in pushed and held)."""
    object_set: Path | None = None
    """An object-set YAML (``envs.object_sets``): scenes hold ``objects`` of its objects
    (of ``category``, if given), drawn by the seed (all of them when it holds no more),
    instead of generated test objects."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_port(self.port)
        check_seed(self.seed)
        if self.num_candidates > UI_MAX_CANDIDATES:  # viser's slider would refuse it in its words
            raise ValueError(
                f"num_candidates must be 1-{UI_MAX_CANDIDATES} in the web UI (its slider's "
                f"range), got {self.num_candidates}"
            )
        check_scene_options(self.objects, self.num_candidates)
        scene_kind(self.scene, self.objects)
        self.check_tracking()
        frames = self.frames
        if (
            isinstance(frames, bool)
            or not isinstance(frames, int)
            or not 1 <= frames <= UI_MAX_FRAMES
        ):
            raise ValueError(f"--frames must be an integer in 1-{UI_MAX_FRAMES}, got {frames!r}")
        if self.sequence_kind is not None and self.sequence_kind not in SEQUENCE_KINDS:
            raise ValueError(
                f"unknown sequence_kind {self.sequence_kind!r}; expected one of {SEQUENCE_KINDS}"
            )
        if not self.rate > 0:
            raise ValueError(f"--rate must be > 0, got {self.rate}")
        if self.sequence_kind is not None and self.estimator != "rfm":
            raise ValueError(
                f"a sequence is tracked by the learned estimator ('rfm'), not {self.estimator!r}"
            )
        if self.export is not None and Path(self.export).is_dir():
            raise ValueError(f"export {self.export} is a directory; give an .html file name")
        if Path(self.export_dir).is_file():
            raise ValueError(f"export_dir {self.export_dir} is a file, not a folder")
        if self.object_set is not None and not Path(self.object_set).is_file():
            raise ValueError(f"object set {self.object_set} is not a file")
