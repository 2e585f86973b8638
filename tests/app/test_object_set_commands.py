"""The user's own objects in every command: one small object-set YAML (a can and a box, the
box's file turned by ``rotation_deg``) through pick, eval-pose, eval-grasp, datagen and the
view's scene builder; records of another set are refused by their fingerprint."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from envs.object_sets import load_object_set, object_set_sha256
from envs.shards import read_split
from flowgrasp.cli import main

SET_YAML = """\
objects:
  - mesh: meshes/can.stl
    category: can
    scale: 1.0
    name: soup
    mass: {can_mass}
  - mesh: meshes/box.obj
    category: box
    scale: 1.0
    rotation_deg: [0, 0, 90]   # the file's long side (y) onto x, as a box's frame has it
    name: tea
"""
ORACLE = ["--planner", "oracle", "--estimator", "oracle", "--perception", "oracle"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    """meshes/can.stl (6.6 x 11 cm) and meshes/box.obj (6 x 12 x 4 cm, long along y)."""
    root = tmp_path_factory.mktemp("own_objects")
    (root / "meshes").mkdir()
    can = trimesh.creation.cylinder(radius=0.033, height=0.11, sections=32)
    can.export(root / "meshes" / "can.stl")
    trimesh.creation.box(extents=(0.06, 0.12, 0.04)).export(root / "meshes" / "box.obj")
    return root


def _set(folder, name="set.yaml", can_mass=0.3):
    path = folder / name
    path.write_text(SET_YAML.format(can_mass=can_mass))
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A private mesh cache (``--cache-dir``) for this module's commands."""
    return tmp_path_factory.mktemp("own_cache")


def _one_error_line(err: str) -> str:
    lines = [line for line in err.replace("\r", "\n").splitlines() if line and "%|" not in line]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_pick_places_the_sets_objects_and_records_their_truth(folder, cache, tmp_path, capsys):
    out = tmp_path / "pick.json"
    argv = ["pick", "--object-set", str(_set(folder)), "--seed", "2", "--json", str(out)]
    assert main([*argv, "--perception", "oracle", "--cache-dir", str(cache)]) == 0
    assert "2 object(s)" in capsys.readouterr().out
    record = json.loads(out.read_text())
    assert record["placed"] == 2 and record["attempts"]
    assert {a["category"] for a in record["attempts"]} <= {"can", "box"}
    # The set's meshes were decomposed into the cache named on the command line.
    assert {p.name.split("_")[1] for p in cache.glob("mesh_*")} == {"can", "box"}


def test_eval_pose_renders_the_set_once_and_scores_it_per_category(folder, cache, tmp_path, capsys):
    out = tmp_path / "pose.json"
    argv = ["eval-pose", "--object-set", str(_set(folder)), "--set", "dev_clean"]
    argv += ["--object-set-samples", "6", "--num-candidates", "10", "--steps", "4"]
    argv += ["--cache-dir", str(cache), "--json", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "rendering 6 objects of object set" in printed and "'dev_clean'" in printed
    report = json.loads(out.read_text())
    assert report["set"] == "set_dev_clean" and report["num_objects"] == 6
    assert set(report["per_category"]) == {"can", "box"}
    assert sum(c["num_objects"] for c in report["per_category"].values()) == 6
    (split,) = (cache / "pose_sets").iterdir()
    manifest, arrays = read_split(split)
    instances = load_object_set(_set(folder), cache_dir=cache)
    assert manifest["object_set"]["sha256"] == object_set_sha256(instances)
    assert manifest["seed"] == 2000 and manifest["options"]["depth_noise"] is False  # dev_clean
    records = out.with_suffix(".records.jsonl").read_text().splitlines()
    # A rerun reads the rendered set and the records: nothing is rendered or estimated again.
    assert main(argv) == 0
    assert "rendering" not in capsys.readouterr().out
    assert out.with_suffix(".records.jsonl").read_text().splitlines() == records
    # Another set (a heavier can) is another render, and its records are not these.
    heavier = [*argv[:2], str(_set(folder, "heavier.yaml", can_mass=0.5)), *argv[3:]]
    assert main(heavier) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "was made with other settings (set_sha256:" in line
    assert len(list((cache / "pose_sets").iterdir())) == 2


def test_eval_grasp_cycles_through_the_set_and_fingerprints_it(folder, cache, tmp_path, capsys):
    out = tmp_path / "grasp.json"
    argv = ["eval-grasp", "--object-set", str(_set(folder)), "--episodes", "2"]
    argv += ["--workers", "1", "--cache-dir", str(cache), "--json", str(out), *ORACLE]
    assert main(argv) == 0
    records = [json.loads(line) for line in out.with_suffix(".records.jsonl").open()]
    assert [r["set_objects"] for r in records] == [["soup"], ["tea"]]
    assert [r["attempts"][0]["category"] for r in records] == ["can", "box"]
    digest = object_set_sha256(load_object_set(_set(folder), cache_dir=cache))
    assert {r["fingerprint"]["object_set_sha256"] for r in records} == {digest}
    assert all("categories" not in r["fingerprint"] for r in records)
    report = json.loads(out.read_text())
    assert set(report["per_category"]) == {"can", "box"} and report["attempts"] == 2
    assert report["object_set"]["sha256"] == digest
    capsys.readouterr()
    heavier = [*argv[:2], str(_set(folder, "heavier.yaml", can_mass=0.5)), *argv[3:]]
    assert main(heavier) == 2
    assert "object_set_sha256:" in _one_error_line(capsys.readouterr().err)


def test_clutter_rounds_draw_the_episodes_objects_by_its_seed():
    from flowgrasp.eval.eval_grasp import EvalGraspConfig, set_indices

    cfg = EvalGraspConfig(scene="clutter", objects=3, seed=40)
    rounds = [set_indices(cfg, k, 5) for k in range(20)]
    assert all(len(set(r)) == 3 for r in rounds)  # distinct: the set holds enough
    assert len(set(rounds)) > 1 and rounds == [set_indices(cfg, k, 5) for k in range(20)]
    single = EvalGraspConfig(scene="single")
    assert [set_indices(single, k, 3) for k in range(4)] == [(0,), (1,), (2,), (0,)]


def test_datagen_writes_shards_of_the_sets_objects(folder, cache, tmp_path):
    out = tmp_path / "mine"
    argv = ["datagen", "--object-set", str(_set(folder)), "--num", "12", "--out", str(out)]
    argv += ["--workers", "1", "--views-per-scene", "2", "--cache-dir", str(cache)]
    assert main(argv) == 0
    manifest, arrays = read_split(out)
    assert manifest["categories"] == ["can", "box"]
    instances = load_object_set(_set(folder), cache_dir=cache)
    assert manifest["object_set"]["sha256"] == object_set_sha256(instances)
    sizes = {i.category: i.size for i in instances}
    np.testing.assert_allclose(sizes["box"], [0.12, 0.06, 0.04], atol=1e-9)  # rotation_deg
    names = np.array(manifest["categories"])[arrays["category"]]
    assert set(names) == {"can", "box"}
    for name, size in zip(names, arrays["size"]):
        np.testing.assert_allclose(size, sizes[name], atol=1e-6)
    # Each object keeps its category's group (neither declares its own).
    np.testing.assert_array_equal(arrays["symmetry"], arrays["category"])


def test_the_view_builds_its_scenes_from_the_set(folder, cache):
    from flowgrasp.pick_controller import make_controller
    from flowgrasp.view.config import ViewConfig

    cfg = ViewConfig(object_set=_set(folder), perception="oracle", objects=2, cache_dir=cache)
    controller = make_controller(cfg)
    try:
        assert controller.categories == ("can", "box")
        keys = {i.key for i in load_object_set(_set(folder), cache_dir=cache)}
        controller.new_scene(seed=3, category=None, num_objects=2)
        assert {o.instance.key for o in controller.scene.objects} == keys
        controller.new_scene(seed=3, category="box", num_objects=2)
        assert [o.category for o in controller.scene.objects] == ["box"]
        with pytest.raises(ValueError, match="the object set holds no 'mug'"):
            controller.new_scene(seed=3, category="mug", num_objects=1)
    finally:
        controller.pipeline.scene.close()
