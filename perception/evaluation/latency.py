"""Latency of the estimator: medians of repeated ``estimate`` calls (``flowgrasp bench``)."""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from collections.abc import Sequence

import numpy as np
import torch

from perception.estimator import PoseEstimate, PoseEstimator
from perception.fusion import DEFAULT_FUSION, FusionConfig
from perception.methods.base import LikelihoodMode
from perception.tracking import DEFAULT_TRACK, TrackConfig

__all__ = ["bench_estimator", "bench_tracking"]


def _cloud(num_points: int, rng: np.random.Generator) -> np.ndarray:
    """A stand-in observation: points of a 6 x 4 x 10 cm ellipsoid shell 0.7 m ahead.
    Latency does not depend on what the points show."""
    d = rng.normal(size=(num_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * np.array([0.03, 0.02, 0.05]) + np.array([0.02, -0.01, 0.7])


def _median_ms(fn, repeats: int, warmup: int) -> tuple[float, float, list[PoseEstimate]]:
    """Median wall time and median process CPU time of ``fn()``, milliseconds, and the
    estimates its last call returned (the work that was timed, to report what it produced)."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(1000.0 * (time.perf_counter() - start))
        cpu.append(1000.0 * (time.process_time() - start_cpu))
    return statistics.median(wall), statistics.median(cpu), out


def _output(estimates: list[PoseEstimate]) -> dict:
    """What a timed call produced: candidates per object, and whether they carry
    likelihoods (so a row that skipped work it claims to time shows)."""
    return {
        "samples": [len(e.samples_T_cam_obj) for e in estimates],
        "finite_likelihoods": bool(all(np.isfinite(e.log_likelihoods).all() for e in estimates)),
    }


def bench_estimator(
    estimator: PoseEstimator,
    *,
    candidates: Sequence[int] = (10, 30, 50, 100),
    batch_objects: int = 5,
    batch_candidates: int = 50,
    steps: int = 10,
    likelihood: LikelihoodMode = "hutchinson",
    fusion: FusionConfig | None = None,
    num_threads: int = 2,
    repeats: int = 20,
    warmup: int = 3,
    num_points: int = 1024,
    seed: int = 0,
) -> dict:
    """Median wall time of ``estimate`` for one object per candidate count, and of
    ``estimate_batch`` for ``batch_objects`` objects, likelihood and fusion included.

    Runs on ``num_threads`` torch threads (restored afterwards). ``fusion`` defaults to the
    likelihood recipe, or to clustering when ``likelihood`` is 'none'. Alongside wall times
    it reports process CPU times: on a machine shared with other jobs the wall time of a
    multi-threaded call swings with their load, while the CPU time (the sum over threads)
    hardly moves. Returns ``{"single_ms": {M: ms}, "single_cpu_ms": {M: ms},
    "single_output": {M: output}, "batch_ms", "batch_cpu_ms", "batch_output",
    "batch_per_object_ms", "batch_objects", "batch_candidates", "steps", "likelihood",
    "num_threads", "repeats"}``, where an output is what the last timed call returned:
    ``{"samples": [candidates per object], "finite_likelihoods": bool}``.
    """
    if fusion is None:
        fusion = FusionConfig(method="cluster") if likelihood == "none" else DEFAULT_FUSION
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
                lambda m=m: [
                    estimator.estimate(
                        cloud,
                        category,
                        num_candidates=m,
                        steps=steps,
                        likelihood=likelihood,
                        fusion=fusion,
                        generator=generator,
                    )
                ],
                repeats,
                warmup,
            )
            for m in candidates
        }
        batch, batch_cpu, batch_out = _median_ms(
            lambda: estimator.estimate_batch(
                clouds,
                names,
                num_candidates=batch_candidates,
                steps=steps,
                likelihood=likelihood,
                fusion=fusion,
                generator=generator,
            ),
            repeats,
            warmup,
        )
    finally:
        torch.set_num_threads(previous_threads)
    return {
        "single_ms": {m: wall for m, (wall, _, _) in single.items()},
        "single_cpu_ms": {m: cpu for m, (_, cpu, _) in single.items()},
        "single_output": {m: _output(out) for m, (_, _, out) in single.items()},
        "batch_ms": batch,
        "batch_cpu_ms": batch_cpu,
        "batch_output": _output(batch_out),
        "batch_per_object_ms": batch / batch_objects,
        "batch_objects": batch_objects,
        "batch_candidates": batch_candidates,
        "steps": steps,
        "likelihood": likelihood,
        "num_threads": num_threads,
        "repeats": repeats,
    }


def bench_tracking(
    estimator: PoseEstimator,
    *,
    objects: Sequence[int] = (1, 5),
    config: TrackConfig = DEFAULT_TRACK,
    num_threads: int = 2,
    repeats: int = 20,
    warmup: int = 3,
    num_points: int = 1024,
    seed: int = 0,
) -> dict:
    """Median wall time of a frame's ``track_batch`` for each count of objects, side by side
    with estimation from noise at the same budget (the tracker's candidates and steps) and
    at the default one (50 candidates, 10 steps), on the same clouds. The tracker starts
    each timed call from the same previous estimate; its lost tests run but cannot fire
    (the stand-in clouds fit no category, and a restart would time estimation from noise).
    Returns ``{N: {"track_ms", "per_frame_ms", "default_ms", "track_fps", "restarts",
    "track_samples"}}`` (``restarts``: the last timed call's tracks judged lost, 0 here;
    ``track_samples``: its candidates per object) plus the settings."""
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    previous_threads = torch.get_num_threads()
    torch.set_num_threads(num_threads)
    # The stand-in clouds are no category's shape, so the lost tests are set never to fire
    # (they still run, and are timed): what is timed is a frame of tracks that hold.
    config = dataclasses.replace(config, min_inlier_share=0.0, max_likelihood_drop=math.inf)
    out: dict = {"start": config.start, "steps": config.steps, "candidates": config.num_candidates}
    try:
        for count in objects:
            clouds = [_cloud(num_points, rng) for _ in range(count)]
            names = [estimator.categories[i % len(estimator.categories)] for i in range(count)]
            first = estimator.estimate_batch(clouds, names, generator=generator)
            tracks: list = []

            def track(first=first, clouds=clouds, names=names, tracks=tracks):
                tracks[:] = estimator.track_batch(
                    clouds, names, first, config=config, generator=generator
                )
                return [t.estimate for t in tracks]

            track_ms, _, _ = _median_ms(track, repeats, warmup)
            restarts = sum(t.reinitialised for t in tracks)
            per_frame_ms, _, _ = _median_ms(
                lambda clouds=clouds, names=names: estimator.estimate_batch(
                    clouds,
                    names,
                    num_candidates=config.num_candidates,
                    steps=config.steps,
                    generator=generator,
                ),
                repeats,
                warmup,
            )
            default_ms, _, _ = _median_ms(
                lambda clouds=clouds, names=names: estimator.estimate_batch(
                    clouds, names, generator=generator
                ),
                repeats,
                warmup,
            )
            out[count] = {
                "track_ms": track_ms,
                "per_frame_ms": per_frame_ms,
                "default_ms": default_ms,
                "track_fps": 1000.0 / track_ms,
                "restarts": int(restarts),
                "track_samples": [len(t.estimate.samples_T_cam_obj) for t in tracks],
            }
    finally:
        torch.set_num_threads(previous_threads)
    return out
