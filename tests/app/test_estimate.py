"""`flowgrasp estimate` on captures from files: export -> estimate -> compare with gt.json,
the shipped example, the README's Python quick start, and bad captures."""

from __future__ import annotations

import json
import re
import shutil
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from flowgrasp.cli import main
from flowgrasp.estimate import EstimateConfig, estimate_capture, result_json
from flowgrasp.eval.pose_blocks import _handle_visible
from flowgrasp.export_capture import ExportCaptureConfig
from flowgrasp.export_capture import run as export
from perception.evaluation.metrics import rotation_error
from perception.frames.capture import deproject, read_capture
from perception.symmetry import Symmetry

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "docs" / "examples" / "capture"


def _compare(
    estimated: list[dict], truth: list[dict], capture=None
) -> list[tuple[str, str, float, float]]:
    """For each true object, the estimated object nearest to it: (true category, estimated
    category, rotation error deg, translation error cm)."""
    known = [o for o in estimated if o["T_cam_obj"] is not None]
    out = []
    for t in truth:
        T_true = np.array(t["T_cam_obj"])
        near = min(
            known, key=lambda o: np.linalg.norm(np.array(o["T_cam_obj"])[:3, 3] - T_true[:3, 3])
        )
        T = np.array(near["T_cam_obj"])
        # Scored with the object's own group, which gt.json records; a mug whose handle
        # this view hides is scored as symmetric about z (the NOCS convention).
        group = Symmetry.from_dict(t["symmetry"])
        if capture is not None and t["category"] == "mug":
            points = deproject(capture.depth, capture.intrinsics.K, capture.mask == t["id"])
            points_obj = (points - T_true[:3, 3]) @ T_true[:3, :3]
            if not _handle_visible(points_obj, np.array(t["size"])):
                group = Symmetry.continuous(flip=False)
        rot = np.degrees(rotation_error(T_true[:3, :3], T[:3, :3], group))
        out.append(
            (t["category"], near["category"], rot, 100 * np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
        )
    return out


@pytest.mark.parametrize("seed", [31, 32])
def test_export_then_estimate_matches_the_truth(tmp_path, seed):
    out = tmp_path / "capture"
    export(ExportCaptureConfig(out=out, seed=seed, kind="clutter", num_objects=3))
    truth = json.loads((out / "gt.json").read_text())["objects"]
    capture, result = estimate_capture(EstimateConfig(capture=out))
    payload = result_json(capture, result, samples=False)
    assert payload["instances"] == "segmented (creases)" and payload["categories"] == "predicted"
    seen = [t for t in truth if t["num_points"] >= 200]
    rows = _compare(payload["objects"], seen, read_capture(out))
    assert len(rows) == len(seen) >= 2
    for category, guessed, _, trans in rows:
        assert guessed == category, rows
        assert trans < 2.0, rows
    # The frame, intrinsics and poses round-trip: every rotation is right but for at most
    # one object (the shipped model gets 84% of development mugs within 5 deg).
    assert sum(rot >= 15.0 for _, _, rot, _ in rows) <= 1, rows


def test_the_capture_mask_and_categories_are_used_when_given():
    capture, result = estimate_capture(EstimateConfig(capture=EXAMPLE, use_mask=True))
    payload = result_json(capture, result, samples=True, use_mask=True)
    truth = json.loads((EXAMPLE / "gt.json").read_text())["objects"]
    assert payload["instances"] == "capture mask" and payload["categories"] == "capture"
    assert [o["id"] for o in payload["objects"]] == [t["id"] for t in truth]
    assert [o["category"] for o in payload["objects"]] == [t["category"] for t in truth]
    for o in payload["objects"]:
        assert len(o["samples_T_cam_obj"]) == 50 and len(o["log_likelihoods"]) == 50
        assert np.allclose(np.array(o["T_cam_obj"])[3], [0, 0, 0, 1])


def test_cli_writes_json_and_an_overlay_of_the_capture_size(tmp_path, capsys):
    out, overlay = tmp_path / "est.json", tmp_path / "overlay.png"
    code = main(
        ["estimate", "--capture", str(EXAMPLE), "--json", str(out), "--overlay", str(overlay)]
    )
    assert code == 0
    payload = json.loads(out.read_text())
    assert set(payload) >= {"objects", "timing_ms"}
    for o in payload["objects"]:
        # The example capture has its camera pose: the world-frame centroid and extent too.
        assert set(o) - {"reason"} == {
            "id",
            "category",
            "category_confidence",
            "category_source",
            "T_cam_obj",
            "size",
            "num_points",
            "centroid_cam",
            "extent_cam",
            "centroid_world",
            "extent_world",
        }
        assert ("reason" in o) == (o["T_cam_obj"] is None)
    image = cv2.imread(str(overlay))
    color = cv2.imread(str(EXAMPLE / "color.png"))
    assert image.shape == color.shape and not np.array_equal(image, color)


def test_the_readme_python_quick_start_runs_and_finds_the_example_objects(monkeypatch):
    monkeypatch.chdir(ROOT)  # its paths are the repository's, as a user runs it
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- quickstart -->\n```python\n(.*?)```", text, re.S)
    assert block, "the README's quick start block is missing its <!-- quickstart --> marker"
    namespace: dict = {}
    exec(compile(block.group(1), "README quick start", "exec"), namespace)
    found = Counter(o.category for o in namespace["result"].objects if o.category != "unknown")
    truth = Counter(t["category"] for t in json.loads((EXAMPLE / "gt.json").read_text())["objects"])
    # Every object is found and named; the category head is right on about 96% of objects
    # (eval-category), so one of the four may carry another known category.
    assert found.total() == truth.total()
    assert (found & truth).total() >= truth.total() - 1, (found, truth)


def _bad_capture(tmp_path: Path, *, depth_scale: float | None = None, depth=None) -> Path:
    out = tmp_path / "bad"
    shutil.copytree(EXAMPLE, out)
    for name in ("mask.png", "categories.json", "gt.json"):
        (out / name).unlink()
    meta = json.loads((out / "meta.json").read_text())
    if depth_scale is not None:
        meta["depth_scale"] = depth_scale
    if depth is not None:  # float metres in depth.npy: no scale applies
        meta.pop("depth_scale", None)
    (out / "meta.json").write_text(json.dumps(meta))
    if depth is not None:
        (out / "depth.png").unlink()
        np.save(out / "depth.npy", depth)
    return out


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: p / "nowhere", "nowhere"),
        (lambda p: _bad_capture(p, depth_scale=1.0), "millimetres"),
        (lambda p: _bad_capture(p, depth=np.zeros((240, 320), np.float32)), "zero"),
    ],
    ids=["missing", "millimetres-as-metres", "all-zero-depth"],
)
def test_bad_captures_end_in_one_error_line(tmp_path, capsys, make, message):
    code = main(["estimate", "--capture", str(make(tmp_path))])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and err.startswith("flowgrasp estimate: error:")
    assert message in err.lower(), err


def test_an_empty_table_gives_an_empty_result_with_its_reason(tmp_path, capsys):
    meta = json.loads((EXAMPLE / "meta.json").read_text())
    K = np.array([[meta["fx"], 0, meta["cx"]], [0, meta["fy"], meta["cy"]], [0, 0, 1.0]])
    v, u = np.mgrid[0:240, 0:320]
    # A tilted plane seen from 0.8 m, nothing on it.
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)])
    normal, d = np.array([0.0, -0.6, -0.8]), 0.8
    depth = (d / -(np.tensordot(normal, rays, axes=1))).astype(np.float32)
    out = _bad_capture(tmp_path, depth=depth)
    code = main(["estimate", "--capture", str(out), "--json", str(tmp_path / "e.json")])
    assert code == 0
    payload = json.loads((tmp_path / "e.json").read_text())
    assert payload["objects"] == [] and "nothing above the table" in payload["reason"]


def test_the_view_of_a_capture_holds_every_instance_and_known_pose():
    from flowgrasp.estimate import capture_snapshot

    capture, result = estimate_capture(EstimateConfig(capture=EXAMPLE))
    snapshot = capture_snapshot(capture, result)
    assert [i.id for i in snapshot.instances] == [o.id for o in result.objects]
    known = [o for o in result.objects if o.estimate is not None]
    assert len(snapshot.poses) == len(snapshot.objects) == len(known) >= 4
    for inst, o in zip(snapshot.instances, result.objects):
        assert inst.category == o.category and len(inst.points_world) == o.num_points


def _example_with(tmp_path, categories: dict | None = None, mask_edit=None) -> Path:
    out = tmp_path / "capture"
    shutil.copytree(EXAMPLE, out)
    if categories is not None:
        (out / "categories.json").write_text(json.dumps(categories))
    if mask_edit is not None:
        mask = cv2.imread(str(out / "mask.png"), cv2.IMREAD_UNCHANGED)
        mask_edit(mask)
        cv2.imwrite(str(out / "mask.png"), mask)
    return out


def test_capitalised_categories_name_the_category(tmp_path):
    names = json.loads((EXAMPLE / "categories.json").read_text())
    shouted = {k: v.upper() for k, v in names.items()}
    capture, result = estimate_capture(
        EstimateConfig(capture=_example_with(tmp_path, shouted), use_mask=True)
    )
    assert [o.category for o in result.objects] == list(names.values())
    assert all(o.estimate is not None for o in result.objects)


def test_a_category_the_model_does_not_know_is_refused_with_the_file(tmp_path, capsys):
    names = json.loads((EXAMPLE / "categories.json").read_text())
    first = next(iter(names))
    path = _example_with(tmp_path, {**names, first: "teapot"})
    assert main(["estimate", "--capture", str(path), "--use-mask"]) == 2
    err = capsys.readouterr().err
    assert "categories.json: instance" in err and "'teapot', a category this model does not" in err


def test_each_object_says_where_its_category_came_from(tmp_path):
    names = json.loads((EXAMPLE / "categories.json").read_text())
    first = next(iter(names))
    capture, result = estimate_capture(
        EstimateConfig(capture=_example_with(tmp_path, {first: names[first]}), use_mask=True)
    )
    payload = result_json(capture, result, samples=False, use_mask=True)
    sources = {o["id"]: o["category_source"] for o in payload["objects"]}
    assert sources.pop(int(first)) == "given" and set(sources.values()) == {"predicted"}
    assert payload["categories"] == f"capture for 1, predicted for {len(sources)}"


def test_every_instance_has_a_place_and_a_reason_when_it_has_no_pose(tmp_path):
    # One instance cut to 5 pixels: no pose, but its centroid, extent and why.
    names = json.loads((EXAMPLE / "categories.json").read_text())
    small = int(next(iter(names)))

    def shrink(mask):
        ys, xs = np.nonzero(mask == small)
        mask[mask == small] = 0
        mask[ys[:5], xs[:5]] = small

    capture, result = estimate_capture(
        EstimateConfig(capture=_example_with(tmp_path, {}, mask_edit=shrink), use_mask=True)
    )
    payload = result_json(capture, result, samples=False, use_mask=True)
    tiny = next(o for o in payload["objects"] if o["id"] == small)
    assert tiny["T_cam_obj"] is None and "valid depth point(s); a pose needs 32" in tiny["reason"]
    for o in payload["objects"]:
        points = deproject(capture.depth, capture.intrinsics.K, result.labels == o["id"])
        np.testing.assert_allclose(o["centroid_cam"], points.mean(0), atol=1e-4)
        np.testing.assert_allclose(o["extent_cam"], np.ptp(points, axis=0), atol=1e-4)
        world = points @ capture.T_world_cam[:3, :3].T + capture.T_world_cam[:3, 3]
        np.testing.assert_allclose(o["centroid_world"], world.mean(0), atol=1e-4)


_BLOCK_PYBULLET = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "pybullet":
            raise ImportError("pybullet is not installed here")
sys.meta_path.insert(0, _Block())
from flowgrasp.cli import main
code = main(sys.argv[1:])
assert "pybullet" not in sys.modules
sys.exit(code)
"""


def test_estimate_runs_without_pybullet(tmp_path):
    # A camera-only command: it imported PyBullet through the pipeline's checkpoint path.
    import subprocess
    import sys

    out = tmp_path / "est.json"
    argv = ["estimate", "--capture", str(EXAMPLE), "--json", str(out)]
    done = subprocess.run(
        [sys.executable, "-c", _BLOCK_PYBULLET, *argv], capture_output=True, text=True, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr
    # Segmented (the capture's mask is not read by default): its four objects, and the
    # robot's hand, which the capture does not mask, as an unknown instance.
    found = json.loads(out.read_text())["objects"]
    assert len([o for o in found if o["category"] != "unknown"]) == 4
    assert len(found) <= 5
