"""Per-object symmetry: the groups a box can have, the size that decides them, the OT pairing
with each object's own group, and the shards that carry it."""

from __future__ import annotations

import json
from itertools import islice

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from perception.methods.flow import pair_targets
from perception.symmetry import TIE_TOLERANCE, Symmetry, symmetry_from_size
from perception.symmetry_ops import symmetric_rotation_error
from perception.training.data import ShardStream, Split, load_objects, merge_groups


def _closed(symmetry: Symmetry) -> bool:
    m = symmetry.rotation_matrices()
    products = np.einsum("aij,bjk->abik", m, m).reshape(-1, 1, 3, 3)
    return bool(np.all(np.abs(products - m[None]).max(axis=(2, 3)).min(axis=1) < 1e-9))


@pytest.mark.parametrize(
    ("symmetry", "order"),
    [
        (Symmetry.octahedral(), 24),
        (Symmetry.dihedral("x", 4), 8),
        (Symmetry.dihedral("z", 4), 8),
        (Symmetry.cyclic("x", 2), 2),
        (Symmetry.box(), 4),
    ],
)
def test_groups_are_closed_with_the_expected_order(symmetry, order):
    m = symmetry.rotation_matrices()
    assert symmetry.order == order == len(m)
    assert _closed(symmetry)
    # Distinct elements.
    assert np.all(np.abs(m[:, None] - m[None]).max(axis=(2, 3))[~np.eye(order, dtype=bool)] > 0.5)


def test_the_larger_box_groups_contain_the_box_group():
    box = Symmetry.box().rotation_matrices()
    for group in (Symmetry.octahedral(), Symmetry.dihedral("x", 4), Symmetry.dihedral("z", 4)):
        m = group.rotation_matrices()
        assert np.all(np.abs(box[:, None] - m[None]).max(axis=(2, 3)).min(axis=1) < 1e-9)


def test_the_estimated_size_decides_a_box_group():
    box = Symmetry.box()
    assert symmetry_from_size(box, np.array([0.2, 0.05, 0.049])) == Symmetry.dihedral("x", 4)
    assert symmetry_from_size(box, np.array([0.101, 0.1, 0.03])) == Symmetry.dihedral("z", 4)
    assert symmetry_from_size(box, np.array([0.06, 0.059, 0.0585])) == Symmetry.octahedral()
    assert symmetry_from_size(box, np.array([0.15, 0.07, 0.04])) == box
    # Just outside the tolerance, no tie.
    z = 0.04
    assert symmetry_from_size(box, np.array([0.2, z * np.exp(TIE_TOLERANCE * 1.05), z])) == box
    # A cube's estimated sides come in any order; any other unsorted estimate reads no tie.
    assert symmetry_from_size(box, np.array([0.064, 0.065, 0.066])) == Symmetry.octahedral()
    assert symmetry_from_size(box, np.array([0.05, 0.2, 0.05])) == box
    can = Symmetry.continuous(flip=True)
    assert symmetry_from_size(can, np.array([0.06, 0.06, 0.06])) == can


def test_ot_pairing_uses_each_rows_own_group():
    torch.manual_seed(0)
    n = 256
    R0 = torch.from_numpy(Rotation.random(n, random_state=1).as_matrix()).float()
    R1 = torch.from_numpy(Rotation.random(n, random_state=2).as_matrix()).float()
    groups = [Symmetry.box(), Symmetry.dihedral("x", 4)]
    index = torch.arange(n) % 2
    paired = pair_targets(R0, R1, category_index=index, symmetries=groups)
    for row in range(n):
        g = groups[int(index[row])].rotation_matrices()
        candidates = R1[row].double().numpy() @ g
        # The target is an equivalent of R1 in the row's group, the nearest to R0.
        errors = np.abs(candidates - paired[row].double().numpy()).max(axis=(1, 2))
        assert errors.min() < 1e-5
        angles = [
            np.arccos(np.clip((np.trace(R0[row].double().numpy().T @ c) - 1) / 2, -1, 1))
            for c in candidates
        ]
        assert np.isclose(angles[int(errors.argmin())], min(angles), atol=1e-4)
    # The 8-element group pulls targets closer to the noise than the 4-element one could.
    d = symmetric_rotation_error(paired.double(), R0.double(), symmetry=Symmetry.none())
    d4 = symmetric_rotation_error(R1.double(), R0.double(), symmetry=groups[0])
    rows = index == 1
    assert float(d[rows].mean()) < float(d4[rows].mean()) - 0.05


def _write_v2_split(path, groups, symmetry_index, seed):
    """A format-2 split of square-section boxes with the given object group indices."""
    rng = np.random.default_rng(seed)
    path.mkdir(parents=True)
    count = len(symmetry_index)
    T = np.tile(np.eye(4, dtype=np.float32), (count, 1, 1))
    T[:, 2, 3] = 0.6
    np.savez(
        path / "shard_00000.npz",
        points_cam=(rng.normal(0, 0.03, (count, 64, 3)) + [0, 0, 0.6]).astype(np.float32),
        colors=np.zeros((count, 64, 3), np.uint8),
        num_visible=np.full(count, 64, np.int32),
        visible_fraction=np.ones(count, np.float32),
        T_cam_obj=T,
        size=np.tile(np.array([0.2, 0.05, 0.05], np.float32), (count, 1)),
        category=np.zeros(count, np.int16),
        symmetry=np.asarray(symmetry_index, np.int16),
        instance_seed=np.arange(count, dtype=np.int64),
        scene_seed=np.arange(count, dtype=np.int64),
    )
    manifest = {
        "format_version": 2,
        "split": "train",
        "seed": seed,
        "num_objects": count,
        "num_points": 64,
        "categories": ["box"],
        "symmetries": {"box": Symmetry.box().to_dict()},
        "symmetry_groups": [g.to_dict() for g in groups],
        "camera": {},
        "shards": [{"file": "shard_00000.npz", "num_objects": count}],
    }
    (path / "manifest.json").write_text(json.dumps(manifest))
    return Split.read(path)


def test_shards_carry_each_objects_group_remapped_to_the_training_table(tmp_path):
    box, d4x, cube = Symmetry.box(), Symmetry.dihedral("x", 4), Symmetry.octahedral()
    a = _write_v2_split(tmp_path / "a", [box, d4x], [0, 1, 1, 0], seed=1)
    b = _write_v2_split(tmp_path / "b", [box, cube, d4x], [2, 1, 0, 2], seed=2)
    categories = ("mug", "box")
    table = merge_groups([a, b], categories, {"mug": Symmetry.none(), "box": box})
    assert table == (Symmetry.none(), box, d4x, cube)
    stream = ShardStream(
        [a, b],
        categories=categories,
        batch_size=2,
        num_points=32,
        augment=None,
        rng=np.random.default_rng(0),
        groups=table,
    )
    seen = torch.cat([batch.symmetry for batch in islice(iter(stream), 12)])
    assert set(seen.tolist()) == {1, 2, 3}
    one = load_objects(
        b, categories=categories, max_objects=4, num_points=32, rng=np.random.default_rng(0)
    )
    # b's own table after the categories': (none, box, cube, d4x).
    assert one.symmetry.tolist() == [3, 2, 1, 3]
    # A split whose object group is not in the table is refused, naming it.
    with pytest.raises(ValueError, match="not in the group table"):
        ShardStream(
            [b],
            categories=categories,
            batch_size=2,
            num_points=32,
            augment=None,
            rng=np.random.default_rng(0),
            groups=(Symmetry.none(), box),
        )
