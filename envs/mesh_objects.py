"""Objects loaded from the user's own mesh files (OBJ, STL, GLB, ...), as a known category.

The user supplies the category, a scale (file units -> metres; detected from the mesh's size
when left out, with a warning unless it reads as metres) and a (4, 4) transform that
aligns the scaled mesh with the category's canonical axes (+z up / symmetry axis, a mug's
handle along +x); the mesh is then re-centred on its bbox, as every canonical frame is. The
result is an ``ObjectInstance`` like a generated one. Collision pieces come from PyBullet's
V-HACD and are cached on disk, keyed by the file's content, the category, scale and transform.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import numbers
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import pybullet
import trimesh

from envs.categories import ObjectInstance, get_category
from envs.object_cache import (
    COLLISION_FILE,
    DEFAULT_CACHE_DIR,
    VISUAL_FILE,
    new_tmp_dir,
    publish_dir,
    read_pieces_obj,
    write_visual_obj,
)
from perception.symmetry import Symmetry


def load_mesh_object(
    path: str | Path,
    category: str,
    *,
    scale: float | None = None,
    T_canon_mesh: np.ndarray | None = None,
    mass: float | None = None,
    friction: float | None = None,
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0),
    cache_dir: str | Path = DEFAULT_CACHE_DIR,
    vhacd_resolution: int = 200_000,
    symmetry: Symmetry | dict | None = None,
) -> ObjectInstance:
    """Load a mesh file as an object of ``category``.

    Args:
        path: mesh file trimesh can read (OBJ, STL, GLB, PLY, ...).
        category: a known category; the object gets its symmetry.
        scale: multiplies the file's coordinates to give metres (0.001 for millimetres);
            None detects it from the mesh's size (``detect_scale``), warning when the file
            is read as centimetres or millimetres.
        T_canon_mesh: (4, 4) rigid transform from the scaled file frame to the canonical
            axes; identity if None. The translation part is irrelevant (the mesh is
            re-centred on its bbox afterwards).
        mass: kg; the middle of the category's range if None.
        friction: lateral friction; the middle of the category's range if None.
        rgba: render colour.
        cache_dir: where the convex decomposition is cached.
        vhacd_resolution: V-HACD voxel budget (finer = more faithful, slower; only the first
            load of a file pays it).
        symmetry: the object's own symmetry (a ``Symmetry`` or its ``to_dict`` form, as an
            object-set YAML gives it) where it has more than its category's, e.g.
            ``Symmetry.dihedral('x', 4)`` for a box whose two short sides tie; the
            category's if None. Its group must contain the category's.
    Returns:
        The object, in its canonical frame.
    """
    spec = get_category(category)
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not a mesh file")
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    if scale is not None and not (isinstance(scale, numbers.Real) and 0 < scale < math.inf):
        raise ValueError(f"scale must be a positive finite number, got {scale!r}")
    T = _checked_transform(T_canon_mesh)
    _check_physics(mass, friction, rgba, vhacd_resolution)
    own = _checked_symmetry(symmetry, spec.symmetry)
    visual = _read_mesh(path)
    if scale is None:
        scale = detect_scale(float(np.max(visual.extents)), name=path.name)
    visual.apply_scale(scale)
    visual.apply_transform(T)
    visual.apply_translation(-0.5 * (visual.bounds[0] + visual.bounds[1]))
    extent = float(np.max(visual.bounds[1] - visual.bounds[0]))
    if not 0.005 <= extent <= 1.0:
        raise ValueError(
            f"{path.name} is {extent:.4g} m across after scaling by {scale}; objects on the "
            "table must be 5 mm - 1 m (is the scale right, e.g. 0.001 for millimetres?)"
        )
    thinnest = float(np.min(visual.bounds[1] - visual.bounds[0]))
    if thinnest < 0.001:
        # A sheet has no volume: its convex pieces, mass and inertia would be nonsense.
        raise ValueError(
            f"{path.name} is {thinnest * 1e3:.3g} mm thick along its thinnest axis: a flat "
            "sheet, not a solid object (at least 1 mm)"
        )
    digest = hashlib.sha1(path.read_bytes())
    digest.update(json.dumps([category, scale, T.round(9).tolist(), vhacd_resolution]).encode())
    key = f"mesh_{category}_{digest.hexdigest()[:16]}"
    pieces = _cached_decomposition(visual, Path(cache_dir), key, vhacd_resolution)
    return ObjectInstance(
        category=category,
        seed=-1,
        visual=visual,
        collision_pieces=tuple(pieces),
        mass=float(np.mean(spec.mass) if mass is None else mass),
        friction=float(np.mean(spec.friction) if friction is None else friction),
        rgba=tuple(float(v) for v in rgba),
        key=key,
        params=dict(source=str(path), scale=scale, T_canon_mesh=T.tolist()),
        symmetry_override=own,
    )


def _checked_symmetry(symmetry, category_symmetry: Symmetry) -> Symmetry | None:
    """The object's own symmetry, checked to contain its category's group; None if none."""
    if symmetry is None:
        return None
    if isinstance(symmetry, dict):
        symmetry = Symmetry.from_dict(symmetry)
    if not isinstance(symmetry, Symmetry):
        raise ValueError(f"symmetry must be a Symmetry or its dict form, got {symmetry!r}")
    if symmetry.kind == "discrete" and category_symmetry.kind in ("discrete", "none"):
        own = symmetry.rotation_matrices()
        for g in category_symmetry.rotation_matrices():
            if not np.any(np.abs(own - g).max(axis=(1, 2)) < 1e-6):
                raise ValueError(
                    "the object's symmetry must contain its category's group (every pose "
                    "the category calls equivalent must stay so); it lacks "
                    f"{np.round(g, 3).tolist()}"
                )
    elif symmetry.kind != category_symmetry.kind and category_symmetry.kind != "none":
        raise ValueError(
            f"the object's symmetry ({symmetry.kind}) must contain its category's "
            f"({category_symmetry.kind})"
        )
    return symmetry


UNIT_RANGES = (
    ("metres", 1.0, 0.6),
    ("centimetres", 0.01, 30.0),
    ("millimetres", 0.001, 600.0),
)
"""(unit, scale to metres, largest extent in file units read as that unit). A tabletop
object is 1-60 cm across: up to 0.6 units it is metres, up to 30 centimetres (a 30-unit
file is a 30 cm object far more often than a 3 cm one), up to 600 millimetres."""


def detect_scale(extent: float, *, name: str = "the mesh") -> float:
    """The scale (file units -> metres) of a mesh whose largest extent is ``extent`` file
    units, by ``UNIT_RANGES``; warns when it is not metres, refuses what fits no unit."""
    if not (math.isfinite(extent) and extent > 0):
        raise ValueError(f"{name} has no extent ({extent!r}): it is degenerate")
    for unit, factor, largest in UNIT_RANGES:
        if extent <= largest:
            if factor != 1.0:
                warnings.warn(
                    f"{name} is {extent:.4g} units across: read as {unit} (scale {factor}); "
                    "pass scale= to say otherwise",
                    stacklevel=3,
                )
            return factor
    raise ValueError(
        f"{name} is {extent:.4g} units across, too large for a tabletop object in metres, "
        "centimetres or millimetres: pass scale= (file units -> metres)"
    )


def _checked_transform(T_canon_mesh: np.ndarray | None) -> np.ndarray:
    """(4, 4) float rigid transform, or a ValueError."""
    message = "T_canon_mesh must be a (4, 4) rigid transform (a proper rotation)"
    try:
        T = np.eye(4) if T_canon_mesh is None else np.asarray(T_canon_mesh, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{message}: {err}") from err
    if T.shape != (4, 4):
        raise ValueError(f"{message}, got shape {T.shape}")
    R = T[:3, :3]
    rigid = np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0
    if not (rigid and np.isfinite(T).all() and np.allclose(T[3], [0, 0, 0, 1])):
        raise ValueError(message)
    return T


def _check_physics(mass, friction, rgba, vhacd_resolution) -> None:
    # PyBullet takes a negative mass or friction without complaint and simulates nonsense.
    if mass is not None and not (isinstance(mass, numbers.Real) and 0 < mass < math.inf):
        raise ValueError(f"mass must be a positive number of kg, got {mass!r}")
    if friction is not None and not (
        isinstance(friction, numbers.Real) and 0 <= friction < math.inf
    ):
        raise ValueError(f"friction must be a non-negative number, got {friction!r}")
    colour = np.asarray(rgba, dtype=object)
    if colour.shape != (4,) or not all(isinstance(v, numbers.Real) and 0 <= v <= 1 for v in colour):
        raise ValueError(f"rgba must be 4 numbers in [0, 1], got {rgba!r}")
    # V-HACD's documented voxel range.
    if not (
        isinstance(vhacd_resolution, numbers.Integral) and 10_000 <= vhacd_resolution <= 64_000_000
    ):
        raise ValueError(
            f"vhacd_resolution must be an integer in 10000-64000000, got {vhacd_resolution!r}"
        )


def _read_mesh(path: Path) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as err:
        raise ValueError(f"cannot read mesh file {path}: {err}") from err
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"cannot read mesh file {path}: it holds no triangles")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"cannot read mesh file {path}: non-finite vertex coordinates")
    return mesh


def _cached_decomposition(
    visual: trimesh.Trimesh, cache_dir: Path, key: str, resolution: int
) -> list[np.ndarray]:
    final_dir = cache_dir / key
    if not (final_dir / COLLISION_FILE).is_file():
        tmp_dir = new_tmp_dir(cache_dir, key)
        write_visual_obj(tmp_dir / VISUAL_FILE, visual)
        with _quiet_stdout():
            pybullet.vhacd(
                str(tmp_dir / VISUAL_FILE),
                str(tmp_dir / COLLISION_FILE),
                str(tmp_dir / "vhacd.log"),
                resolution=resolution,
            )
        if not (tmp_dir / COLLISION_FILE).is_file() or not read_pieces_obj(
            tmp_dir / COLLISION_FILE
        ):
            raise ValueError(f"convex decomposition of {key} produced no pieces")
        publish_dir(tmp_dir, final_dir)
    return read_pieces_obj(final_dir / COLLISION_FILE)


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (V-HACD prints its progress there)."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "wb") as devnull:
        os.dup2(devnull.fileno(), 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
