"""``flowgrasp datagen --backend ray`` on a local 2-CPU Ray instance: the same shards and
manifest as the local renderer for the same seed, every shard written by the driver from
the arrays its actor sent back, and a shard that fails stops the run in one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from envs.camera import ViewpointSampler  # noqa: E402
from envs.shards import SHARD_ARRAYS, read_shard, shard_file  # noqa: E402
from flowgrasp import datagen  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    """A local Ray instance of two CPUs (two actors) for this module's tests."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _config(out, **overrides) -> datagen.DatagenCommandConfig:
    options = dict(
        out=out,
        num=20,
        seed=11,
        split="test",
        shard_size=7,
        views_per_scene=2,
        num_instances=5,
        occlusion_fraction=0.5,
    )
    return datagen.DatagenCommandConfig(**{**options, **overrides})


def _manifest(out) -> dict:
    manifest = json.loads((out / "manifest.json").read_text())
    for option in ("out", "workers"):  # where it went and how many workers: not the data
        manifest["options"].pop(option)
    return manifest


@pytest.mark.slow
def test_ray_and_local_backends_write_the_same_split(tmp_path, cluster):
    assert datagen.run(_config(tmp_path / "local", workers=1)) == 0
    assert datagen.run(_config(tmp_path / "ray", workers=2, backend="ray")) == 0
    local, on_ray = _manifest(tmp_path / "local"), _manifest(tmp_path / "ray")
    assert local == on_ray and [s["num_objects"] for s in local["shards"]] == [7, 7, 6]
    assert "backend" not in local["options"]  # the manifest records the rendering alone
    for k in range(3):
        a = read_shard(tmp_path / "local" / shard_file(k), 1024)
        b = read_shard(tmp_path / "ray" / shard_file(k), 1024)
        assert set(a) == set(SHARD_ARRAYS)
        for name in SHARD_ARRAYS:
            np.testing.assert_array_equal(a[name], b[name], err_msg=f"shard {k} {name}")
            assert a[name].dtype == b[name].dtype
    # Another seed gives other shards: the equality above is not that of empty content.
    assert datagen.run(_config(tmp_path / "other", seed=12)) == 0
    other = read_shard(tmp_path / "other" / shard_file(0), 1024)["points_cam"]
    ray_0 = read_shard(tmp_path / "ray" / shard_file(0), 1024)["points_cam"]
    assert not np.array_equal(other, ray_0)


def test_a_shard_that_fails_on_its_actor_stops_the_run_in_one_line(tmp_path, cluster):
    # Viewpoints that look away from the table: no view ever holds an object.
    away = ViewpointSampler(target=(10.0, 10.0, 0.05))
    cfg = _config(tmp_path / "d", num=3, shard_size=3, backend="ray", viewpoints=away)
    with pytest.raises(ValueError, match=r"^shard 0 failed: NothingVisibleError: 20 scenes"):
        datagen.run(cfg)
    assert not (tmp_path / "d" / "manifest.json").exists()


def test_the_backend_options_are_checked_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="--ray-address names a Ray cluster; it needs --backend"):
        _config(tmp_path / "d", ray_address="auto")
    with pytest.raises(ValueError, match="unknown backend 'slurm'"):
        _config(tmp_path / "d", backend="slurm")
