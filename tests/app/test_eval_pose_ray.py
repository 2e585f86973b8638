"""``flowgrasp eval-pose --backend ray`` on a local 2-CPU Ray instance: the same records and
summary as the one-process run (timings apart), a block at a time on two actors, and a
resumed run that estimates only the blocks whose records are missing."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

ray = pytest.importorskip("ray")

from flowgrasp.eval.eval_pose import EvalPoseConfig, run  # noqa: E402


def _records(path) -> list[dict]:
    """The records by column and index, their timings left out (they differ run to run)."""
    records = [json.loads(line) for line in path.read_text().splitlines()]
    for record in records:
        record.pop("ms")
    return sorted(records, key=lambda r: (r["column"], r["index"]))


def _summary(path) -> dict:
    columns = json.loads(path.read_text())["columns"]
    return {name: {k: v for k, v in c.items() if k != "fps"} for name, c in columns.items()}


@pytest.mark.slow
def test_ray_and_local_backends_give_identical_records(tiny_split, tmp_path, ray_cluster):
    # Two learned columns (the second: the candidates sweep's M=2) in blocks of two over
    # five objects: six blocks, the last one holding object 5 beyond --max-objects.
    cfg = EvalPoseConfig(
        set=str(tiny_split),
        max_objects=5,
        batch_size=2,
        num_candidates=4,
        candidates=(2,),
        steps=2,
        seed=3,
    )
    assert run(replace(cfg, json=tmp_path / "local.json")) == 0
    on_ray = replace(cfg, backend="ray", workers=2, json=tmp_path / "ray.json")
    assert run(on_ray) == 0
    local = _records(tmp_path / "local.records.jsonl")
    assert len(local) == 12 and local == _records(tmp_path / "ray.records.jsonl")
    assert _summary(tmp_path / "local.json") == _summary(tmp_path / "ray.json")
    # Resume: with two blocks' records gone (objects 2, 3 of one column, 4 of the other),
    # a rerun estimates just those blocks again and lands on the same records.
    path = tmp_path / "ray.records.jsonl"
    lines = path.read_text().splitlines()
    first, second = local[0]["column"], local[-1]["column"]
    gone = {(first, 2), (first, 3), (second, 4)}
    kept = [x for x in lines if (json.loads(x)["column"], json.loads(x)["index"]) not in gone]
    assert len(kept) == 9
    path.write_text("\n".join(kept) + "\n")
    assert run(on_ray) == 0
    again = path.read_text().splitlines()
    assert again[:9] == kept and len(again) == 12 and _records(path) == local
    # Nothing missing: nothing estimated, nothing written.
    assert run(on_ray) == 0
    assert path.read_text().splitlines() == again


def test_the_backend_options_are_checked_before_any_work(tiny_split, tmp_path):
    base = dict(set=str(tiny_split), json=tmp_path / "x.json")
    with pytest.raises(ValueError, match="--workers counts Ray actors; it needs --backend ray"):
        EvalPoseConfig(**base, workers=2)
    with pytest.raises(ValueError, match="--device cuda needs --backend local"):
        EvalPoseConfig(**base, backend="ray", device="cuda")
    with pytest.raises(ValueError, match="--ray-address names a Ray cluster"):
        EvalPoseConfig(**base, ray_address="auto")


def test_a_block_that_fails_on_its_actor_is_reported_after_the_others(tiny_split, ray_cluster):
    from pathlib import Path

    from flowgrasp.eval import pose_blocks
    from flowgrasp.eval.eval_pose import _columns, _load_set

    cfg = EvalPoseConfig(set=str(tiny_split), num_candidates=4, steps=2, batch_size=3)
    data = _load_set(Path(tiny_split))
    good, bad = pose_blocks.blocks(_columns(cfg)[0], data, 6, set(), cfg)
    # An estimator no actor can load: that block's job raises there.
    bad = (replace(bad[0], kind="nope"), bad[1])
    written = []
    with pytest.raises(ValueError, match=r"^1 of 2 blocks failed \(first: .+ objects 3-5: ") as err:
        pose_blocks.run_on_ray([bad, good], written.append, address=None, workers=2)
    assert "ValueError: unknown estimator 'nope'" in str(err.value)
    assert sorted(r["index"] for r in written) == [0, 1, 2]  # the good block's records
