"""The options many commands share, declared once, and their checks, each written once with
its message.

The commands' configs inherit the option groups (a flag's name, default and help are
written here and nowhere else): ``ModelOptions`` (the learned estimator and its candidates:
every command that estimates), ``FrameOptions`` (+ how a frame is segmented: estimate),
``SceneOptions`` (+ how a simulated scene is rendered, and ``CacheOptions``: where its
meshes are kept; eval-perception) and ``PipelineOptions`` (+ perception, pose estimator,
planner and the execution's stop: pick, eval-grasp and view, whose pipeline
``flowgrasp.pipeline.PipelineConfig.of`` builds from it); ``TrackOptions`` (the learned
tracker's warm start and budget and the tracks' gate: eval-track and track);
``BackendOptions`` (where a command's episodes run: the local process pool or a Ray
cluster; eval-grasp); and ``DeviceOptions`` (where the networks run: train, estimate,
track, eval-pose and bench), declared in ``perception.device`` because train's config lives
in perception, and taken from there. A config's ``__post_init__``
runs the checks, so a bad value stops the command with one line naming the flag and its
range, before any work starts. Nothing here loads model or simulation code (the names
below that mirror the simulation's are spelled out and a test holds them equal).
"""

from __future__ import annotations

import importlib.util
import os
import socket
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

from perception.device import DeviceName, DeviceOptions
from perception.shipped import SHIPPED_CHECKPOINT

__all__ = [
    "CONTACT_FORCE",
    "BackendName",
    "BackendOptions",
    "CacheOptions",
    "DEFAULT_CANDIDATES",
    "CameraName",
    "DeviceName",
    "DeviceOptions",
    "EstimatorName",
    "FrameOptions",
    "ModelOptions",
    "PipelineOptions",
    "PreGraspName",
    "SceneOptions",
    "SegmenterName",
    "SequenceKindName",
    "TrackOptions",
    "MAX_OBJECTS",
    "MAX_SEED",
    "PerceptionName",
    "check_candidates",
    "check_host",
    "check_output_file",
    "check_port",
    "check_ray_address",
    "check_scene_options",
    "check_seed",
]

PerceptionName = Literal["predicted", "oracle"]
"""Where a pipeline's instance masks and categories come from (``flowgrasp.perceivers``):
'predicted' (the frame's segmentation and the category head) or 'oracle' (the simulator's).
Declared here, with the options, so that a command's options load no model code."""
DEFAULT_CANDIDATES = 50
"""Pose candidates per object that every command draws unless told otherwise."""
MAX_OBJECTS = 8
"""Most objects a scene holds (``envs.placement.MAX_OBJECTS``, spelled out so the options
load no simulation code)."""
MAX_SEED = 2**63 - 1
"""The largest seed: seeds reach torch's and numpy's generators and the records as int64."""
EstimatorName = Literal["rfm", "icp", "oracle", "none"]
"""The pose estimator of a pipeline: 'rfm' (the learned one), 'icp' (the classical
baseline), 'oracle' (true poses) or 'none' (no pose estimator)."""
CameraName = Literal["ideal", "realistic"]
"""``envs.appearance.CameraName``, spelled out so the options load no simulation code."""
SegmenterName = Literal["colour", "creases", "boundary", "votes"]
"""``perception.frames.segmentation.Grouping``, spelled out likewise."""
SequenceKindName = Literal["turntable", "orbit", "slide", "occluder", "pushed", "held"]
"""``envs.sequences.SequenceKind``, the scripted motions of a tracking sequence, spelled
out likewise."""
PreGraspName = Literal["none", "slide"]
"""What a pick does with an object refused as it lies (``flowgrasp.pre_grasp``)."""
BackendName = Literal["local", "ray"]
"""Where a command's jobs run: 'local' (``flowgrasp.eval.workers``, processes on this
machine) or 'ray' (``flowgrasp.eval.ray_pool``, actors on a Ray cluster)."""
CONTACT_FORCE = 20.0
"""``envs.execute.ExecutionConfig.contact_force``, N, spelled out likewise."""


def check_seed(seed: object, *, span: int = 1, flag: str = "--seed") -> None:
    """A ValueError unless ``seed`` (an int) and the ``span - 1`` seeds after it (the
    episodes or frames of a run: ``seed + k``) lie in 0 to :data:`MAX_SEED`."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"{flag} must be an integer, got {seed!r}")
    last = MAX_SEED - max(span - 1, 0)
    if not 0 <= seed <= last:
        also = "" if span <= 1 else f" (its {span} runs use seeds {flag[2:]} + 0 .. {span - 1})"
        raise ValueError(f"{flag} must be an integer in 0-{last}{also}, got {seed}")


def check_candidates(num_candidates: int) -> None:
    """A ValueError unless ``num_candidates`` (pose candidates per object) lies in 1 to
    ``perception.estimator.MAX_CANDIDATES``, the most the estimator draws."""
    if num_candidates < 1:
        raise ValueError(f"num_candidates must be >= 1, got {num_candidates}")
    from perception.estimator import MAX_CANDIDATES  # here: the options load no model code

    if num_candidates > MAX_CANDIDATES:
        raise ValueError(
            f"num_candidates must be 1-{MAX_CANDIDATES} (pose samples per object), "
            f"got {num_candidates}"
        )


def check_scene_options(objects: int, num_candidates: int) -> None:
    """The objects of a pick scene (1-8) and the pose candidates (:func:`check_candidates`):
    a ValueError if not."""
    if not 1 <= objects <= MAX_OBJECTS:
        raise ValueError(f"objects must be 1-{MAX_OBJECTS}, got {objects}")
    check_candidates(num_candidates)


def check_port(port: int, *, name: str = "port") -> None:
    """A ValueError unless ``port`` is a TCP port number, 1-65535.

    viser's server thread dies on a number outside that range and never says so: the
    command would wait for it forever.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ValueError(f"{name} must be an integer in 1-65535, got {port!r}")


def check_host(host: str, *, name: str = "host") -> None:
    """A ValueError unless this machine can listen on ``host`` (an address or a name).

    viser retries a host it cannot bind on 1000 ports and then waits forever; binding a
    throw-away socket first turns that into an error.
    """
    if not isinstance(host, str) or not host:
        raise ValueError(f"{name} must be an address or a host name, got {host!r}")
    try:
        family, kind, _, _, address = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)[0]
    except (OSError, UnicodeError) as err:
        raise ValueError(f"{name} {host!r} is not an address or a known host name") from err
    try:
        with socket.socket(family, kind) as probe:
            probe.bind((address[0], 0))
    except OSError as err:
        raise ValueError(
            f"cannot listen on {name} {host!r} ({err.strerror}): it is not an address of this "
            "computer; use 127.0.0.1, or 0.0.0.0 for every interface"
        ) from err


def check_output_file(path: str | Path | None, *, flag: str) -> None:
    """A ValueError unless the file ``path`` (None: nothing to write) can be written when
    the command ends: not a directory, and its folder writable (or creatable in the
    nearest folder that exists). A throw-away file is made there and removed; nothing else
    is created, so a refused command leaves no trace."""
    if path is None:
        return
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path} is a directory; give a file name")
    folder = path.parent if str(path.parent) else Path(".")
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"cannot write {flag} {path}: {existing} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".flowgrasp-probe-", dir=existing)
    except OSError as err:
        what = "its folder" if existing == folder else f"its folder {folder} would be made in"
        raise ValueError(
            f"cannot write {flag} {path}: {what} {existing} does not take new files "
            f"({err.strerror or err})"
        ) from None
    os.close(fd)
    os.unlink(probe)


@dataclass(frozen=True)
class ModelOptions:
    """The learned estimator and how many pose candidates it draws."""

    checkpoint: Path = SHIPPED_CHECKPOINT
    """Checkpoint of the learned ('rfm') estimator: RFMPose or a trained baseline (its method
    is read from the checkpoint), a run directory or a NAME.safetensors file."""
    num_candidates: int = DEFAULT_CANDIDATES
    """Pose candidates per object."""

    def __post_init__(self) -> None:
        check_candidates(self.num_candidates)


@dataclass(frozen=True)
class FrameOptions(ModelOptions):
    """+ how a frame's pixels are grouped into objects."""

    segmenter: SegmenterName = "creases"
    """How a frame is segmented (``perception.frames.segmentation``): 'creases' (surfaces cut
    at concave creases, colour a soft cue: printed objects, a camera's colour), 'boundary'
    (the creases away from the boundaries a small network sees between touching objects),
    'votes' (the creases' groups split and merged by a small network's votes for each
    pixel's object centre) or 'colour' (links cut at colour jumps: flat-coloured
    renders)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.segmenter not in get_args(SegmenterName):
            raise ValueError(
                f"unknown segmenter {self.segmenter!r}; expected {get_args(SegmenterName)}"
            )


@dataclass(frozen=True)
class CacheOptions:
    """Where the object meshes (and renders made from them) are kept."""

    cache_dir: Path | None = None
    """Object mesh cache, also holding eval-pose's renders of object sets (default:
    $FLOWGRASP_CACHE, else ~/.cache/flowgrasp/objects); where they are kept changes no
    result."""


@dataclass(frozen=True)
class SceneOptions(FrameOptions, CacheOptions):
    """+ how a simulated scene is rendered, and where its meshes are kept."""

    camera: CameraName = "realistic"
    """'ideal' (flat colours under one light) or 'realistic' (``envs.appearance``: surface
    patterns, light and shadows, exposure and white balance, and at least the 'indoor'
    colour noise)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.camera not in get_args(CameraName):
            raise ValueError(f"unknown camera {self.camera!r}; expected {get_args(CameraName)}")


@dataclass(frozen=True)
class PipelineOptions(SceneOptions):
    """+ what a pick perceives and plans with: the pipeline (``flowgrasp.pipeline``)."""

    perception: PerceptionName = "predicted"
    """Instance masks and categories: 'predicted' (the frame's segmentation and the category
    head) or 'oracle' (the simulator's, an explicit oracle)."""
    estimator: EstimatorName = "rfm"
    """'rfm' (the learned estimator of --checkpoint), 'icp' (classical baseline), 'oracle'
    (true poses; needs --perception oracle) or 'none' (no pose estimator; needs a planner
    that plans without one, 'antipodal')."""
    planner: str = "robust"
    """Grasp planner: 'robust', 'mean', 'oracle', 'random', 'antipodal' (model-free: the
    observed points only) or 'robust+antipodal' / 'mean+antipodal' (the model-free planner
    for what the first has no plan for)."""
    grasp_kinds: tuple[str, ...] = ()
    """Only grasps of these template kinds (e.g. handle: a mug by its handle); empty: all."""
    min_robustness: float = 0.05
    """Smallest weighted share of the pose samples a candidate must hold under (the robust
    planner; the mean planner's fused pose is one sample, so it holds or not)."""
    contact_force: float = CONTACT_FORCE
    """Net external force on the arm that stops a motion as a collision, N (a Panda's
    collision reflex: 20 N)."""
    pre_grasp: PreGraspName = "none"
    """What a pick does with an object the planner refuses as it lies (a flat box wider
    than the opening): 'none' (the refusal stands) or 'slide' (press it towards a table
    edge, look again and grasp what overhangs: ``flowgrasp.pre_grasp``)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.perception not in get_args(PerceptionName):
            raise ValueError(
                f"unknown perception {self.perception!r}; expected 'predicted' or 'oracle'"
            )
        if self.estimator not in get_args(EstimatorName):
            raise ValueError(
                f"unknown estimator {self.estimator!r}; expected {get_args(EstimatorName)}"
            )
        if self.pre_grasp not in get_args(PreGraspName):
            raise ValueError(
                f"unknown pre_grasp {self.pre_grasp!r}; expected {get_args(PreGraspName)}"
            )
        object.__setattr__(self, "grasp_kinds", tuple(self.grasp_kinds))
        force = self.contact_force
        if isinstance(force, bool) or not (isinstance(force, (int, float)) and force > 0):
            raise ValueError(f"contact_force must be a positive force in N, got {force}")


@dataclass(frozen=True)
class TrackOptions:
    """How a sequence is tracked: the learned tracker's warm start and budget
    (``perception.tracking.TrackConfig``) and how far an instance may be from a track to
    continue it (``perception.multi_track``). The configs that take it call
    ``check_tracking`` from their ``__post_init__``."""

    start: float = 0.8
    """The tracker's warm-start time (``perception.tracking.TrackConfig.start``; the
    defaults here are TrackConfig's, a test holds them equal)."""
    steps: int = 1
    """Its Euler steps from ``start``."""
    track_candidates: int = 20
    """Its candidates a frame."""
    gate: float = 0.08
    """Farthest an instance's centroid may be from a track's centre to continue it, m."""

    def check_tracking(self) -> None:
        """A ValueError naming the flag unless every tracking option is in range."""
        for name in ("steps", "track_candidates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(
                    f"--{name.replace('_', '-')} must be an integer >= 1, got {value!r}"
                )
        if not self.gate > 0:
            raise ValueError(f"--gate must be > 0 m, got {self.gate}")
        self.track_config()  # its own checks (start in (0, 1))

    def track_config(self):
        """The ``perception.tracking.TrackConfig`` of these options."""
        from perception.tracking import TrackConfig  # here: the options load no model code

        return TrackConfig(start=self.start, steps=self.steps, num_candidates=self.track_candidates)


@dataclass(frozen=True)
class BackendOptions:
    """Where the jobs run: this machine's process pool or a Ray cluster's actors. The
    configs that take it call ``check_backend`` from their ``__post_init__``."""

    backend: BackendName = "local"
    """'local' (worker processes on this machine) or 'ray' (one actor per worker on a Ray
    cluster, each keeping its simulation between jobs; needs the optional extra:
    pip install -e ".[ray]")."""
    ray_address: str | None = None
    """The Ray cluster of --backend ray: 'auto' (the one started on this machine by
    `ray start --head`) or HOST:PORT (its head); default: a Ray instance started for the
    run on this machine."""

    def check_backend(self) -> None:
        """A ValueError naming the flag unless the backend can run: a known name, Ray
        installed for 'ray', and an address that is 'auto' or a HOST:PORT that answers."""
        if self.backend not in get_args(BackendName):
            raise ValueError(f"unknown backend {self.backend!r}; expected {get_args(BackendName)}")
        if self.backend != "ray":
            if self.ray_address is not None:
                raise ValueError("--ray-address names a Ray cluster; it needs --backend ray")
            return
        if self.ray_address not in (None, "auto"):
            check_ray_address(self.ray_address)
        if importlib.util.find_spec("ray") is None:
            raise ValueError('--backend ray needs Ray, an optional extra: pip install -e ".[ray]"')


def check_ray_address(address: str) -> None:
    """A ValueError unless ``address`` is HOST:PORT and something listens there (a Ray
    head). Ray itself retries an address nobody answers at for minutes."""
    host, _, port = str(address).rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--ray-address must be 'auto' or HOST:PORT, got {address!r}")
    check_port(int(port), name="--ray-address's port")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=5.0):
            pass
    except OSError as err:
        raise ValueError(
            f"no Ray cluster answers at --ray-address {address} ({err.strerror or err}); "
            "start one with `ray start --head` and give the address it prints"
        ) from None
