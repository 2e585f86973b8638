"""The latency benchmark returns its figures (timings themselves are not asserted)."""

from __future__ import annotations

import torch

from perception.bench import bench_estimator


def test_bench_estimator_reports_every_case(tiny_estimator):
    threads = torch.get_num_threads()
    result = bench_estimator(
        tiny_estimator,
        candidates=(2, 3),
        batch_objects=2,
        batch_candidates=3,
        repeats=1,
        warmup=0,
        num_threads=1,
    )
    assert set(result["single_ms"]) == {2, 3}
    assert all(v > 0 for v in result["single_ms"].values())
    assert result["batch_ms"] > 0 and result["batch_objects"] == 2
    assert result["batch_per_object_ms"] == result["batch_ms"] / 2
    assert torch.get_num_threads() == threads


def test_bench_without_likelihood_falls_back_to_clustering(tiny_estimator):
    # Fusion by likelihood needs likelihoods; 'none' must still run (the ablation row).
    result = bench_estimator(
        tiny_estimator,
        candidates=(3,),
        batch_objects=1,
        batch_candidates=3,
        likelihood="none",
        repeats=1,
        warmup=0,
        num_threads=1,
    )
    assert result["likelihood"] == "none" and result["single_ms"][3] > 0
    assert result["single_cpu_ms"][3] > 0 and result["batch_cpu_ms"] > 0
