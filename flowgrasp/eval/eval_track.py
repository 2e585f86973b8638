"""`flowgrasp eval-track`: tracking against per-frame estimation on scripted sequences.

Sequence k (seed ``seed + k``) sets a scene of ``--scene`` kind, takes the first view of
that seed and plays ``--frames`` frames of ``--kind`` motion (``envs.sequences``: objects on
a turntable, a camera circling them, a slide to and fro, a board passing in front, one
object pushed across the table by the arm, or one lifted and carried in its hand; the
arm's pixels perception leaves out as it does at run time). Each frame is rendered through
the configured camera and sensor, and perception finds the instances and categories
(``--perception predicted``, the default, or the simulator's masks, an explicit oracle).
Four columns then estimate the same instances:

- ``per_frame``: every frame from noise, at the tracker's budget (its candidates and steps);
- ``per_frame_full``: every frame from noise at the estimator's default budget (50
  candidates, 10 steps: what a pick does);
- ``track``: the flow warm-started from each object's previous estimate
  (``PoseEstimator.track_batch``). Instances are associated with tracks by category and
  by the nearest tracked centre in the world frame (within ``--gate``); an instance no
  track takes starts one from noise, and a track lost on its points or its likelihood
  starts again (counted);
- ``icp_track``: the classical tracker, ICP to the category template from the previous
  pose (``IcpEstimator.track``), associated the same way, started and restarted by ICP
  from scratch.

Scores, after estimation: each instance is matched to a scene body by its mask (truth,
evaluation only) and scored against that body's true pose at that frame, symmetry-aware.
The summary (``OUT.json``) follows eval-pose's report schema: ``columns`` by name, each
with ``mean`` (5deg2cm, 10deg5cm, rotation and translation errors), ``per_category``,
``fps`` (frames a second from the median time of a frame's estimation, every object of
it) and the lost-track counts. Records (one per sequence and column, with the settings'
fingerprint) are written as they come, and a rerun resumes them. A sequence whose scene
the arm cannot act on (``pushed``, ``held``: nothing it can push, or take from above and
carry) is recorded as skipped, with the reason, and counted (``skipped_sequences``).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

import numpy as np

from flowgrasp.eval import fingerprint
from flowgrasp.eval.reports import append_records, read_records
from flowgrasp.eval.stats import paired_rate_difference
from flowgrasp.options import (
    BackendOptions,
    PipelineOptions,
    SequenceKindName,
    TrackOptions,
    check_output_file,
    check_seed,
)

__all__ = ["COLUMNS", "EvalTrackConfig", "run", "summarise"]

COLUMNS = ("per_frame", "per_frame_full", "track", "icp_track")
BOUNDS = {"5deg2cm": (5.0, 2.0), "10deg5cm": (10.0, 5.0)}
"""Each metric's bounds: rotation (deg) and translation (cm) an object-frame must be within."""
BASELINES = ("per_frame", "per_frame_full")
"""The columns the trackers are compared with, paired."""
TRACK_SETTINGS_VERSION = 1
"""Bumped when the tracker's or the association's code-level settings change."""


@dataclass(frozen=True)
class EvalTrackConfig(PipelineOptions, TrackOptions, BackendOptions):
    """Options of `flowgrasp eval-track`: the pipeline's (``flowgrasp.options.PipelineOptions``:
    perception, segmenter, camera, checkpoint), the tracker's (``TrackOptions``: warm start,
    steps, candidates, gate; per_frame takes as many steps and candidates from noise), where
    the sequences run (``BackendOptions``: this process, or a Ray cluster's actors) and
    these."""

    sequences: int = 5
    """Sequences, each its own scene seed."""
    frames: int = 30
    """Frames a sequence (the first starts every track from noise)."""
    kind: SequenceKindName = "turntable"
    """The motion (``envs.sequences``): 'turntable', 'orbit', 'slide', 'occluder', 'pushed'
    (the arm pushes one object) or 'held' (the arm lifts and carries one), under physics."""
    rate: float = 3.0
    """Degrees a frame (turntable, orbit, occluder) or centimetres a frame (slide, and the
    arm's hand in pushed and held)."""
    scene: Literal["single", "clutter"] = "clutter"
    """The scene kind of each sequence."""
    objects: int = 3
    """Objects of a clutter scene."""
    seed: int = 0
    """Sequence k uses scene seed ``seed + k`` (published figures: 1,000,000+)."""
    json: Path | None = None
    """Summary file; default runs/eval_track/track.json (records and table beside it)."""
    overwrite: bool = False
    """Discard the records already there and start afresh."""
    workers: int | None = None
    """--backend ray: Ray actors (one CPU each, each keeping its pipeline between
    sequences); default: one per CPU of the cluster. The local backend plays the sequences
    in this process."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_backend()
        if self.workers is not None:
            if self.backend != "ray":
                raise ValueError("--workers counts Ray actors; it needs --backend ray")
            if self.workers < 1:
                raise ValueError(f"--workers must be at least 1, got {self.workers}")
        if self.estimator != "rfm":
            raise ValueError(
                f"eval-track tracks the learned estimator ('rfm'), not {self.estimator!r}"
            )
        for name in ("sequences", "frames", "objects"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(
                    f"--{name.replace('_', '-')} must be an integer >= 1, got {value!r}"
                )
        if self.kind not in get_args(SequenceKindName):
            raise ValueError(
                f"unknown kind {self.kind!r}; expected one of {get_args(SequenceKindName)}"
            )
        if not self.rate > 0:
            raise ValueError(f"--rate must be > 0, got {self.rate}")
        self.check_tracking()
        check_seed(self.seed, span=self.sequences)
        if self.json is not None and Path(self.json).is_dir():
            raise ValueError(f"--json {self.json} is a directory; name the summary file")
        check_output_file(self.json, flag="--json")


def column_fingerprint(cfg: EvalTrackConfig, column: str, checkpoint_sha256: str) -> dict:
    """The settings that decide a column's records, by name."""
    from envs.sensor import sensor_fingerprint
    from flowgrasp.pipeline import PipelineConfig

    pipeline = PipelineConfig.of(cfg)
    return {
        "column": column,
        "version": TRACK_SETTINGS_VERSION,
        "checkpoint_sha256": checkpoint_sha256,
        "perception": cfg.perception,
        "segmenter": cfg.segmenter,
        "camera": cfg.camera,
        "sensor": sensor_fingerprint(pipeline.sensor) if pipeline.depth_noise else None,
        "frames": cfg.frames,
        "kind": cfg.kind,
        "rate": cfg.rate,
        "scene": cfg.scene,
        "objects": cfg.objects if cfg.scene == "clutter" else 1,
        "track": dataclasses.asdict(cfg.track_config()),
        "gate": cfg.gate,
    }


def run_sequence(pipeline, cfg: EvalTrackConfig, seed: int) -> dict[str, dict]:
    """One sequence's records, one per column."""
    from envs.arm_push import UnplayableError
    from envs.sequences import Motion, start_actor

    if cfg.scene == "single":
        scene = pipeline.new_scene(seed)
    else:
        scene = pipeline.new_scene(seed, kind="clutter", num_objects=cfg.objects)
    bodies = [o.body_id for o in scene.objects]
    motion = Motion.start(
        cfg.kind,
        cfg.rate,
        pipeline.camera_pose(seed, 0),
        {b: scene.T_world_obj(b) for b in bodies},
        np.random.default_rng([seed, 18]),
    )
    try:
        actor = start_actor(motion, scene)
    except UnplayableError as err:  # e.g. nothing in this scene the hand can take
        skipped = {"seed": seed, "frames": [], "skipped": str(err)}
        counts = {"tracks_started": 0, "restarts": 0}
        return {c: skipped | (counts if c in ("track", "icp_track") else {}) for c in COLUMNS}
    try:
        return _play(pipeline, cfg, seed, scene, bodies, motion, actor)
    finally:
        if actor is not None:
            actor.remove()


def _play(pipeline, cfg, seed, scene, bodies, motion, actor) -> dict[str, dict]:
    import torch

    from envs.sequences import set_frame
    from flowgrasp.eval import truth
    from flowgrasp.pipeline import MIN_POINTS, PerceivedObject, _load_estimator

    estimator = pipeline.estimator
    from perception.multi_track import MultiTracker

    config = cfg.track_config()
    trackers = {
        "track": MultiTracker.learned(estimator, config, gate=cfg.gate),
        "icp_track": MultiTracker.icp(
            _load_estimator("icp", str(cfg.checkpoint)), config, gate=cfg.gate
        ),
    }
    frames = {c: [] for c in COLUMNS}
    budget = cfg.track_config()
    for f in range(cfg.frames):
        T_world_cam = set_frame(motion, scene, f, cfg.frames, actor)
        rgbd = pipeline.observe(scene, T_world_cam, np.random.default_rng([seed, 18, f]))
        found = pipeline.perception.find(rgbd, scene, generator=torch.Generator().manual_seed(f))
        known = [
            i
            for i in found.instances
            if i.known and len(i.points_cam) >= MIN_POINTS and i.category in estimator.categories
        ]
        instances = [(i.points_cam, i.category) for i in known]
        results: dict[str, list] = {}
        times: dict[str, float] = {}
        for column in COLUMNS:
            generator = torch.Generator().manual_seed(int(seed * 1000 + f))
            tick = time.perf_counter()
            if column in trackers:  # every frame, so tracks without an instance age
                tracked = trackers[column].step(instances, T_world_cam, generator=generator)
                results[column] = [(t.estimate, t.restarted) for t in tracked]
            elif not instances:
                results[column] = []
            else:
                # per_frame at the tracker's budget; per_frame_full at the default one.
                own = {"num_candidates": budget.num_candidates, "steps": budget.steps}
                out = estimator.estimate_batch(
                    [x[0] for x in instances],
                    [x[1] for x in instances],
                    **(own if column == "per_frame" else {}),
                    generator=generator,
                )
                results[column] = [(e, False) for e in out]
            times[column] = 1e3 * (time.perf_counter() - tick)
        # Evaluation only, after estimation: which body each instance is, and its truth.
        objects = [
            PerceivedObject(instance=i, points_cam=i.points_cam, estimate=None) for i in known
        ]
        truth.match_objects(scene, rgbd, found.labels, objects)
        seen = {o.body_id for o in objects if o.body_id is not None}
        for column in COLUMNS:
            scored = []
            for o, (estimate, restarted) in zip(objects, results[column], strict=True):
                if o.body_id is None:
                    continue
                rot, trans = truth.pose_error(
                    estimate, o.T_cam_obj_true, scene.object(o.body_id).symmetry
                )
                scored.append(
                    {
                        "body": int(o.body_id),
                        "category": scene.object(o.body_id).category,
                        "predicted_category": o.category,
                        "rot_deg": round(rot, 4),
                        "trans_cm": round(trans, 4),
                        "restarted": bool(restarted),
                    }
                )
            frames[column].append(
                {
                    "frame": f,
                    "ms": round(times[column], 3),
                    "objects": scored,
                    "missed": len(set(bodies) - seen),
                }
            )
    return {
        c: {
            "seed": seed,
            "frames": frames[c],
            **(
                {"tracks_started": trackers[c].started, "restarts": trackers[c].restarts}
                if c in trackers
                else {}
            ),
            # The body the arm pushes or carries (its objects' "body"), where it acts.
            **({"moved_by_robot": int(actor.body_id)} if hasattr(actor, "body_id") else {}),
        }
        for c in COLUMNS
    }


def _rates(objects: list[dict]) -> dict:
    rot = np.array([o["rot_deg"] for o in objects])
    trans = np.array([o["trans_cm"] for o in objects])
    return {
        "count": len(objects),
        **{
            name: float(np.mean((rot <= r) & (trans <= t))) if len(objects) else None
            for name, (r, t) in BOUNDS.items()
        },
        "mean_rot_deg": float(rot.mean()) if len(objects) else None,
        "mean_trans_cm": float(trans.mean()) if len(objects) else None,
    }


def summarise(records: list[dict], *, skip_first: bool = True) -> dict:
    """One column's report over its sequence records: every scored object of every frame
    (the first frame left out with ``skip_first``: both columns start from noise there)."""
    objects = [
        o
        for r in records
        for fr in r["frames"]
        if not (skip_first and fr["frame"] == 0)
        for o in fr["objects"]
    ]
    per_category = {}
    for name in sorted({o["category"] for o in objects}):
        per_category[name] = _rates([o for o in objects if o["category"] == name])
    ms = [fr["ms"] for r in records for fr in r["frames"] if fr["frame"] > 0 and fr["objects"]]
    median = statistics.median(ms) if ms else None
    out = {
        "sequences": len(records),
        "mean": _rates(objects),
        "per_category": per_category,
        "median_frame_ms": median,
        "fps": None if not median else 1000.0 / median,
        "objects_per_frame": float(
            np.mean([len(fr["objects"]) for r in records for fr in r["frames"]])
        )
        if any(r["frames"] for r in records)
        else None,
        "skipped_sequences": sum("skipped" in r for r in records),
        "missed_object_frames": int(sum(fr["missed"] for r in records for fr in r["frames"])),
    }
    if records and "restarts" in records[0]:
        out["restarts"] = int(sum(r["restarts"] for r in records))
        out["tracks_started"] = int(sum(r["tracks_started"] for r in records))
    return out


def _hits(record: dict, metric: str) -> tuple[int, int]:
    """(objects within the metric's bounds, objects scored) of one sequence, frame 0 out."""
    rot_max, trans_max = BOUNDS[metric]
    objects = [o for fr in record["frames"] if fr["frame"] > 0 for o in fr["objects"]]
    hits = sum(o["rot_deg"] <= rot_max and o["trans_cm"] <= trans_max for o in objects)
    return int(hits), len(objects)


def paired(records: list[dict], baseline: list[dict]) -> dict:
    """This column minus the baseline's, in points, per metric: the sequences resampled as
    clusters (their frames are not independent), the same sequences in both."""
    if [r["seed"] for r in records] != [r["seed"] for r in baseline] or not records:
        return {}
    out = {}
    for metric in BOUNDS:
        a = [_hits(r, metric) for r in records]
        b = [_hits(r, metric) for r in baseline]
        out[metric] = paired_rate_difference(
            [x[0] for x in a], [x[1] for x in a], [x[0] for x in b], [x[1] for x in b]
        )
    return out


def _table(reports: dict[str, dict]) -> str:
    names = list(reports)
    rows = ["| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]

    def row(label, get):
        rows.append(f"| {label} | " + " | ".join(get(reports[n]) for n in names) + " |")

    def pct(v):
        return "-" if v is None else f"{100 * v:.1f}"

    def num(v, fmt="{:.2f}"):
        return "-" if v is None else fmt.format(v)

    row("object-frames", lambda r: str(r["mean"]["count"]))
    row("5deg2cm (%)", lambda r: pct(r["mean"]["5deg2cm"]))
    row("10deg5cm (%)", lambda r: pct(r["mean"]["10deg5cm"]))
    row("mean rotation error (deg)", lambda r: num(r["mean"]["mean_rot_deg"]))
    row("mean translation error (cm)", lambda r: num(r["mean"]["mean_trans_cm"]))
    for base in BASELINES:
        for metric in BOUNDS:

            def vs(r, metric=metric, base=base):
                d = r.get(f"vs_{base}", {}).get(metric)
                if not d:
                    return "-"
                lo, hi = d["ci95"]
                return f"{d['diff']:+.1f} [{lo:+.1f}, {hi:+.1f}]"

            row(f"{metric} minus {base} (points)", vs)
    row("median frame (ms)", lambda r: num(r["median_frame_ms"], "{:.1f}"))
    row("frames a second", lambda r: num(r["fps"], "{:.0f}"))
    row(
        "tracks restarted / started",
        lambda r: f"{r['restarts']} / {r['tracks_started']}" if "restarts" in r else "-",
    )
    for name in sorted({c for r in reports.values() for c in r["per_category"]}):
        row(
            f"{name}: 5deg2cm (%)",
            lambda r, n=name: pct(r["per_category"].get(n, {}).get("5deg2cm")),
        )
    return "\n".join(rows)


_worker: dict = {}
"""Per process (a Ray actor): the settings of the pipeline it keeps, and the pipeline."""


def run_track_job(job: tuple[EvalTrackConfig, int]) -> dict[str, dict]:
    """A worker's sequence ``(cfg, seed)``: every column's record of it (unstamped), on a
    pipeline built once per process (again when the settings change) and kept."""
    import torch

    from flowgrasp.pipeline import Pipeline, PipelineConfig

    cfg, seed = job
    torch.set_num_threads(1)
    if _worker.get("cfg") != cfg:
        old = _worker.get("pipeline")
        if old is not None and old.scene is not None:
            old.scene.close()
        _worker["cfg"], _worker["pipeline"] = cfg, Pipeline(PipelineConfig.of(cfg))
    return run_sequence(_worker["pipeline"], cfg, seed)


def run(cfg: EvalTrackConfig) -> int:
    import torch
    from tqdm import tqdm

    from flowgrasp.pipeline import Pipeline, PipelineConfig

    out, records_path = fingerprint.output_paths(
        cfg.json, "runs/eval_track/track.json", overwrite=cfg.overwrite
    )
    records = read_records(records_path)
    digest = fingerprint.checkpoint_sha256(cfg.checkpoint)
    prints = {c: column_fingerprint(cfg, c, digest) for c in COLUMNS}
    for c in COLUMNS:
        fingerprint.check_resume(records, column=c, fingerprint=prints[c], path=records_path)
    torch.set_num_threads(1)
    seeds = [cfg.seed + k for k in range(cfg.sequences)]
    have = {(r["column"], r["seed"]) for r in records}
    todo = [s for s in seeds if any((c, s) not in have for c in COLUMNS)]
    with append_records(records_path) as sink:

        def write(seed: int, made: dict[str, dict]) -> None:
            for c in COLUMNS:  # a sequence's columns all at once
                if (c, seed) in have:
                    continue
                record = fingerprint.stamp({"column": c, **made[c]}, prints[c])
                records.append(record)
                sink.write(json.dumps(record) + "\n")
            sink.flush()

        if todo and cfg.backend == "ray":
            from flowgrasp.eval.ray_pool import run_all

            run_all(
                run_track_job,
                [(cfg, seed) for seed in todo],
                lambda job, made: write(job[1], made),
                address=cfg.ray_address,
                workers=cfg.workers,
                describe=lambda job: f"sequence {job[1]}",
                unit="sequence",
            )
        elif todo:
            pipeline = Pipeline(PipelineConfig.of(cfg))
            try:
                for seed in tqdm(todo, desc="sequences", unit="seq"):
                    write(seed, run_sequence(pipeline, cfg, seed))
            finally:
                if pipeline.scene is not None:
                    pipeline.scene.close()
    reports = {}
    ordered = {}
    for c in COLUMNS:
        mine = {r["seed"]: r for r in records if r["column"] == c}
        ordered[c] = [mine[s] for s in seeds if s in mine]
        reports[c] = summarise(ordered[c])
    for c in COLUMNS:
        for base in BASELINES:
            if c != base:
                reports[c][f"vs_{base}"] = paired(ordered[c], ordered[base])
    out.write_text(json.dumps({"columns": reports, "settings": prints}, indent=2))
    table = _table(reports)
    out.with_suffix(".md").write_text(table + "\n")
    print(table)
    print(f"wrote {out}, {out.with_suffix('.md')} and {records_path}")
    return 0
