"""`flowgrasp eval-pose`: NOCS/Omni6DPose metrics of one or several estimators on a test set.

A *column* is one estimator with one setting (a checkpoint, the ICP baseline, a number of
candidates, a fusion rule). Every column runs over the same objects; per-object scores are
appended to ``OUT.records.jsonl`` as they come, so an interrupted run resumes where it
stopped. The summary goes to ``OUT.json`` (single column: the documented schema; several:
one such entry per column), a markdown table ``OUT.md`` and error-CDF plots.

Every record carries its column's fingerprint (``flowgrasp.eval.fingerprint``): the estimator
kind, the checkpoint's and the test set manifest's content hashes, the sampler settings
(candidates, steps, fusion, seed, batch size) and the scoring convention. A rerun whose
settings differ refuses and names them (``--overwrite`` starts afresh). Objects are
estimated in fixed blocks of ``batch_size`` consecutive objects, each seeded by its first
index, so an object's result never depends on ``max_objects`` or on where a run was cut.

``--object-set FILE`` scores the user's own objects instead: the objects of an object-set
YAML rendered with the sampling of the named ``--set`` (``flowgrasp.eval.object_set_renders``,
cached by the set's content), reported per category as usual; the rendered set's manifest,
which holds the object set's content hash, is in every record's fingerprint.

``--backend ray [--ray-address auto|HOST:PORT] [--workers N]`` estimates the blocks on the
actors of a Ray cluster instead (``flowgrasp.eval.pose_blocks``: one task a block, each
actor loading an estimator once), every column's blocks at once, into the same records as
each block comes back: the same records as this process makes, apart from the timings.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
from tqdm import tqdm

from flowgrasp.eval import fingerprint, pose_blocks
from flowgrasp.eval.pose_report import PAIRED_METRICS, write_pose_markdown
from flowgrasp.eval.reports import (
    append_records,
    read_records,
    write_plots_or_warn,
    write_pose_plots,
)
from flowgrasp.options import (
    BackendOptions,
    CacheOptions,
    DeviceOptions,
    ModelOptions,
    check_output_file,
    check_seed,
)
from flowgrasp.pipeline import _load_estimator
from perception.device import resolve_device
from perception.estimator import MAX_CANDIDATES, MAX_STEPS
from perception.evaluation.metrics import ObjectScore, aggregate
from perception.evaluation.paired import paired_difference
from perception.training.data import Split

if TYPE_CHECKING:
    from envs.datagen import DatagenConfig

PUBLISHED_SETS = ("clean", "clutter", "occluded", "noisy", "packed", "pile")
"""The held-out sets (``envs.heldout``) the published figures come from: never tune on them."""
DEV_SETS = tuple(f"dev_{name}" for name in PUBLISHED_SETS)
"""The same kinds of scenes from development seeds and instances: tune and ablate on these."""
SETS = PUBLISHED_SETS + DEV_SETS
ICP_CANDIDATES = 8
"""Hypotheses the ICP baseline refines (its own notion of candidates)."""


@dataclass(frozen=True)
class EvalPoseConfig(ModelOptions, CacheOptions, DeviceOptions, BackendOptions):
    """Options of `flowgrasp eval-pose`: the learned estimator's
    (``flowgrasp.options.ModelOptions``: the first column's checkpoint, and the candidates
    of every column without its own count), where the learned columns' networks run
    (``DeviceOptions``), where the blocks are estimated (``BackendOptions``: this process,
    or Ray actors) and these."""

    set: str = "dev_clean"
    """Test set: 'clean', 'clutter', 'occluded', 'noisy', 'packed', 'pile' (held-out, for
    published figures; rendered from configs/test_SET.yaml on first use), their development
    twins 'dev_clean', ... (configs/dev_SET.yaml; tune on these) or the path of a split
    directory. A named set on disk made by other object generators or another depth sensor
    model than its config's is rendered again."""
    method: Literal["rfm", "icp"] = "rfm"
    """The first column's estimator: 'rfm' (the checkpoint) or 'icp' (classical baseline)."""
    compare: tuple[str, ...] = ()
    """Further columns: 'NAME=CHECKPOINT' for a learned model, or 'icp'."""
    candidates: tuple[int, ...] = ()
    """Ablation: a column of the first estimator per number of candidates."""
    fusion_ablation: bool = False
    """Ablation: add columns that fuse without the likelihood ranking ('cluster': the same
    mode-seeking clustering on all candidates) and by a plain mean of all candidates."""
    refine_ablation: bool = False
    """Ablation: add a column of the first estimator whose box poses are not refined
    against the observed points (``perception.refine``)."""
    steps: int = 10
    """Sampler steps of the learned columns (each method's own solver)."""
    max_objects: int | None = None
    """Evaluate only the first objects of the set."""
    batch_size: int = 16
    """Objects per batched estimate call."""
    nocs_mug_convention: bool = False
    """Score a mug whose handle is hidden as symmetric about z (the NOCS convention)."""
    seed: int = 0
    """Seeds point subsampling and sampling."""
    json: Path | None = None
    """Summary file; default runs/eval_pose/SET.json (records and table beside it)."""
    overwrite: bool = False
    """Discard the records, summary, table and plots already at that place and start
    afresh (needed to rerun into it with other settings)."""
    object_set: Path | None = None
    """An object-set YAML (``envs.object_sets``): score its objects, rendered with the
    sampling of the named ``--set`` (viewpoints, rest poses, noise, clutter) into the cache
    on first use; default summary runs/eval_pose/STEM_SET.json."""
    object_set_samples: int | None = None
    """Objects to render from ``--object-set`` (default: as many as ``--set`` holds)."""
    workers: int | None = None
    """--backend ray: Ray actors (one CPU each, each loading an estimator once and keeping
    it); default: one per CPU of the cluster. The local backend estimates in this
    process."""

    def __post_init__(self) -> None:
        # Checked before any column runs, so bad options never cost an evaluation.
        super().__post_init__()
        check_seed(self.seed)
        self.check_backend()
        if self.workers is not None:
            if self.backend != "ray":
                raise ValueError("--workers counts Ray actors; it needs --backend ray")
            if self.workers < 1:
                raise ValueError(f"--workers must be at least 1, got {self.workers}")
        if self.backend == "ray" and self.device != "cpu":
            # Ray gives an actor no GPU unless it asks for one, and these ask for a CPU.
            raise ValueError(
                f"--backend ray estimates on the actors' CPUs; --device {self.device} needs "
                "--backend local"
            )
        if self.max_objects is not None and self.max_objects < 1:
            raise ValueError(f"max_objects must be >= 1 (or left out), got {self.max_objects}")
        if self.batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {self.batch_size}")
        # The estimator's own limits, here too: it would refuse them only once the set is
        # rendered and the first column has run (the candidates: ModelOptions).
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        if self.steps > MAX_STEPS:
            raise ValueError(f"steps must be 1-{MAX_STEPS}, got {self.steps}")
        if any(not 1 <= count <= MAX_CANDIDATES for count in self.candidates):
            raise ValueError(
                f"every --candidates entry must be 1-{MAX_CANDIDATES}, got {list(self.candidates)}"
            )
        if self.json is not None and Path(self.json).is_dir():
            raise ValueError(f"--json {self.json} is a directory; name the summary file")
        check_output_file(self.json, flag="--json")
        if self.object_set is not None:
            if not Path(self.object_set).is_file():
                raise ValueError(f"object set {self.object_set} is not a file")
            if self.set not in SETS:
                raise ValueError(
                    f"--object-set is rendered with a named set's sampling: --set must be one "
                    f"of {', '.join(SETS)}, got {self.set!r}"
                )
        if self.object_set_samples is not None:
            if self.object_set is None:
                raise ValueError("--object-set-samples needs --object-set")
            if self.object_set_samples < 1:
                raise ValueError(f"object_set_samples must be >= 1, got {self.object_set_samples}")


@dataclass(frozen=True)
class Column:
    name: str
    kind: str
    checkpoint: str
    num_candidates: int
    fusion: str = "likelihood"
    refine_boxes: bool = True


def _columns(cfg: EvalPoseConfig) -> list[Column]:
    first_name = "icp" if cfg.method == "icp" else Path(cfg.checkpoint).name
    first_count = ICP_CANDIDATES if cfg.method == "icp" else cfg.num_candidates
    first = Column(first_name, cfg.method, str(cfg.checkpoint), first_count)
    cols = [first]
    for spec in cfg.compare:
        if spec == "icp":
            cols.append(Column("icp", "icp", "", ICP_CANDIDATES))
        elif "=" in spec:
            name, path = spec.split("=", 1)
            cols.append(Column(name, "rfm", path, cfg.num_candidates))
        else:
            raise SystemExit(f"--compare entries are NAME=CHECKPOINT or 'icp', got {spec!r}")
    for count in cfg.candidates:
        if count == first.num_candidates:  # the first column already is this point
            continue
        cols.append(Column(f"{first.name} M={count}", first.kind, first.checkpoint, count))
    if cfg.fusion_ablation:
        if first.kind != "rfm":
            raise SystemExit("--fusion-ablation needs a learned first column (its candidates)")
        for fusion in ("cluster", "mean"):
            name = f"{first.name} {fusion}"
            cols.append(Column(name, first.kind, first.checkpoint, first.num_candidates, fusion))
    if cfg.refine_ablation:
        if first.kind != "rfm":
            raise SystemExit("--refine-ablation needs a learned first column")
        name = f"{first.name} unrefined"
        cols.append(
            Column(name, first.kind, first.checkpoint, first.num_candidates, refine_boxes=False)
        )
    names = [c.name for c in cols]
    if len(set(names)) != len(names):
        raise SystemExit(f"column names must be distinct, got {names}")
    return cols


def resolve_set(name: str) -> Path:
    """The split directory of a named test set, rendered first if it is missing or stale
    (``_stale_because``)."""
    if name not in SETS:
        path = Path(name)
        if not (path / "manifest.json").is_file():
            raise SystemExit(f"unknown test set {name!r}: expected one of {SETS} or a split dir")
        return path
    from envs import datagen
    from flowgrasp.eval.object_set_renders import named_set_config

    data_cfg = named_set_config(name, dev_sets=DEV_SETS)
    manifest_path = Path(data_cfg.out) / "manifest.json"
    if not manifest_path.is_file():
        print(f"rendering test set '{name}' into {data_cfg.out}")
        datagen.run(data_cfg)
    else:
        stale = _stale_because(_read_manifest(manifest_path), data_cfg)
        if stale:
            print(f"re-rendering test set '{name}' into {data_cfg.out}: {stale}")
            datagen.run(dataclasses.replace(data_cfg, overwrite=True))
    return Path(data_cfg.out)


def _read_manifest(manifest_path: Path) -> dict:
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError):
        return {}
    return manifest if isinstance(manifest, dict) else {}


def _stale_because(manifest: dict, data_cfg: DatagenConfig) -> str | None:
    """Why a named set on disk is not what its config renders today, None if it is."""
    from envs import datagen
    from envs.camera import DepthNoise

    if manifest.get("families") != datagen.families_fingerprint():
        return "the object families changed"  # its objects are not today's
    if "depth_model" in manifest:
        recorded = manifest["depth_model"]
    else:  # written before manifests named the model: 'simple', if any
        options = manifest.get("options")
        noisy = isinstance(options, dict) and options.get("depth_noise") is True
        recorded = DepthNoise().to_dict() if noisy else None
    wanted = json.loads(json.dumps(datagen.recorded_depth_model(data_cfg)))
    if recorded != wanted:
        return "its depth sensor model is not the config's"
    return None


def _load_set(path: Path) -> dict:
    """The set's objects with enough visible points (at least 32), in the set's order."""
    split = Split.read(path)
    keys = ["points_cam", "T_cam_obj", "size", "category", "num_visible"]
    if split.groups:  # format 2 records each object's own group
        keys.append("symmetry")
    arrays: dict[str, list] = {}
    for shard in split.shards:
        try:
            with np.load(shard) as data:
                for key in keys:
                    arrays.setdefault(key, []).append(data[key])
        except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError) as err:
            raise ValueError(f"{shard}: not a readable data shard ({err})") from err
    out = {k: np.concatenate(v) for k, v in arrays.items()}
    out["category_name"] = np.array([split.categories[i] for i in out["category"]])
    # Each object is scored with its own group (format 2 records it; format 1: its
    # category's, the first len(categories) entries of the table).
    groups = list(split.groups) or [split.symmetries[c] for c in split.categories]
    out["symmetry"] = out.get("symmetry", out["category"]).astype(np.int64)
    index = np.nonzero(out["num_visible"] >= 32)[0]
    return {
        **{k: v[index] for k, v in out.items() if isinstance(v, np.ndarray)},
        "symmetries": split.symmetries,
        "groups": groups,
    }


def _run_column(
    col: Column, data: dict, count: int, done: set[int], cfg: EvalPoseConfig, sink
) -> None:
    """Estimate the objects below ``count`` that are not ``done``, a whole block at a time
    (``pose_blocks.blocks``: the sampler draws for a block jointly, so a block is always
    estimated complete and only its missing records are written)."""
    estimator = _load_estimator(col.kind, col.checkpoint, device=resolve_device(cfg.device))
    bar = tqdm(total=count, initial=len(done & set(range(count))), desc=col.name, unit="obj")
    for block, missing in pose_blocks.blocks(col, data, count, done, cfg):
        for record in pose_blocks.score(block, pose_blocks.estimate(estimator, block)):
            if record["index"] in missing:
                sink(record)
        bar.update(sum(i < count for i in missing))
    bar.close()


def _run_on_ray(
    columns: list[Column], data: dict, count: int, done: dict, cfg: EvalPoseConfig, sink
) -> None:
    """Every column's missing blocks on Ray actors, each record written as its block
    returns; ``done``: column name -> the indices already recorded."""
    jobs = [job for c in columns for job in pose_blocks.blocks(c, data, count, done[c.name], cfg)]
    pose_blocks.run_on_ray(jobs, sink, address=cfg.ray_address, workers=cfg.workers)


def column_fingerprint(col: Column, cfg: EvalPoseConfig, set_sha256: str, hashes: dict) -> dict:
    """Every setting that decides a record of column ``col``, by name (a setting the
    column's estimator ignores is None). ``hashes``: checkpoint -> content hash, so each
    checkpoint is hashed once."""
    learned = col.kind == "rfm"
    if learned and col.checkpoint not in hashes:
        hashes[col.checkpoint] = fingerprint.checkpoint_sha256(col.checkpoint)
    return {
        "kind": col.kind,
        "checkpoint_sha256": hashes[col.checkpoint] if learned else None,
        "set_sha256": set_sha256,
        "num_candidates": col.num_candidates,
        "steps": cfg.steps if learned else None,
        "fusion": col.fusion if learned else None,
        "refine_boxes": col.refine_boxes if learned else None,
        "seed": cfg.seed if learned else None,
        "batch_size": cfg.batch_size if learned else None,
        "nocs_mug_convention": cfg.nocs_mug_convention,
        # Named off the CPU only, so that the CPU's records keep the fingerprints they had.
        **({"device": cfg.device} if learned and cfg.device != "cpu" else {}),
    }


def _score(rec: dict) -> ObjectScore:
    return ObjectScore(**{f.name: rec[f.name] for f in fields(ObjectScore)})


def _resolve_object_set(cfg: EvalPoseConfig) -> Path:
    """The split of ``cfg.object_set`` rendered with ``cfg.set``'s sampling (cached)."""
    from flowgrasp.eval.object_set_renders import named_set_config, render_object_set

    return render_object_set(
        cfg.object_set,
        named_set_config(cfg.set, dev_sets=DEV_SETS),
        recipe_name=cfg.set,
        num=cfg.object_set_samples,
        cache_dir=cfg.cache_dir,
    )


def run(cfg: EvalPoseConfig) -> int:
    resolve_device(cfg.device)  # a GPU asked for and missing is refused before any work
    if cfg.object_set is not None:
        set_dir = _resolve_object_set(cfg)
        set_name = f"{Path(cfg.object_set).stem}_{cfg.set}"
    else:
        set_dir = resolve_set(cfg.set)
        set_name = cfg.set if cfg.set in SETS else Path(cfg.set).name
    out_json = cfg.json or Path("runs/eval_pose") / f"{set_name}.json"
    out_json.parent.mkdir(parents=True, exist_ok=True)
    records_path = out_json.with_suffix(".records.jsonl")
    if cfg.overwrite:
        stem = out_json.with_suffix("")
        plots = [stem.parent / f"{stem.name}_{k}.png" for k in ("rotation_cdf", "translation_cdf")]
        plots.append(stem.parent / f"{stem.name}_candidates.png")
        fingerprint.discard(records_path, out_json, out_json.with_suffix(".md"), *plots)
    data = _load_set(set_dir)
    count = len(data["category"])
    count = count if cfg.max_objects is None else min(cfg.max_objects, count)
    columns = _columns(cfg)
    set_sha256 = fingerprint.sha256_of_files(set_dir / "manifest.json")
    hashes: dict = {}
    prints = {c.name: column_fingerprint(c, cfg, set_sha256, hashes) for c in columns}
    records = read_records(records_path)
    for col in columns:  # every column is checked before any object is estimated
        fingerprint.check_resume(
            records, column=col.name, fingerprint=prints[col.name], path=records_path
        )
    with append_records(records_path) as sink:

        def write(rec: dict) -> None:
            rec = fingerprint.stamp(rec, prints[rec["column"]])
            records.append(rec)
            sink.write(json.dumps(rec) + "\n")
            sink.flush()

        done = {c.name: {r["index"] for r in records if r["column"] == c.name} for c in columns}
        if cfg.backend == "local":
            for col in columns:
                _run_column(col, data, count, done[col.name], cfg, write)
        else:
            _run_on_ray(columns, data, count, done, cfg, write)
    symmetric = [c for c, sym in data["symmetries"].items() if sym.is_symmetric]
    summaries, scores, used = {}, {}, []
    for col in columns:
        mine = {r["index"]: r for r in records if r["column"] == col.name and r["index"] < count}
        rows = [mine[i] for i in sorted(mine)]
        used += rows
        scores[col.name] = [_score(r) for r in rows]
        summary = aggregate(scores[col.name])
        summaries[col.name] = {
            "method": col.name,
            "model": _model_name(col),
            "set": set_name,
            # The pose sets hold each object's points cut out by its true mask, with its
            # true category: an oracle perception (eval-perception measures the predicted).
            "perception": "oracle",
            "num_objects": summary["num_objects"],
            "num_candidates": col.num_candidates,
            "fusion": col.fusion,
            "refine_boxes": col.refine_boxes if col.kind == "rfm" else None,
            "steps": cfg.steps if col.kind == "rfm" else None,
            "checkpoint": col.checkpoint if col.kind == "rfm" else col.kind,
            "mean": summary["mean"],
            "per_category": summary["per_category"],
            "mean_symmetric": _mean_of(
                summary["per_category"], [c for c in symmetric if c in summary["per_category"]]
            ),
            "fps": 1e3 / float(np.median([r["ms"] for r in rows])),
        }
        if col is not columns[0]:
            summaries[col.name]["vs_first"] = {
                metric: paired_difference(
                    scores[col.name], scores[columns[0].name], metric=metric, seed=cfg.seed
                )
                for metric in PAIRED_METRICS
            }
    payload = (
        summaries[columns[0].name]
        if len(columns) == 1
        else {"set": set_name, "perception": "oracle", "columns": summaries}
    )
    out_json.write_text(json.dumps(payload, indent=2))
    table = write_pose_markdown(summaries, set_name, symmetric, out_json.with_suffix(".md"))
    drawn = write_plots_or_warn(
        lambda: write_pose_plots(used, summaries, out_json.with_suffix("")), "pose plots"
    )
    print(table)
    print(f"wrote {out_json}, {out_json.with_suffix('.md')}" + (" and plots" if drawn else ""))
    return 0


def _mean_of(per_category: dict, names: list[str]) -> dict:
    """The unweighted mean over the named categories' metrics ({} for none)."""
    if not names:
        return {}
    keys = [k for k in per_category[names[0]] if k != "num_objects"]
    return {k: float(np.mean([per_category[c][k] for c in names])) for k in keys}


def _model_name(col: Column) -> str:
    """The generative method a learned column's checkpoint was trained with, or the kind."""
    if col.kind != "rfm":
        return col.kind
    from perception.checkpoint import checkpoint_paths

    meta_path = checkpoint_paths(col.checkpoint)[1]
    return json.loads(meta_path.read_text())["method"]
