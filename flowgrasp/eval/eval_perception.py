"""`flowgrasp eval-perception`: segmentation, categories and poses from rendered frames.

Each frame is a seeded scene of test objects (``--scene single``, ``clutter``, ``packed`` or
``pile``) seen from the pick's first viewpoint with the depth noise model. On that one
frame it runs the predicted perception (segmentation of the frame, the category head) and
the oracle perception (the simulator's masks and categories), then the same estimator, and
records:

- segmentation against the true instance masks (``perception.evaluation.segmentation_metrics``):
  per-object mask IoU, precision / recall at IoU >= 0.5, over- and under-segmentation;
- categories of the predicted instances that match an object: accuracy, the confusion
  matrix (``unknown`` included), the confidence;
- poses of every visible object (>= 50 valid pixels) under both perceptions, side by side
  on the same frames: 5deg2cm and 10deg5cm, an object the predicted perception missed, or
  called unknown, counting as a miss; the difference with a paired 95% interval.

Records are appended per frame to ``OUT.records.jsonl`` with the run's fingerprint, so an
interrupted run resumes and a rerun with other settings refuses (``--overwrite``).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from envs.colour_sensor import ColourNoiseName
from envs.heldout import seed_range_name
from envs.placement import MAX_OBJECTS, SCENE_KINDS
from envs.sensor import sensor_fingerprint
from envs.touching import touching_pairs
from flowgrasp.eval import fingerprint
from flowgrasp.eval.reports import append_records, read_records
from flowgrasp.eval.stats import paired_rate_difference, wilson
from flowgrasp.eval.truth import pose_error, true_T_cam_obj
from flowgrasp.options import (
    SceneOptions,
    check_output_file,
    check_seed,
)
from flowgrasp.perceivers import UNKNOWN
from flowgrasp.pipeline import Pipeline, PipelineConfig, scene_instances
from perception.evaluation.segmentation_metrics import aggregate

PERCEPTIONS = ("predicted", "oracle")
THRESHOLDS = {"5deg2cm": (5.0, 2.0), "10deg5cm": (10.0, 5.0)}
"""Pose metric name -> (degrees, centimetres)."""
PERCEPTION_SCENES = (*SCENE_KINDS, "touching")
"""The scene kinds of the pick, and the touching pairs (``envs.touching``)."""
MIN_PIXELS = 50
"""A true object with fewer valid depth pixels in the frame is not counted as visible."""


@dataclass(frozen=True)
class EvalPerceptionConfig(SceneOptions):
    """Options of `flowgrasp eval-perception`: the estimator's, segmenter's and scene's
    (``flowgrasp.options.SceneOptions``; the segmenter is the predicted column's, and every
    grouping is scored on each frame) and these."""

    scene: str = "clutter"
    """'single' (one object a frame), or ``objects`` objects a frame: 'clutter' (apart),
    'packed' (upright and tight) or 'pile' (dropped in a heap); or 'touching' (two pairs
    of same-coloured objects in contact, side by side 0-5 mm apart or stacked:
    ``envs.touching``; ``objects`` does not apply)."""
    frames: int = 100
    """Frames (scenes) to evaluate."""
    objects: int = 5
    """Objects of a multi-object scene (2 to 8)."""
    seed: int = 0
    """Frame k is the scene of episode seed ``seed + k`` (published figures: 1,000,000+)."""
    colour_noise: ColourNoiseName = "none"
    """The colour camera's noise on every frame (``envs.colour_sensor``): 'none', 'indoor'
    or 'dim', or a constant Gaussian noise of 2, 4 or 8 levels ('sigma2', 'sigma4',
    'sigma8')."""
    json: Path | None = None
    """Summary file; default runs/eval_perception/SCENE.json (records and table beside it)."""
    overwrite: bool = False
    """Discard the records and summary already at that place and start afresh."""

    def __post_init__(self) -> None:
        if self.frames < 1 or self.num_candidates < 1:
            raise ValueError("--frames and --num-candidates must be at least 1")
        super().__post_init__()
        check_seed(self.seed, span=self.frames)
        if self.scene not in PERCEPTION_SCENES:
            raise ValueError(f"unknown scene {self.scene!r}; expected one of {PERCEPTION_SCENES}")
        if not 2 <= self.objects <= MAX_OBJECTS:
            raise ValueError(
                f"objects must be 2 to {MAX_OBJECTS} (a multi-object scene), got {self.objects}"
            )
        if self.json is not None and Path(self.json).is_dir():
            raise ValueError(f"--json {self.json} is a directory; name the summary file")
        check_output_file(self.json, flag="--json")


def run_fingerprint(cfg: EvalPerceptionConfig) -> dict:
    """Every setting that decides a frame's record (the colour noise only when there is
    some, so records of exact renders keep their fingerprint)."""
    colour = {} if cfg.colour_noise == "none" else {"colour_noise": cfg.colour_noise}
    camera = {} if cfg.camera == "ideal" else {"camera": cfg.camera}
    segmenter = {} if cfg.segmenter == "colour" else {"segmenter": cfg.segmenter}
    return {
        **colour,
        **camera,
        **segmenter,
        "scene": cfg.scene,
        "objects": {"single": 1, "touching": 4}.get(cfg.scene, cfg.objects),
        "seed": cfg.seed,
        "num_candidates": cfg.num_candidates,
        "checkpoint_sha256": fingerprint.checkpoint_sha256(cfg.checkpoint),
        "category_head_sha256": fingerprint.category_head_sha256(cfg.checkpoint),
        # Every frame is segmented by every grouping, the learned ones among them.
        "boundary_sha256": fingerprint.boundary_sha256(),
        "centres_sha256": fingerprint.centres_sha256(),
        "depth_noise": True,
        "sensor": sensor_fingerprint(PipelineConfig().sensor),
        "min_pixels": MIN_PIXELS,
    }


def evaluate_frame(pipelines: dict[str, Pipeline], cfg: EvalPerceptionConfig, seed: int) -> dict:
    """The record of the frame of episode ``seed`` under every perception."""
    from perception.evaluation.segmentation_metrics import instance_metrics

    first = pipelines[PERCEPTIONS[0]]
    kind = cfg.scene
    pairs = []
    if kind == "touching":
        scene = first.new_scene(seed, kind="single", instances=[])
        instances = scene_instances(seed, kind="clutter", num_objects=4, category=None)
        pairs = touching_pairs(scene, instances, np.random.default_rng([seed, 29]))
    else:
        scene = first.new_scene(seed, kind=kind, num_objects=cfg.objects)
    rng = np.random.default_rng([seed, 13, 0])
    rgbd = first.observe(scene, first.camera_pose(seed, 0), rng)
    truth_labels = np.zeros(rgbd.depth.shape, dtype=np.int32)
    visible = []
    for k, obj in enumerate(scene.objects, start=1):
        # The truth is every pixel the object shows, depth dropouts included (the predicted
        # labels fill them in too); it counts as visible with enough valid depth.
        mask = rgbd.seg == obj.body_id
        truth_labels[mask] = k
        if int((mask & (rgbd.depth > 0)).sum()) >= MIN_PIXELS:
            visible.append(obj.body_id)
    record = {"seed": seed, "scene": kind, "objects": []}
    per_body: dict[int, dict] = {
        b: {"category": scene.object(b).category, "pixels": int((rgbd.seg == b).sum())}
        for b in visible
    }
    draw = int(rng.integers(2**31))
    for name in PERCEPTIONS:
        pipeline = pipelines[name]
        perceived = pipeline.perceive_frame(scene, rgbd, torch.Generator().manual_seed(draw))
        record[f"timing_ms_{name}"] = perceived.timing_ms
        if name == "predicted":
            record["segmentation"] = _jsonable(
                instance_metrics(perceived.found.labels, truth_labels)
            )
            by = _every_segmenter(rgbd, perceived.found.ignore, truth_labels)
            labels_by = {grouping: entry.pop("labels") for grouping, entry in by.items()}
            record["segmentation_by"] = by
            if kind == "touching":
                record["pairs"] = _pairs_merged(
                    perceived.found.labels, rgbd.seg, pairs, visible, labels_by
                )
            record["instances_found"] = len(perceived.objects)
            record["unmatched_instances"] = sum(o.body_id is None for o in perceived.objects)
        for o in perceived.objects:
            if o.body_id not in per_body:
                continue
            entry = {"category": o.category, "confidence": o.instance.confidence}
            if o.estimate is not None:
                T_true = true_T_cam_obj(scene, o.body_id, rgbd.T_world_cam)
                entry["rot_err_deg"], entry["trans_err_cm"] = pose_error(
                    o.estimate, T_true, scene.object(o.body_id).symmetry
                )
            per_body[o.body_id][name] = entry
    record["objects"] = list(per_body.values())
    return record


def _pairs_merged(labels, seg, pairs, visible, labels_by: dict) -> dict:
    """For the touching pairs both of whose objects are visible: how many, and how many the
    predicted segmentation (and each segmenter's ``labels_by``) took as one instance (one
    label holding the most of both objects' pixels)."""
    shown = [(a, b) for a, b in pairs if a in visible and b in visible]
    out = {"pairs": len(shown), "merged": sum(_one(labels, seg, a, b) for a, b in shown)}
    for grouping, by in labels_by.items():
        out[f"merged_{grouping}"] = sum(_one(by, seg, a, b) for a, b in shown)
    return out


def _one(labels: np.ndarray, seg: np.ndarray, a: int, b: int) -> bool:
    def main(body: int) -> int:
        ids, counts = np.unique(labels[seg == body], return_counts=True)
        keep = ids > 0
        return int(ids[keep][np.argmax(counts[keep])]) if keep.any() else 0

    first = main(a)
    return first > 0 and first == main(b)


def _every_segmenter(rgbd, ignore: np.ndarray, truth_labels: np.ndarray) -> dict:
    """Segmentation metrics, time and (H, W) labels (under "labels", which the caller drops
    before recording) of every grouping (``SegmentationConfig.grouping``) on the frame,
    side by side (the predicted column's own is among them)."""
    import time

    from perception.evaluation.segmentation_metrics import instance_metrics
    from perception.frames.segmentation import GROUPINGS, SegmentationConfig, segment

    out = {}
    # The predicted column's own grouping is run again here, so that every grouping's time
    # is taken the same way on the same frame.
    for grouping in GROUPINGS:
        tick = time.perf_counter()
        seg = segment(
            rgbd.rgb,
            rgbd.depth,
            rgbd.intrinsics.K,
            T_world_cam=rgbd.T_world_cam,
            ignore=ignore,
            config=SegmentationConfig(grouping=grouping),
        )
        ms = 1e3 * (time.perf_counter() - tick)
        out[grouping] = {
            **_jsonable(instance_metrics(seg.labels, truth_labels)),
            "ms": ms,
            "labels": seg.labels,
        }
    return out


def summarise(records: list[dict]) -> dict:
    """The report of a run from its frame records."""

    objects = [o for r in records for o in r["objects"]]
    report: dict = {
        "frames": len(records),
        "seeds": _seed_span(records),
        "objects_visible": len(objects),
        "segmentation": aggregate([r["segmentation"] for r in records]),
        "segmentation_by": _by_segmenter(records),
        **_touching(records),
        "categories": _categories(objects),
        "poses": {},
        "timing_ms": {
            name: {
                stage: float(np.median([r[f"timing_ms_{name}"][stage] for r in records]))
                for stage in records[0][f"timing_ms_{name}"]
            }
            for name in PERCEPTIONS
        }
        if records
        else {},
    }
    for metric, (deg, cm) in THRESHOLDS.items():
        hits = {name: [] for name in PERCEPTIONS}
        for r in records:
            for name in PERCEPTIONS:
                hits[name].append(sum(_hit(o.get(name), deg, cm) for o in r["objects"]))
        trials = [len(r["objects"]) for r in records]
        entry = {}
        for name in PERCEPTIONS:
            ok = int(sum(hits[name]))
            entry[name] = {
                "rate": 100 * ok / max(len(objects), 1),
                "ci95": wilson(ok, len(objects)),
            }
        entry["predicted_minus_oracle"] = paired_rate_difference(
            hits["predicted"], trials, hits["oracle"], trials
        )
        report["poses"][metric] = entry
    return report


def _touching(records: list[dict]) -> dict:
    """Touching frames: the pairs both of whose objects were visible and the share of them
    each segmentation merged into one instance, with its 95% interval."""
    if not records or "pairs" not in records[0]:
        return {}
    total = sum(r["pairs"]["pairs"] for r in records)
    out = {"pairs": total}
    for key in [k for k in records[0]["pairs"] if k.startswith("merged")]:
        # A grouping added since some frames were recorded is reported on none of them.
        if any(key not in r["pairs"] for r in records):
            continue
        merged = sum(r["pairs"][key] for r in records)
        out[key] = {
            "count": merged,
            "rate": 100 * merged / max(total, 1),
            "ci95": wilson(merged, total),
        }
        if key != "merged" and total:
            # Against the predicted column's own segmenter on the same pairs, frames resampled.
            trials = [r["pairs"]["pairs"] for r in records]
            out[key]["minus_predicted"] = paired_rate_difference(
                [r["pairs"][key] for r in records],
                trials,
                [r["pairs"]["merged"] for r in records],
                trials,
            )
    return {"touching_pairs": out}


def _by_segmenter(records: list[dict]) -> dict:
    """Each grouping's segmentation over the frames that record it (every frame's record
    made since the side-by-side was added)."""
    groupings = records[0].get("segmentation_by", {}) if records else {}
    out = {}
    for grouping in groupings:
        frames = [
            r["segmentation_by"][grouping]
            for r in records
            if grouping in r.get("segmentation_by", {})
        ]
        if len(frames) == len(records):
            out[grouping] = {
                **aggregate(frames),
                "median_ms": float(np.median([f["ms"] for f in frames])),
            }
    return out


def _hit(entry: dict | None, deg: float, cm: float) -> bool:
    return (
        entry is not None
        and entry.get("rot_err_deg") is not None
        and entry["rot_err_deg"] < deg
        and entry["trans_err_cm"] < cm
    )


def _categories(objects: list[dict]) -> dict:
    """Accuracy and confusion of the predicted categories over the visible objects; an
    object the segmentation missed is counted apart ('missed'), not as a wrong category."""
    found = [o for o in objects if "predicted" in o]
    confusion: dict[str, Counter] = {}
    for o in found:
        confusion.setdefault(o["category"], Counter())[o["predicted"]["category"]] += 1
    correct = sum(o["predicted"]["category"] == o["category"] for o in found)
    unknown = sum(o["predicted"]["category"] == UNKNOWN for o in found)
    return {
        "matched": len(found),
        "missed": len(objects) - len(found),
        "accuracy": 100 * correct / max(len(found), 1),
        "accuracy_ci95": wilson(correct, len(found)),
        "unknown_rate": 100 * unknown / max(len(found), 1),
        "confusion": {t: dict(c) for t, c in sorted(confusion.items())},
    }


def _seed_span(records: list[dict]) -> dict:
    seeds = [r["seed"] for r in records]
    if not seeds:
        return {"range": "none", "first": None, "last": None}
    return {"range": seed_range_name(seeds), "first": min(seeds), "last": max(seeds)}


def _jsonable(value):
    return json.loads(json.dumps(value, default=lambda x: np.asarray(x).tolist()))


def run(cfg: EvalPerceptionConfig) -> int:
    out_json = cfg.json or Path("runs/eval_perception") / f"{cfg.scene}.json"
    out_json.parent.mkdir(parents=True, exist_ok=True)
    records_path = out_json.with_suffix(".records.jsonl")
    if cfg.overwrite:
        fingerprint.discard(records_path, out_json, out_json.with_suffix(".md"))
    fp = run_fingerprint(cfg)
    records = read_records(records_path)
    fingerprint.check_resume(
        records, column=cfg.scene, fingerprint=fp, path=records_path, key="scene"
    )
    torch.set_num_threads(1)
    pipelines = {
        name: Pipeline(
            PipelineConfig(
                perception=name,
                checkpoint=cfg.checkpoint,
                num_candidates=cfg.num_candidates,
                colour_noise=cfg.colour_noise,
                camera=cfg.camera,
                segmenter=cfg.segmenter,
                cache_dir=cfg.cache_dir,
            )
        )
        for name in PERCEPTIONS
    }
    # Both columns share one scene (the first pipeline's) and one estimator.
    pipelines["oracle"]._estimator = pipelines["predicted"].estimator
    done = {r["seed"] for r in records}
    seeds = [cfg.seed + k for k in range(cfg.frames)]
    try:
        with append_records(records_path) as sink:
            for seed in tqdm([s for s in seeds if s not in done], desc=cfg.scene, unit="frame"):
                rec = fingerprint.stamp(evaluate_frame(pipelines, cfg, seed), fp)
                records.append(rec)
                sink.write(json.dumps(rec) + "\n")
                sink.flush()
    finally:
        if pipelines["predicted"].scene is not None:
            pipelines["predicted"].scene.close()
    mine = [r for r in records if r["seed"] in set(seeds)]
    report = {
        "scene": cfg.scene,
        "perception": list(PERCEPTIONS),
        **summarise(sorted(mine, key=lambda r: r["seed"])),
    }
    out_json.write_text(json.dumps(report, indent=2))
    table = perception_table(report)
    out_json.with_suffix(".md").write_text(table + "\n")
    print(table)
    print(f"wrote {out_json} and {out_json.with_suffix('.md')}")
    return 0


def perception_table(report: dict) -> str:
    """Markdown: segmentation, categories, and poses under both perceptions."""
    seg, cat = report["segmentation"], report["categories"]
    rows = [
        ("frames / visible objects", f"{report['frames']} / {report['objects_visible']}"),
        ("mask IoU of matched objects (mean)", f"{seg.get('mean_iou', float('nan')):.3f}"),
        ("instance precision / recall (IoU >= 0.5)", _pr(seg)),
        ("over- / under-segmented", f"{seg.get('over_segmented')} / {seg.get('under_segmented')}"),
    ]
    for grouping, by in report.get("segmentation_by", {}).items():
        rows.append(
            (
                f"segmenter {grouping}: precision / recall, IoU, over / under, median ms",
                f"{_pr(by)}, {by.get('mean_iou', float('nan')):.3f}, "
                f"{by.get('over_segmented')} / {by.get('under_segmented')}, {by['median_ms']:.0f}",
            )
        )
    pairs = report.get("touching_pairs")
    if pairs:
        for key, entry in pairs.items():
            if key == "pairs":
                continue
            who = "predicted" if key == "merged" else f"segmenter {key.split('_', 1)[1]}"
            rows.append(
                (
                    f"touching pairs merged, {who}",
                    f"{entry['count']} of {pairs['pairs']}: {_pct(entry['rate'], entry['ci95'])}",
                )
            )
            d = entry.get("minus_predicted")
            if d is not None:
                rows.append(
                    (
                        f"touching pairs merged, {who} minus predicted (paired 95%)",
                        f"{d['diff']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]",
                    )
                )
    rows += [
        ("category accuracy (matched objects)", _pct(cat["accuracy"], cat["accuracy_ci95"])),
        ("called unknown (matched objects)", f"{cat['unknown_rate']:.1f}%"),
    ]
    for metric, entry in report["poses"].items():
        for name in PERCEPTIONS:
            rows.append((f"{metric}, {name} masks + categories", _pct(**entry[name])))
        d = entry["predicted_minus_oracle"]
        rows.append(
            (
                f"{metric}, predicted minus oracle (paired 95%)",
                f"{d['diff']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]",
            )
        )
    timing = report["timing_ms"].get("predicted", {})
    for stage in ("segment", "classify", "estimate", "perceive"):
        if stage in timing:
            rows.append((f"median {stage} (ms), predicted", f"{timing[stage]:.1f}"))
    lines = [f"| {report['scene']} | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in rows]
    return "\n".join(lines)


def _pr(seg: dict) -> str:
    return f"{seg.get('precision', float('nan')):.3f} / {seg.get('recall', float('nan')):.3f}"


def _pct(rate: float, ci95) -> str:
    return f"{rate:.1f} [{ci95[0]:.1f}, {ci95[1]:.1f}]"
