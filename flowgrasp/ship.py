"""`make ship`: put a trained run's model where the project ships it from, and verify it.

``python -m flowgrasp.ship RUN_DIR [--val-dir data/val] [--min-10deg5cm 90]`` loads the run's
checkpoint (which validates weights against config), re-scores it on the validation split,
refuses a model that scores below the floor or is not finished, then writes
``perception/assets/default.safetensors`` + ``default.json`` (each to a temporary name,
then renamed) and reloads the shipped pair to check that every tensor came through
bit-for-bit. Prints each shipped file's SHA-256 (as `sha256sum` gives it) and the
checkpoint's content hash that the evaluations' fingerprints record.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import torch

from flowgrasp.eval.fingerprint import checkpoint_sha256
from perception.checkpoint import checkpoint_paths, load_checkpoint
from perception.shipped import SHIPPED_CHECKPOINT as SHIPPED


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def ship(
    run_dir: Path,
    *,
    target: Path = SHIPPED,
    val_dir: Path | None = None,
    min_10deg5cm: float = 90.0,
    val_objects: int = 200,
) -> dict:
    """Copy ``run_dir``'s model to ``target`` (+ its .json) after checking it; returns what was
    shipped: {"sha256": {file: hash}, "checkpoint_sha256", "steps", "val": {...} or None}.
    Raises ValueError when the run is unfinished, scores below ``min_10deg5cm`` on
    ``val_dir``, or the copy differs."""
    weights, config = checkpoint_paths(run_dir)
    model, meta = load_checkpoint(run_dir)
    planned = meta.training.get("config", {}).get("steps")
    done = meta.training.get("steps")
    if planned is not None and done is not None and done < planned:
        raise ValueError(f"{run_dir}: training stopped at step {done} of {planned}; resume it")
    val = None
    if val_dir is not None:
        from perception.estimator import PoseEstimator
        from perception.training.data import Split, load_objects
        from perception.training.validation import validate

        batch = load_objects(
            Split.read(val_dir),
            categories=meta.categories,
            max_objects=val_objects,
            num_points=meta.model.num_points,
            rng=np.random.default_rng(0),
        )
        val = validate(PoseEstimator(model, meta), batch)
        if val["10deg5cm"] < min_10deg5cm:
            raise ValueError(
                f"{run_dir}: 10deg5cm {val['10deg5cm']:.1f} on {val_dir} is below the floor "
                f"{min_10deg5cm}; not shipping it"
            )
    target_weights, target_config = checkpoint_paths(target)
    target_weights.parent.mkdir(parents=True, exist_ok=True)
    for src, dst in ((weights, target_weights), (config, target_config)):
        tmp = dst.with_name(dst.name + ".tmp")
        shutil.copyfile(src, tmp)
        tmp.replace(dst)
    shipped, _ = load_checkpoint(target)
    for name, tensor in model.state_dict().items():
        if not torch.equal(tensor, shipped.state_dict()[name]):
            raise ValueError(f"{target_weights}: tensor {name!r} differs from {weights}")
    return {
        "sha256": {p.name: sha256(p) for p in (target_weights, target_config)},
        "checkpoint_sha256": checkpoint_sha256(target),
        "steps": done,
        "val": val,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flowgrasp.ship", description=__doc__)
    parser.add_argument("run_dir", type=Path, help="the training run (e.g. runs/default)")
    parser.add_argument("--val-dir", type=Path, default=Path("data/val"))
    parser.add_argument("--min-10deg5cm", type=float, default=90.0)
    args = parser.parse_args(argv)
    val_dir = args.val_dir if (args.val_dir / "manifest.json").is_file() else None
    try:
        report = ship(args.run_dir, val_dir=val_dir, min_10deg5cm=args.min_10deg5cm)
    except (ValueError, FileNotFoundError) as err:
        print(f"ship: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=2))
    print(f"shipped {args.run_dir} as {SHIPPED} (+ {SHIPPED.with_suffix('.json').name})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
