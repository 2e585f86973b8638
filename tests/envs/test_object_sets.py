"""Object sets: a YAML file listing the user's meshes, loaded as objects with their own
names, units, alignment, physics and symmetry; every mistake named by file, entry, field."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
import yaml

from envs.mesh_objects import load_mesh_object
from envs.object_sets import load_object_set
from envs.transforms import rot_x
from perception.symmetry import Symmetry

FAST = dict(decomposition="vhacd", vhacd_resolution=20_000)
HALF_TURN_X = [[[1, 0, 0], [0, 1, 0], [0, 0, 1]], [[1, 0, 0], [0, -1, 0], [0, 0, -1]]]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """meshes/carton.obj (a 12 x 5 x 5 cm box in millimetres, long axis along z) and
    meshes/can.stl (a can in metres)."""
    root = tmp_path_factory.mktemp("set")
    (root / "meshes").mkdir()
    carton = trimesh.creation.box(extents=(50.0, 50.0, 120.0))
    carton.export(root / "meshes" / "carton.obj")
    trimesh.creation.cylinder(radius=0.033, height=0.12, sections=32).export(
        root / "meshes" / "can.stl"
    )
    return root


def _write(folder, objects, name="set.yaml"):
    path = folder / name
    path.write_text(yaml.safe_dump({"objects": objects}))
    return path


def test_a_set_loads_every_field(folder, cache_dir):
    T_canon_mesh = np.eye(4)
    T_canon_mesh[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # the file's z (long) -> x
    path = _write(
        folder,
        [
            {
                "mesh": "meshes/carton.obj",
                "category": "box",
                "scale": 0.001,
                "symmetry": {"cyclic": "x", "order": 2},
                "transform": T_canon_mesh.tolist(),
                "mass": 0.2,
                "friction": 0.6,
                "rgba": [0.8, 0.2, 0.2, 1.0],
                "name": "milk",
            },
            {"mesh": "meshes/can.stl", "category": "can"},
        ],
    )
    milk, can = load_object_set(path, cache_dir=cache_dir, **FAST)
    assert milk.params["name"] == "milk" and can.params["name"] == "can"
    np.testing.assert_allclose(milk.size, [0.12, 0.05, 0.05], atol=1e-9)  # long axis now x
    assert (milk.mass, milk.friction, milk.rgba) == (0.2, 0.6, (0.8, 0.2, 0.2, 1.0))
    np.testing.assert_allclose(milk.symmetry.rotation_matrices(), HALF_TURN_X, atol=1e-12)
    assert milk.category == "box" and milk.params["scale"] == 0.001
    assert can.symmetry.kind == "axis" and can.params["scale"] == 1.0  # detected: metres
    same = load_mesh_object(
        folder / "meshes" / "can.stl", "can", cache_dir=cache_dir, name="can", **FAST
    )
    assert same.key == can.key


@pytest.mark.parametrize(
    "symmetry, expected",
    [
        ({"dihedral": "x", "order": 4}, Symmetry.dihedral("x", 4)),
        ({"kind": "discrete", "rotations": HALF_TURN_X}, Symmetry.discrete(HALF_TURN_X)),
        ({"kind": "axis", "axis": [0, 0, 1], "flip": True}, Symmetry.continuous(flip=True)),
        ({"kind": "none"}, Symmetry.none()),
    ],
)
def test_symmetry_long_and_short_forms(folder, cache_dir, symmetry, expected):
    path = _write(folder, [{"mesh": "meshes/carton.obj", "category": "box", "scale": 0.001,
                            "symmetry": symmetry}])  # fmt: skip
    (obj,) = load_object_set(path, cache_dir=cache_dir, **FAST)
    assert obj.symmetry == expected


CARTON = {"mesh": "meshes/carton.obj", "category": "box", "scale": 0.001}
BAD = [
    ("unknown", {**CARTON, "colour": "red"}, "objects[1] ('carton'): unknown field(s) colour; "
     "allowed: mesh, category, scale, symmetry, transform, mass, friction, rgba, name"),
    ("missing", {"mesh": "meshes/carton.obj"}, "missing required field(s) category"),
    ("category", {**CARTON, "category": "teapot"}, "category: unknown category 'teapot'"),
    ("scale-str", {**CARTON, "scale": "1e-3"}, "scale: expected a number, got '1e-3'"),
    ("scale-neg", {**CARTON, "scale": -1}, "scale: scale must be a positive finite number"),
    ("mass", {**CARTON, "mass": 0}, "mass: mass must be a positive number of kg, got 0.0"),
    ("friction", {**CARTON, "friction": True}, "friction: expected a number, got True"),
    ("rgba", {**CARTON, "rgba": [255, 0, 0, 255]}, "rgba: rgba must be 4 numbers in [0, 1]"),
    ("transform", {**CARTON, "transform": [[1, 0], [0, 1]]},
     "transform: T_canon_mesh must be a (4, 4) rigid transform (a proper rotation), got shape"),
    ("name", {**CARTON, "name": 3}, "name: expected a non-empty string, got 3"),
    ("mesh-missing", {**CARTON, "mesh": "meshes/nope.obj"}, "('nope'): mesh: mesh file not found"),
    ("symmetry-kind", {**CARTON, "symmetry": {"kind": "box"}}, "symmetry: expected kind none"),
    ("symmetry-key", {**CARTON, "symmetry": {"kind": "none", "axis": [0, 0, 1]}},
     "symmetry: unknown key(s) axis for kind none; allowed: kind"),
    ("symmetry-short", {**CARTON, "symmetry": {"dihedral": "w", "order": 4}},
     "symmetry: dihedral axis must be 'x', 'y' or 'z', got 'w'"),
    ("symmetry-group", {**CARTON, "symmetry": {"kind": "discrete", "rotations":
     [np.eye(3).tolist(), rot_x(np.pi / 2).tolist()]}},
     "symmetry: the symmetry's rotations are not a group"),
]  # fmt: skip


@pytest.mark.parametrize("entry, message", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_a_bad_entry_names_the_file_the_entry_and_the_field(folder, tmp_path, entry, message):
    path = _write(folder, [{"mesh": "meshes/can.stl", "category": "can"}, entry], "bad.yaml")
    with pytest.raises((ValueError, FileNotFoundError)) as info:
        load_object_set(path, cache_dir=tmp_path / "cache", **FAST)
    assert str(info.value).startswith(f"{path}: objects[1] ("), str(info.value)
    assert message in str(info.value)
    assert not (tmp_path / "cache").exists()  # checked before any decomposition ran


@pytest.mark.parametrize(
    "text, message",
    [
        ("objects: [", "not a readable YAML file"),
        ("meshes: []", "expected one top-level key 'objects', found ['meshes']"),
        ("objects: []", "'objects' must be a non-empty list of objects"),
        ("objects: [meshes/can.stl]", "objects[0]: expected a mapping of fields"),
        (
            "objects: [{mesh: meshes/can.stl, category: can}, {mesh: x/can.obj, category: can}]",
            "objects[1] ('can'): name: 'can' is also objects[0]'s name",
        ),
    ],
)
def test_a_bad_file_is_refused_with_its_path(folder, tmp_path, text, message):
    path = folder / "broken.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_object_set(path, cache_dir=tmp_path / "cache", **FAST)
    assert str(info.value).startswith(str(path)) and message in str(info.value)
    with pytest.raises(FileNotFoundError, match="object-set file not found"):
        load_object_set(folder / "nope.yaml")
