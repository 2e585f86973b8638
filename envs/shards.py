"""The on-disk format of a data split: ``manifest.json`` plus ``shard_XXXXX.npz`` files.

The format is the contract of docs/architecture.md (the estimator's loader reads the same
files): per shard, S objects with P points each, as the arrays of ``SHARD_ARRAYS``. Shards
and the manifest are written whole under a temporary name and renamed, so a reader never
sees half a file.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

import numpy as np

FORMAT_VERSION = 2
"""2 added each object's own symmetry (``symmetry``, an index into the manifest's
``symmetry_groups``); readers of the estimator's side still take version 1 (every object
with its category's group)."""
MANIFEST_FILE = "manifest.json"

SHARD_ARRAYS: dict[str, tuple[np.dtype, str]] = {
    "points_cam": (np.dtype(np.float32), "SP3"),
    "colors": (np.dtype(np.uint8), "SP3"),
    "num_visible": (np.dtype(np.int32), "S"),
    "visible_fraction": (np.dtype(np.float32), "S"),
    "T_cam_obj": (np.dtype(np.float32), "S44"),
    "size": (np.dtype(np.float32), "S3"),
    "category": (np.dtype(np.int16), "S"),
    "symmetry": (np.dtype(np.int16), "S"),
    "instance_seed": (np.dtype(np.int64), "S"),
    "scene_seed": (np.dtype(np.int64), "S"),
}
"""Array name -> (dtype, shape letters: S objects, P points, digits fixed sizes)."""


def shard_file(index: int) -> str:
    """File name of shard ``index``."""
    return f"shard_{index:05d}.npz"


def check_shard(arrays: dict[str, np.ndarray], num_points: int, where: str = "shard") -> int:
    """Validate names, dtypes and shapes of one shard's arrays; returns S.

    Raises:
        ValueError: naming the offending array.
    """
    missing = sorted(set(SHARD_ARRAYS) - set(arrays))
    extra = sorted(set(arrays) - set(SHARD_ARRAYS))
    if missing or extra:
        raise ValueError(f"{where}: missing arrays {missing}, unexpected arrays {extra}")
    num = len(arrays["category"])
    for name, (dtype, letters) in SHARD_ARRAYS.items():
        array = arrays[name]
        expected = tuple(num if c == "S" else num_points if c == "P" else int(c) for c in letters)
        if array.dtype != dtype or array.shape != expected:
            raise ValueError(
                f"{where}: {name} is {array.dtype}{list(array.shape)}, "
                f"expected {dtype}{list(expected)}"
            )
    return num


def _atomic_write(path: Path, write) -> None:
    # A hidden name unique to this process: readers' shard_*.npz globs never match it.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "wb") as handle:
            write(handle)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_shard(path: Path, arrays: dict[str, np.ndarray], num_points: int) -> None:
    """Validate and write one shard (compressed npz, no pickles) atomically."""
    check_shard(arrays, num_points, str(path))
    _atomic_write(Path(path), lambda handle: np.savez_compressed(handle, **arrays))


def write_manifest(split_dir: Path, manifest: dict) -> None:
    """Write ``manifest.json`` atomically."""
    text = json.dumps(manifest, indent=1).encode()
    _atomic_write(Path(split_dir) / MANIFEST_FILE, lambda handle: handle.write(text))


def read_manifest(split_dir: str | Path) -> dict:
    """The manifest of a split directory."""
    path = Path(split_dir) / MANIFEST_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no {MANIFEST_FILE} in {split_dir}: not a data split")
    manifest = json.loads(path.read_text())
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: format_version {manifest.get('format_version')!r}, expected {FORMAT_VERSION}"
        )
    return manifest


def read_shard(path: str | Path, num_points: int) -> dict[str, np.ndarray]:
    """One shard's arrays, validated."""
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    check_shard(arrays, num_points, str(path))
    return arrays


def read_split(split_dir: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """Read a whole split: (manifest, arrays concatenated over its shards).

    Checks every shard against the manifest (its object count, the point count, category
    indices in range) and the total against ``num_objects``.
    """
    split_dir = Path(split_dir)
    manifest = read_manifest(split_dir)
    num_points = manifest["num_points"]
    parts = []
    for entry in manifest["shards"]:
        arrays = read_shard(split_dir / entry["file"], num_points)
        if len(arrays["category"]) != entry["num_objects"]:
            raise ValueError(
                f"{entry['file']}: holds {len(arrays['category'])} objects, "
                f"the manifest says {entry['num_objects']}"
            )
        parts.append(arrays)
    if not parts:
        raise ValueError(f"{split_dir}: the manifest lists no shards")
    merged = {name: np.concatenate([a[name] for a in parts]) for name in SHARD_ARRAYS}
    if len(merged["category"]) != manifest["num_objects"]:
        raise ValueError(
            f"{split_dir}: shards hold {len(merged['category'])} objects, "
            f"the manifest says {manifest['num_objects']}"
        )
    if merged["category"].min() < 0 or merged["category"].max() >= len(manifest["categories"]):
        raise ValueError(f"{split_dir}: category index outside the manifest's categories")
    return manifest, merged
