"""Networks: shapes, permutation invariance, normalisation, the split first layer."""

from __future__ import annotations

import torch

from perception.networks import ModelConfig, PointEncoder, RFMPoseModel
from perception.so3 import random_rotation


def test_default_architecture_is_the_recipe():
    model = RFMPoseModel(ModelConfig(num_categories=3))
    params = sum(p.numel() for p in model.parameters())
    assert 0.7e6 < params < 1.0e6  # PointNet 3-64-128-256 + 3x512 field + scale MLP
    assert [m.out_features for m in model.encoder.mlp if hasattr(m, "out_features")] == [
        64,
        128,
        256,
    ]


def test_shapes_and_permutation_invariance(tiny_config):
    torch.manual_seed(0)
    model = RFMPoseModel(tiny_config())
    points = torch.randn(4, 100, 3)
    cats = torch.tensor([0, 1, 2, 0])
    cond = model.condition(points, cats)
    assert cond.shape == (4, 32 + 8)
    shuffled = points[:, torch.randperm(100)]
    assert torch.allclose(model.condition(shuffled, cats), cond, atol=1e-6)
    R = random_rotation((4, 7))
    t = torch.randn(4, 7, 3)
    context = model.field.context(cond)[:, None]
    v_R, v_t = model.field(context, torch.rand(4, 7), R, t)
    assert v_R.shape == (4, 7, 3) and v_t.shape == (4, 7, 3)
    # A scalar time broadcasts over every candidate of every object.
    v_R_scalar, _ = model.field(context, torch.tensor(0.3), R, t)
    v_R_full, _ = model.field(context, torch.full((4, 7), 0.3), R, t)
    assert torch.allclose(v_R_scalar, v_R_full, atol=1e-6)
    size = model.size(cond, R[:, 0])
    assert size.shape == (4, 3) and (size > 0).all()


def test_normalisation_round_trip(tiny_config):
    model = RFMPoseModel(tiny_config(metric_scale=0.2))
    points = torch.randn(2, 50, 3) * 0.05 + torch.tensor([0.1, 0.0, 0.8])
    normalised, centroid = model.normalise(points)
    assert torch.allclose(normalised.mean(dim=1), torch.zeros(2, 3), atol=1e-5)
    assert torch.allclose(normalised * 0.2 + centroid[:, None], points, atol=1e-6)
    t_cam = torch.tensor([[0.12, 0.01, 0.82], [0.0, 0.0, 0.7]])
    assert torch.allclose(model.to_camera(model.from_camera(t_cam, centroid), centroid), t_cam)


def test_config_dict_round_trip(tiny_config):
    cfg = tiny_config()
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg


def test_winner_only_encoder_matches_the_plain_max_pool():
    torch.manual_seed(1)
    encoder = PointEncoder((16, 32, 48))
    points = torch.randn(5, 200, 3)
    fast = encoder(points)
    grads_fast = torch.autograd.grad(fast.square().sum(), list(encoder.parameters()))
    plain = encoder.mlp(points).amax(dim=-2)
    grads_plain = torch.autograd.grad(plain.square().sum(), list(encoder.parameters()))
    assert torch.allclose(fast, plain, atol=1e-6)
    for a, b in zip(grads_fast, grads_plain):
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-4)
    with torch.no_grad():
        assert torch.allclose(encoder(points), plain, atol=1e-6)
