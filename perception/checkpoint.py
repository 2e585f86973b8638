"""Checkpoints: safetensors weights plus a JSON config, never a pickle.

A model checkpoint is either a directory holding ``model.safetensors`` + ``config.json``, or
a pair of sibling files ``NAME.safetensors`` + ``NAME.json`` (the shipped model). The
weights are the EMA weights used for inference; the JSON holds the method, the model
config (architecture and input normalisation), the category names in embedding order,
their symmetry specs and a training summary.

Resuming training needs more: ``train_state.safetensors`` (raw weights and optimizer
moments) + ``train_state.json`` (step, optimizer hyper-parameters, loop state) beside the
model files in a training run's directory.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from perception.methods.registry import get_method
from perception.networks import ModelConfig, RFMPoseModel
from perception.symmetry import Symmetry

__all__ = [
    "CheckpointMeta",
    "checkpoint_paths",
    "load_checkpoint",
    "load_train_state",
    "save_checkpoint",
    "save_train_state",
]

FORMAT_VERSION = 1


@dataclass(frozen=True)
class CheckpointMeta:
    """Everything in a checkpoint besides the weights."""

    method: str
    """Name of the generative method (:data:`perception.methods.registry.METHODS`)."""
    model: ModelConfig
    """Architecture and normalisation."""
    categories: tuple[str, ...]
    """Category names in embedding order."""
    symmetries: dict[str, Symmetry]
    """Symmetry spec of every category."""
    training: dict = field(default_factory=dict)
    """Free-form training summary (steps, time, data, final metrics)."""

    def to_dict(self) -> dict:
        return {
            "format_version": FORMAT_VERSION,
            "method": self.method,
            "model": self.model.to_dict(),
            "categories": list(self.categories),
            "symmetries": {name: sym.to_dict() for name, sym in self.symmetries.items()},
            "normalisation": {"centre": "centroid", "metric_scale": self.model.metric_scale},
            "training": self.training,
        }

    @staticmethod
    def from_dict(d: dict) -> CheckpointMeta:
        """The metadata in ``d``; a ValueError naming the missing or malformed entry."""
        if not isinstance(d, dict):
            raise ValueError(f"checkpoint config must be a JSON object, got {type(d).__name__}")
        if d.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"unsupported checkpoint format_version {d.get('format_version')!r}")
        missing = [key for key in ("method", "model", "categories", "symmetries") if key not in d]
        if missing:
            raise ValueError(f"checkpoint config lacks the key(s) {missing}")
        names, symmetries = d["categories"], d["symmetries"]
        if not isinstance(names, list) or not all(isinstance(c, str) for c in names):
            raise ValueError(f"checkpoint 'categories' must be a list of names, got {names!r}")
        if not isinstance(symmetries, dict) or not isinstance(d["model"], dict):
            raise ValueError("checkpoint 'symmetries' and 'model' must be JSON objects")
        categories = tuple(names)
        missing = [c for c in categories if c not in symmetries]
        if missing:
            raise ValueError(f"checkpoint config has no symmetry for categories {missing}")
        try:
            model = ModelConfig.from_dict(d["model"])
            symmetry_of = {c: Symmetry.from_dict(symmetries[c]) for c in categories}
        except (KeyError, TypeError, ValueError) as err:
            # from_dict of a hand-edited file fails deep inside (a missing 'num_categories',
            # a string for a list): say which part of the config it was.
            raise ValueError(f"malformed checkpoint 'model' or 'symmetries' entry: {err}") from err
        return CheckpointMeta(
            method=d["method"],
            model=model,
            categories=categories,
            symmetries=symmetry_of,
            training=d.get("training", {}),
        )


def checkpoint_paths(path: str | Path) -> tuple[Path, Path]:
    """(weights, config) paths of a checkpoint given as a directory or either file of a pair."""
    path = Path(path)
    if path.suffix in (".safetensors", ".json"):
        return path.with_suffix(".safetensors"), path.with_suffix(".json")
    if path.is_file():
        raise ValueError(f"{path} is neither a checkpoint directory nor a .safetensors/.json file")
    return path / "model.safetensors", path / "config.json"


def save_checkpoint(path: str | Path, *, model: nn.Module, meta: CheckpointMeta) -> None:
    """Writes ``model``'s weights and ``meta`` to a directory or a file pair (see module doc)."""
    weights_path, config_path = checkpoint_paths(path)
    weights_path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    _atomic(weights_path, lambda p: save_file(tensors, str(p), metadata={"format": "flowgrasp"}))
    _atomic(config_path, lambda p: p.write_text(json.dumps(meta.to_dict(), indent=2)))


def _atomic(path: Path, write) -> None:
    # Write then rename, so that a reader (or a crash) never sees half a file.
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    tmp.replace(path)


def _load_into(module: nn.Module, tensors: dict[str, torch.Tensor], source: Path) -> None:
    expected = module.state_dict()
    for name in expected:
        if name not in tensors:
            raise ValueError(f"{source}: tensor {name!r} is missing from the checkpoint")
        if tensors[name].shape != expected[name].shape:
            raise ValueError(
                f"{source}: tensor {name!r} has shape {tuple(tensors[name].shape)}, "
                f"the model expects {tuple(expected[name].shape)}"
            )
        if tensors[name].is_floating_point() and not torch.isfinite(tensors[name]).all():
            # A diverged run saves NaN weights; every estimate would come out NaN.
            raise ValueError(f"{source}: tensor {name!r} holds NaN or infinite values")
    extra = sorted(set(tensors) - set(expected))
    if extra:
        raise ValueError(f"{source}: unexpected tensor {extra[0]!r} (the model has no such weight)")
    module.load_state_dict(tensors)


def load_checkpoint(path: str | Path) -> tuple[RFMPoseModel, CheckpointMeta]:
    """The model (eval mode, EMA weights) and metadata of a checkpoint. Never unpickles.

    Raises FileNotFoundError for missing files; ValueError, naming the file, for a config
    that is not JSON or lacks keys, a weights file that is not safetensors (truncated,
    corrupt, a pickle), non-finite weights or a weights/config mismatch (naming the tensor).
    """
    weights_path, config_path = checkpoint_paths(path)
    for p in (weights_path, config_path):
        if not p.is_file():
            raise FileNotFoundError(f"checkpoint file not found: {p}")
    try:
        meta = CheckpointMeta.from_dict(_read_json(config_path))
        _check_model_config(meta)
    except ValueError as err:
        raise ValueError(f"{config_path}: {err}") from err
    try:
        model = RFMPoseModel(meta.model)
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"{config_path}: the model config builds no model: {err}") from err
    _load_into(model, _read_tensors(weights_path), weights_path)
    return model.eval(), meta


def _read_json(path: Path) -> dict:
    """The JSON object in ``path``; a ValueError (without the path) if it is not one."""
    try:
        value = json.loads(path.read_text())
    except UnicodeDecodeError as err:
        raise ValueError(f"not a text file ({err.reason} at byte {err.start})") from err
    except json.JSONDecodeError as err:
        raise ValueError(f"not valid JSON ({err.msg} at line {err.lineno})") from err
    if not isinstance(value, dict):
        raise ValueError(f"expected a JSON object, got {type(value).__name__}")
    return value


def _read_tensors(path: Path) -> dict[str, torch.Tensor]:
    try:
        return load_file(str(path))
    except SafetensorError as err:
        # Truncated or corrupt files, and pickled torch files given a .safetensors name.
        raise ValueError(
            f"{path}: not a readable safetensors file ({err}); a truncated copy or a "
            "pickled torch file? Checkpoints are never unpickled"
        ) from err


def _check_model_config(meta: CheckpointMeta) -> None:
    """Values a hand-edited config.json can get wrong that would only fail (or give NaN)
    later, inside an estimate: an unknown method, a count that is not a positive int, a
    scale that is not a positive number."""
    get_method(meta.method)
    cfg = meta.model
    if cfg.num_categories != len(meta.categories):
        raise ValueError(
            f"{len(meta.categories)} categories but the model embeds {cfg.num_categories}"
        )
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if isinstance(value, tuple):
            ok = bool(value) and all(_positive_int(v) for v in value)
            expected = "a list of positive integers"
        elif isinstance(f.default, float):
            ok = isinstance(value, (int, float)) and math.isfinite(value) and value > 0
            expected = "a positive number"
        else:
            ok, expected = _positive_int(value), "a positive integer"
        if not ok:
            raise ValueError(f"model {f.name} must be {expected}, got {value!r}")


def _positive_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def save_train_state(
    run_dir: str | Path, *, model: nn.Module, optimizer: torch.optim.Optimizer, state: dict
) -> None:
    """Raw weights, optimizer moments and the loop's JSON-able ``state`` (step, ...)."""
    run_dir = Path(run_dir)
    opt = optimizer.state_dict()
    tensors = {f"model.{k}": v.detach().contiguous() for k, v in model.state_dict().items()}
    scalars: dict[str, dict] = {}
    for index, entry in opt["state"].items():
        for key, value in entry.items():
            if torch.is_tensor(value):
                tensors[f"optim.{index}.{key}"] = value.detach().contiguous()
            else:
                scalars.setdefault(str(index), {})[key] = value
    payload = {"state": state, "param_groups": opt["param_groups"], "optim_scalars": scalars}
    _atomic(run_dir / "train_state.safetensors", lambda p: save_file(tensors, str(p)))
    _atomic(run_dir / "train_state.json", lambda p: p.write_text(json.dumps(payload, indent=2)))


def load_train_state(
    run_dir: str | Path, *, model: nn.Module, optimizer: torch.optim.Optimizer
) -> dict:
    """Restores what :func:`save_train_state` wrote; returns the loop's ``state`` dict."""
    run_dir = Path(run_dir)
    weights_path, state_path = run_dir / "train_state.safetensors", run_dir / "train_state.json"
    for p in (weights_path, state_path):
        if not p.is_file():
            raise FileNotFoundError(f"train state file not found: {p}")
    try:
        payload = _read_json(state_path)
        missing = [k for k in ("state", "param_groups", "optim_scalars") if k not in payload]
        if missing:
            raise ValueError(f"train state lacks the key(s) {missing}")
    except ValueError as err:
        raise ValueError(f"{state_path}: {err}") from err
    tensors = _read_tensors(weights_path)
    model_tensors = {k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")}
    _load_into(model, model_tensors, weights_path)
    opt_state: dict[int, dict] = {}
    for key, value in tensors.items():
        if key.startswith("optim."):
            _, index, name = key.split(".", 2)
            opt_state.setdefault(int(index), {})[name] = value
    for index, entry in payload["optim_scalars"].items():
        opt_state.setdefault(int(index), {}).update(entry)
    groups = payload["param_groups"]
    for group in groups:
        if "betas" in group:
            group["betas"] = tuple(group["betas"])
    optimizer.load_state_dict({"state": opt_state, "param_groups": groups})
    return payload["state"]
