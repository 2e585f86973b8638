"""Training on two processes (torchrun, gloo) follows one process's loss curve, writes one
log and one checkpoint, and resumes from it; a batch the processes cannot share is refused.

The two ranks train on exactly the objects, point subsamples and draws the one process
does (each its half of every global batch); what differs is only the order in which the
gradients of the halves are summed, so the curves agree to float32 rounding, not merely in
distribution. ``TOLERANCE`` leaves that rounding (about 1e-7 relative) a hundred-fold room
to grow over the steps and is still far below what a lost all-reduce or a different draw
would move (per cent).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import yaml

from perception.methods.base import ObjectiveConfig
from perception.methods.registry import get_method
from perception.networks import RFMPoseModel
from perception.so3 import random_rotation
from perception.symmetry import Symmetry
from perception.training.train import TrainConfig, run

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "configs" / "tiny.yaml"
STEPS, MORE = 30, 40
TOLERANCE = 1e-4
"""Largest relative difference between the two curves' logged values."""
VALIDATION_LINE = f"step {MORE}: 5deg2cm"


def _tiny() -> TrainConfig:
    """configs/tiny.yaml's run (the YAML's lists as the config's tuples)."""
    values = yaml.safe_load(TINY.read_text())
    return TrainConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def _flags(train: Path, val: Path, out_dir: Path, steps: int) -> list[str]:
    return [
        "--config", str(TINY), "--train-dirs", str(train), "--val-dir", str(val),
        "--out-dir", str(out_dir), "--steps", str(steps), "--no-progress",
    ]  # fmt: skip


def _torchrun(flags: list[str], *extra: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "FLOWGRASP_DEBUG"):
        env.pop(name, None)
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    command += ["--nproc_per_node", "2", "-m", "flowgrasp", "train", *flags, *extra]
    return subprocess.run(command, capture_output=True, text=True, cwd=ROOT, env=env, timeout=150)


def _curve(out_dir: Path) -> list[dict]:
    lines = [json.loads(x) for x in (out_dir / "log.jsonl").read_text().splitlines()]
    return [{k: v for k, v in x.items() if k != "time_s"} for x in lines]


def _assert_close(one: list[dict], two: list[dict]) -> None:
    assert [x["step"] for x in one] == [x["step"] for x in two]
    for a, b in zip(one, two):
        a, b = a.get("val", a), b.get("val", b)
        assert a.keys() == b.keys()
        for key in a:
            scale = max(abs(a[key]), 1e-3)
            assert abs(a[key] - b[key]) <= TOLERANCE * scale, (key, a[key], b[key])


@pytest.mark.slow
def test_two_processes_follow_one_and_resume(synthetic_splits, tmp_path):
    train, val = synthetic_splits
    cfg = _tiny()
    one, two = tmp_path / "one", tmp_path / "two"

    def alone(steps: int, **changes) -> None:
        changed = dict(train_dirs=(str(train),), val_dir=str(val), out_dir=str(one), steps=steps)
        run(replace(cfg, progress=False, **changed, **changes))

    alone(STEPS)
    proc = _torchrun(_flags(train, val, two, STEPS))
    assert proc.returncode == 0, proc.stderr[-3000:]
    _assert_close(_curve(one), _curve(two))
    assert sorted(p.name for p in two.iterdir()) == sorted(p.name for p in one.iterdir())
    summary = json.loads((two / "config.json").read_text())["training"]
    assert summary["processes"] == 2 and summary["steps"] == STEPS

    # Both resume from the checkpoint at STEPS; the second rank reads the one rank 0 wrote.
    alone(MORE, resume=True)
    proc = _torchrun(_flags(train, val, two, MORE), "--resume")
    assert proc.returncode == 0, proc.stderr[-3000:]
    curve = _curve(two)
    assert [x["step"] for x in curve if "loss" in x] == list(range(10, MORE + 1, 10))
    _assert_close(_curve(one), curve)
    # Only rank 0 validates and reports: one validation line from the two processes.
    assert (proc.stdout + proc.stderr).count(VALIDATION_LINE) == 1


def test_a_batch_the_processes_cannot_share_is_refused(synthetic_splits, tmp_path, monkeypatch):
    train, _ = synthetic_splits
    monkeypatch.setenv("WORLD_SIZE", "3")
    monkeypatch.setenv("RANK", "0")
    cfg = replace(
        _tiny(),
        train_dirs=(str(train),),
        val_dir=None,
        out_dir=str(tmp_path),
    )
    with pytest.raises(ValueError, match="batch_objects 16 .* does not split evenly over "):
        run(cfg)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("name", ["rfm", "euclid_fm", "score_diffusion"])
def test_the_ranks_halves_use_the_one_process_draws(name, tiny_config):
    """Each rank draws for the global batch and keeps its rows: the mean of the halves'
    losses is the whole batch's loss, and every rank's generator ends where one process's
    does."""
    method = get_method(name)
    torch.manual_seed(0)
    model = RFMPoseModel(tiny_config(output_dims=method.output_dims))
    B = 6
    cond = torch.randn(B, model.cfg.encoder_dims[-1] + model.cfg.category_dim)
    R1 = random_rotation((B,), generator=torch.Generator().manual_seed(1))
    t1 = torch.randn(B, 3)
    symmetry = torch.tensor([0, 1, 0, 1, 1, 0])
    groups = (Symmetry.none(), Symmetry.box())

    def loss(rows: slice, shard):
        generator = torch.Generator().manual_seed(7)
        value, _ = method.loss(
            model, cond[rows], R1[rows], t1[rows], symmetry[rows], symmetries=groups,
            config=ObjectiveConfig(draws=4), generator=generator, shard=shard,
        )  # fmt: skip
        return value, torch.rand(1, generator=generator)

    whole, after = loss(slice(None), None)
    halves = [loss(slice(r * 3, (r + 1) * 3), (r, 2)) for r in range(2)]
    assert torch.allclose((halves[0][0] + halves[1][0]) / 2, whole, rtol=1e-5)
    assert all(torch.equal(next_draw, after) for _, next_draw in halves)
