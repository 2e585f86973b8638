"""Reading user mesh files: every common format, a GLB's scene graph flattened, broken files
refused with the file and the fault named, open meshes repaired or loaded with a warning."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from envs.mesh_files import read_mesh_file
from envs.mesh_objects import load_mesh_object

FAST = dict(decomposition="vhacd", vhacd_resolution=20_000)


def _box(extents=(0.04, 0.05, 0.08)) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents)


@pytest.mark.parametrize("ext", ["obj", "stl", "glb", "ply"])
def test_each_format_reads_as_the_same_closed_solid(tmp_path, ext):
    box = _box()
    box.apply_translation([0.01, -0.02, 0.03])
    path = tmp_path / f"box.{ext}"
    box.export(path)
    mesh = read_mesh_file(path)
    assert mesh.is_watertight and mesh.is_winding_consistent
    np.testing.assert_allclose(mesh.bounds, box.bounds, atol=1e-6)
    assert mesh.volume == pytest.approx(box.volume, rel=1e-6)


def test_a_glb_scene_is_flattened_with_its_node_transforms(tmp_path, cache_dir):
    """Two parts under nested nodes: a 2 cm cube moved 5 cm up inside a node itself turned a
    quarter about z and moved 1 cm along x, beside a base slab at the root."""
    scene = trimesh.Scene()
    scene.add_geometry(_box((0.06, 0.04, 0.02)), node_name="base", geom_name="base")
    turn = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 0, 1])
    turn[:3, 3] = [0.01, 0.0, 0.0]
    scene.graph.update(frame_to="arm", frame_from=scene.graph.base_frame, matrix=turn)
    cube = _box((0.02, 0.02, 0.02))
    cube.apply_translation([0.0, 0.015, 0.0])  # off-centre, so the turn moves it
    scene.add_geometry(
        cube,
        node_name="cube",
        geom_name="cube",
        parent_node_name="arm",
        transform=trimesh.transformations.translation_matrix([0.0, 0.0, 0.05]),
    )
    path = tmp_path / "two_parts.glb"
    scene.export(path)
    mesh = read_mesh_file(path)
    # The cube's centre (0, 0.015, 0.05) turned about z to (-0.015, 0, 0.05), then + 1 cm x.
    top = mesh.vertices[mesh.vertices[:, 2] > 0.02]
    np.testing.assert_allclose(top.mean(axis=0), [-0.005, 0.0, 0.05], atol=1e-6)
    assert len(mesh.split(only_watertight=False)) == 2
    obj = load_mesh_object(path, "box", scale=1.0, cache_dir=cache_dir, **FAST)
    np.testing.assert_allclose(obj.size, [0.06, 0.04, 0.07], atol=1e-6)


def _cloud(path):
    trimesh.PointCloud(np.random.default_rng(0).random((50, 3)) * 0.1).export(path)


def _folded(path):
    # A closed surface of zero volume: a tilted 8 x 8 cm square (its bbox is not flat),
    # split along one diagonal on top and the other underneath.
    corners = [[0, 0, 0], [0.08, 0, 0.08], [0.08, 0.08, 0.08], [0, 0.08, 0]]
    trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3], [1, 0, 3], [1, 3, 2]]).export(path)


def _slivers(path):
    path.write_text("v 0 0 0\nv 0.05 0 0\nv 0.1 0 0\nv 0 0.1 0.1\nf 1 2 3\nf 4 4 1\n")


BROKEN = [
    ("empty.stl", lambda path: path.write_bytes(b""), "the file is empty"),
    ("cloud.ply", _cloud, "it holds 50 points and no faces (a point cloud, not a surface)"),
    (
        "inf.obj",
        lambda path: path.write_text(
            "v 0 0 0\nv inf 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 3 4\n"
        ),
        "non-finite (NaN or infinite) coordinates in 1 of its 4 vertices",
    ),
    ("slivers.obj", _slivers, "all its 2 faces are degenerate (zero area)"),
    ("folded.stl", _folded, "folded.stl is closed but encloses 0 mm^3: a degenerate solid"),
]


@pytest.mark.parametrize("name, write, message", BROKEN, ids=[b[0] for b in BROKEN])
def test_a_broken_file_is_refused_with_its_name_and_fault(tmp_path, name, write, message):
    path = tmp_path / name
    write(path)
    with pytest.raises(ValueError) as info:
        load_mesh_object(path, "box", scale=1.0, cache_dir=tmp_path / "cache", **FAST)
    assert name in str(info.value) and message in str(info.value)
    assert not (tmp_path / "cache").exists()


def test_a_small_hole_is_filled_without_a_word(tmp_path, cache_dir):
    box = _box()
    holed = trimesh.Trimesh(box.vertices, box.faces[1:])  # one triangle missing
    holed.faces[3:6] = holed.faces[3:6, ::-1]  # and three faces wound the wrong way
    assert not holed.is_watertight
    path = tmp_path / "holed.ply"
    holed.export(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obj = load_mesh_object(path, "box", scale=1.0, cache_dir=cache_dir, **FAST)
    assert obj.visual.is_watertight and obj.visual.is_winding_consistent
    assert obj.visual.volume == pytest.approx(box.volume, rel=1e-6)  # PLY holds float32


def test_an_open_mesh_loads_with_one_warning_and_a_hull_mass(tmp_path, cache_dir):
    """A cup without a floor (a 24-sided hole) is loaded; its mass sits in its pieces."""
    tube = trimesh.creation.annulus(r_min=0.03, r_max=0.035, height=0.08, sections=24)
    keep = ~np.isclose(tube.triangles_center[:, 2], -0.04)  # drop the bottom ring
    cup = trimesh.Trimesh(tube.vertices, tube.faces[keep])
    path = tmp_path / "bottomless.obj"
    cup.export(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obj = load_mesh_object(path, "mug", scale=1.0, cache_dir=cache_dir, **FAST)
    said = [str(w.message) for w in caught]
    assert len(said) == 1 and "bottomless.obj is not watertight" in said[0], said
    assert "48 open edges" in said[0] and "mass and inertia come from their hulls" in said[0]
    assert not obj.visual.is_watertight
    com, _, inertia = obj.mass_properties
    assert np.all(np.isfinite(com)) and np.all(inertia > 0)
