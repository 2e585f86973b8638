"""Object sets: the user's meshes listed in one YAML file, loaded as ``ObjectInstance``s.

```yaml
objects:
  - mesh: meshes/carton.obj        # required; relative to this file's folder
    category: box                  # required; a known category (envs.categories)
    scale: 0.001                   # optional: file units -> metres; detected when absent
    rotation_deg: [90, 0, 0]       # optional: file axes -> canonical axes, see below
    symmetry: {cyclic: x, order: 2}  # optional; see below
    mass: 0.2                      # optional, kg (default: the middle of the category's range)
    friction: 0.6                  # optional (default: likewise)
    rgba: [0.8, 0.2, 0.2, 1.0]     # optional
    name: carton                   # optional, defaults to the file's stem; unique in the set
  - mesh: meshes/can.stl
    category: can
    T_canon_mesh: [[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]]  # optional
```

The alignment maps the (scaled) file frame to the category's canonical frame (+z up and
along the symmetry axis, a mug's handle along +x, a box's x longest): a file point ``p``
lands at ``R p``, and the mesh is then re-centred on its bounding box. Give it one way or
none (identity):

- ``rotation_deg: [rx, ry, rz]``: extrinsic x-y-z Euler angles in degrees: turn rx about the
  x axis, then ry about the (fixed) y axis, then rz about the (fixed) z axis, so
  ``R = Rz(rz) Ry(ry) Rx(rx)`` (scipy's ``Rotation.from_euler("xyz", ..., degrees=True)``).
  A file whose up axis is +y (a Y-up export) stands upright with ``[90, 0, 0]``.
- ``T_canon_mesh``: the (4, 4) rigid transform itself (its translation is irrelevant).
  ``transform`` is its older name, still read; two of the three in one entry are refused.

``symmetry`` is the object's own group where it differs from its category's: the long form
``Symmetry.to_dict`` writes (``{kind: discrete, rotations: [[[...3x3...]], ...]}``,
``{kind: axis, axis: [0, 0, 1], flip: true}``, ``{kind: none}``), or a short form:
``{dihedral: x, order: 4}`` (``Symmetry.dihedral``: 2 * order rotations) or
``{cyclic: x, order: 2}`` (``Symmetry.cyclic``: the order turns about one axis, e.g. a
gable-top carton's 180 deg turn about its long axis). Each field is checked as
``load_mesh_object`` checks it; every error is one line naming the file, the entry (index
and name) and the field. All entries are checked before the first mesh is decomposed.

``object_set_sha256`` is a loaded set's content hash (evaluations fingerprint their records
with it); ``draw_indices`` and ``draw_scene`` pick a scene's objects from a set by a seeded
generator.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import yaml

from envs.categories import ObjectInstance, get_category
from envs.mesh_objects import (
    check_physics,
    check_scale,
    checked_symmetry,
    checked_transform,
    load_mesh_object,
)
from envs.placement import SceneConfig
from geometry.rigid import rot_x, rot_y, rot_z
from perception.symmetry import Symmetry

REQUIRED = ("mesh", "category")
OPTIONAL = (
    "scale",
    "rotation_deg",
    "T_canon_mesh",
    "transform",
    "symmetry",
    "mass",
    "friction",
    "rgba",
    "name",
)
ALIGNMENT = ("rotation_deg", "T_canon_mesh", "transform")
"""The fields that set the file-to-canonical rotation: at most one per entry."""
ARGUMENT = {"mesh": "path", "rotation_deg": "T_canon_mesh", "transform": "T_canon_mesh"}
"""YAML field -> ``load_mesh_object`` argument, where the names differ."""


def load_object_set(path: str | Path, *, cache_dir: str | Path | None = None, **options):
    """The objects an object-set YAML file lists, in its order.

    Args:
        path: the YAML file; mesh paths in it are relative to its folder.
        cache_dir: where the convex decompositions are cached (None: the cache setting,
            ``envs.object_cache.default_cache_dir``).
        options: further ``load_mesh_object`` keywords for every object (``decomposition``,
            ``coacd_threshold``, ``vhacd_resolution``).
    Returns:
        list[ObjectInstance], ``params['name']`` holding each one's name.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"object-set file not found: {path}")
    try:
        document = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not a readable YAML file: {err}") from err
    if not isinstance(document, dict) or set(document) != {"objects"}:
        found = sorted(document) if isinstance(document, dict) else type(document).__name__
        raise ValueError(f"{path}: expected one top-level key 'objects', found {found}")
    entries = document["objects"]
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{path}: 'objects' must be a non-empty list of objects")
    # Every entry is checked before the first (slow) decomposition runs.
    names: dict[str, int] = {}
    arguments: list[tuple[str, dict]] = []
    for index, entry in enumerate(entries):
        kwargs = _entry_arguments(path, index, entry)
        where = f"{path}: objects[{index}] ({kwargs['name']!r})"
        if kwargs["name"] in names:
            raise ValueError(
                f"{where}: name: {kwargs['name']!r} is also objects[{names[kwargs['name']]}]'s "
                "name (names must be unique; set 'name' on one of them)"
            )
        if not kwargs["path"].is_file():
            raise FileNotFoundError(f"{where}: mesh: mesh file not found: {kwargs['path']}")
        names[kwargs["name"]] = index
        arguments.append((where, kwargs))
    instances: list[ObjectInstance] = []
    for where, kwargs in arguments:
        try:
            instances.append(load_mesh_object(cache_dir=cache_dir, **kwargs, **options))
        except ValueError as err:
            raise ValueError(f"{where}: mesh: {err}") from err
    return instances


def _entry_arguments(path: Path, index: int, entry) -> dict:
    """``load_mesh_object`` keywords of one entry, each field checked, errors located."""
    where = f"{path}: objects[{index}]"
    if not isinstance(entry, dict):
        raise ValueError(f"{where}: expected a mapping of fields, got {entry!r}")
    if isinstance(entry.get("name"), str):
        where += f" ({entry['name']!r})"
    elif isinstance(entry.get("mesh"), str):
        where += f" ({Path(entry['mesh']).stem!r})"
    unknown = sorted(set(map(str, entry)) - set(REQUIRED) - set(OPTIONAL))
    if unknown:
        raise ValueError(
            f"{where}: unknown field(s) {', '.join(unknown)}; allowed: "
            f"{', '.join(REQUIRED + OPTIONAL)}"
        )
    missing = [k for k in REQUIRED if k not in entry]
    if missing:
        raise ValueError(f"{where}: missing required field(s) {', '.join(missing)}")
    aligned = [k for k in ALIGNMENT if k in entry]
    if len(aligned) > 1:
        raise ValueError(
            f"{where}: {aligned[1]}: give rotation_deg or T_canon_mesh, not both (found "
            f"{' and '.join(aligned)}; 'transform' is T_canon_mesh's older name)"
        )
    kwargs = {}
    for field, value in entry.items():
        try:
            kwargs[ARGUMENT.get(field, field)] = _PARSERS[field](value, path.parent)
        except (TypeError, ValueError) as err:
            raise ValueError(f"{where}: {field}: {err}") from err
    kwargs.setdefault("name", kwargs["path"].stem)
    return kwargs


def _mesh(value, folder: Path) -> Path:
    if not isinstance(value, str) or not value:
        raise ValueError(f"expected a file path, got {value!r}")
    return folder / value


def _category(value, folder: Path) -> str:
    if not isinstance(value, str):
        raise ValueError(f"expected a category name, got {value!r}")
    get_category(value)
    return value


def _number(value) -> float:
    # YAML reads 1e-3 (no dot) as a string and yes/no as booleans: neither is a number.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"expected a number, got {value!r}")
    return float(value)


def _scale(value, folder: Path) -> float:
    scale = _number(value)
    check_scale(scale)
    return scale


def _mass(value, folder: Path) -> float:
    mass = _number(value)
    check_physics(mass, None, (0, 0, 0, 0))
    return mass


def _friction(value, folder: Path) -> float:
    friction = _number(value)
    check_physics(None, friction, (0, 0, 0, 0))
    return friction


def _rgba(value, folder: Path) -> tuple[float, ...]:
    if not isinstance(value, list):
        raise ValueError(f"expected a list of 4 numbers in [0, 1], got {value!r}")
    rgba = tuple(_number(v) for v in value)
    check_physics(None, None, rgba)
    return rgba


def _transform(value, folder: Path) -> np.ndarray:
    if not (isinstance(value, list) and all(isinstance(row, list) for row in value)):
        raise ValueError(f"expected a 4 x 4 nested list (T_canon_mesh), got {value!r}")
    return checked_transform(np.array([[_number(v) for v in row] for row in value]))


def _rotation_deg(value, folder: Path) -> np.ndarray:
    if not (isinstance(value, list) and len(value) == 3):
        raise ValueError(
            f"expected a list of 3 angles in degrees [rx, ry, rz] (extrinsic x-y-z), got {value!r}"
        )
    rx, ry, rz = (math.radians(_number(v)) for v in value)
    if not all(math.isfinite(a) for a in (rx, ry, rz)):
        raise ValueError(f"expected 3 finite angles in degrees, got {value!r}")
    return rotation_from_euler_deg(value)


def rotation_from_euler_deg(angles_deg) -> np.ndarray:
    """(4, 4) ``T_canon_mesh`` of ``rotation_deg: [rx, ry, rz]``: extrinsic x-y-z Euler
    angles in degrees, ``R = Rz(rz) Ry(ry) Rx(rx)``; no translation."""
    rx, ry, rz = (math.radians(float(a)) for a in angles_deg)
    T = np.eye(4)
    T[:3, :3] = rot_z(rz) @ rot_y(ry) @ rot_x(rx)
    return T


def _name(value, folder: Path) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"expected a non-empty string, got {value!r}")
    return value


def _symmetry(value, folder: Path) -> Symmetry:
    if not isinstance(value, dict):
        raise ValueError(f"expected a mapping such as {{dihedral: x, order: 4}}, got {value!r}")
    short = {"dihedral", "cyclic"} & set(value)
    if short:
        form = short.pop()
        if set(value) != {form, "order"}:
            raise ValueError(f"the short form is {{{form}: AXIS, order: N}}, got {value!r}")
        axis, order = value[form], value["order"]
        if form == "dihedral":
            return Symmetry.dihedral(axis, order)
        return Symmetry.cyclic(axis, order)
    allowed = {"none": {"kind"}, "axis": {"kind", "axis", "flip", "flip_axis"}}
    allowed["discrete"] = {"kind", "rotations"}
    kind = value.get("kind")
    if kind not in allowed:
        raise ValueError(
            f"expected kind none, axis or discrete, or a short form {{dihedral: AXIS, order: "
            f"N}} / {{cyclic: AXIS, order: N}}; got {value!r}"
        )
    extra = set(value) - allowed[kind]
    if extra:
        raise ValueError(
            f"unknown key(s) {', '.join(sorted(map(str, extra)))} for kind {kind}; allowed: "
            f"{', '.join(sorted(allowed[kind]))}"
        )
    return checked_symmetry(value)


_PARSERS = {
    "mesh": _mesh,
    "category": _category,
    "scale": _scale,
    "symmetry": _symmetry,
    "rotation_deg": _rotation_deg,
    "T_canon_mesh": _transform,
    "transform": _transform,
    "mass": _mass,
    "friction": _friction,
    "rgba": _rgba,
    "name": _name,
}


def object_set_sha256(instances: list[ObjectInstance]) -> str:
    """Content hash of a loaded set, in its order: each object's cache key (the mesh file's
    bytes, category, scale, alignment and decomposition), name, mass, friction, colour and
    own symmetry. A set whose objects differ in anything that changes a scene hashes
    differently; moving the files or the YAML does not change it."""
    digest = hashlib.sha256()
    for inst in instances:
        own = inst.symmetry_override
        entry = [
            inst.key,
            inst.params.get("name"),
            round(inst.mass, 9),
            round(inst.friction, 9),
            [round(v, 9) for v in inst.rgba],
            None if own is None else own.to_dict(),
        ]
        digest.update(json.dumps(entry, sort_keys=True, default=_plain).encode())
    return digest.hexdigest()


def _plain(value):
    # Symmetry.to_dict may hold numpy arrays or scalars.
    return np.asarray(value).tolist()


def draw_indices(num_objects: int, count: int, rng: np.random.Generator) -> list[int]:
    """``count`` indices into a set of ``num_objects``: distinct while the set holds that
    many; else every object once and the rest drawn again (a clutter larger than the set
    holds copies), in a random order."""
    if num_objects < 1 or count < 1:
        raise ValueError(f"need a non-empty set and count >= 1, got {num_objects} and {count}")
    if count <= num_objects:
        picks = rng.choice(num_objects, size=count, replace=False)
    else:
        extra = rng.choice(num_objects, size=count - num_objects, replace=True)
        picks = rng.permutation(np.concatenate([np.arange(num_objects), extra]))
    return [int(i) for i in picks]


def draw_scene(
    instances: list[ObjectInstance], config: SceneConfig, rng: np.random.Generator
) -> list[ObjectInstance]:
    """A scene's objects from a set, drawn as ``envs.placement.draw_layout`` draws
    procedural ones: a clutter with probability ``config.clutter_fraction``, of
    2..``config.max_objects`` objects (``draw_indices``), else one object."""
    clutter = rng.random() < config.clutter_fraction
    low = min(2, config.max_objects)
    count = int(rng.integers(low, config.max_objects + 1)) if clutter else 1
    return [instances[i] for i in draw_indices(len(instances), count, rng)]
