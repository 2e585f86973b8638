"""Pose sets rendered from the user's object set with a named set's sampling, cached by content.

``flowgrasp eval-pose --object-set FILE --set NAME`` scores an estimator on the objects of
an object-set YAML (``envs.object_sets``), rendered exactly as the named pose set NAME
renders its procedural objects (``configs/test_NAME.yaml`` or ``configs/dev_NAME.yaml``:
scene seeds, single or clutter scenes, rest poses, viewpoints, lights, depth noise,
occluders, points per object), with the set's objects in the scenes instead
(``envs.datagen``'s ``object_set``). The split is written once, into
``CACHE/pose_sets/STEM-NAME-KEY/`` under the mesh cache folder (``envs.object_cache``), KEY a
hash of the set's content and of the rendering options: a rerun reads it, and a changed
mesh, field or option renders a new one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from envs import datagen
from envs.object_cache import resolve_cache_dir
from envs.object_sets import load_object_set, object_set_sha256
from envs.shards import MANIFEST_FILE

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
"""Where the named pose sets' data configs live."""
PLACE_ONLY = ("out", "workers", "overwrite", "cache_dir", "object_set")
"""Data options that say where or how fast, not what: left out of the key."""


def named_set_config(name: str, *, dev_sets: tuple[str, ...]) -> datagen.DatagenConfig:
    """The data config of the named pose set ``name`` (``configs/dev_*.yaml`` for the
    development sets ``dev_sets``, ``configs/test_NAME.yaml`` for the published ones)."""
    from flowgrasp.cli import load_config

    file = f"{name}.yaml" if name in dev_sets else f"test_{name}.yaml"
    return load_config(datagen.DatagenConfig, CONFIG_DIR / file)


def render_object_set(
    object_set: str | Path,
    recipe: datagen.DatagenConfig,
    *,
    recipe_name: str,
    num: int | None = None,
    cache_dir: str | Path | None = None,
) -> Path:
    """The split directory of ``object_set``'s objects rendered with ``recipe``'s sampling,
    rendered first if it is not in the cache.

    Args:
        object_set: the object-set YAML; read and checked first (one error line for a bad
            entry), its meshes decomposed into the cache.
        recipe: the named set's data config whose sampling is reused.
        recipe_name: that set's name, part of the folder's name.
        num: objects (samples) to render; the recipe's count if None.
        cache_dir: the mesh cache folder (None: the cache setting); the split goes in its
            ``pose_sets`` folder.
    Returns:
        The split directory (``manifest.json`` + shards, the format of ``envs.shards``).
    """
    path = Path(object_set)
    instances = load_object_set(path, cache_dir=cache_dir)
    config = dataclasses.replace(
        recipe,
        num=recipe.num if num is None else num,
        object_set=path.resolve(),
        cache_dir=None if cache_dir is None else Path(cache_dir),
        overwrite=True,  # a render cut short left shards without a manifest: start afresh
    )
    what = {k: v for k, v in dataclasses.asdict(config).items() if k not in PLACE_ONLY} | {
        "object_set_sha256": object_set_sha256(instances)
    }
    key = hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()
    out = resolve_cache_dir(cache_dir) / "pose_sets" / f"{path.stem}-{recipe_name}-{key[:16]}"
    if not (out / MANIFEST_FILE).is_file():
        print(
            f"rendering {config.num} objects of object set {path} with the sampling of "
            f"'{recipe_name}' into {out}"
        )
        datagen.run(dataclasses.replace(config, out=out))
    return out
