"""``flowgrasp bench-collision``: how faithfully each convex decomposition keeps a mesh's
concavities, as a table (the solids, the measure and the figures: ``envs.collision_bench``)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from envs.collision_bench import CONFIGS, SHAPES, measure, shapes, table

__all__ = ["CollisionBenchConfig", "run"]


@dataclass
class CollisionBenchConfig:
    """Options of the collision-shape benchmark."""

    shapes: tuple[str, ...] = SHAPES
    """Which solids: bottle, mug, bowl, l_bracket."""
    methods: tuple[Literal["coacd", "vhacd"], ...] = ("vhacd", "coacd")
    """Which methods' settings of ``CONFIGS`` to run."""
    seed: int = 0
    """Seed of the uniform volume samples."""
    json: Path = field(default_factory=lambda: Path("runs/collision_bench/collision_bench.json"))
    """Where to write the figures (a .md table beside it)."""

    def __post_init__(self) -> None:
        unknown = sorted(set(self.shapes) - set(SHAPES))
        if unknown or not self.shapes:
            raise ValueError(f"shapes must be some of {SHAPES}, got {self.shapes}")
        if not self.methods or not set(self.methods) <= {"coacd", "vhacd"}:
            raise ValueError(f"methods must be some of coacd, vhacd, got {self.methods}")


def run(cfg: CollisionBenchConfig) -> list[dict]:
    """Measure every chosen shape x setting; print and write the table. Returns the rows."""
    rng = np.random.default_rng(cfg.seed)
    chosen = [c for c in CONFIGS if c.method in cfg.methods]
    rows = [measure(s, c, rng) for s in shapes() if s.name in cfg.shapes for c in chosen]
    cfg.json.parent.mkdir(parents=True, exist_ok=True)
    cfg.json.write_text(json.dumps(rows, indent=2))
    cfg.json.with_suffix(".md").write_text(table(rows) + "\n")
    print(table(rows))
    return rows
