"""A user's object with its own symmetry (more or less than its category's): loaded with
it, scored with it; a set of rotations that is not a group is refused."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from envs.mesh_objects import load_mesh_object
from geometry.rigid import make_T

FAST = dict(decomposition="vhacd", vhacd_resolution=20_000)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("objects")


def test_a_square_section_box_is_scored_with_its_dihedral_group(tmp_path, cache_dir):
    from flowgrasp.eval.truth import pose_error
    from grasping.planners import oracle_estimate
    from perception.symmetry import Symmetry

    carton = trimesh.creation.box(extents=(0.12, 0.05, 0.05))  # the two short sides tie
    path = tmp_path / "carton.obj"
    carton.export(path)
    own = Symmetry.dihedral("x", 4)
    obj = load_mesh_object(
        path,
        "box",
        scale=1.0,
        symmetry=own.to_dict(),
        cache_dir=cache_dir,
        **FAST,
    )
    assert obj.symmetry == own and len(own.rotation_matrices()) == 8
    # An estimate a quarter turn off about the long axis: the same carton to the eye.
    T_true = make_T(np.eye(3), [0.0, 0.0, 0.7])
    quarter = make_T(
        trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0])[:3, :3], [0.0, 0.0, 0.7]
    )
    estimate = oracle_estimate(
        category="box", symmetry=Symmetry.box(), T_frame_obj=quarter, frame="cam", size=obj.size
    )
    assert pose_error(estimate, T_true, obj.symmetry)[0] == pytest.approx(0.0, abs=1e-4)
    assert pose_error(estimate, T_true)[0] == pytest.approx(90.0, abs=1e-4)
    # Less symmetry than the box category is fine: a gable-top carton only has the half
    # turn about its long axis, so a half turn about z is a different pose for it.
    gable = Symmetry.discrete([np.eye(3), np.diag([1.0, -1.0, -1.0])])
    carton_obj = load_mesh_object(
        path, "box", scale=1.0, symmetry=gable.to_dict(), cache_dir=cache_dir, **FAST
    )
    half_z = make_T(np.diag([-1.0, -1.0, 1.0]), [0.0, 0.0, 0.7])
    turned = oracle_estimate(
        category="box", symmetry=Symmetry.box(), T_frame_obj=half_z, frame="cam", size=obj.size
    )
    assert pose_error(turned, T_true, carton_obj.symmetry)[0] == pytest.approx(180.0, abs=1e-4)
    assert pose_error(turned, T_true, Symmetry.box())[0] == pytest.approx(0.0, abs=1e-4)
    # A set of rotations that is not closed under composition is no symmetry group.
    not_closed = Symmetry.discrete([np.eye(3), Symmetry.dihedral("x", 4).rotation_matrices()[1]])
    with pytest.raises(ValueError, match="rotations are not a group"):
        load_mesh_object(path, "box", scale=1.0, symmetry=not_closed, cache_dir=cache_dir)


def _first_box_of_style(style: str):
    from envs.categories import instance_seed, make_instance

    for index in range(400):
        inst = make_instance("box", instance_seed("test", index))
        if inst.params["style"] == style:
            return inst
    raise AssertionError(f"no {style} box in the first 400 test instances")


def test_the_shipped_estimator_reads_a_square_section_boxs_group_from_its_size(cache_dir):
    """A generated carton whose short sides tie: the estimate carries the dihedral group
    (decided from the estimated size) and its fused pose is right under that group."""
    import torch

    from envs.camera import look_at
    from envs.observation import observe
    from envs.scene import SceneConfig, TabletopScene
    from flowgrasp.eval.truth import pose_error
    from flowgrasp.pipeline import DEFAULT_CHECKPOINT
    from perception.estimator import PoseEstimator
    from perception.symmetry import Symmetry

    carton = _first_box_of_style("square")
    assert carton.symmetry == Symmetry.dihedral("x", 4)
    estimator = PoseEstimator.from_checkpoint(DEFAULT_CHECKPOINT, category_head=False)
    hits, groups = 0, []
    with TabletopScene(config=SceneConfig(), with_robot=False, cache_dir=cache_dir) as scene:
        for k in range(4):
            (obj,) = scene.reset(300 + k, instances=[carton])
            target = scene.T_world_obj(obj.body_id)[:3, 3]
            offset = np.array([0.35 * np.cos(k), 0.35 * np.sin(k), 0.3])
            (seen,) = observe(scene, look_at(target + offset, target)).objects
            estimate = estimator.estimate(
                seen.points_cam, "box", generator=torch.Generator().manual_seed(k)
            )
            groups.append(estimate.symmetry)
            rot, trans = pose_error(estimate, seen.T_cam_obj, carton.symmetry)
            hits += rot < 10 and trans < 2
    assert groups.count(Symmetry.dihedral("x", 4)) >= 3, groups
    assert hits >= 3
