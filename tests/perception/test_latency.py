"""The estimator's latency benchmark (``perception.evaluation.latency``) times the work it names
(timings themselves are never asserted: the machine is shared). Each row must report what
its timed call produced."""

from __future__ import annotations

import math

import pytest
import torch

from perception.evaluation.latency import bench_estimator, bench_tracking
from perception.tracking import TrackConfig

SMALL = {"batch_objects": 2, "batch_candidates": 3, "repeats": 1, "warmup": 0, "num_threads": 1}


def test_bench_estimator_times_every_configured_row(tiny_estimator):
    threads = torch.get_num_threads()
    result = bench_estimator(tiny_estimator, candidates=(2, 5, 3), **SMALL)
    # One row per configured candidate count, in order, each timing a call that drew
    # exactly that many candidates (an estimator ignoring num_candidates would show here).
    assert list(result["single_ms"]) == list(result["single_cpu_ms"]) == [2, 5, 3]
    assert {m: out["samples"] for m, out in result["single_output"].items()} == {
        2: [2],
        5: [5],
        3: [3],
    }
    assert result["batch_output"]["samples"] == [3, 3]
    assert result["batch_objects"] == 2 and result["batch_candidates"] == 3
    assert all(out["finite_likelihoods"] for out in result["single_output"].values())
    assert result["batch_output"]["finite_likelihoods"]
    assert all(math.isfinite(v) for v in result["single_ms"].values())
    assert result["batch_per_object_ms"] == pytest.approx(result["batch_ms"] / 2)
    assert result["likelihood"] == "hutchinson" and result["num_threads"] == 1
    assert torch.get_num_threads() == threads


def test_bench_without_likelihood_times_a_call_without_likelihoods(tiny_estimator):
    # The 'none' ablation row must really skip the likelihood (and so fall back from
    # likelihood fusion to clustering), or its timing says nothing.
    none = bench_estimator(tiny_estimator, candidates=(3,), likelihood="none", **SMALL)
    assert none["likelihood"] == "none"
    assert not none["single_output"][3]["finite_likelihoods"]
    assert not none["batch_output"]["finite_likelihoods"]
    assert none["single_output"][3]["samples"] == [3]
    exact = bench_estimator(tiny_estimator, candidates=(3,), likelihood="exact", **SMALL)
    assert exact["single_output"][3]["finite_likelihoods"]


def test_bench_needs_a_timed_repeat(tiny_estimator):
    with pytest.raises(ValueError, match="repeats must be >= 1"):
        bench_estimator(tiny_estimator, candidates=(2,), **{**SMALL, "repeats": 0})


def test_bench_tracking_times_a_tracked_frame_beside_estimation_from_noise(tiny_estimator):
    config = TrackConfig(num_candidates=4, steps=1, min_inlier_share=0.0)
    result = bench_tracking(
        tiny_estimator, objects=(1, 3), config=config, repeats=1, warmup=0, num_threads=1
    )
    assert result["candidates"] == 4 and result["steps"] == 1
    for count in (1, 3):
        row = result[count]
        # Nothing was lost (no points test), so the timed call tracked every object.
        assert row["restarts"] == 0 and row["track_samples"] == [4] * count
        assert row["track_fps"] == pytest.approx(1000.0 / row["track_ms"])
