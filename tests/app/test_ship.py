"""`make ship`: a finished, good run lands in the assets bit-for-bit; anything else is refused."""

from __future__ import annotations

import json
import shutil

import pytest

from envs.datagen import DatagenConfig
from envs.datagen import run as datagen
from flowgrasp.pipeline import DEFAULT_CHECKPOINT
from flowgrasp.ship import main, sha256, ship


@pytest.fixture
def run_dir(tmp_path):
    """A training run's directory holding the shipped model (a finished 15k-step run)."""
    out = tmp_path / "run"
    out.mkdir()
    shutil.copyfile(DEFAULT_CHECKPOINT, out / "model.safetensors")
    shutil.copyfile(DEFAULT_CHECKPOINT.with_suffix(".json"), out / "config.json")
    return out


@pytest.fixture(scope="module")
def val_split(tmp_path_factory):
    out = tmp_path_factory.mktemp("val")
    cfg = DatagenConfig(
        out=out, num=25, seed=1000, split="test", num_instances=50, views_per_scene=2
    )
    datagen(cfg)
    return out


def test_ship_copies_bit_for_bit_and_reports_the_hash(run_dir, tmp_path, val_split):
    target = tmp_path / "assets" / "default.safetensors"
    report = ship(run_dir, target=target, val_dir=val_split)
    assert (run_dir / "model.safetensors").read_bytes() == target.read_bytes()
    assert (run_dir / "config.json").read_bytes() == target.with_suffix(".json").read_bytes()
    assert report["sha256"]["default.safetensors"] == sha256(target)
    assert report["steps"] == 15000
    # The shipped model on unseen validation objects: far above any broken model.
    assert report["val"]["10deg5cm"] >= 90.0


def test_unfinished_run_is_refused(run_dir, tmp_path):
    meta = json.loads((run_dir / "config.json").read_text())
    meta["training"]["steps"] = 4000
    (run_dir / "config.json").write_text(json.dumps(meta))
    target = tmp_path / "assets" / "default.safetensors"
    with pytest.raises(ValueError, match="step 4000 of 15000"):
        ship(run_dir, target=target)
    assert not target.exists()


def test_model_below_the_floor_is_refused(run_dir, tmp_path, val_split):
    target = tmp_path / "assets" / "default.safetensors"
    with pytest.raises(ValueError, match="below the floor"):
        ship(run_dir, target=target, val_dir=val_split, min_10deg5cm=100.1)
    assert not target.exists()


def test_cli_reports_a_missing_run_in_one_line(tmp_path, capsys):
    assert main([str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not found" in err[0]
