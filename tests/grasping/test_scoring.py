"""Robustness of grasp candidates across a pose distribution, weights, swept collisions."""

from __future__ import annotations

import numpy as np
import pytest

from geometry.rigid import make_T, rot_z
from grasping.scoring import (
    LazyRanking,
    map_templates,
    robustness,
    sample_weights,
    score_candidates,
    swept_collisions,
)
from grasping.shapes import ShapePrior
from grasping.templates import make_templates
from perception.symmetry import Symmetry

BOX = np.array([0.07, 0.05, 0.035])
"""A box whose narrow (5 cm) and wide (7 cm) sides both fit the 8 cm opening, so that the
width limit alone cannot decide between them."""


def _table(spacing: float = 0.01) -> np.ndarray:
    x, y = np.meshgrid(np.arange(0.3, 0.71, spacing), np.arange(-0.2, 0.21, spacing))
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=-1)


def _box_pose() -> np.ndarray:
    return make_T(rot_z(0.4), np.array([0.5, 0.0, 0.5 * BOX[2]]))


def _yaw_samples(T_world_obj: np.ndarray, spread: float, num: int, rng) -> np.ndarray:
    """Pose samples turned about the object's own z axis by up to +-spread."""
    yaws = rng.uniform(-spread, spread, num)
    return np.stack([T_world_obj @ make_T(rot_z(a), rng.normal(0, 1e-3, 3)) for a in yaws])


def test_top_grasp_across_the_narrow_side_is_more_robust_to_yaw() -> None:
    """Spread 20 deg about the box's z axis, the axis a top grasp approaches along: turning
    about it swings the box's corners towards the open fingers, which the 5 cm side absorbs
    (1.5 cm of slack per finger) and the 7 cm side does not (5 mm). A spread about the closing
    or the approach-perpendicular axis would only tilt both grasps alike."""
    rng = np.random.default_rng(0)
    T_world_obj = _box_pose()
    samples = _yaw_samples(T_world_obj, np.deg2rad(20.0), 64, rng)
    weights = sample_weights(rng.normal(0.0, 5.0, len(samples)))
    templates = make_templates(category="box", size=BOX, symmetry=Symmetry.box())
    candidates = score_candidates(
        templates=templates,
        shape=ShapePrior("box", BOX),
        generators_T_world_obj=T_world_obj[None],
        samples_T_world_obj=samples,
        weights=weights,
        scene_points_world=_table(),
        approach_distance=0.1,
    )
    top = candidates.T_world_grasp[:, 2, 2] < -0.99
    narrow = top & np.array([n == "box_z_across_y" for n in candidates.name])
    wide = top & np.array([n == "box_z_across_x" for n in candidates.name])
    assert narrow.any() and wide.any()
    best_narrow = candidates.robustness[narrow].max()
    best_wide = candidates.robustness[wide].max()
    # The wide grasp's fingers land on the box beyond ~14 deg: about a quarter of the samples.
    assert best_narrow > 0.95
    assert best_wide < 0.85
    assert best_narrow > best_wide + 0.15
    # Without the spread both hold.
    nominal = robustness(
        templates=templates,
        T_world_grasp=candidates.T_world_grasp,
        template_index=candidates.template_index,
        samples_T_world_obj=T_world_obj[None],
        weights=np.ones(1),
        shape=ShapePrior("box", BOX),
    )
    assert np.all(nominal[narrow | wide] == 1.0)


@pytest.mark.parametrize(
    ("category", "size", "symmetry"),
    [
        ("mug", (0.11, 0.08, 0.095), Symmetry.none()),
        ("bowl", (0.13, 0.13, 0.05), Symmetry.continuous(flip=False)),
        ("bottle", (0.06, 0.06, 0.19), Symmetry.continuous(flip=False)),
        ("can", (0.06, 0.06, 0.1), Symmetry.continuous(flip=True)),
        ("box", (0.11, 0.06, 0.045), Symmetry.box()),
    ],
)
def test_true_pose_holds_and_a_wrong_one_does_not(category, size, symmetry) -> None:
    """Every template holds under its own pose; none holds under a pose farther away than
    the object is wide (20 cm: at 10 cm a bowl's rim grasp can land on the moved rim)."""
    size = np.asarray(size)
    templates = make_templates(category=category, size=size, symmetry=symmetry)
    shape = ShapePrior(category, size)
    T_world_obj = make_T(rot_z(1.0), np.array([0.5, 0.1, 0.5 * size[2]]))
    T_world_grasp, t_idx, _ = map_templates(templates, T_world_obj[None])
    kwargs = dict(
        templates=templates, T_world_grasp=T_world_grasp, template_index=t_idx, shape=shape
    )
    held = robustness(samples_T_world_obj=T_world_obj[None], weights=np.ones(1), **kwargs)
    assert np.all(held == 1.0)
    far = T_world_obj.copy()
    far[0, 3] += 0.2
    moved = robustness(samples_T_world_obj=far[None], weights=np.ones(1), **kwargs)
    assert np.all(moved == 0.0)
    # Robustness is the weighted fraction: half the weight on each gives one half.
    both = np.stack([T_world_obj, far])
    assert np.allclose(robustness(samples_T_world_obj=both, weights=np.full(2, 0.5), **kwargs), 0.5)


def test_sample_weights() -> None:
    rng = np.random.default_rng(2)
    ll = rng.normal(0.0, 30.0, 50)
    w = sample_weights(ll)
    assert np.isclose(w.sum(), 1.0) and np.all(w > 0)
    order = np.argsort(-ll)
    assert np.all(np.diff(w[order]) < 0)
    # Ranks only use the ordering: any increasing map of the log-likelihoods gives the same.
    assert np.allclose(sample_weights(3.0 * ll + 7.0), w)
    assert np.isclose(w.max() / w.min(), 50.0)
    # A softmax of a flow's spread-out log-likelihoods is nearly one-hot.
    assert sample_weights(ll, scheme="softmax").max() > 0.9
    assert np.allclose(sample_weights(np.full(5, np.nan)), 0.2)
    with_bad = sample_weights(np.array([1.0, -np.inf, 0.0, np.nan]))
    assert with_bad[0] > with_bad[2] > with_bad[1] and np.isclose(with_bad[1], with_bad[3])
    assert np.allclose(sample_weights(np.zeros(4)), 0.25)
    assert sample_weights(np.zeros(0)).shape == (0,)


def test_swept_volume_meets_the_table() -> None:
    """A side approach with the fingers closing vertically on a flat box runs a finger into
    the table; the top grasp across its narrow side does not."""
    T_world_obj = _box_pose()
    templates = make_templates(category="box", size=BOX, symmetry=Symmetry.box())
    T_world_grasp, t_idx, _ = map_templates(templates, T_world_obj[None])
    counts = swept_collisions(
        T_world_grasp=T_world_grasp,
        opening=templates.opening[t_idx],
        points_world=_table(),
        approach_distance=0.1,
    )
    names = np.array([templates.name[i] for i in t_idx])
    top = (T_world_grasp[:, 2, 2] < -0.99) & (names == "box_z_across_y")
    vertical_closing = np.abs(T_world_grasp[:, 2, 1]) > 0.99
    assert np.all(counts[top] == 0)
    assert np.all(counts[vertical_closing] > 0)
    # An obstacle right above the box blocks the top approach.
    obstacle = T_world_obj[:3, 3] + np.array([0.0, 0.0, 0.08])
    blocked = swept_collisions(
        T_world_grasp=T_world_grasp[top],
        opening=templates.opening[t_idx[top]],
        points_world=obstacle[None],
        approach_distance=0.1,
    )
    assert np.all(blocked == 1)
    none = swept_collisions(
        T_world_grasp=T_world_grasp,
        opening=templates.opening[t_idx],
        points_world=np.zeros((0, 3)),
        approach_distance=0.1,
    )
    assert np.all(none == 0)


def test_identical_generators_give_one_set_of_candidates() -> None:
    templates = make_templates(
        category="can", size=np.array([0.06, 0.06, 0.1]), symmetry=Symmetry.continuous(flip=True)
    )
    T = make_T(np.eye(3), np.array([0.5, 0.0, 0.05]))
    once, _, _ = map_templates(templates, T[None])
    thrice, _, source = map_templates(templates, np.stack([T, T, T]))
    assert len(once) == len(thrice) == len(templates)
    assert np.all(source == 0)


@pytest.mark.parametrize("chunk", [1, 3, 50])
def test_the_lazy_ranking_is_the_full_ranking(chunk) -> None:
    """Walked to the end, LazyRanking yields exactly argsort(-value, stable) over the
    candidates at or above min_robustness, ties included, whatever the batch size; walked
    part way, it has scored only part."""
    rng = np.random.default_rng(chunk)
    num = 60
    weight = rng.choice([0.5, 0.9, 1.0], num)
    offset = rng.choice([0.0, 0.05], num)
    truth = rng.choice([0.0, 0.02, 0.5, 0.75, 1.0], num)  # ties on purpose
    scored = []

    def score(index):
        scored.extend(index.tolist())
        return truth[index]

    robust, value = np.full(num, np.nan), np.full(num, np.nan)
    ranking = LazyRanking(
        bound=weight + offset,
        weight=weight,
        offset=offset,
        robustness=robust,
        value=value,
        score=score,
        min_robustness=0.05,
        chunk=chunk,
    )
    first = next(iter(ranking))
    assert len(set(scored)) < num
    full = truth * weight + offset
    ok = truth >= 0.05
    expected = np.argsort(-np.where(ok, full, -np.inf), kind="stable")[: ok.sum()]
    assert first == expected[0]
    assert list(ranking) == expected.tolist()
    assert list(ranking) == expected.tolist()  # walked again: the same
    assert sorted(scored) == list(range(num))  # each scored once
    np.testing.assert_array_equal(robust, truth)
    np.testing.assert_array_equal(value[ok], full[ok])
    assert np.all(value[~ok] == -np.inf)
    assert ranking.ahead(int(expected[2]), 3) == expected[2:5].tolist()
