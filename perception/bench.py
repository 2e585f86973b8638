"""Latency of the estimator: medians of repeated ``estimate`` calls (``flowgrasp bench``)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence

import numpy as np
import torch

from perception.estimator import PoseEstimator
from perception.methods import LikelihoodMode

__all__ = ["bench_estimator"]


def _cloud(num_points: int, rng: np.random.Generator) -> np.ndarray:
    """A stand-in observation: points of a 6 x 4 x 10 cm ellipsoid shell 0.7 m ahead.
    Latency does not depend on what the points show."""
    d = rng.normal(size=(num_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * np.array([0.03, 0.02, 0.05]) + np.array([0.02, -0.01, 0.7])


def _median_ms(fn, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(1000.0 * (time.perf_counter() - start))
    return statistics.median(times)


def bench_estimator(
    estimator: PoseEstimator,
    *,
    candidates: Sequence[int] = (10, 30, 50, 100),
    batch_objects: int = 5,
    batch_candidates: int = 50,
    steps: int = 10,
    likelihood: LikelihoodMode = "hutchinson",
    num_threads: int = 2,
    repeats: int = 20,
    warmup: int = 3,
    num_points: int = 1024,
    seed: int = 0,
) -> dict:
    """Median wall time of ``estimate`` for one object per candidate count, and of
    ``estimate_batch`` for ``batch_objects`` objects, likelihood and fusion included.

    Runs on ``num_threads`` torch threads (restored afterwards). Returns
    ``{"single_ms": {M: ms}, "batch_ms": ms, "batch_per_object_ms": ms, "batch_objects": B,
    "batch_candidates": M, "steps", "likelihood", "num_threads", "repeats"}``.
    """
    rng = np.random.default_rng(seed)
    category = estimator.categories[0]
    cloud = _cloud(num_points, rng)
    clouds = [_cloud(num_points, rng) for _ in range(batch_objects)]
    names = [estimator.categories[i % len(estimator.categories)] for i in range(batch_objects)]
    generator = torch.Generator().manual_seed(seed)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    try:
        single = {
            int(m): _median_ms(
                lambda m=m: estimator.estimate(
                    cloud,
                    category,
                    num_candidates=m,
                    steps=steps,
                    likelihood=likelihood,
                    generator=generator,
                ),
                repeats,
                warmup,
            )
            for m in candidates
        }
        batch = _median_ms(
            lambda: estimator.estimate_batch(
                clouds,
                names,
                num_candidates=batch_candidates,
                steps=steps,
                likelihood=likelihood,
                generator=generator,
            ),
            repeats,
            warmup,
        )
    finally:
        torch.set_num_threads(previous_threads)
    return {
        "single_ms": single,
        "batch_ms": batch,
        "batch_per_object_ms": batch / batch_objects,
        "batch_objects": batch_objects,
        "batch_candidates": batch_candidates,
        "steps": steps,
        "likelihood": likelihood,
        "num_threads": num_threads,
        "repeats": repeats,
    }
