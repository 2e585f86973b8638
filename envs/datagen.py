"""``flowgrasp datagen``: render a split of training or test objects into shards.

``flowgrasp datagen --out DIR --num N --seed S --split train|test --workers W``

Work is cut into shards of ``shard_size`` objects. Shard k draws its scenes from seeds
derived from (seed, split, k, scene index) and starts from a freshly built simulation, so
its content depends only on the config and k, never on how many workers run or which one
takes it. Each scene is viewed ``views_per_scene`` times; every view yields each object with
at least ``min_visible_pixels`` valid depth pixels (clutter included), until the shard is
full. The format is described in ``envs.shards`` and docs/architecture.md. Workers only
render (``render_shard`` returns a shard's arrays); this process writes every file, so a
caller's pool (``run``'s ``make_pool``: Ray actors for ``flowgrasp datagen --backend ray``)
may run on machines that share no disk with it.

``--object-set FILE`` fills the scenes with the objects of an object-set YAML
(``envs.object_sets``) instead of procedural instances, with the same scene, rest-pose,
viewpoint, light, noise and occlusion sampling: data to fine-tune on the user's own objects.
The manifest then names the set and its content hash, and its categories are the set's.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import multiprocessing
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from envs.camera import CameraIntrinsics, ViewpointSampler
from envs.categories import (
    CATEGORIES,
    CATEGORY_NAMES,
    Split,
    get_category,
    instance_seed,
    make_instance,
)
from envs.object_cache import resolve_cache_dir
from envs.object_sets import draw_scene, load_object_set, object_set_sha256
from envs.observation import NothingVisibleError, observe
from envs.scene import SceneConfig, TabletopScene
from envs.sensor import DEFAULT_SENSOR, DepthModel, SensorName, make_depth_model
from envs.shards import FORMAT_VERSION, MANIFEST_FILE, shard_file, write_manifest, write_shard
from perception.symmetry import Symmetry

_SPLIT_STREAM = {"train": 0, "test": 1}

MakePool = Callable[..., Any]
"""Builds a pool of workers for a job function (see ``run``)."""


@dataclass(frozen=True)
class DatagenConfig:
    """Options of ``flowgrasp datagen``."""

    out: Path = Path("data/train")
    """Split directory to write (manifest.json + shard_XXXXX.npz)."""
    num: int = 1000
    """Number of objects (samples) in the split."""
    seed: int = 0
    """Base seed; with the split and the other options it fixes every sample."""
    split: Split = "train"
    """'train' or 'test': which instance seed stream the objects come from."""
    workers: int = 1
    """Worker processes, each with its own PyBullet client; 1 runs in this process. (Ray
    actors with ``flowgrasp datagen --backend ray``, which passes ``run`` its pool.)"""
    categories: tuple[str, ...] = CATEGORY_NAMES
    """Categories to draw objects from."""
    category_weights: tuple[float, ...] | None = None
    """Relative draw weight of each of ``categories``; None: uniform."""
    num_instances: int = 100
    """Distinct instances per category the scenes draw from."""
    instance_offset: int = 0
    """First instance index of that pool (held-out sets start at
    ``envs.heldout.HELDOUT_INSTANCE_OFFSET``)."""
    clutter_fraction: float = 0.5
    """Fraction of scenes that are clutter (2..max_objects objects) rather than one object."""
    packed_fraction: float = 0.0
    """Fraction of scenes that are packed (``pile_objects`` upright objects, tight)."""
    pile_fraction: float = 0.0
    """Fraction of scenes that are piles (``pile_objects`` objects dropped in a heap)."""
    max_objects: int = 6
    """Most objects in a clutter scene."""
    pile_objects: tuple[int, int] = (5, 8)
    """Objects in a packed or pile scene (inclusive range)."""
    lying_fraction: float = 0.3
    """Probability that a bottle, can or box is placed lying on its side."""
    views_per_scene: int = 4
    """Viewpoints rendered per settled scene."""
    occlusion_fraction: float = 0.0
    """Fraction of views whose objects get random square occluders."""
    occlusion_area: float = 0.1
    """Share of each object's pixels the occluders remove, in an occluded view."""
    depth_noise: bool = True
    """Apply the depth sensor model named by ``sensor``."""
    sensor: SensorName = DEFAULT_SENSOR
    """Depth model: 'd435', 'd415' (``envs.sensor.DepthSensor`` presets) or 'simple'
    (``envs.camera.DepthNoise``, the older model); see docs/sensor.md."""
    randomize_light: bool = True
    """Draw a light direction per view (otherwise PyBullet's default light)."""
    num_points: int = 1024
    """Points per object, sampled with replacement from its visible pixels."""
    min_visible_pixels: int = 100
    """An object with fewer valid depth pixels in a view is not a sample."""
    shard_size: int = 250
    """Objects per shard (the last shard holds the remainder)."""
    camera: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    """Camera intrinsics."""
    viewpoints: ViewpointSampler = field(default_factory=ViewpointSampler)
    """Viewpoint distribution around the workspace."""
    object_set: Path | None = None
    """An object-set YAML (``envs.object_sets``): each scene holds objects of the set, drawn
    by its seed (one, or a clutter as ``clutter_fraction`` and ``max_objects`` say),
    instead of procedural instances; ``categories``, ``category_weights``,
    ``num_instances`` and ``instance_offset`` then do not apply."""
    cache_dir: Path | None = None
    """Object mesh cache (default: $FLOWGRASP_CACHE, else ~/.cache/flowgrasp/objects)."""
    overwrite: bool = False
    """Replace an existing split in ``out`` instead of refusing to touch it."""

    def __post_init__(self) -> None:
        if self.num < 1 or self.shard_size < 1 or self.workers < 1 or self.num_points < 1:
            raise ValueError("num, shard_size, workers and num_points must be >= 1")
        if self.split not in _SPLIT_STREAM:
            raise ValueError(f"unknown split {self.split!r}; expected 'train' or 'test'")
        for name in self.categories:
            get_category(name)
        make_depth_model(self.sensor)  # an unknown sensor name fails here, not in a worker
        # A view count or pixel threshold below 1 would loop over scenes that never yield a
        # sample; a fraction outside [0, 1] silently acts as 0 or 1.
        if self.views_per_scene < 1 or self.min_visible_pixels < 1:
            raise ValueError(
                f"views_per_scene and min_visible_pixels must be >= 1, got "
                f"{self.views_per_scene} and {self.min_visible_pixels}"
            )
        for name in ("clutter_fraction", "lying_fraction", "occlusion_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if not 0.0 <= self.occlusion_area < 1.0:
            raise ValueError(f"occlusion_area must be in [0, 1), got {self.occlusion_area}")
        if self.object_set is not None and not Path(self.object_set).is_file():
            raise ValueError(f"object set {self.object_set} is not a file")
        self.scene_config()  # its own checks: instance counts, max_objects

    def scene_config(self) -> SceneConfig:
        """The ``SceneConfig`` the scenes of this split are drawn with."""
        return SceneConfig(
            categories=tuple(self.categories),
            category_weights=None
            if self.category_weights is None
            else tuple(float(w) for w in self.category_weights),
            split=self.split,
            num_instances=self.num_instances,
            instance_offset=self.instance_offset,
            clutter_fraction=self.clutter_fraction,
            packed_fraction=self.packed_fraction,
            pile_fraction=self.pile_fraction,
            max_objects=self.max_objects,
            pile_objects=tuple(int(n) for n in self.pile_objects),
            lying_fraction=self.lying_fraction,
        )


def scene_seed(cfg: DatagenConfig, shard: int, scene: int) -> int:
    """The seed of scene ``scene`` of shard ``shard`` (a non-negative int64)."""
    seq = np.random.SeedSequence([cfg.seed, _SPLIT_STREAM[cfg.split], shard, scene])
    return int(seq.generate_state(1, np.uint64)[0] >> np.uint64(1))


def run(cfg: DatagenConfig, *, make_pool: MakePool | None = None) -> int:
    """Write the split described by ``cfg``; returns 0.

    ``make_pool``: where the shards are rendered, called as ``make_pool(render_shard,
    workers=cfg.workers)``: a context manager whose ``imap(jobs)`` yields, per job as it
    finishes, a result with ``job``, ``value`` (the shard's arrays) and ``error`` (None, or
    the message that stopped it), as ``flowgrasp.eval.workers.WorkerPool`` does. None:
    ``cfg.workers`` processes of this machine (one: this process)."""
    out = Path(cfg.out)
    # The set is read (and its meshes decomposed, once, into the cache) before anything is
    # written or a worker starts: a bad entry is one error line, not one per worker.
    instances = _object_set(cfg)
    _prepare_out(out, cfg.overwrite)
    counts = [
        min(cfg.shard_size, cfg.num - k * cfg.shard_size)
        for k in range(math.ceil(cfg.num / cfg.shard_size))
    ]
    jobs = [(cfg, k, n) for k, n in enumerate(counts)]
    start = time.perf_counter()
    with tqdm(total=cfg.num, unit="obj", desc=f"datagen {cfg.split}") as bar:
        # Written here, as each arrives: a worker on another machine needs no shared disk.
        for k, arrays in _rendered(jobs, cfg.workers, make_pool):
            write_shard(out / shard_file(k), arrays, cfg.num_points)
            bar.update(len(arrays["category"]))
    seconds = time.perf_counter() - start
    options = {k: _jsonable(v) for k, v in dataclasses.asdict(cfg).items()}
    categories = _split_categories(cfg, instances)
    manifest = {
        "format_version": FORMAT_VERSION,
        "split": cfg.split,
        "seed": cfg.seed,
        "num_objects": cfg.num,
        "num_points": cfg.num_points,
        "categories": list(categories),
        "symmetries": {n: CATEGORIES[n].symmetry.to_dict() for n in categories},
        "symmetry_groups": [g.to_dict() for g in _symmetry_groups(cfg, instances)],
        "families": families_fingerprint(),
        "camera": cfg.camera.to_dict(),
        "depth_model": recorded_depth_model(cfg),
        "shards": [{"file": shard_file(k), "num_objects": n} for k, n in enumerate(counts)],
        "options": options,
    }
    if instances is not None:
        manifest["object_set"] = object_set_summary(cfg.object_set, instances)
    write_manifest(out, manifest)
    size = sum(f.stat().st_size for f in out.glob("shard_*.npz"))
    print(
        f"wrote {cfg.num} objects in {len(counts)} shards to {out} "
        f"({cfg.num / seconds:.1f} objects/s, {size / cfg.num / 1024:.1f} KiB per object)"
    )
    return 0


def depth_model(cfg: DatagenConfig) -> DepthModel | None:
    """The depth model the split's views are taken with, None for exact depth."""
    return make_depth_model(cfg.sensor) if cfg.depth_noise else None


def recorded_depth_model(cfg: DatagenConfig) -> dict | None:
    """The settings of the split's depth model as its manifest records them (None: exact
    depth), so that a set rendered with another sensor model can be told apart."""
    model = depth_model(cfg)
    return None if model is None else model.to_dict()


def _split_categories(cfg: DatagenConfig, instances=None) -> tuple[str, ...]:
    """The split's categories (``cfg.categories``, or those of the object set's
    ``instances``) in ``CATEGORY_NAMES`` order; shard category indices point here."""
    wanted = cfg.categories if instances is None else {i.category for i in instances}
    return tuple(name for name in CATEGORY_NAMES if name in wanted)


def _object_set(cfg: DatagenConfig):
    """The objects of ``cfg.object_set`` (None without one), read once per process."""
    if cfg.object_set is None:
        return None
    # The file's text is part of the key: a set edited between two runs of one process.
    key = (str(cfg.object_set), Path(cfg.object_set).read_bytes(), str(cfg.cache_dir))
    if _worker_set.get("key") != key:
        _worker_set["instances"] = load_object_set(cfg.object_set, cache_dir=cfg.cache_dir)
        _worker_set["key"] = key
    return _worker_set["instances"]


def object_set_summary(path: Path, instances) -> dict:
    """The manifest's ``object_set`` entry: the file, its content hash and each object's
    name, category and size (metres)."""
    return {
        "file": str(path),
        "sha256": object_set_sha256(instances),
        "objects": [
            {"name": i.params.get("name"), "category": i.category, "size": i.size.tolist()}
            for i in instances
        ],
    }


def families_fingerprint() -> str:
    """A short hash of what the object generators make now (the cache keys, which hold a
    digest of the geometry, of the first test instances of every category): a split
    rendered by other generators has another, so an evaluation can tell a stale set."""
    digest = hashlib.sha1()
    for name in CATEGORY_NAMES:
        for index in range(3):
            digest.update(make_instance(name, instance_seed("test", index)).key.encode())
    return digest.hexdigest()[:16]


def _symmetry_groups(cfg: DatagenConfig, instances=None) -> tuple[Symmetry, ...]:
    """Every group an object of the split can have: the categories' own (in category order,
    so that index c is category c's), then the other groups their instances declare (or
    the object set's ``instances`` declare). Shard ``symmetry`` indices point here."""
    names = _split_categories(cfg, instances)
    groups = [CATEGORIES[n].symmetry for n in names]
    if instances is None:
        for name in names:
            groups += [g for g in CATEGORIES[name].object_symmetries if g not in groups]
    else:
        groups += [i.symmetry for i in instances if i.symmetry not in groups]
    return tuple(groups)


def _prepare_out(out: Path, overwrite: bool) -> None:
    existing = [out / MANIFEST_FILE] if (out / MANIFEST_FILE).exists() else []
    existing += sorted(out.glob("shard_*.npz"))
    if existing and not overwrite:
        raise FileExistsError(
            f"{out} already holds a split ({len(existing)} files); pass --overwrite"
        )
    for path in existing:
        path.unlink()
    out.mkdir(parents=True, exist_ok=True)


def _jsonable(value):
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    return value


_worker_scene: TabletopScene | None = None
_worker_set: dict = {}
"""Per process: the object set last read (``key``: its path, text and cache) and its
objects."""


def render_shard(job: tuple[DatagenConfig, int, int]) -> dict[str, np.ndarray]:
    """Shard ``k``'s arrays (``envs.shards.SHARD_ARRAYS``), ``count`` objects of them, for
    ``job = (cfg, k, count)``; they depend on ``cfg`` and ``k`` alone. Module level, so a
    pool's workers import it; each keeps its PyBullet scene between shards."""
    global _worker_scene
    cfg, k, count = job
    stale = _worker_scene is not None and (
        _worker_scene.config != cfg.scene_config()
        or _worker_scene.cache_dir != resolve_cache_dir(cfg.cache_dir)
    )
    if stale:
        _worker_scene.close()
    if _worker_scene is None or stale:
        _worker_scene = TabletopScene(
            config=cfg.scene_config(), with_robot=False, cache_dir=cfg.cache_dir
        )
    scene = _worker_scene
    # A fresh simulation per shard: shard k's physics cannot depend on earlier shards.
    scene.reset(None, rebuild=True)
    instances = _object_set(cfg)
    split = (_split_categories(cfg, instances), _symmetry_groups(cfg, instances))
    noise = depth_model(cfg)
    rows: dict[str, list] = {name: [] for name in _ROW_FIELDS}
    j = 0
    barren = 0
    while len(rows["category"]) < count:
        seed = scene_seed(cfg, k, j)
        j += 1
        drawn = None
        if instances is not None:
            drawn = draw_scene(instances, cfg.scene_config(), np.random.default_rng([seed, 2]))
        try:
            scene.reset(seed, instances=drawn)
        except RuntimeError:
            continue  # an object fell off the table while settling: skip this scene
        rng = np.random.default_rng([seed, 1])
        before = len(rows["category"])
        for _ in range(cfg.views_per_scene):
            _add_view(scene, cfg, noise, rng, seed, rows, split)
        barren = barren + 1 if len(rows["category"]) == before else 0
        if barren >= 20:
            raise NothingVisibleError(
                f"20 scenes in a row gave no object with >= {cfg.min_visible_pixels} visible "
                "pixels: the viewpoints do not see the workspace (check --viewpoints.* and "
                "--camera.*)"
            )
    return {
        name: np.asarray(rows[name][:count], dtype=dtype) for name, dtype in _ROW_FIELDS.items()
    }


def _numbered_shard(job: tuple[DatagenConfig, int, int]) -> tuple[int, dict[str, np.ndarray]]:
    return job[1], render_shard(job)


def _rendered(jobs: list, workers: int, make_pool: MakePool | None) -> Iterator[tuple[int, dict]]:
    """(k, shard k's arrays) for each job, in the order they finish."""
    if make_pool is not None:
        with make_pool(render_shard, workers=min(workers, len(jobs))) as pool:
            for result in pool.imap(jobs):
                if result.error is not None:
                    raise ValueError(f"shard {result.job[1]} failed: {result.error}")
                yield result.job[1], result.value
    elif min(workers, len(jobs)) == 1:  # one worker: this process, no spawn
        for job in jobs:
            yield _numbered_shard(job)
    else:
        # spawn: each worker starts clean and opens its own PyBullet client.
        context = multiprocessing.get_context("spawn")
        with context.Pool(min(workers, len(jobs))) as pool:
            yield from pool.imap_unordered(_numbered_shard, jobs)


_ROW_FIELDS = {
    "points_cam": np.float32,
    "colors": np.uint8,
    "num_visible": np.int32,
    "visible_fraction": np.float32,
    "T_cam_obj": np.float32,
    "size": np.float32,
    "category": np.int16,
    "symmetry": np.int16,
    "instance_seed": np.int64,
    "scene_seed": np.int64,
}


def _add_view(
    scene, cfg: DatagenConfig, noise, rng: np.random.Generator, seed: int, rows, split
) -> None:
    """Render one view of ``scene`` and append its visible objects to ``rows``; ``split``:
    (categories, symmetry groups) the shard's indices point into."""
    T_world_cam = cfg.viewpoints.sample(rng)
    light = None
    if cfg.randomize_light:
        azimuth, elevation = rng.uniform(0, 2 * np.pi), rng.uniform(0.4, 1.5)
        light = (
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        )
    occlusion = cfg.occlusion_area if rng.random() < cfg.occlusion_fraction else 0.0
    try:
        observation = observe(
            scene,
            T_world_cam,
            intrinsics=cfg.camera,
            noise=noise,
            occlusion=occlusion,
            min_pixels=cfg.min_visible_pixels,
            rng=rng,
            light_direction=light,
        )
    except NothingVisibleError:
        return
    categories, groups = split
    for obj in observation.objects:
        pick = rng.integers(obj.num_visible, size=cfg.num_points)
        rows["points_cam"].append(obj.points_cam[pick])
        rows["colors"].append(obj.colors[pick])
        rows["num_visible"].append(obj.num_visible)
        rows["visible_fraction"].append(obj.visible_fraction)
        rows["T_cam_obj"].append(obj.T_cam_obj)
        rows["size"].append(obj.size)
        rows["category"].append(categories.index(obj.category))
        rows["symmetry"].append(groups.index(obj.symmetry))
        rows["instance_seed"].append(obj.instance_seed)
        rows["scene_seed"].append(seed)
