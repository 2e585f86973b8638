"""Object sets: a YAML file listing the user's meshes, loaded as objects with their own
names, units, alignment, physics and symmetry; every mistake named by file, entry, field."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
import yaml
from scipy.spatial.transform import Rotation

from envs.mesh_objects import load_mesh_object
from envs.object_sets import draw_indices, load_object_set, object_set_sha256
from geometry.rigid import rot_x, rot_z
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
     "allowed: mesh, category, scale, rotation_deg, T_canon_mesh, transform, symmetry, mass, "
     "friction, rgba, name"),
    ("missing", {"mesh": "meshes/carton.obj"}, "missing required field(s) category"),
    ("category", {**CARTON, "category": "teapot"}, "category: unknown category 'teapot'"),
    ("scale-str", {**CARTON, "scale": "1e-3"}, "scale: expected a number, got '1e-3'"),
    ("scale-neg", {**CARTON, "scale": -1}, "scale: scale must be a positive finite number"),
    ("mass", {**CARTON, "mass": 0}, "mass: mass must be a positive number of kg, got 0.0"),
    ("friction", {**CARTON, "friction": True}, "friction: expected a number, got True"),
    ("rgba", {**CARTON, "rgba": [255, 0, 0, 255]}, "rgba: rgba must be 4 numbers in [0, 1]"),
    ("transform", {**CARTON, "transform": [[1, 0], [0, 1]]},
     "transform: T_canon_mesh must be a (4, 4) rigid transform (a proper rotation), got shape"),
    ("T_canon_mesh", {**CARTON, "T_canon_mesh": np.diag([1, 1, -1, 1]).tolist()},
     "T_canon_mesh: T_canon_mesh must be a (4, 4) rigid transform (a proper rotation)"),
    ("rotation-2", {**CARTON, "rotation_deg": [90, 0]},
     "rotation_deg: expected a list of 3 angles in degrees [rx, ry, rz] (extrinsic x-y-z), "
     "got [90, 0]"),
    ("rotation-str", {**CARTON, "rotation_deg": [90, "y", 0]},
     "rotation_deg: expected a number, got 'y'"),
    ("rotation-nan", {**CARTON, "rotation_deg": [float("nan"), 0, 0]},
     "rotation_deg: expected 3 finite angles in degrees"),
    ("rotation-and-T", {**CARTON, "rotation_deg": [0, 0, 90], "T_canon_mesh": np.eye(4).tolist()},
     "T_canon_mesh: give rotation_deg or T_canon_mesh, not both (found rotation_deg and "
     "T_canon_mesh;"),
    ("transform-and-T", {**CARTON, "transform": np.eye(4).tolist(),
     "T_canon_mesh": np.eye(4).tolist()}, "transform: give rotation_deg or T_canon_mesh"),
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


def test_rotation_deg_turns_the_file_axes_extrinsically_x_then_y_then_z(folder, cache_dir):
    # The carton is 5 x 5 x 12 cm with its long side along the file's z; a point p of the
    # file lands at R p with R = Rz(rz) Ry(ry) Rx(rx), then the mesh is re-centred.
    angles = [90.0, 0.0, 30.0]
    entry = {**CARTON, "rotation_deg": angles, "name": "turned"}
    (obj,) = load_object_set(_write(folder, [entry], "turned.yaml"), cache_dir=cache_dir, **FAST)
    R = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
    np.testing.assert_allclose(R, rot_z(np.radians(30)) @ rot_x(np.radians(90)), atol=1e-12)
    file_vertices = trimesh.load(folder / "meshes" / "carton.obj").vertices * 0.001
    expected = file_vertices @ R.T
    expected -= 0.5 * (expected.min(axis=0) + expected.max(axis=0))
    got = np.asarray(obj.visual.vertices)
    assert len(got) == len(expected) == 8
    # The same corners (in any order): each loaded vertex is one expected one.
    distance = np.linalg.norm(got[:, None] - expected[None], axis=-1)
    assert distance.min(axis=1).max() < 1e-9 and len(set(distance.argmin(axis=1))) == 8
    # Rx(90) stands the long side (file z) along -y; the 30 deg about z then mixes x and y.
    long_axis = R @ [0, 0, 1]
    np.testing.assert_allclose(long_axis, [0.5, -np.sqrt(3) / 2, 0], atol=1e-12)


def test_the_three_ways_to_align_give_the_same_object(folder, cache_dir):
    angles = [0, 90, 0]  # the file's z (long side) onto x, as a box's canonical frame wants
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
    entries = [
        {**CARTON, "rotation_deg": angles, "name": "by_angles"},
        {**CARTON, "T_canon_mesh": T.tolist(), "name": "by_matrix"},
        {**CARTON, "transform": T.tolist(), "name": "by_old_name"},
    ]
    objs = load_object_set(_write(folder, entries, "aligned.yaml"), cache_dir=cache_dir, **FAST)
    np.testing.assert_allclose(objs[0].size, [0.12, 0.05, 0.05], atol=1e-9)
    assert objs[0].key == objs[1].key == objs[2].key


def test_the_content_hash_follows_the_objects_not_the_files_place(folder, tmp_path, cache_dir):
    entries = [{**CARTON, "mass": 0.2}, {"mesh": "meshes/can.stl", "category": "can"}]
    first = load_object_set(_write(folder, entries, "hashed.yaml"), cache_dir=cache_dir, **FAST)
    moved = tmp_path / "elsewhere"
    (moved / "meshes").mkdir(parents=True)
    for name in ("carton.obj", "can.stl"):
        (moved / "meshes" / name).write_bytes((folder / "meshes" / name).read_bytes())
    again = load_object_set(_write(moved, entries, "copy.yaml"), cache_dir=cache_dir, **FAST)
    heavier = [{**CARTON, "mass": 0.3}, entries[1]]
    other = load_object_set(_write(folder, heavier, "heavier.yaml"), cache_dir=cache_dir, **FAST)
    assert object_set_sha256(first) == object_set_sha256(again) != object_set_sha256(other)
    assert object_set_sha256(first) != object_set_sha256(first[::-1])


def test_draws_are_distinct_while_the_set_allows_and_cover_it_beyond():
    rng = np.random.default_rng(0)
    for _ in range(50):
        picks = draw_indices(5, 3, rng)
        assert len(set(picks)) == 3 and set(picks) <= set(range(5))
        more = draw_indices(2, 5, rng)
        assert len(more) == 5 and set(more) == {0, 1}  # every object, then repeats
    assert draw_indices(9, 4, np.random.default_rng(7)) == draw_indices(
        9, 4, np.random.default_rng(7)
    )
    with pytest.raises(ValueError, match="non-empty set"):
        draw_indices(0, 1, rng)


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
