"""Fixtures: tiny synthetic data splits in the data generator's shard format.

Until (and besides) the real generator, tests train on simple analytic shapes: a can
(cylinder, symmetric about z with a flip), a box with three distinct extents (4-element
group) and a mug (cylinder with a handle along +x, no symmetry), resting on a table and
seen from above (or, optionally, under arbitrary rotations). Only surface points facing the
camera are kept, a cheap stand-in for self-occlusion; 1024 are drawn with replacement, as
the generator does.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from perception.checkpoint import CheckpointMeta
from perception.estimator import PoseEstimator
from perception.networks import ModelConfig, RFMPoseModel
from perception.symmetry import Symmetry

CATEGORIES = ("can", "box", "mug")
SYMMETRIES = {
    "can": Symmetry.continuous(flip=True),
    "box": Symmetry.box(),
    "mug": Symmetry.none(),
}
NUM_POINTS = 1024


@pytest.fixture(autouse=True)
def _few_threads():
    # Tests share a small machine: keep torch from spreading over every core.
    torch.set_num_threads(1)


def _cylinder(n: int, radius: float, height: float, rng: np.random.Generator):
    side, cap = 2 * np.pi * radius * height, np.pi * radius**2
    kind = rng.choice(3, size=n, p=np.array([side, cap, cap]) / (side + 2 * cap))
    theta = rng.uniform(0, 2 * np.pi, n)
    rho = np.where(kind == 0, radius, radius * np.sqrt(rng.random(n)))
    z = np.where(kind == 0, rng.uniform(-height / 2, height / 2, n), 0.0)
    z = np.where(kind == 1, height / 2, np.where(kind == 2, -height / 2, z))
    points = np.stack([rho * np.cos(theta), rho * np.sin(theta), z], axis=1)
    normals = np.zeros_like(points)
    normals[kind == 0] = np.stack([np.cos(theta), np.sin(theta), np.zeros(n)], axis=1)[kind == 0]
    normals[kind == 1, 2], normals[kind == 2, 2] = 1.0, -1.0
    return points, normals


def _box(n: int, extents: np.ndarray, rng: np.random.Generator):
    ex, ey, ez = extents
    areas = np.array([ey * ez, ey * ez, ex * ez, ex * ez, ex * ey, ex * ey])
    face = rng.choice(6, size=n, p=areas / areas.sum())
    points = (rng.random((n, 3)) - 0.5) * extents
    axis, sign = face // 2, np.where(face % 2 == 0, 1.0, -1.0)
    points[np.arange(n), axis] = sign * extents[axis] / 2
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return points, normals


def _instance(category: str, rng: np.random.Generator):
    """(points (n, 3), normals (n, 3), size (3,)) in the canonical frame."""
    n = 4000
    if category == "can":
        r, h = rng.uniform(0.03, 0.045), rng.uniform(0.09, 0.14)
        return (*_cylinder(n, r, h, rng), np.array([2 * r, 2 * r, h]))
    if category == "box":
        extents = np.array(
            [rng.uniform(0.15, 0.19), rng.uniform(0.09, 0.12), rng.uniform(0.04, 0.06)]
        )
        return (*_box(n, extents, rng), extents)
    r, h, reach = rng.uniform(0.035, 0.045), rng.uniform(0.08, 0.1), 0.03
    body_p, body_n = _cylinder(n, r, h, rng)
    handle_extents = np.array([reach, 0.012, h / 2])
    handle_p, handle_n = _box(n // 4, handle_extents, rng)
    handle_p[:, 0] += r + reach / 2
    points, normals = np.concatenate([body_p, handle_p]), np.concatenate([body_n, handle_n])
    points[:, 0] -= reach / 2  # the canonical origin is the bounding-box centre
    return points, normals, np.array([2 * r + reach, 2 * r, h])


def _tabletop_pose(category: str, size: np.ndarray, rng: np.random.Generator):
    """(R_cam_obj, t_cam_obj) of an object resting on a table, seen from above at 30-75 deg
    elevation (the kind of view the data generator renders)."""
    # Resting orientation: which object axis points up, then a random yaw.
    if category == "box":
        rest = Rotation.from_euler("x", 90 * rng.integers(2), degrees=True)
    elif category == "can" and rng.random() < 0.3:
        rest = Rotation.from_euler("x", 90, degrees=True)  # lying on its side
    else:
        rest = Rotation.identity()
    R_world_obj = (Rotation.from_euler("z", rng.uniform(0, 360), degrees=True) * rest).as_matrix()
    height = np.abs(R_world_obj @ size)[2] / 2
    t_world_obj = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), height])
    elevation, azimuth = np.radians(rng.uniform(30, 75)), rng.uniform(0, 2 * np.pi)
    horizontal = np.cos(elevation) * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    direction = horizontal + np.array([0.0, 0.0, np.sin(elevation)])
    cam_pos = rng.uniform(0.5, 0.8) * direction
    forward = -direction  # OpenCV camera: z forward, y down, x right
    down = np.array([0.0, 0.0, -1.0]) - forward * -forward[2]
    down /= np.linalg.norm(down)
    R_world_cam = np.stack([np.cross(down, forward), down, forward], axis=1)
    return R_world_cam.T @ R_world_obj, R_world_cam.T @ (t_world_obj - cam_pos)


def make_objects(num: int, seed: int, *, poses: str = "tabletop") -> dict[str, np.ndarray]:
    """``num`` objects in the shard format's arrays: random categories and shapes, poses
    'tabletop' (resting on a table, seen from above) or 'any' (Haar rotations)."""
    rng = np.random.default_rng(seed)
    out: dict[str, list] = {k: [] for k in ("points_cam", "T_cam_obj", "size", "category")}
    out["num_visible"] = []
    for _ in range(num):
        category = int(rng.integers(len(CATEGORIES)))
        points, normals, size = _instance(CATEGORIES[category], rng)
        if poses == "tabletop":
            R, t = _tabletop_pose(CATEGORIES[category], size, rng)
        else:
            R = Rotation.random(random_state=rng).as_matrix()
            t = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.5, 0.8)])
        points_cam, normals_cam = points @ R.T + t, normals @ R.T
        visible = np.flatnonzero((normals_cam * points_cam).sum(1) < 0)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        out["points_cam"].append(points_cam[rng.choice(visible, NUM_POINTS)])
        out["T_cam_obj"].append(T)
        out["size"].append(size)
        out["category"].append(category)
        out["num_visible"].append(len(visible))
    return {k: np.asarray(v) for k, v in out.items()}


def write_split(
    path: Path, *, num_objects: int, shard_size: int, seed: int, split: str, poses: str = "tabletop"
) -> Path:
    """Writes a split directory (manifest + shards) exactly as the data generator does."""
    path.mkdir(parents=True, exist_ok=True)
    shards = []
    for index, start in enumerate(range(0, num_objects, shard_size)):
        count = min(shard_size, num_objects - start)
        objs = make_objects(count, seed * 1000 + index, poses=poses)
        name = f"shard_{index:05d}.npz"
        np.savez(
            path / name,
            points_cam=objs["points_cam"].astype(np.float32),
            colors=np.zeros((count, NUM_POINTS, 3), dtype=np.uint8),
            num_visible=objs["num_visible"].astype(np.int32),
            visible_fraction=np.ones(count, dtype=np.float32),
            T_cam_obj=objs["T_cam_obj"].astype(np.float32),
            size=objs["size"].astype(np.float32),
            category=objs["category"].astype(np.int16),
            instance_seed=np.arange(start, start + count, dtype=np.int64),
            scene_seed=np.arange(start, start + count, dtype=np.int64),
        )
        shards.append({"file": name, "num_objects": count})
    manifest = {
        "format_version": 1,
        "split": split,
        "seed": seed,
        "num_objects": num_objects,
        "num_points": NUM_POINTS,
        "categories": list(CATEGORIES),
        "symmetries": {c: SYMMETRIES[c].to_dict() for c in CATEGORIES},
        "camera": {"width": 160, "height": 120, "fov_deg": 25.0},
        "shards": shards,
        "options": {"synthetic": True, "poses": poses},
    }
    (path / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return path


@pytest.fixture(scope="session")
def synthetic_splits(tmp_path_factory) -> tuple[Path, Path]:
    """(train, val) split directories: 3 shards of 64 objects, and 32 objects."""
    root = tmp_path_factory.mktemp("synthetic")
    train = write_split(root / "train", num_objects=192, shard_size=64, seed=1, split="train")
    val = write_split(root / "val", num_objects=32, shard_size=32, seed=2, split="test")
    return train, val


def tiny_model_config(**overrides) -> ModelConfig:
    """A small, fast architecture for tests (the default one is ~0.9M parameters)."""
    base = dict(
        num_categories=len(CATEGORIES),
        num_points=128,
        encoder_dims=(16, 32),
        category_dim=8,
        time_dim=16,
        field_hidden=64,
        field_layers=2,
        scale_hidden=32,
    )
    return ModelConfig(**{**base, **overrides})


@pytest.fixture
def tiny_estimator():
    """An untrained estimator over the synthetic categories (seeded initialisation)."""
    torch.manual_seed(0)
    cfg = tiny_model_config()
    return PoseEstimator(RFMPoseModel(cfg), CheckpointMeta("rfm", cfg, CATEGORIES, SYMMETRIES))


@pytest.fixture
def synthetic_objects():
    """Factory of seeded synthetic objects in the shard format's arrays:
    ``synthetic_objects(num, seed)`` (see ``make_objects``)."""
    return make_objects


@pytest.fixture
def tiny_config():
    """Factory of small model configs: ``tiny_config(field_hidden=32)``."""
    return tiny_model_config
