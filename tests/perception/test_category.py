"""The category head: shapes, calibration, the unknown decision, storage, the estimator API."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch

from perception.category.evaluation import evaluate_categories, expected_calibration_error
from perception.category.head import (
    UNKNOWN,
    Calibration,
    CategoryHead,
    HeadConfig,
    category_head_paths,
    fit_temperature,
    load_category_head,
    save_category_head,
)
from perception.category.train import TrainCategoryConfig, read_outlier_points, run
from perception.checkpoint import save_checkpoint
from perception.estimator import PoseEstimator

CATS = ("can", "box", "mug")


def _head(feature_dim: int = 16, seed: int = 0) -> CategoryHead:
    torch.manual_seed(seed)
    # No confidence floor: an untrained head is rarely sure of anything.
    calibration = Calibration(min_confidence=0.0)
    return CategoryHead(HeadConfig(feature_dim, hidden=(12, 8)), CATS, calibration).eval()


def _cloud(seed: int, num: int = 300) -> np.ndarray:
    """(num, 3) metres: a 3 cm blob 0.7 m in front of the camera."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(num, 3)) * 0.03 + np.array([0.05, -0.02, 0.7])


def _with_head(estimator: PoseEstimator) -> PoseEstimator:
    dim = estimator.model.cfg.encoder_dims[-1]
    return PoseEstimator(estimator.model, estimator.meta, _head(dim).requires_grad_(False))


def test_head_shapes_and_probabilities():
    head = _head()
    feature = torch.randn(5, 16)
    assert head(feature).shape == (5, 3) and head.embed(feature).shape == (5, 8)
    assert head.ood_score(head.embed(feature)).shape == (5,)
    preds = head.predict(feature)
    assert len(preds) == 5
    for p in preds:
        assert set(p.probabilities) == set(CATS)
        assert math.isclose(sum(p.probabilities.values()), 1.0, rel_tol=1e-9)
        assert p.confidence == max(p.probabilities.values())
        assert p.known and p.category == max(p.probabilities, key=p.probabilities.get)
    with pytest.raises(ValueError, match="distinct names"):
        CategoryHead(HeadConfig(), ("can", UNKNOWN))


def test_temperature_recovers_overconfidence_and_lowers_nll():
    rng = np.random.default_rng(0)
    true_logits = torch.from_numpy(rng.normal(size=(4000, 5)) * 2.0)
    torch.manual_seed(0)
    labels = torch.multinomial(torch.softmax(true_logits, -1), 1)[:, 0]
    overconfident = 3.0 * true_logits  # the model's logits: 3x too sharp
    temperature = fit_temperature(overconfident, labels)
    assert temperature == pytest.approx(3.0, rel=0.1)

    def nll(t: float) -> float:
        return float(torch.nn.functional.cross_entropy(overconfident / t, labels))

    assert nll(temperature) < nll(1.0) - 0.1
    assert nll(temperature) <= min(nll(0.9 * temperature), nll(1.1 * temperature))
    probs = lambda t: torch.softmax(overconfident / t, -1).numpy()  # noqa: E731
    ece_raw = expected_calibration_error(probs(1.0), labels.numpy())
    ece_cal = expected_calibration_error(probs(temperature), labels.numpy())
    assert ece_cal < 0.03 < ece_raw


def test_low_confidence_or_high_ood_score_is_unknown():
    head = _head()
    feature = torch.randn(6, 16) * 3
    free = head.predict(feature)
    conf = sorted(p.confidence for p in free)
    score = sorted(p.ood_score for p in free)
    head.calibration = Calibration(1.0, 0.5 * (conf[0] + conf[1]), math.inf)
    by_conf = head.predict(feature)
    assert [p.known for p in by_conf] == [p.confidence > conf[0] for p in free]
    head.calibration = Calibration(1.0, 0.0, 0.5 * (score[-1] + score[-2]))
    by_score = head.predict(feature)
    assert [p.known for p in by_score] == [p.ood_score < score[-1] for p in free]
    assert not all(q.known for q in by_conf) and not all(q.known for q in by_score)
    for q in by_conf + by_score:
        assert (q.category == UNKNOWN) == (not q.known)
        assert q.category in (*CATS, UNKNOWN)
    # The decision changes, the calibrated probabilities do not.
    assert by_score[0].probabilities == free[0].probabilities


def test_each_class_has_its_own_ood_threshold():
    head = _head()
    torch.manual_seed(0)
    labels = torch.arange(60) % len(CATS)
    centres = torch.randn(len(CATS), 16) * 6
    feature = centres[labels] + torch.randn(60, 16)
    head.fit_gaussians(head.embed(feature), labels, shrinkage=0.1)
    scores, nearest = head.ood_scores(head.embed(feature))
    assert len(set(nearest.tolist())) > 1
    assert torch.equal(scores, head.ood_score(head.embed(feature)))
    free = head.predict(feature)
    # A threshold that rejects nothing for class 0 and everything for the others.
    others = [-math.inf] * (len(CATS) - 1)
    head.calibration = Calibration(1.0, 0.0, math.inf, (math.inf, *others))
    judged = head.predict(feature)
    for p, k in zip(judged, nearest.tolist()):
        assert p.ood_rejected == (k != 0) and p.known == (k == 0)
    assert any(p.known for p in judged) and not all(p.known for p in judged)
    assert [p.ood_score for p in judged] == [p.ood_score for p in free]
    # Stored as a list, read back as a tuple.
    assert Calibration(1.0, 0.5, 2.0, [1.0, 2.0, 3.0]).class_max_ood_score == (1.0, 2.0, 3.0)


def test_gaussians_score_far_embeddings_higher():
    head = _head()
    rng = np.random.default_rng(1)
    centres = rng.normal(size=(3, 8)) * 4
    labels = torch.from_numpy(np.repeat(np.arange(3), 400))
    embedding = torch.from_numpy(centres[labels.numpy()] + rng.normal(size=(1200, 8))).float()
    head.fit_gaussians(embedding, labels, shrinkage=0.01)
    np.testing.assert_allclose(head.class_mean.numpy(), centres, atol=0.2)
    near = head.ood_score(torch.from_numpy(centres).float())
    far = head.ood_score(torch.from_numpy(centres + 6.0).float())
    assert torch.all(far > near + 20)


def test_saved_head_loads_beside_its_checkpoint_and_refuses_another(tmp_path, tiny_estimator):
    ckpt = tmp_path / "ckpt"
    save_checkpoint(ckpt, model=tiny_estimator.model, meta=tiny_estimator.meta)
    head = _head(tiny_estimator.model.cfg.encoder_dims[-1])
    head.calibration = Calibration(1.7, 0.4, 12.5)
    save_category_head(ckpt, head, model=tiny_estimator.model, pose_checkpoint=ckpt)
    assert category_head_paths(ckpt) == (ckpt / "category.safetensors", ckpt / "category.json")
    loaded = PoseEstimator.from_checkpoint(ckpt)
    assert loaded.has_category_head and loaded.category_head.calibration == head.calibration
    assert not PoseEstimator.from_checkpoint(ckpt, category_head=False).has_category_head
    clouds = [_cloud(0), _cloud(1)]
    ours = PoseEstimator(tiny_estimator.model, tiny_estimator.meta, head)
    a = ours.classify_batch(clouds, generator=torch.Generator().manual_seed(0))
    b = loaded.classify_batch(clouds, generator=torch.Generator().manual_seed(0))
    assert a == b

    # A file pair NAME.safetensors + NAME.json keeps its head in NAME.category.*.
    pair = tmp_path / "shipped" / "default.safetensors"
    save_checkpoint(pair, model=tiny_estimator.model, meta=tiny_estimator.meta)
    save_category_head(pair, head, model=tiny_estimator.model, pose_checkpoint=pair)
    assert (tmp_path / "shipped" / "default.category.json").is_file()
    assert PoseEstimator.from_checkpoint(pair.with_suffix(".json")).has_category_head

    # Another encoder (one weight changed) must not silently reuse the head.
    other = tmp_path / "other"
    with torch.no_grad():
        tiny_estimator.model.encoder.mlp[0].weight[0, 0] += 0.01
    save_checkpoint(other, model=tiny_estimator.model, meta=tiny_estimator.meta)
    for path in category_head_paths(ckpt):
        shutil.copy(path, other / path.name)
    with pytest.raises(ValueError, match="fitted on another pose encoder"):
        PoseEstimator.from_checkpoint(other)
    with pytest.raises(ValueError, match="fitted on another pose encoder"):
        load_category_head(other, tiny_estimator.model)


def test_malformed_head_files_are_refused(tmp_path, tiny_estimator):
    ckpt = tmp_path / "ckpt"
    save_checkpoint(ckpt, model=tiny_estimator.model, meta=tiny_estimator.meta)
    head = _head(tiny_estimator.model.cfg.encoder_dims[-1])
    _, config = save_category_head(ckpt, head, model=tiny_estimator.model, pose_checkpoint=ckpt)
    stored = json.loads(config.read_text())
    config.write_text(json.dumps({**stored, "calibration": {"temperature": -1.0}}))
    with pytest.raises(ValueError, match="malformed category head config"):
        PoseEstimator.from_checkpoint(ckpt)
    config.unlink()
    with pytest.raises(FileNotFoundError, match="category.json"):
        PoseEstimator.from_checkpoint(ckpt)


def test_classify_without_a_head_says_how_to_train_one(tiny_estimator):
    assert not tiny_estimator.has_category_head
    with pytest.raises(ValueError, match="train-category"):
        tiny_estimator.classify_batch([_cloud(0)])


@pytest.mark.parametrize(
    ("clouds", "message"),
    [
        ([np.full((40, 3), np.nan)], "object 0: points_cam contains NaN or infinite coordinates"),
        ([_cloud(0), _cloud(1)[:10]], "object 1: 10 points; at least 32 are needed"),
        ([_cloud(0) * 1000.0], "Are they in millimetres?"),
        ([_cloud(0)[:, :2]], "object 0: points_cam must have shape (N, 3)"),
        (_cloud(0), "points_cam must be one (N, 3) array per object"),
        ([], "classify_batch needs at least one object"),
        (None, "points_cam must be a sequence"),
    ],
)
def test_classify_checks_its_input_like_the_estimator(tiny_estimator, clouds, message):
    estimator = _with_head(tiny_estimator)
    with pytest.raises(ValueError) as info:
        estimator.classify_batch(clouds)
    assert message in str(info.value)


def test_classify_is_seeded_and_one_prediction_per_object(tiny_estimator):
    estimator = _with_head(tiny_estimator)
    clouds = [_cloud(k, num=200 + 100 * k) for k in range(3)]
    a = estimator.classify_batch(clouds, generator=torch.Generator().manual_seed(3))
    b = estimator.classify_batch(clouds, generator=torch.Generator().manual_seed(3))
    assert a == b and len(a) == 3
    with pytest.raises(ValueError, match="generator must be a torch.Generator"):
        estimator.classify_batch(clouds, generator=3)


def test_training_is_seeded_calibrates_and_evaluates(tmp_path, synthetic_splits, tiny_estimator):
    train, val = synthetic_splits
    ckpt = tmp_path / "ckpt"
    save_checkpoint(ckpt, model=tiny_estimator.model, meta=tiny_estimator.meta)
    cfg = TrainCategoryConfig(
        checkpoint=str(ckpt),
        train_dir=str(train),
        val_dir=str(val),
        steps=60,
        batch=32,
        stats_batches=2,
        hidden=(16,),
        outliers=None,
        views=None,
        num_threads=1,
        progress=False,
    )
    summary = run(cfg)
    weights, _ = category_head_paths(ckpt)
    first = weights.read_bytes()
    assert run(cfg)["calibration"] == summary["calibration"] and weights.read_bytes() == first
    estimator = PoseEstimator.from_checkpoint(ckpt)
    assert estimator.has_category_head
    assert summary["calibration"]["temperature"] > 0
    assert np.isfinite(summary["calibration"]["max_ood_score"])
    per_class = summary["calibration"]["class_max_ood_score"]
    assert len(per_class) == len(estimator.category_head.categories)
    assert all(np.isfinite(per_class))
    result = evaluate_categories(estimator, val, {"noise": [_cloud(k) for k in range(4)]})
    counts = np.array(result["confusion"]["counts"])
    assert counts.sum() == result["num_objects"] > 0
    assert result["confusion"]["columns"][-1] == UNKNOWN
    assert 0.0 <= result["rejection_rate"] <= 1.0 and 0.0 <= result["ece"] <= 1.0
    # Shapes this distinct from a random encoder's features: the tiny head learns them.
    assert result["accuracy_top1"] > 0.6
    assert result["ood"]["noise"]["num"] == 4
    with pytest.raises(ValueError, match="must be >= 1"):
        TrainCategoryConfig(steps=0)
    with pytest.raises(ValueError, match="ood_false_rejection must be in"):
        TrainCategoryConfig(ood_false_rejection=1.0)


def test_outlier_exposure_lowers_the_confidence_on_outliers_only(
    tmp_path, synthetic_splits, tiny_estimator
):
    train, val = synthetic_splits
    outliers = tmp_path / "outliers.npz"
    np.savez(outliers, points_cam=np.stack([_cloud(100 + k) for k in range(32)]).astype(np.float32))
    np.testing.assert_allclose(read_outlier_points(str(outliers))[0], _cloud(100), atol=1e-6)
    confidence, top1 = {}, {}
    for name, path in (("plain", None), ("exposed", str(outliers))):
        ckpt = tmp_path / name
        save_checkpoint(ckpt, model=tiny_estimator.model, meta=tiny_estimator.meta)
        cfg = TrainCategoryConfig(
            checkpoint=str(ckpt), train_dir=str(train), val_dir=str(val), steps=60, batch=32,
            stats_batches=2, hidden=(16,), outliers=path, outlier_weight=1.0, views=None,
            num_threads=1,
            progress=False,
        )  # fmt: skip
        summary = run(cfg)
        assert summary["outlier_views"] == (0 if path is None else 32)
        estimator = PoseEstimator.from_checkpoint(ckpt)
        # Unseen clouds of the outliers' kind (other seeds than the 32 trained on).
        clouds = [_cloud(500 + k) for k in range(16)]
        preds = estimator.classify_batch(clouds, generator=torch.Generator().manual_seed(0))
        confidence[name] = np.mean([p.confidence for p in preds])
        top1[name] = summary["val"]["accuracy_top1"]
    assert confidence["exposed"] < confidence["plain"] - 0.2, confidence
    assert top1["exposed"] > 0.6, top1  # the known categories are still told apart
    with pytest.raises(FileNotFoundError, match="outlier views not found"):
        read_outlier_points(str(tmp_path / "missing.npz"))
    np.savez(tmp_path / "flat.npz", points_cam=np.zeros((4, 3), np.float32))
    with pytest.raises(ValueError, match=r"must be \(N, P, 3\)"):
        read_outlier_points(str(tmp_path / "flat.npz"))


def test_several_gaussians_per_class_model_a_family_of_clusters():
    """A class made of two far-apart clusters: one Gaussian per class calls the gap between
    them ordinary, two per class call it strange."""
    torch.manual_seed(0)
    n = 200
    labels = torch.arange(n) % len(CATS)
    side = torch.where(torch.arange(n) // len(CATS) % 2 == 0, 1.0, -1.0)
    feature = torch.randn(n, 16) * 0.3
    # Class k: clusters at 30 + 20 k -+ 8 (positive, where SiLU is nearly the identity).
    feature[:, 0] += 30.0 + 8.0 * side + 20.0 * labels
    feature[:, 1:] += 10.0
    gap = torch.full((1, 16), 10.0)
    gap[0, 0] = 50.0  # between class 1's two clusters
    scores = {}
    for components in (1, 2):
        head = CategoryHead(HeadConfig(16, hidden=(12, 8), components=components), CATS)
        with torch.no_grad():
            head.hidden[0].weight.copy_(torch.eye(12, 16))
            head.hidden[0].bias.zero_()
            head.hidden[2].weight.copy_(torch.eye(8, 12))
            head.hidden[2].bias.zero_()
        head.feature_std.fill_(1.0)
        head.fit_gaussians(head.embed(feature), labels, shrinkage=0.1, seed=0)
        with torch.no_grad():
            inside = head.ood_score(head.embed(feature)).median()
            scores[components] = float(head.ood_score(head.embed(gap))[0] - inside)
        with torch.no_grad():
            _, nearest = head.ood_scores(head.embed(feature))
        assert torch.equal(nearest, labels)  # every object's nearest Gaussian is its class's
    assert scores[2] > scores[1] + 10.0, scores
