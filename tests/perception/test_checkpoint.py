"""Checkpoints: round trips (directory and file pair), mismatches named, train state."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file, save_file

from perception.checkpoint import (
    CheckpointMeta,
    load_checkpoint,
    load_train_state,
    save_checkpoint,
    save_train_state,
)
from perception.networks import RFMPoseModel
from perception.symmetry import Symmetry

CATS = ("can", "box", "mug")
SYMS = {"can": Symmetry.continuous(flip=True), "box": Symmetry.box(), "mug": Symmetry.none()}


def _model_and_meta(tiny_config, **overrides):
    torch.manual_seed(0)
    cfg = tiny_config(**overrides)
    return RFMPoseModel(cfg), CheckpointMeta("rfm", cfg, CATS, SYMS, {"steps": 3})


def _outputs(model: RFMPoseModel) -> torch.Tensor:
    gen = torch.Generator().manual_seed(1)
    points = torch.randn(2, 64, 3, generator=gen)
    cond = model.condition(points, torch.tensor([0, 2]))
    R = torch.eye(3).expand(2, 5, 3, 3)
    v_R, v_t = model.field(
        model.field.context(cond)[:, None], torch.tensor(0.5), R, torch.zeros(2, 5, 3)
    )
    return torch.cat([v_R.flatten(), v_t.flatten(), model.size(cond, R[:, 0]).flatten()])


@pytest.mark.parametrize("layout", ["directory", "pair"])
def test_round_trip(tmp_path, tiny_config, layout):
    model, meta = _model_and_meta(tiny_config)
    path = tmp_path / "run" if layout == "directory" else tmp_path / "default.safetensors"
    save_checkpoint(path, model=model, meta=meta)
    if layout == "pair":
        assert (tmp_path / "default.json").is_file()
        path = tmp_path / "default.json"  # either file of the pair names the checkpoint
    loaded, loaded_meta = load_checkpoint(path)
    assert not loaded.training
    assert torch.equal(_outputs(loaded), _outputs(model))
    assert loaded_meta == meta
    config = json.loads(
        (tmp_path / ("run/config.json" if layout == "directory" else "default.json")).read_text()
    )
    assert config["normalisation"] == {
        "centre": "centroid",
        "metric_scale": meta.model.metric_scale,
    }
    assert config["symmetries"]["box"]["kind"] == "discrete"


def test_shape_mismatch_names_the_tensor(tmp_path, tiny_config):
    model, meta = _model_and_meta(tiny_config)
    save_checkpoint(tmp_path, model=model, meta=meta)
    wider, wider_meta = _model_and_meta(tiny_config, field_hidden=96)
    (tmp_path / "config.json").write_text(json.dumps(wider_meta.to_dict()))
    with pytest.raises(ValueError, match=r"tensor 'field\.context\.weight' has shape"):
        load_checkpoint(tmp_path)


def test_missing_and_unexpected_tensors_are_named(tmp_path, tiny_config):
    model, meta = _model_and_meta(tiny_config)
    save_checkpoint(tmp_path, model=model, meta=meta)
    tensors = load_file(str(tmp_path / "model.safetensors"))
    missing = {k: v for k, v in tensors.items() if k != "scale.mlp.0.bias"}
    save_file(missing, str(tmp_path / "model.safetensors"))
    with pytest.raises(ValueError, match=r"'scale\.mlp\.0\.bias' is missing"):
        load_checkpoint(tmp_path)
    save_file({**tensors, "extra.weight": torch.zeros(2)}, str(tmp_path / "model.safetensors"))
    with pytest.raises(ValueError, match=r"unexpected tensor 'extra\.weight'"):
        load_checkpoint(tmp_path)


def test_category_count_mismatch_and_missing_files(tmp_path, tiny_config):
    model, meta = _model_and_meta(tiny_config)
    save_checkpoint(tmp_path, model=model, meta=meta)
    config = json.loads((tmp_path / "config.json").read_text())
    config["categories"] = ["can", "box"]
    (tmp_path / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError, match="2 categories"):
        load_checkpoint(tmp_path)
    with pytest.raises(FileNotFoundError, match="model.safetensors"):
        load_checkpoint(tmp_path / "empty")
    (tmp_path / "weights.pt").write_bytes(b"")
    with pytest.raises(ValueError, match="neither"):
        load_checkpoint(tmp_path / "weights.pt")


def test_train_state_round_trip(tmp_path, tiny_config):
    model, _ = _model_and_meta(tiny_config)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)
    for _ in range(2):
        optimizer.zero_grad()
        _outputs(model).square().sum().backward()
        optimizer.step()
    save_train_state(
        tmp_path, model=model, optimizer=optimizer, state={"step": 2, "elapsed_s": 1.5}
    )
    fresh, _ = _model_and_meta(tiny_config)
    torch.nn.init.zeros_(fresh.field.out.weight)
    fresh_opt = torch.optim.AdamW(fresh.parameters(), lr=5.0)
    state = load_train_state(tmp_path, model=fresh, optimizer=fresh_opt)
    assert state == {"step": 2, "elapsed_s": 1.5}
    assert torch.equal(_outputs(fresh), _outputs(model))
    assert fresh_opt.param_groups[0]["lr"] == 1e-3
    a, b = optimizer.state_dict()["state"], fresh_opt.state_dict()["state"]
    assert a.keys() == b.keys()
    for index in a:
        for key in a[index]:
            assert torch.equal(torch.as_tensor(a[index][key]), torch.as_tensor(b[index][key]))
