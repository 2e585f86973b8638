"""User meshes collide as their convex pieces: concavities stay open, pieces are cached by
method and settings, and the decomposition neither prints nor varies between runs."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pybullet as p
import pytest
import trimesh

from envs.collision_bench import bottle, inside_pieces, l_bracket, shapes
from envs.convex_decomposition import Decomposition, coacd_pieces
from envs.mesh_objects import load_mesh_object
from envs.scene import TabletopScene
from geometry.rigid import make_T

NECK_PROBE = 0.002
"""Radius of the sphere put beside the bottle's neck, metres."""


@pytest.fixture(scope="module")
def bottle_object(tmp_path_factory, cache_dir):
    """The bench's bottle (1 cm neck under a 1.6 cm cap on a 3.5 cm body) loaded with the
    default decomposition."""
    path = tmp_path_factory.mktemp("bottle") / "bottle.stl"
    bottle().mesh.export(path)
    return load_mesh_object(path, "bottle", scale=1.0, cache_dir=cache_dir)


def _neck_probe(obj) -> np.ndarray:
    """(3,) canonical point halfway up the neck, 6 mm off its surface (under the cap's
    rim), inside the bottle's convex hull."""
    bottom = obj.visual.bounds[0, 2]
    return np.array([0.016, 0.0, bottom + 0.19])


def _closest_distance(scene: TabletopScene, instance, point_obj: np.ndarray) -> float:
    """Signed distance (metres, negative = penetration) between ``instance``'s collision
    shape, standing upright on the table, and a small sphere at ``point_obj``."""
    T_world_obj = make_T(np.eye(3), [0.5, 0.0, 0.5 * instance.size[2] + 0.01])
    body = scene.add_object(instance, T_world_obj).body_id
    c = scene.client
    sphere = p.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=p.createCollisionShape(
            p.GEOM_SPHERE, radius=NECK_PROBE, physicsClientId=c
        ),
        basePosition=(T_world_obj[:3, :3] @ point_obj + T_world_obj[:3, 3]).tolist(),
        physicsClientId=c,
    )
    points = p.getClosestPoints(body, sphere, distance=0.05, physicsClientId=c)
    p.removeBody(sphere, physicsClientId=c)
    scene.remove_object(body)
    assert points, "nothing within 5 cm: the probe is not beside the bottle"
    return min(point[8] for point in points)


def test_a_concave_neck_stays_open_in_collision(bottle_object, cache_dir):
    obj = bottle_object
    assert obj.params["decomposition"]["method"] == "coacd"
    probe = _neck_probe(obj)
    assert not obj.visual.contains(probe[None])[0]
    assert trimesh.convex.convex_hull(obj.visual).contains(probe[None])[0]
    # The same bottle colliding as one convex hull: the neck's ring is filled in.
    one_hull = dataclasses.replace(
        obj, collision_pieces=(np.vstack(obj.collision_pieces),), key=obj.key + "_one_hull"
    )
    with TabletopScene(None, with_robot=False, cache_dir=cache_dir) as scene:
        kept = _closest_distance(scene, obj, probe)
        filled = _closest_distance(scene, one_hull, probe)
    # The 4 mm gap less the neck piece's chords (about 1 mm) and PyBullet's margin (1 mm).
    assert kept > 0.001, kept
    assert filled < 0.0, filled


def test_the_pieces_cover_the_bottle_tightly(bottle_object):
    pieces = bottle_object.collision_pieces
    rng = np.random.default_rng(0)
    low, high = bottle_object.visual.bounds
    points = rng.uniform(low, high, size=(20_000, 3))
    in_mesh = bottle_object.visual.contains(points)
    in_pieces = inside_pieces(list(pieces), points)
    assert (in_mesh & ~in_pieces).sum() < 0.01 * in_mesh.sum()  # nothing of it left out
    assert (in_pieces & ~in_mesh).sum() < 0.03 * in_mesh.sum()  # little outside it


def test_the_cache_key_holds_the_method_and_its_settings(tmp_path, cache_dir):
    path = tmp_path / "bracket.obj"
    l_bracket().mesh.export(path)
    coarse = load_mesh_object(path, "box", scale=1.0, cache_dir=cache_dir, coacd_threshold=0.2)
    fine = load_mesh_object(path, "box", scale=1.0, cache_dir=cache_dir, coacd_threshold=0.1)
    vhacd = load_mesh_object(
        path, "box", scale=1.0, cache_dir=cache_dir, decomposition="vhacd", vhacd_resolution=20_000
    )
    vhacd_fine = load_mesh_object(
        path, "box", scale=1.0, cache_dir=cache_dir, decomposition="vhacd", vhacd_resolution=40_000
    )
    assert len({coarse.key, fine.key, vhacd.key, vhacd_fine.key}) == 4
    meta = json.loads((cache_dir / vhacd.key / "meta.json").read_text())
    assert meta["decomposition"] == {"method": "vhacd", "resolution": 20_000}
    assert coarse.params["decomposition"] == {"method": "coacd", "threshold": 0.2, "seed": 0}
    # The V-HACD threshold does not change a CoACD result: same key, read from the cache.
    again = load_mesh_object(
        path, "box", scale=1.0, cache_dir=cache_dir, coacd_threshold=0.2, vhacd_resolution=30_000
    )
    assert again.key == coarse.key


def test_coacd_is_silent_and_deterministic(capfd):
    mesh = l_bracket().mesh
    first = coacd_pieces(mesh, threshold=0.1)
    second = coacd_pieces(mesh, threshold=0.1)
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert len(first) == len(second) >= 2  # the corner is cut, not hulled
    assert all(np.array_equal(a, b) for a, b in zip(first, second))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"method": "hull"}, "decomposition must be one of ('coacd', 'vhacd'), got 'hull'"),
        ({"coacd_threshold": 0.0}, "coacd_threshold must be a number in 0.01-1, got 0.0"),
        ({"vhacd_resolution": 5.5}, "vhacd_resolution must be an integer"),
    ],
)
def test_bad_decomposition_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Decomposition(**kwargs)


def test_every_bench_probe_lies_in_a_real_concavity():
    """The bench's premise: its probes are outside each solid but inside its hull, so a
    single hull covers them all and a faithful decomposition none."""
    for shape in shapes():
        hull = [np.asarray(shape.mesh.convex_hull.vertices)]
        assert not shape.contains(shape.probes).any(), shape.name
        assert inside_pieces(hull, shape.probes).all(), shape.name


def test_the_bench_writes_its_table(tmp_path):
    from flowgrasp.bench_collision import CollisionBenchConfig, run

    out = tmp_path / "bench.json"
    rows = run(CollisionBenchConfig(shapes=("l_bracket",), methods=("coacd",), json=out))
    assert [r["settings"] for r in rows] == ["threshold 0.1", "threshold 0.05", "threshold 0.03"]
    assert json.loads(out.read_text()) == rows
    assert all(r["open"] == 100.0 and r["excess"] < 1.0 and r["pieces"] >= 2 for r in rows)
    assert out.with_suffix(".md").read_text().count("| l_bracket | coacd |") == 3
    with pytest.raises(ValueError, match="shapes must be some of"):
        CollisionBenchConfig(shapes=("teapot",))
