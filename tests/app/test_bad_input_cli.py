"""Bad input to every ``flowgrasp`` subcommand: exit status 2 with one line on stderr that
says what and where (tyro's own parse errors keep tyro's box, also status 2), never a
traceback or a hang.

Cells run ``flowgrasp.cli.main`` in this process; ``test_executable`` runs the installed
command. ``MATRIX`` drives the tests and ``tests/write_bad_input_doc.py`` writes it, with the
perception and envs matrices, to docs/bad_input.md; ``test_the_doc_is_current`` checks it.
"""

from __future__ import annotations

import importlib.util
import os
import shlex
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
import torch
import trimesh
from bad_input_cells import Cell, params

from envs.shards import shard_file, write_manifest, write_shard
from flowgrasp import cli
from perception.symmetry import Symmetry

ROOT = Path(__file__).resolve().parents[2]
SHIPPED_JSON = ROOT / "perception" / "assets" / "default.json"
ONE_LINE = "exit 2, one line"
TYRO_BOX = "exit 2, tyro's box"


class Case(NamedTuple):
    argv: str
    """The arguments after ``flowgrasp``; {tmp}, {split}, {bad_ckpt}, {nohead} are filled in."""
    files: dict[str, str | bytes] = {}
    """Files to write under {tmp} first (name -> content)."""
    stop: str | None = None
    """'evaluate' or 'spawn': fail the test if eval-pose starts estimating or eval-grasp
    starts workers, i.e. if the input was not refused up front."""
    env: dict[str, str] = {}
    """Environment variables set for the command (the launcher's, a machine without a GPU)."""
    hide: tuple[str, ...] = ()
    """Modules the command cannot import (an optional extra not installed)."""


def _prefixed(prefix: str, cells: list[Cell]) -> list[Cell]:
    """The cells with ids 'PREFIX-ID', unique over the subcommands."""
    return [c._replace(id=f"{prefix}-{c.id}") for c in cells]


def _c(
    argv: str,
    files: dict | None = None,
    stop: str | None = None,
    env: dict | None = None,
    hide: tuple[str, ...] = (),
) -> Case:
    return Case(argv, files or {}, stop, env or {}, hide)


NO_GPU = {"CUDA_VISIBLE_DEVICES": ""}
"""A machine whose torch sees no CUDA GPU."""


TOP = _prefixed(
    "top",
    [
        Cell(
            "unknown-subcommand",
            "an unknown subcommand",
            "exit 2, usage",
            "flowgrasp: unknown subcommand 'fly'",
            _c("fly"),
        ),
        Cell(
            "config-no-name",
            "--config without a file name",
            ONE_LINE,
            "flowgrasp train: error: --config needs a file name",
            _c("train --config"),
        ),
    ],
)

YAML = _prefixed(
    "yaml",
    [
        Cell(
            "missing",
            "a config file that does not exist",
            ONE_LINE,
            "config file not found: ",
            _c("train --config {tmp}/nope.yaml"),
        ),
        Cell(
            "directory",
            "a directory as the config",
            ONE_LINE,
            "is a directory, not a YAML file",
            _c("train --config {tmp}"),
        ),
        Cell(
            "syntax",
            "invalid YAML syntax",
            ONE_LINE,
            "c.yaml: not valid YAML (",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "steps: [1,\nlr: 2\n"}),
        ),
        Cell(
            "binary",
            "a binary file",
            ONE_LINE,
            "c.yaml: not a text file",
            _c("train --config {tmp}/c.yaml", {"c.yaml": b"\xff\xfe\x00\x01"}),
        ),
        Cell(
            "list-top",
            "a list at the top level",
            ONE_LINE,
            "c.yaml: expected a mapping of option names to values, got list",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "- 1\n- 2\n"}),
        ),
        Cell(
            "scalar-top",
            "a number at the top level",
            ONE_LINE,
            "expected a mapping of option names to values, got int",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "42\n"}),
        ),
        Cell(
            "unknown-key",
            "an unknown key",
            ONE_LINE,
            "c.yaml: unknown option(s) ['stepz'] for TrainConfig",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "stepz: 3\n"}),
        ),
        Cell(
            "str-for-int",
            "a string where an int is expected",
            ONE_LINE,
            "c.yaml: steps: expected an integer, got 'many' (str)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "steps: many\n"}),
        ),
        Cell(
            "float-for-int",
            "a float where an int is expected",
            ONE_LINE,
            "steps: expected an integer, got 1.5 (float)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "steps: 1.5\n"}),
        ),
        Cell(
            "bool-for-int",
            "true where an int is expected",
            ONE_LINE,
            "steps: expected an integer, got True (bool)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "steps: true\n"}),
        ),
        Cell(
            "list-for-scalar",
            "a list where a number is expected",
            ONE_LINE,
            "lr: expected a number, got [0.1] (list)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "lr: [0.1]\n"}),
        ),
        Cell(
            "nan",
            "NaN for a float option",
            ONE_LINE,
            "lr: expected a number, got nan (float)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "lr: .nan\n"}),
        ),
        Cell(
            "tuple-item",
            "a tuple with a wrong element",
            ONE_LINE,
            "encoder_dims[1]: expected an integer, got 'wide' (str)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "encoder_dims: [64, wide]\n"}),
        ),
        Cell(
            "scalar-for-tuple",
            "a scalar where a list is expected",
            ONE_LINE,
            "encoder_dims: expected a list of integers, got 64 (int)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "encoder_dims: 64\n"}),
        ),
        Cell(
            "optional",
            "a number for an optional string",
            ONE_LINE,
            "val_dir: expected a string or null, got 3 (int)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "val_dir: 3\n"}),
        ),
        Cell(
            "int-for-bool",
            "1 for a boolean",
            ONE_LINE,
            "ot_pairing: expected true or false, got 1 (int)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "ot_pairing: 1\n"}),
        ),
        Cell(
            "out-of-range",
            "a value the config's own check refuses",
            ONE_LINE,
            "c.yaml: these options must be >= 1: {'steps': -1}",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "steps: -1\n"}),
        ),
        Cell(
            "literal",
            "a value outside a Literal",
            ONE_LINE,
            "split: expected one of 'train', 'test', got 'val' (str)",
            _c("datagen --config {tmp}/c.yaml", {"c.yaml": "split: val\n"}),
        ),
        Cell(
            "path",
            "a list for a path",
            ONE_LINE,
            "out: expected a path, got ['a', 'b'] (list)",
            _c("datagen --config {tmp}/c.yaml", {"c.yaml": "out: [a, b]\n"}),
        ),
        Cell(
            "nested-type",
            "a wrong type in a nested dataclass",
            ONE_LINE,
            "c.yaml: camera: width: expected an integer, got 'wide' (str)",
            _c("datagen --config {tmp}/c.yaml", {"c.yaml": "camera:\n  width: wide\n"}),
        ),
        Cell(
            "nested-key",
            "an unknown key in a nested dataclass",
            ONE_LINE,
            "camera: unknown option(s) ['widht'] for CameraIntrinsics",
            _c("datagen --config {tmp}/c.yaml", {"c.yaml": "camera:\n  widht: 3\n"}),
        ),
        Cell(
            "nested-scalar",
            "a number for a nested dataclass",
            ONE_LINE,
            "camera: expected a mapping of CameraIntrinsics options, got 320 (int)",
            _c("datagen --config {tmp}/c.yaml", {"c.yaml": "camera: 320\n"}),
        ),
        Cell(
            "nested-check",
            "a nested value its own check refuses",
            ONE_LINE,
            "camera: image must be at least 8x8 pixels",
            _c("datagen --config {tmp}/c.yaml", {"c.yaml": "camera:\n  width: 4\n"}),
        ),
        Cell(
            "optional-int",
            "a string for an optional int",
            ONE_LINE,
            "max_objects: expected an integer or null, got 'all' (str)",
            _c("eval-pose --config {tmp}/c.yaml", {"c.yaml": "max_objects: all\n"}),
        ),
    ],
)

TYRO = _prefixed(
    "tyro",
    [
        Cell(
            "not-an-int",
            "a flag value of the wrong type",
            TYRO_BOX,
            "invalid literal for int() with base 10: 'abc'",
            _c("train --steps abc"),
        ),
        Cell(
            "unknown-flag",
            "an unknown flag",
            TYRO_BOX,
            "Unrecognized options: --stepz",
            _c("train --stepz 3"),
        ),
        Cell(
            "choice",
            "a value outside a Literal flag",
            TYRO_BOX,
            "gan",
            _c("eval-pose --method gan"),
        ),
        Cell(
            "nested-flag",
            "a nested flag its config refuses",
            TYRO_BOX,
            "image must be at least 8x8 pixels",
            _c("datagen --camera.width 4 --out {tmp}/d"),
        ),
    ],
)

DATAGEN = _prefixed(
    "datagen",
    [
        Cell(
            "num-0",
            "--num 0",
            ONE_LINE,
            "flowgrasp datagen: error: num, shard_size, workers and num_points must be >= 1",
            _c("datagen --num 0 --out {tmp}/d"),
        ),
        Cell(
            "views-0",
            "--views-per-scene 0",
            ONE_LINE,
            "views_per_scene and min_visible_pixels must be >= 1",
            _c("datagen --views-per-scene 0 --out {tmp}/d"),
        ),
        Cell(
            "category",
            "an unknown category",
            ONE_LINE,
            "unknown category 'teapot'",
            _c("datagen --categories mug teapot --out {tmp}/d"),
        ),
        Cell(
            "out-is-file",
            "a file as --out",
            ONE_LINE,
            "File exists",
            _c("datagen --num 1 --out {tmp}/f", {"f": "a file"}),
        ),
        Cell(
            "existing-split",
            "an --out that holds a split",
            ONE_LINE,
            "already holds a split (1 files); pass --overwrite",
            _c("datagen --num 1 --out {tmp}/d", {"d/manifest.json": "{}"}),
        ),
        Cell(
            "ray-address-local",
            "--ray-address with the local backend",
            ONE_LINE,
            "--ray-address names a Ray cluster; it needs --backend ray",
            _c("datagen --num 1 --ray-address auto --out {tmp}/d"),
        ),
        Cell(
            "ray-address-unreachable",
            "--ray-address where no cluster listens",
            ONE_LINE,
            "no Ray cluster answers at --ray-address 127.0.0.1:1",
            _c("datagen --num 1 --backend ray --ray-address 127.0.0.1:1 --out {tmp}/d"),
        ),
    ],
)

TRAIN = _prefixed(
    "train",
    [
        Cell(
            "steps",
            "--steps -1",
            ONE_LINE,
            "flowgrasp train: error: these options must be >= 1: {'steps': -1}",
            _c("train --steps -1"),
        ),
        Cell("lr", "--lr -1", ONE_LINE, "lr must be in (0, inf), got -1.0", _c("train --lr -1")),
        Cell("method", "--method gan", ONE_LINE, "unknown method 'gan'", _c("train --method gan")),
        Cell(
            "no-split",
            "a --train-dirs folder that is not a split",
            ONE_LINE,
            "no manifest.json in split directory",
            _c("train --train-dirs {tmp} --val-dir None --out-dir {tmp}/run"),
        ),
        Cell(
            "bad-manifest",
            "a manifest that is not JSON",
            ONE_LINE,
            "manifest.json: not valid JSON",
            _c(
                "train --train-dirs {tmp}/s --val-dir None --out-dir {tmp}/run",
                {"s/manifest.json": "{"},
            ),
        ),
        Cell(
            "out-is-file",
            "a file as --out-dir",
            ONE_LINE,
            "File exists",
            _c("train --train-dirs {split} --val-dir None --out-dir {tmp}/f", {"f": "a file"}),
        ),
        Cell(
            "corrupt-resume",
            "--resume from a corrupt train state",
            ONE_LINE,
            "train_state.json: not valid JSON",
            _c(
                "train --train-dirs {split} --val-dir None --out-dir {tmp}/run --resume",
                {"run/train_state.json": "{", "run/train_state.safetensors": b""},
            ),
        ),
        Cell(
            "device-cuda",
            "--device cuda on a machine without a CUDA GPU",
            ONE_LINE,
            "--device cuda: this machine has no CUDA GPU that torch can use",
            _c(
                "train --device cuda --steps 1 --train-dirs {split} --val-dir None "
                "--out-dir {tmp}/run",
                env=NO_GPU,
            ),
        ),
        Cell(
            "world-size",
            "a global batch that does not split over torchrun's processes",
            ONE_LINE,
            "batch_objects 16 (the global batch) does not split evenly over WORLD_SIZE 3",
            _c(
                "train --batch-objects 16 --steps 1 --train-dirs {split} --val-dir None "
                "--out-dir {tmp}/run",
                env={"WORLD_SIZE": "3", "RANK": "0", "LOCAL_RANK": "0"},
            ),
        ),
    ],
)

EVAL_POSE = _prefixed(
    "eval-pose",
    [
        Cell(
            "set",
            "--set nonexistent",
            ONE_LINE,
            "flowgrasp eval-pose: error: unknown test set 'nonexistent'",
            _c("eval-pose --set nonexistent --json {tmp}/e.json"),
        ),
        Cell(
            "device-cuda",
            "--device cuda on a machine without a CUDA GPU",
            ONE_LINE,
            "--device cuda: this machine has no CUDA GPU",
            _c("eval-pose --device cuda --json {tmp}/e.json", stop="evaluate", env=NO_GPU),
        ),
        Cell(
            "set-not-split",
            "a --set folder without a manifest",
            ONE_LINE,
            "unknown test set",
            _c("eval-pose --set {tmp} --json {tmp}/e.json"),
        ),
        Cell(
            "set-bad-manifest",
            "a --set manifest that is not JSON",
            ONE_LINE,
            "manifest.json: not valid JSON",
            _c("eval-pose --set {tmp}/s --json {tmp}/e.json", {"s/manifest.json": "{"}),
        ),
        Cell(
            "checkpoint-missing",
            "a --checkpoint that does not exist",
            ONE_LINE,
            "checkpoint file not found",
            _c("eval-pose --set {split} --checkpoint {tmp}/nope.safetensors --json {tmp}/e.json"),
        ),
        Cell(
            "checkpoint-corrupt",
            "a truncated --checkpoint",
            ONE_LINE,
            "not a readable safetensors file",
            _c("eval-pose --set {split} --checkpoint {bad_ckpt} --json {tmp}/e.json"),
        ),
        Cell(
            "candidates-0",
            "--num-candidates 0",
            ONE_LINE,
            "num_candidates must be >= 1, got 0",
            _c("eval-pose --set {split} --num-candidates 0 --json {tmp}/e.json"),
        ),
        Cell(
            "steps-0",
            "--steps 0",
            ONE_LINE,
            "steps must be >= 1, got 0",
            _c("eval-pose --set {split} --steps 0 --json {tmp}/e.json"),
        ),
        Cell(
            "steps-2000",
            "--steps 2000 (a named set was rendered for a minute before the refusal)",
            ONE_LINE,
            "steps must be 1-1000, got 2000",
            _c("eval-pose --set clean --steps 2000 --json {tmp}/e.json", stop="evaluate"),
        ),
        Cell(
            "candidates-100000",
            "--num-candidates 100000 (the first column ran before the refusal)",
            ONE_LINE,
            "num_candidates must be 1-10000 (pose samples per object), got 100000",
            _c(
                "eval-pose --set {split} --num-candidates 100000 --json {tmp}/e.json",
                stop="evaluate",
            ),
        ),
        Cell(
            "json-unwritable",
            "a --json whose folder cannot be made",
            ONE_LINE,
            "cannot write --json /proc/x/e.json: its folder /proc/x would be made in /proc",
            _c("eval-pose --set {split} --json /proc/x/e.json", stop="evaluate"),
        ),
        Cell(
            "compare",
            "a malformed --compare entry",
            ONE_LINE,
            "--compare entries are NAME=CHECKPOINT or 'icp'",
            _c("eval-pose --set {split} --compare nonsense --json {tmp}/e.json"),
        ),
        Cell(
            "max-objects--1",
            "--max-objects -1",
            ONE_LINE,
            "max_objects",
            _c("eval-pose --set {split} --max-objects -1 --json {tmp}/e.json", stop="evaluate"),
        ),
        Cell(
            "max-objects-0",
            "--max-objects 0",
            ONE_LINE,
            "max_objects",
            _c("eval-pose --set {split} --max-objects 0 --json {tmp}/e.json", stop="evaluate"),
        ),
        Cell(
            "batch-size-0",
            "--batch-size 0",
            ONE_LINE,
            "batch_size",
            _c("eval-pose --set {split} --batch-size 0 --json {tmp}/e.json", stop="evaluate"),
        ),
        Cell(
            "candidates-sweep-0",
            "--candidates 0",
            ONE_LINE,
            "candidates",
            _c("eval-pose --set {split} --candidates 0 --json {tmp}/e.json", stop="evaluate"),
        ),
        Cell(
            "json-dir",
            "a directory as --json",
            ONE_LINE,
            "is a directory",
            _c("eval-pose --set {split} --json {tmp}", stop="evaluate"),
        ),
        Cell(
            "workers-local",
            "--workers with the local backend (it estimates in one process)",
            ONE_LINE,
            "--workers counts Ray actors; it needs --backend ray",
            _c("eval-pose --set {split} --workers 4 --json {tmp}/e.json", stop="evaluate"),
        ),
        Cell(
            "ray-device-cuda",
            "--backend ray with --device cuda (the actors hold no GPU)",
            ONE_LINE,
            "--backend ray estimates on the actors' CPUs; --device cuda needs --backend local",
            _c(
                "eval-pose --set {split} --backend ray --device cuda --json {tmp}/e.json",
                stop="evaluate",
            ),
        ),
        Cell(
            "ray-address-unreachable",
            "--ray-address where no cluster listens",
            ONE_LINE,
            "no Ray cluster answers at --ray-address 127.0.0.1:1",
            _c(
                "eval-pose --set {split} --backend ray --ray-address 127.0.0.1:1 "
                "--json {tmp}/e.json",
                stop="evaluate",
            ),
        ),
        Cell(
            "corrupt-shard",
            "a truncated shard in --set",
            ONE_LINE,
            "shard_00000.npz",
            _c(
                "eval-pose --set {tmp}/s --json {tmp}/e.json",
                {"s/manifest.json": "COPY", "s/shard_00000.npz": b"PK\x03\x04truncated"},
            ),
        ),
    ],
)

EVAL_GRASP = _prefixed(
    "eval-grasp",
    [
        Cell(
            "episodes-0",
            "--episodes 0",
            ONE_LINE,
            "flowgrasp eval-grasp: error: --episodes and --workers must be at least 1",
            _c("eval-grasp --episodes 0 --json {tmp}/g.json"),
        ),
        Cell(
            "workers-0",
            "--workers 0",
            ONE_LINE,
            "--episodes and --workers must be at least 1",
            _c("eval-grasp --workers 0 --json {tmp}/g.json"),
        ),
        Cell(
            "category",
            "--categories teapot",
            ONE_LINE,
            "unknown category 'teapot'",
            _c("eval-grasp --categories teapot --json {tmp}/g.json"),
        ),
        Cell(
            "compare",
            "a malformed --compare entry",
            ONE_LINE,
            "--compare entries are PLANNER:ESTIMATOR",
            _c("eval-grasp --compare nonsense --json {tmp}/g.json"),
        ),
        Cell("scene", "--scene crowd", TYRO_BOX, "crowd", _c("eval-grasp --scene crowd")),
        Cell(
            "objects-9",
            "--scene clutter --objects 9",
            ONE_LINE,
            "objects",
            _c("eval-grasp --scene clutter --objects 9 --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "candidates-0",
            "--num-candidates 0",
            ONE_LINE,
            "num_candidates",
            _c("eval-grasp --num-candidates 0 --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "planner",
            "--planner nonsense",
            ONE_LINE,
            "unknown planner 'nonsense'",
            _c("eval-grasp --planner nonsense --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "estimator-none",
            "--estimator none with a planner that needs a pose estimate",
            ONE_LINE,
            "plans from a pose estimate; use a planner that needs none (['antipodal'])",
            _c("eval-grasp --estimator none --json {tmp}/g.json"),
        ),
        Cell(
            "checkpoint-missing",
            "a --checkpoint that does not exist",
            ONE_LINE,
            "checkpoint file not found",
            _c("eval-grasp --checkpoint {tmp}/nope.safetensors --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "json-dir",
            "a directory as --json",
            ONE_LINE,
            "is a directory",
            _c("eval-grasp --json {tmp}", stop="spawn"),
        ),
        Cell(
            "json-unwritable",
            "a --json in a folder that is a file",
            ONE_LINE,
            "bad.json is a file, not a folder",
            _c("eval-grasp --json {tmp}/bad.json/g.json", stop="spawn"),
        ),
        Cell(
            "contact-force-0",
            "--contact-force 0",
            ONE_LINE,
            "contact_force must be a positive force in N, got 0",
            _c("eval-grasp --contact-force 0 --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "checkpoint-truncated",
            "a truncated --checkpoint (every episode was an ERROR record, exit 0, before)",
            ONE_LINE,
            "bad.safetensors",
            _c("eval-grasp --checkpoint {bad_ckpt} --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "checkpoint-no-head",
            "a --checkpoint without its category head (a 0% table before)",
            ONE_LINE,
            "predicted perception needs the estimator's category head beside its checkpoint",
            _c("eval-grasp --checkpoint {nohead} --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "candidates-100000",
            "--num-candidates 100000 (a 0% table before)",
            ONE_LINE,
            "num_candidates must be 1-10000 (pose samples per object), got 100000",
            _c("eval-grasp --num-candidates 100000 --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "seed-negative",
            "--seed -1 (a 0% table before)",
            ONE_LINE,
            "--seed must be an integer in 0-9223372036854775758 (its 50 runs use seeds seed + 0 "
            ".. 49), got -1",
            _c("eval-grasp --seed -1 --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "backend-ray-missing",
            "--backend ray where Ray is not installed",
            ONE_LINE,
            '--backend ray needs Ray, an optional extra: pip install -e ".[ray]"',
            _c("eval-grasp --backend ray --json {tmp}/g.json", stop="spawn", hide=("ray",)),
        ),
        Cell(
            "ray-address-local",
            "--ray-address with the local backend",
            ONE_LINE,
            "--ray-address names a Ray cluster; it needs --backend ray",
            _c("eval-grasp --ray-address auto --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "ray-address-malformed",
            "--ray-address that is neither 'auto' nor HOST:PORT",
            ONE_LINE,
            "--ray-address must be 'auto' or HOST:PORT, got 'head'",
            _c("eval-grasp --backend ray --ray-address head --json {tmp}/g.json", stop="spawn"),
        ),
        Cell(
            "ray-address-unreachable",
            "--ray-address where no cluster listens (Ray retried it for minutes)",
            ONE_LINE,
            "no Ray cluster answers at --ray-address 127.0.0.1:1",
            _c(
                "eval-grasp --backend ray --ray-address 127.0.0.1:1 --json {tmp}/g.json",
                stop="spawn",
            ),
        ),
    ],
)

BENCH = _prefixed(
    "bench",
    [
        Cell(
            "repeats-0",
            "--repeats 0",
            ONE_LINE,
            "flowgrasp bench: error: repeats and threads must be >= 1, got 0, 2",
            _c("bench --repeats 0 --json {tmp}/b.json"),
        ),
        Cell(
            "threads-0",
            "--threads 0",
            ONE_LINE,
            "repeats and threads must be >= 1",
            _c("bench --threads 0 --json {tmp}/b.json"),
        ),
        Cell(
            "scenes-1",
            "--scenes 1",
            ONE_LINE,
            "scenes must be >= 2 (the first one warms up), got 1",
            _c("bench --scenes 1 --json {tmp}/b.json"),
        ),
        Cell(
            "planner",
            "--planner nonsense",
            ONE_LINE,
            "unknown planner 'nonsense'",
            _c("bench --planner nonsense --json {tmp}/b.json"),
        ),
        Cell(
            "json-dir",
            "a directory as --json",
            ONE_LINE,
            "is a directory; give a file name",
            _c("bench --json {tmp}"),
        ),
        Cell(
            "checkpoint-missing",
            "a --checkpoint that does not exist",
            ONE_LINE,
            "checkpoint file not found",
            _c("bench --checkpoint {tmp}/nope.safetensors --json {tmp}/b.json"),
        ),
        Cell(
            "checkpoint-corrupt",
            "a truncated --checkpoint",
            ONE_LINE,
            "not a readable safetensors file",
            _c("bench --checkpoint {bad_ckpt} --json {tmp}/b.json"),
        ),
    ],
)

PICK = _prefixed(
    "pick",
    [
        Cell(
            "objects-9",
            "--objects 9",
            ONE_LINE,
            "flowgrasp pick: error: objects must be 1-8, got 9",
            _c("pick --objects 9"),
        ),
        Cell(
            "json-unwritable",
            "a --json whose folder cannot be made (it failed after the pick)",
            ONE_LINE,
            "cannot write --json /proc/x/p.json: its folder /proc/x would be made in /proc does "
            "not take new files",
            _c("pick --json /proc/x/p.json"),
        ),
        Cell(
            "seed-negative",
            "--seed -1 (numpy's 'expected non-negative integer' before)",
            ONE_LINE,
            "flowgrasp pick: error: --seed must be an integer in 0-9223372036854775807, got -1",
            _c("pick --seed -1"),
        ),
        Cell(
            "objects-0",
            "--objects 0",
            ONE_LINE,
            "objects must be 1-8, got 0",
            _c("pick --objects 0"),
        ),
        Cell(
            "category",
            "--category teapot",
            ONE_LINE,
            "unknown category 'teapot'",
            _c("pick --category teapot"),
        ),
        Cell(
            "candidates-0",
            "--num-candidates 0",
            ONE_LINE,
            "num_candidates must be >= 1, got 0",
            _c("pick --num-candidates 0"),
        ),
        Cell(
            "planner",
            "--planner nonsense",
            ONE_LINE,
            "unknown planner 'nonsense'",
            _c("pick --planner nonsense"),
        ),
        Cell(
            "estimator-none",
            "--estimator none with a planner that needs a pose estimate",
            ONE_LINE,
            "plans from a pose estimate",
            _c("pick --estimator none"),
        ),
        Cell(
            "port-99999",
            "--port 99999",
            ONE_LINE,
            "port must be an integer in 1-65535, got 99999",
            _c("pick --port 99999"),
        ),
        Cell(
            "port-0",
            "--port 0",
            ONE_LINE,
            "port must be an integer in 1-65535, got 0",
            _c("pick --port 0"),
        ),
        Cell("estimator", "--estimator magic", TYRO_BOX, "magic", _c("pick --estimator magic")),
        Cell(
            "json-dir",
            "a directory as --json",
            ONE_LINE,
            "is a directory; give a file name",
            _c("pick --json {tmp}"),
        ),
        Cell(
            "checkpoint-missing",
            "a --checkpoint that does not exist",
            ONE_LINE,
            "checkpoint file not found",
            _c("pick --checkpoint {tmp}/nope.safetensors"),
        ),
        Cell(
            "checkpoint-corrupt",
            "a truncated --checkpoint",
            ONE_LINE,
            "not a readable safetensors file",
            _c("pick --checkpoint {bad_ckpt}"),
        ),
        Cell(
            "view-host",
            "--view on a host that is not this computer's",
            ONE_LINE,
            "cannot listen on host '203.0.113.7'",
            _c("pick --estimator oracle --perception oracle --view --host 203.0.113.7"),
        ),
    ],
)

VIEW = _prefixed(
    "view",
    [
        Cell(
            "port-99999",
            "--port 99999 (hung before)",
            ONE_LINE,
            "flowgrasp view: error: port must be an integer in 1-65535, got 99999",
            _c("view --port 99999"),
        ),
        Cell(
            "port-65536",
            "--port 65536",
            ONE_LINE,
            "port must be an integer in 1-65535",
            _c("view --port 65536"),
        ),
        Cell(
            "port-0",
            "--port 0",
            ONE_LINE,
            "port must be an integer in 1-65535, got 0",
            _c("view --port 0"),
        ),
        Cell(
            "host-foreign",
            "a host address that is not this computer's (hung before)",
            ONE_LINE,
            "cannot listen on host '203.0.113.7' (Cannot assign requested address): it is not "
            "an address of this computer; use 127.0.0.1, or 0.0.0.0 for every interface",
            _c("view --host 203.0.113.7"),
        ),
        Cell(
            "host-name",
            "a host name that does not resolve",
            ONE_LINE,
            "host 'no such host' is not an address or a known host name",
            _c("view --host 'no such host'"),
        ),
        Cell(
            "objects-0",
            "--objects 0",
            ONE_LINE,
            "objects must be 1-8, got 0",
            _c("view --objects 0"),
        ),
        Cell(
            "candidates-0",
            "--num-candidates 0",
            ONE_LINE,
            "num_candidates must be >= 1, got 0",
            _c("view --num-candidates 0"),
        ),
        Cell(
            "candidates-201",
            "--num-candidates 201 (viser's slider text before)",
            ONE_LINE,
            "num_candidates must be 1-200 in the web UI (its slider's range), got 201",
            _c("view --num-candidates 201"),
        ),
        Cell(
            "category",
            "--category teapot",
            ONE_LINE,
            "unknown category 'teapot'",
            _c("view --category teapot"),
        ),
        Cell(
            "export-dir",
            "a directory as --export",
            ONE_LINE,
            "is a directory; give an .html file name",
            _c("view --export {tmp}"),
        ),
        Cell(
            "export-dir-file",
            "a file as --export-dir",
            ONE_LINE,
            "is a file, not a folder",
            _c("view --export-dir {tmp}/f", {"f": "a file"}),
        ),
    ],
)

EXECUTABLE = _prefixed(
    "executable",
    [
        Cell(
            "view-port",
            "flowgrasp view --port 99999",
            ONE_LINE,
            "flowgrasp view: error: port must be an integer in 1-65535",
            _c("view --port 99999"),
        ),
        Cell(
            "pick-objects",
            "flowgrasp pick --objects 9 (pybullet's banner kept off stderr)",
            ONE_LINE,
            "flowgrasp pick: error: objects must be 1-8, got 9",
            _c("pick --objects 9"),
        ),
        Cell(
            "train-yaml",
            "flowgrasp train --config with a wrong type",
            ONE_LINE,
            "steps: expected an integer, got 'many' (str)",
            _c("train --config {tmp}/c.yaml", {"c.yaml": "steps: many\n"}),
        ),
        Cell(
            "train-tyro",
            "flowgrasp train --steps abc",
            TYRO_BOX,
            "invalid literal for int()",
            _c("train --steps abc"),
        ),
        Cell(
            "debug",
            "FLOWGRASP_DEBUG=1 flowgrasp view --port 99999",
            "exit 1, traceback",
            "Traceback (most recent call last)",
            _c("view --port 99999"),
        ),
    ],
)

CAPTURE_CLI = _prefixed(
    "estimate",
    [
        Cell(
            "capture-missing",
            "--capture names nothing",
            ONE_LINE,
            "no such capture folder",
            _c("estimate --capture {tmp}/nope"),
        ),
        Cell(
            "device-cuda",
            "--device cuda on a machine without a CUDA GPU",
            ONE_LINE,
            "--device cuda: this machine has no CUDA GPU",
            _c("estimate --capture {tmp}/nope --device cuda", env=NO_GPU),
        ),
        Cell(
            "capture-empty",
            "a capture folder without its files",
            ONE_LINE,
            "missing color: color.png",
            _c("estimate --capture {tmp}/empty", files={"empty/readme.txt": "notes"}),
        ),
        Cell(
            "candidates-0",
            "--num-candidates 0",
            ONE_LINE,
            "num_candidates must be >= 1, got 0",
            _c("estimate --capture {tmp} --num-candidates 0"),
        ),
        Cell(
            "seed-huge",
            "--seed 99999999999999999999 (torch's 'Overflow when unpacking long long' before)",
            ONE_LINE,
            "--seed must be an integer in 0-9223372036854775807, got 99999999999999999999",
            _c("estimate --capture {tmp} --seed 99999999999999999999"),
        ),
        Cell(
            "overlay-dir",
            "a directory as --overlay",
            ONE_LINE,
            "is a directory; give a file name",
            _c("estimate --capture {tmp} --overlay {tmp}"),
        ),
    ],
)

EXPORT_CAPTURE = _prefixed(
    "export-capture",
    [
        Cell(
            "not-empty",
            "an --out folder that holds other files",
            ONE_LINE,
            "is not empty; pass --overwrite",
            _c("export-capture --out {tmp}/out", files={"out/notes.txt": "mine"}),
        ),
        Cell(
            "objects-0",
            "--num-objects 0",
            ONE_LINE,
            "num_objects must be 1 to 6",
            _c("export-capture --out {tmp}/c --num-objects 0"),
        ),
        Cell(
            "sequence-0",
            "a sequence of no frames",
            ONE_LINE,
            "--sequence must be 1 to 1000 frames, got 0",
            _c("export-capture --out {tmp}/c --sequence 0"),
        ),
        Cell(
            "rate-0",
            "a sequence that does not move",
            ONE_LINE,
            "--rate must be a number in (0, 45] (degrees or centimetres a frame), got 0.0",
            _c("export-capture --out {tmp}/c --sequence 4 --rate 0"),
        ),
        Cell(
            "held-nothing",
            "a held sequence of a scene with nothing the open hand can take from above "
            "(scene 10: one bowl, 10.7 cm across)",
            ONE_LINE,
            "no object of scene 10 can be grasped from above and carried",
            _c(
                "export-capture --out {tmp}/c --kind single --seed 10 --sequence 3 "
                "--sequence-kind held"
            ),
        ),
    ],
)

_FRAME = {"seq/meta.json": "{}", "seq/000000_color.png": b"", "seq/000000_depth.png": b""}
"""A sequence's first frame (its files' contents are not read before the check fails)."""

TRACK = _prefixed(
    "track",
    [
        Cell(
            "missing",
            "--capture-seq names nothing",
            ONE_LINE,
            "no such capture sequence folder",
            _c("track --capture-seq {tmp}/nope"),
        ),
        Cell(
            "device-cuda",
            "--device cuda on a machine without a CUDA GPU",
            ONE_LINE,
            "--device cuda: this machine has no CUDA GPU",
            _c("track --capture-seq {tmp}/nope --device cuda", env=NO_GPU),
        ),
        Cell(
            "empty",
            "a folder without frames",
            ONE_LINE,
            "no frames; a sequence holds 000000_color.png, 000000_depth.png",
            _c("track --capture-seq {tmp}/empty", files={"empty/readme.txt": "notes"}),
        ),
        Cell(
            "single-capture",
            "a single capture's folder (color.png, depth.png, meta.json)",
            ONE_LINE,
            "holds one capture (color, depth, meta.json), not a sequence",
            _c(
                "track --capture-seq {tmp}/one",
                files={"one/color.png": b"", "one/depth.png": b"", "one/meta.json": "{}"},
            ),
        ),
        Cell(
            "no-depth",
            "a frame without its depth",
            ONE_LINE,
            "missing depth: 000001_depth.png or 000001_depth.npy or 000001_depth.exr",
            _c("track --capture-seq {tmp}/seq", files=_FRAME | {"seq/000001_color.png": b""}),
        ),
        Cell(
            "gap",
            "frames 000000 and 000002 without 000001",
            ONE_LINE,
            "frames 0 to 2 lack 1 number(s) (1); number the frames consecutively",
            _c(
                "track --capture-seq {tmp}/seq",
                files=_FRAME | {"seq/000002_color.png": b"", "seq/000002_depth.png": b""},
            ),
        ),
        Cell(
            "no-meta",
            "frames without meta.json",
            ONE_LINE,
            "missing meta.json (the intrinsics and depth scale every frame shares)",
            _c(
                "track --capture-seq {tmp}/seq",
                files={k: v for k, v in _FRAME.items() if "meta" not in k},
            ),
        ),
        Cell(
            "candidates-0",
            "--track-candidates 0",
            ONE_LINE,
            "--track-candidates must be an integer >= 1, got 0",
            _c("track --capture-seq {tmp} --track-candidates 0"),
        ),
        Cell(
            "json-dir",
            "a directory as --json",
            ONE_LINE,
            "is a directory; give a file name",
            _c("track --capture-seq {tmp} --json {tmp}"),
        ),
        Cell(
            "overlay-file",
            "a file as --overlay, which names a folder",
            ONE_LINE,
            "is a file; give a folder for the images",
            _c("track --capture-seq {tmp} --overlay {tmp}/f.png", files={"f.png": b""}),
        ),
    ],
)

EVAL_PERCEPTION = _prefixed(
    "eval-perception",
    [
        Cell(
            "frames-0",
            "--frames 0",
            ONE_LINE,
            "--frames and --num-candidates must be at least 1",
            _c("eval-perception --frames 0"),
        ),
        Cell(
            "seed-negative",
            "--seed -1",
            ONE_LINE,
            "--seed must be an integer in 0-",
            _c("eval-perception --seed -1"),
        ),
        Cell(
            "objects-9",
            "--objects 9",
            ONE_LINE,
            "objects must be 2 to 8",
            _c("eval-perception --objects 9"),
        ),
    ],
)

TRAIN_CATEGORY = _prefixed(
    "train-category",
    [
        Cell(
            "checkpoint-missing",
            "a --checkpoint that does not exist",
            ONE_LINE,
            "checkpoint file not found",
            _c("train-category --checkpoint {tmp}/nope.safetensors"),
        ),
        Cell(
            "train-dir-missing",
            "a --train-dir that holds no training split (refused before any rendering)",
            ONE_LINE,
            "no manifest.json in split directory",
            _c("train-category --train-dir {tmp}/none"),
        ),
        Cell(
            "views-not-views",
            "a --views file that holds something else (refused before any rendering)",
            ONE_LINE,
            "not a category-view file",
            _c("train-category --train-dir {split} --views {tmp}/v.npz", {"v.npz": "not views"}),
        ),
    ],
)

TRAIN_BOUNDARY = _prefixed(
    "train-boundary",
    [
        Cell(
            "no-steps",
            "--steps 0",
            ONE_LINE,
            "steps, batch >= 1, crop >= 16 and frames >= 2 are required",
            _c("train-boundary --steps 0"),
        ),
        Cell(
            "frames-not-frames",
            "a --frames-path that holds something else (refused before training)",
            ONE_LINE,
            "is not a file of boundary frames",
            _c("train-boundary --frames-path {tmp}/f.npz", {"f.npz": "not frames"}),
        ),
        Cell(
            "out-directory",
            "an --out that is a directory",
            ONE_LINE,
            "is a directory; name the weights file",
            _c("train-boundary --out {tmp}"),
        ),
    ],
)

TRAIN_CENTRES = _prefixed(
    "train-centres",
    [
        Cell(
            "no-steps",
            "--steps 0",
            ONE_LINE,
            "steps, batch >= 1, crop >= 16 and frames >= 2 are required",
            _c("train-centres --steps 0"),
        ),
        Cell(
            "frames-not-frames",
            "a --frames-path that holds something else (refused before training)",
            ONE_LINE,
            "is not a file of boundary frames",
            _c("train-centres --frames-path {tmp}/f.npz", {"f.npz": "not frames"}),
        ),
        Cell(
            "out-directory",
            "an --out that is a directory",
            ONE_LINE,
            "is a directory; name the weights file",
            _c("train-centres --out {tmp}"),
        ),
    ],
)

PERCEPTION = _prefixed(
    "perception",
    [
        Cell(
            "compare-perception",
            "an eval-grasp column with an unknown perception",
            ONE_LINE,
            "PLANNER:ESTIMATOR[:PERCEPTION[:SEGMENTER]]",
            _c("eval-grasp --compare robust:rfm:magic"),
        ),
        Cell(
            "compare-segmenter",
            "an eval-grasp column with an unknown segmenter",
            ONE_LINE,
            "segmenter colour|creases|boundary|votes), got 'robust:rfm:predicted:magic'",
            _c("eval-grasp --compare robust:rfm:predicted:magic"),
        ),
        Cell(
            "compare-segmenter-oracle",
            "an eval-grasp column that segments the oracle's masks",
            ONE_LINE,
            "a segmenter applies to predicted perception only",
            _c("eval-grasp --compare robust:rfm:oracle:boundary"),
        ),
        Cell(
            "oracle-estimator-predicted-masks",
            "the oracle estimator (true poses) with the predicted perception",
            ONE_LINE,
            "needs the true masks too",
            _c("pick --estimator oracle"),
        ),
    ],
)

BOX_OBJ = trimesh.creation.box(extents=(0.1, 0.06, 0.04)).export(file_type="obj")
"""A 10 x 6 x 4 cm box, the mesh of the object-set cells."""
GOOD = "mesh: b.obj, category: box, scale: 1.0"


def _set(entry: str = GOOD) -> dict:
    """Files of an object set {tmp}/s.yaml with one entry (a YAML flow mapping's body)."""
    return {"s.yaml": f"objects:\n  - {{{entry}}}\n", "b.obj": BOX_OBJ}


OBJECT_SET = _prefixed(
    "object-set",
    [
        Cell(
            "missing-mesh",
            "an entry whose mesh file does not exist (`mesh: nope.obj`)",
            ONE_LINE,
            "s.yaml: objects[0] ('nope'): mesh: mesh file not found: ",
            _c("pick --object-set {tmp}/s.yaml", _set("mesh: nope.obj, category: box")),
        ),
        Cell(
            "unknown-category",
            "an unknown category (`category: teapot`)",
            ONE_LINE,
            "s.yaml: objects[0] ('b'): category: unknown category 'teapot'",
            _c(
                "eval-grasp --object-set {tmp}/s.yaml",
                _set("mesh: b.obj, category: teapot"),
                stop="spawn",
            ),
        ),
        Cell(
            "scale-type",
            "a scale that is not a number (`scale: big`)",
            ONE_LINE,
            "s.yaml: objects[0] ('b'): scale: expected a number, got 'big'",
            _c(
                "eval-pose --object-set {tmp}/s.yaml",
                _set("mesh: b.obj, category: box, scale: big"),
                stop="evaluate",
            ),
        ),
        Cell(
            "rotation-2",
            "two angles where three are expected (`rotation_deg: [90, 0]`)",
            ONE_LINE,
            "objects[0] ('b'): rotation_deg: expected a list of 3 angles in degrees [rx, ry, rz]",
            _c(
                "datagen --object-set {tmp}/s.yaml --out {tmp}/d",
                _set(f"{GOOD}, rotation_deg: [90, 0]"),
            ),
        ),
        Cell(
            "rotation-and-matrix",
            "both `rotation_deg` and `T_canon_mesh` in one entry",
            ONE_LINE,
            "objects[0] ('b'): T_canon_mesh: give rotation_deg or T_canon_mesh, not both",
            _c(
                "view --object-set {tmp}/s.yaml",
                _set(
                    f"{GOOD}, rotation_deg: [0, 0, 90], T_canon_mesh: [[1, 0, 0, 0], "
                    "[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]"
                ),
            ),
        ),
        Cell(
            "unknown-field",
            "an unknown field (`colour: red`)",
            ONE_LINE,
            "objects[0] ('b'): unknown field(s) colour; allowed: mesh, category, scale, "
            "rotation_deg, T_canon_mesh",
            _c("pick --object-set {tmp}/s.yaml", _set(f"{GOOD}, colour: red")),
        ),
        Cell(
            "not-a-list",
            "`objects:` that is not a list",
            ONE_LINE,
            "s.yaml: 'objects' must be a non-empty list of objects",
            _c("eval-pose --object-set {tmp}/s.yaml", {"s.yaml": "objects: b.obj\n"}),
        ),
        Cell(
            "file-missing",
            "an object set that does not exist",
            ONE_LINE,
            "nope.yaml is not a file",
            _c("eval-grasp --object-set {tmp}/nope.yaml"),
        ),
        Cell(
            "file-missing-datagen",
            "an object set that does not exist (datagen)",
            ONE_LINE,
            "nope.yaml is not a file",
            _c("datagen --object-set {tmp}/nope.yaml --out {tmp}/d"),
        ),
        Cell(
            "pose-split-dir",
            "eval-pose: an object set with a split directory as --set (it needs a named set's "
            "sampling)",
            ONE_LINE,
            "--object-set is rendered with a named set's sampling: --set must be one of",
            _c("eval-pose --object-set {tmp}/s.yaml --set {split}", _set()),
        ),
        Cell(
            "samples-alone",
            "eval-pose: --object-set-samples without --object-set",
            ONE_LINE,
            "--object-set-samples needs --object-set",
            _c("eval-pose --object-set-samples 5"),
        ),
        Cell(
            "grasp-categories",
            "eval-grasp: --categories with --object-set",
            ONE_LINE,
            "with --object-set the episodes take the set's objects (leave --categories out)",
            _c("eval-grasp --object-set {tmp}/s.yaml --categories can", _set()),
        ),
        Cell(
            "view-category",
            "view: a --category the object set does not hold",
            ONE_LINE,
            "the object set holds no 'mug'; its categories: ['box']",
            _c("view --object-set {tmp}/s.yaml --category mug", _set()),
        ),
    ],
)

MATRIX = [
    ("flowgrasp (no or unknown subcommand)", "test_cli", TOP),
    ("--config FILE.yaml (any subcommand)", "test_cli", YAML),
    ("tyro's own parse errors", "test_cli", TYRO),
    ("flowgrasp datagen", "test_cli", DATAGEN),
    ("flowgrasp train", "test_cli", TRAIN),
    ("flowgrasp eval-pose", "test_cli", EVAL_POSE),
    ("flowgrasp eval-grasp", "test_cli", EVAL_GRASP),
    ("flowgrasp bench", "test_cli", BENCH),
    ("flowgrasp pick", "test_cli", PICK),
    ("flowgrasp view", "test_cli", VIEW),
    ("flowgrasp estimate", "test_cli", CAPTURE_CLI),
    ("flowgrasp export-capture", "test_cli", EXPORT_CAPTURE),
    ("flowgrasp track", "test_cli", TRACK),
    ("flowgrasp eval-perception", "test_cli", EVAL_PERCEPTION),
    ("flowgrasp train-category", "test_cli", TRAIN_CATEGORY),
    ("flowgrasp train-boundary", "test_cli", TRAIN_BOUNDARY),
    ("flowgrasp train-centres", "test_cli", TRAIN_CENTRES),
    ("--perception (pick, eval-grasp)", "test_cli", PERCEPTION),
    ("--object-set FILE (pick, eval-grasp, eval-pose, view, datagen)", "test_cli", OBJECT_SET),
    ("the installed flowgrasp executable", "test_executable", EXECUTABLE),
]


@pytest.fixture(scope="module")
def tiny_split(tmp_path_factory) -> Path:
    """A valid 4-object split (cans and boxes, 3 cm blobs 0.7 m away) in the shard format."""
    path = tmp_path_factory.mktemp("bad_input") / "split"
    path.mkdir()
    rng = np.random.default_rng(0)
    num, points = 4, 1024
    T = np.tile(np.eye(4, dtype=np.float32), (num, 1, 1))
    T[:, 2, 3] = 0.7
    arrays = {
        "points_cam": (rng.normal(size=(num, points, 3)) * 0.03 + [0, 0, 0.7]).astype(np.float32),
        "colors": np.zeros((num, points, 3), np.uint8),
        "num_visible": np.full(num, 500, np.int32),
        "visible_fraction": np.ones(num, np.float32),
        "T_cam_obj": T,
        "size": np.full((num, 3), 0.06, np.float32),
        "category": np.array([0, 1, 0, 1], np.int16),
        "symmetry": np.array([0, 1, 0, 1], np.int16),
        "instance_seed": np.arange(num, dtype=np.int64),
        "scene_seed": np.arange(num, dtype=np.int64),
    }
    write_shard(path / shard_file(0), arrays, points)
    categories = ["can", "box"]
    symmetries = {"can": Symmetry.continuous(flip=True), "box": Symmetry.box()}
    manifest = {
        "format_version": 2,
        "split": "test",
        "seed": 0,
        "num_objects": num,
        "num_points": points,
        "categories": categories,
        "symmetries": {c: symmetries[c].to_dict() for c in categories},
        "symmetry_groups": [symmetries[c].to_dict() for c in categories],
        "camera": {},
        "shards": [{"file": shard_file(0), "num_objects": num}],
        "options": {},
    }
    write_manifest(path, manifest)
    return path


class _WorkStartedError(Exception):
    """Raised where work starts: the input should have been refused before this point."""


def _prepare(cell: Cell, tmp: Path, split: Path, monkeypatch) -> list[str]:
    """Write the cell's files, stub out the work it must not reach, set its environment;
    -> its argv."""
    if "CUDA_VISIBLE_DEVICES" in cell.case.env and torch.cuda.is_initialized():
        pytest.skip("CUDA started in this process: hiding the GPU no longer takes effect")
    for name, value in cell.case.env.items():
        monkeypatch.setenv(name, value)
    for name in cell.case.hide:
        monkeypatch.setitem(sys.modules, name, None)
    bad_ckpt = tmp / "bad.safetensors"
    bad_ckpt.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{trunc")
    (tmp / "bad.json").write_text(SHIPPED_JSON.read_text())
    for name, content in cell.case.files.items():
        target = tmp / name
        target.parent.mkdir(parents=True, exist_ok=True)
        if content == "COPY":
            content = (split / name.split("/")[-1]).read_text()
        target.write_bytes(content) if isinstance(content, bytes) else target.write_text(content)
    if cell.case.stop == "evaluate":
        import flowgrasp.eval.eval_pose as eval_pose

        monkeypatch.setattr(eval_pose, "_run_column", _raise_reached)
    if cell.case.stop == "spawn":
        import flowgrasp.eval.eval_grasp as eval_grasp

        monkeypatch.setattr(eval_grasp, "WorkerPool", _raise_reached)
    nohead = tmp / "nohead.safetensors"  # the shipped model, its category head left behind
    if "{nohead}" in cell.case.argv:
        nohead.write_bytes(SHIPPED_JSON.with_suffix(".safetensors").read_bytes())
        nohead.with_suffix(".json").write_text(SHIPPED_JSON.read_text())
    text = cell.case.argv.format(tmp=tmp, split=split, bad_ckpt=bad_ckpt, nohead=nohead)
    return shlex.split(text)


def _raise_reached(*args, **kwargs):
    raise _WorkStartedError("the work started before the bad input was refused")


def _check(cell: Cell, rc: int, err: str) -> None:
    # A run that started shows its progress bar ("name:  0%|   | 0/4 [...]") before the
    # error; the error itself must still be one line of its own.
    lines = [line for line in err.replace("\r", "\n").splitlines() if line and "%|" not in line]
    assert "Traceback" not in err, err
    assert cell.message in err, err
    if cell.response == ONE_LINE:
        assert rc == 2, err
        assert len(lines) == 1, err
        assert lines[0].startswith(f"flowgrasp {cell.case.argv.split()[0]}: error: "), err
    elif cell.response == TYRO_BOX:
        assert rc == 2, err
        assert len(lines) > 1 and "--help" in err, err  # the box (ASCII when not a tty)
    else:
        assert rc == 2 and "usage: flowgrasp SUBCOMMAND" in err, err


@pytest.mark.parametrize(
    "cell", params([c for _, test, cells in MATRIX if test == "test_cli" for c in cells])
)
def test_cli(cell, tmp_path, tiny_split, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # a default output path would land here, not in the repo
    argv = _prepare(cell, tmp_path, tiny_split, monkeypatch)
    monkeypatch.delenv("FLOWGRASP_DEBUG", raising=False)
    rc = cli.main(argv)
    _check(cell, rc, capsys.readouterr().err)


_EXECUTABLE = Path(sys.executable).with_name("flowgrasp")


@pytest.mark.skipif(not _EXECUTABLE.exists(), reason="the flowgrasp command is not installed")
@pytest.mark.parametrize("cell", params(EXECUTABLE))
def test_executable(cell, tmp_path, tiny_split, monkeypatch):
    argv = _prepare(cell, tmp_path, tiny_split, monkeypatch)
    env = {k: v for k, v in os.environ.items() if k != "FLOWGRASP_DEBUG"}
    if cell.id == "executable-debug":
        env["FLOWGRASP_DEBUG"] = "1"
    proc = subprocess.run(
        [str(_EXECUTABLE), *argv],
        capture_output=True,
        text=True,
        timeout=120,  # a hang (the old --port 99999) fails here instead of blocking the run
        cwd=tmp_path,
        env=env,
    )
    if cell.id == "executable-debug":
        assert proc.returncode == 1 and cell.message in proc.stderr, proc.stderr
        assert "ValueError: port must be an integer in 1-65535" in proc.stderr
        return
    _check(cell, proc.returncode, proc.stderr)


def _doc_writer():
    spec = importlib.util.spec_from_file_location(
        "write_bad_input_doc", ROOT / "tests" / "write_bad_input_doc.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_doc_is_current():
    writer = _doc_writer()
    assert (ROOT / "docs" / "bad_input.md").read_text() == writer.render(), (
        "docs/bad_input.md is out of date: run python tests/write_bad_input_doc.py"
    )
