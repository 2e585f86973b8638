"""Object sets: the user's meshes listed in one YAML file, loaded as ``ObjectInstance``s.

```yaml
objects:
  - mesh: meshes/carton.obj        # relative to this file's folder
    category: box
    scale: 0.001                   # optional: file units -> metres; detected when absent
    symmetry: {cyclic: x, order: 2}  # optional; see below
    transform: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # optional T_canon_mesh
    mass: 0.2                      # optional, kg
    friction: 0.6                  # optional
    rgba: [0.8, 0.2, 0.2, 1.0]     # optional
    name: carton                   # optional, defaults to the file's stem; unique in the set
```

``symmetry`` is the object's own group where it differs from its category's: the long form
``Symmetry.to_dict`` writes (``{kind: discrete, rotations: [[[...3x3...]], ...]}``,
``{kind: axis, axis: [0, 0, 1], flip: true}``, ``{kind: none}``), or a short form:
``{dihedral: x, order: 4}`` (``Symmetry.dihedral``: 2 * order rotations) or
``{cyclic: x, order: 2}`` (``Symmetry.cyclic``: the order turns about one axis, e.g. a
gable-top carton's 180 deg turn about its long axis). Each field is checked as
``load_mesh_object`` checks it; every error names the file, the entry (index and name) and
the field. All entries are checked before the first mesh is decomposed.
"""

from __future__ import annotations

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
from envs.object_cache import DEFAULT_CACHE_DIR
from perception.symmetry import Symmetry

REQUIRED = ("mesh", "category")
OPTIONAL = ("scale", "symmetry", "transform", "mass", "friction", "rgba", "name")
ARGUMENT = {"mesh": "path", "transform": "T_canon_mesh"}
"""YAML field -> ``load_mesh_object`` argument, where the names differ."""


def load_object_set(path: str | Path, *, cache_dir: str | Path = DEFAULT_CACHE_DIR, **options):
    """The objects an object-set YAML file lists, in its order.

    Args:
        path: the YAML file; mesh paths in it are relative to its folder.
        cache_dir: where the convex decompositions are cached.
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
    "transform": _transform,
    "mass": _mass,
    "friction": _friction,
    "rgba": _rgba,
    "name": _name,
}
