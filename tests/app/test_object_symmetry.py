"""A user's object with more symmetry than its category: loaded with it, scored with it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from envs.mesh_objects import load_mesh_object
from envs.transforms import make_T

RESOLUTION = 20_000


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("objects")


def test_a_square_section_box_is_scored_with_its_dihedral_group(tmp_path, cache_dir):
    from flowgrasp.pipeline import pose_error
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
        vhacd_resolution=RESOLUTION,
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
    # A group that drops one of the box category's own equivalences is refused.
    with pytest.raises(ValueError, match="must contain its category's group"):
        load_mesh_object(
            path, "box", scale=1.0, symmetry=Symmetry.dihedral("z", 3), cache_dir=cache_dir
        )
