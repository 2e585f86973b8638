"""User meshes: loaded in any common format, aligned to the canonical frame, cached."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh

from envs.camera import look_at
from envs.categories import make_instance
from envs.mesh_objects import load_mesh_object
from envs.observation import observe
from envs.scene import TabletopScene
from geometry.rigid import apply, invert, make_T, rot_x

# V-HACD with coarse voxels: about a second per mesh here (CoACD takes a minute and more on
# this many-part mug); the bottle-neck tests in test_mesh_collision.py cover CoACD.
FAST = dict(decomposition="vhacd", vhacd_resolution=20_000)

# The generated mug is a cup with its handle's pieces welded on: every load warns that it is
# not watertight (test_a_welded_mesh_warns_once checks that warning).
pytestmark = pytest.mark.filterwarnings("ignore:mug.* is not watertight:UserWarning")


@pytest.fixture(scope="module")
def mug_files(tmp_path_factory):
    """A generated mug written in millimetres with y up (as CAD exports often are), and the
    transform that brings it back to the canonical z-up frame."""
    folder = tmp_path_factory.mktemp("meshes")
    reference = make_instance("mug", 4)
    mesh = reference.visual.copy()
    mesh.apply_scale(1000.0)
    mesh.apply_transform(make_T(rot_x(-np.pi / 2), [40.0, -7.0, 3.0]))
    paths = {ext: folder / f"mug.{ext}" for ext in ("obj", "stl", "glb", "ply")}
    for path in paths.values():
        mesh.export(path)
    return reference, paths, make_T(rot_x(np.pi / 2), [0.0, 0.0, 0.0])


@pytest.mark.parametrize("ext", ["obj", "stl", "glb", "ply"])
def test_loaded_mesh_is_in_the_canonical_frame(mug_files, cache_dir, ext):
    reference, paths, T_canon_mesh = mug_files
    obj = load_mesh_object(
        paths[ext],
        "mug",
        scale=0.001,
        T_canon_mesh=T_canon_mesh,
        cache_dir=cache_dir,
        **FAST,
    )
    np.testing.assert_allclose(obj.size, reference.size, atol=1e-6)
    np.testing.assert_allclose(obj.visual.bounds.sum(axis=0), 0.0, atol=1e-9)
    _, distance, _ = trimesh.proximity.closest_point(reference.visual, obj.visual.vertices)
    assert distance.max() < 1e-5
    assert obj.symmetry == reference.symmetry and obj.seed == -1
    assert len(obj.collision_pieces) >= 4


def test_decomposition_is_cached_and_keeps_the_mug_hollow(mug_files, cache_dir):
    reference, paths, T_canon_mesh = mug_files
    kwargs = dict(scale=0.001, T_canon_mesh=T_canon_mesh, cache_dir=cache_dir, **FAST)
    first = load_mesh_object(paths["stl"], "mug", **kwargs)
    collision_file = cache_dir / first.key / "collision.obj"
    stamp = collision_file.stat().st_mtime_ns
    again = load_mesh_object(paths["stl"], "mug", **kwargs)
    assert collision_file.stat().st_mtime_ns == stamp
    assert all(np.array_equal(a, b) for a, b in zip(first.collision_pieces, again.collision_pieces))
    other = load_mesh_object(paths["stl"], "mug", **{**kwargs, "scale": 0.0011})
    assert other.key != first.key
    axis_x = -0.5 * reference.size[0] + reference.params["radius"] * (1 + reference.params["flare"])
    cavity = np.array([[axis_x, 0.0, 0.2 * reference.size[2]]])
    hulls = [trimesh.convex.convex_hull(v) for v in first.collision_pieces]
    assert not any(h.contains(cavity)[0] for h in hulls)


def test_loaded_object_behaves_like_a_generated_one(mug_files, cache_dir):
    _, paths, T_canon_mesh = mug_files
    obj = load_mesh_object(
        paths["obj"],
        "mug",
        scale=0.001,
        T_canon_mesh=T_canon_mesh,
        cache_dir=cache_dir,
        **FAST,
    )
    with TabletopScene(None, with_robot=False, cache_dir=cache_dir) as scene:
        scene.reset(5, instances=[obj])
        body = scene.objects[0].body_id
        T_world_obj = scene.T_world_obj(body)
        assert T_world_obj[2, 2] > 0.999  # still upright
        view = observe(scene, look_at(T_world_obj[:3, 3] + [0.4, 0.2, 0.35], T_world_obj[:3, 3]))
        points_obj = apply(invert(view.objects[0].T_cam_obj), view.objects[0].points_cam)
        assert np.all(np.abs(points_obj) <= 0.5 * obj.size + 1e-3)


def test_a_welded_mesh_warns_once(mug_files, cache_dir):
    _, paths, T_canon_mesh = mug_files
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obj = load_mesh_object(
            paths["obj"], "mug", scale=0.001, T_canon_mesh=T_canon_mesh, cache_dir=cache_dir, **FAST
        )
    said = [str(w.message) for w in caught]
    assert len(said) == 1 and "mug.obj is not watertight" in said[0], said
    assert "edges shared by more than two faces" in said[0] and "open edges" not in said[0]
    com, _, _ = obj.mass_properties  # from the pieces' hulls: inside the mug's bbox
    assert np.all(np.abs(com) < 0.5 * obj.size)


def test_bad_mesh_inputs_raise(tmp_path, cache_dir, mug_files):
    _, paths, _ = mug_files
    with pytest.raises(FileNotFoundError, match="mesh file not found"):
        load_mesh_object(tmp_path / "nope.obj", "mug", cache_dir=cache_dir)
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(b"\x00\x01 this is not a mesh")
    with pytest.raises(ValueError, match="cannot read mesh file"):
        load_mesh_object(garbage, "mug", cache_dir=cache_dir)
    with pytest.raises(ValueError, match="unknown category"):
        load_mesh_object(paths["obj"], "teapot", cache_dir=cache_dir)
    with pytest.raises(ValueError, match="m across after scaling"):
        load_mesh_object(paths["obj"], "mug", scale=1.0, cache_dir=cache_dir)
    with pytest.raises(ValueError, match="rigid transform"):
        load_mesh_object(paths["obj"], "mug", scale=0.001, T_canon_mesh=np.diag([1, 1, -1, 1]))


def test_a_millimetre_mesh_is_detected_and_warned_about(mug_files, cache_dir):
    reference, paths, T_canon_mesh = mug_files
    with pytest.warns(UserWarning, match="read as millimetres \\(scale 0.001\\)"):
        obj = load_mesh_object(
            paths["stl"],
            "mug",
            T_canon_mesh=T_canon_mesh,
            cache_dir=cache_dir,
            **FAST,
        )
    np.testing.assert_allclose(obj.size, reference.size, atol=1e-4)
    assert obj.params["scale"] == 0.001


@pytest.mark.parametrize(
    "extent, unit, scale",
    [
        (0.12, None, 1.0),
        (0.6, None, 1.0),
        (12.0, "centimetres", 0.01),
        (150.0, "millimetres", 0.001),
    ],
)
def test_units_follow_the_size_of_a_tabletop_object(extent, unit, scale):
    from envs.mesh_objects import detect_scale

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert detect_scale(extent) == scale
    said = [str(w.message) for w in caught]
    assert (said == []) if unit is None else (len(said) == 1 and unit in said[0]), said


@pytest.mark.parametrize("extent", [5000.0, 0.0, float("nan")])
def test_a_size_no_unit_explains_is_refused(extent):
    from envs.mesh_objects import detect_scale

    with pytest.raises(ValueError, match="pass scale=|degenerate"):
        detect_scale(extent, name="thing.stl")


def test_a_flat_sheet_is_refused(tmp_path, cache_dir):
    sheet = trimesh.Trimesh(
        vertices=[[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], faces=[[0, 1, 2], [0, 2, 3]]
    )
    path = tmp_path / "sheet.stl"
    sheet.export(path)
    with pytest.raises(ValueError, match="a flat sheet, not a solid object"):
        load_mesh_object(path, "box", scale=1.0, cache_dir=cache_dir)
