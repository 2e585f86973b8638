"""Fixtures of the app tests."""

from __future__ import annotations

import pytest

from envs import datagen


@pytest.fixture(scope="module")
def tiny_split(tmp_path_factory):
    """A 6-object test split (single objects, exact depth), rendered once per module (a
    module may change its copy)."""
    out = tmp_path_factory.mktemp("pose") / "split"
    datagen.run(
        datagen.DatagenConfig(
            out=out,
            num=6,
            seed=5,
            split="test",
            clutter_fraction=0.0,
            views_per_scene=1,
            depth_noise=False,
            num_instances=5,
        )
    )
    return out


@pytest.fixture(scope="module")
def capture_sequence(tmp_path_factory):
    """``flowgrasp export-capture --sequence``: 4 frames of two cups and a box on a
    turntable turning 8 degrees a frame (its settings are in its meta.json's provenance),
    once per module."""
    from flowgrasp import cli

    out = tmp_path_factory.mktemp("sequence") / "seq"
    argv = f"export-capture --seed 4 --num-objects 3 --out {out}"
    argv += " --sequence 4 --sequence-kind turntable --rate 8"
    assert cli.main(argv.split()) == 0
    return out


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray instance of two CPUs (two actors) for a module's tests (skipped where
    the optional extra is not installed)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()
