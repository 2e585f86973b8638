"""Bad input to the perception entry points: a ValueError or FileNotFoundError that says what
and where, never another exception, a hang or a silent garbage estimate.

``MATRIX`` drives the tests and ``tests/write_bad_input_doc.py`` writes it to
docs/bad_input.md (``tests/app/test_bad_input_cli.py`` checks the doc is current).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from bad_input_cells import Cell, params
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from safetensors.torch import load_file, save_file

from perception.checkpoint import load_checkpoint, load_train_state, save_checkpoint
from perception.estimator import PoseEstimator
from perception.training.train import TrainConfig


def _points(num: int = 300, seed: int = 0) -> np.ndarray:
    """(num, 3) metres: a 3 cm blob 0.7 m in front of the camera."""
    rng = np.random.default_rng(seed)
    return rng.normal(size=(num, 3)) * 0.03 + np.array([0.05, -0.02, 0.7])


def _with(index: int, value: float) -> np.ndarray:
    points = _points()
    points.flat[index] = value
    return points


_RAGGED = [[0.0, 0.0, 0.7]] * 40 + [[0.0, 0.7]]

# case: (points, category, keyword arguments)
ESTIMATE = [
    Cell(
        "nan",
        "a NaN coordinate",
        "ValueError",
        "object 0: points_cam contains NaN or infinite coordinates",
        (_with(7, np.nan), "can", {}),
    ),
    Cell(
        "inf",
        "an infinite coordinate",
        "ValueError",
        "NaN or infinite",
        (_with(100, -np.inf), "can", {}),
    ),
    Cell(
        "empty",
        "an empty (0, 3) array",
        "ValueError",
        "0 points; at least 32 are needed",
        (np.zeros((0, 3)), "can", {}),
    ),
    Cell(
        "empty-list",
        "an empty list",
        "ValueError",
        "points_cam must have shape (N, 3), got (0,)",
        ([], "can", {}),
    ),
    Cell("few", "31 points", "ValueError", "31 points; at least 32", (_points(31), "can", {})),
    Cell(
        "1d",
        "a flat (3N,) array",
        "ValueError",
        "must have shape (N, 3), got (900,)",
        (_points().reshape(-1), "can", {}),
    ),
    Cell(
        "2-columns",
        "(N, 2) points",
        "ValueError",
        "must have shape (N, 3), got (300, 2)",
        (_points()[:, :2], "can", {}),
    ),
    Cell(
        "transposed",
        "(3, N) points",
        "ValueError",
        "must have shape (N, 3), got (3, 300)",
        (_points().T, "can", {}),
    ),
    Cell(
        "3d",
        "a (1, N, 3) batch array for one object",
        "ValueError",
        "must have shape (N, 3), got (1, 300, 3)",
        (_points()[None], "can", {}),
    ),
    Cell(
        "strings",
        "an array of strings",
        "ValueError",
        "must be an (N, 3) array of real numbers (metres)",
        (_points().astype(str), "can", {}),
    ),
    Cell(
        "objects-none",
        "an object array holding None (None reads as NaN)",
        "ValueError",
        "NaN or infinite",
        (np.full((40, 3), None), "can", {}),
    ),
    Cell(
        "objects-str",
        "an object array holding a string",
        "ValueError",
        "array of real numbers (metres): could not convert",
        (np.array([["x", 0.0, 0.7]] * 40, dtype=object), "can", {}),
    ),
    Cell(
        "bool",
        "a boolean array",
        "ValueError",
        "array of real numbers (metres): dtype bool",
        (np.ones((40, 3), bool), "can", {}),
    ),
    Cell(
        "complex", "a complex array", "ValueError", "dtype complex128", (_points() + 0j, "can", {})
    ),
    Cell(
        "ragged",
        "a ragged list of rows",
        "ValueError",
        "array of real numbers",
        (_RAGGED, "can", {}),
    ),
    Cell(
        "millimetres",
        "points in millimetres (x 1000)",
        "ValueError",
        "Are they in millimetres? points_cam is in metres",
        (_points() * 1000, "can", {}),
    ),
    Cell(
        "int-millimetres",
        "integer millimetres",
        "ValueError",
        "in millimetres",
        ((_points() * 1000).astype(np.int64), "can", {}),
    ),
    Cell(
        "huge",
        "1e30 coordinates",
        "ValueError",
        "reach 7.742e+29 m from the camera",
        (_points() * 1e30, "can", {}),
    ),
    Cell(
        "far",
        "an object 50 m away",
        "ValueError",
        "a tabletop object lies within 10 m",
        (_points() + [0, 0, 50], "can", {}),
    ),
    Cell(
        "wide",
        "points spanning 3 m",
        "ValueError",
        "span 3 m",
        (np.linspace([0, 0, 1], [3, 0, 1], 64), "can", {}),
    ),
    Cell(
        "one-point",
        "one point repeated",
        "ValueError",
        "the points are (nearly) one point",
        (np.tile([0.0, 0.0, 0.7], (64, 1)), "can", {}),
    ),
    Cell(
        "category",
        "an unknown category",
        "ValueError",
        "unknown category 'teapot'; this model knows ['can', 'box', 'mug']",
        (_points(), "teapot", {}),
    ),
    Cell(
        "category-type",
        "a category that is not a string",
        "ValueError",
        "a category is a name (str), got 3 (int)",
        (_points(), 3, {}),
    ),
    Cell(
        "candidates-0",
        "num_candidates=0",
        "ValueError",
        "num_candidates must be an integer >= 1",
        (_points(), "can", {"num_candidates": 0}),
    ),
    Cell(
        "candidates-float",
        "num_candidates=2.5",
        "ValueError",
        "num_candidates must be an integer >= 1, got 2.5",
        (_points(), "can", {"num_candidates": 2.5}),
    ),
    Cell(
        "candidates-str",
        "num_candidates='5'",
        "ValueError",
        "num_candidates must be an integer",
        (_points(), "can", {"num_candidates": "5"}),
    ),
    Cell(
        "candidates-nan",
        "num_candidates=NaN",
        "ValueError",
        "num_candidates must be an integer",
        (_points(), "can", {"num_candidates": float("nan")}),
    ),
    Cell(
        "candidates-huge",
        "num_candidates=10**9 (would exhaust memory)",
        "ValueError",
        "(at most 10000)",
        (_points(), "can", {"num_candidates": 10**9}),
    ),
    Cell(
        "steps-0",
        "steps=0",
        "ValueError",
        "steps must be an integer >= 1",
        (_points(), "can", {"steps": 0}),
    ),
    Cell(
        "steps-huge",
        "steps=10**6",
        "ValueError",
        "(at most 1000)",
        (_points(), "can", {"steps": 10**6}),
    ),
    Cell(
        "solver",
        "an unknown solver",
        "ValueError",
        "unknown solver 'rk4'",
        (_points(), "can", {"solver": "rk4"}),
    ),
    Cell(
        "likelihood",
        "an unknown likelihood mode",
        "ValueError",
        "unknown likelihood 'exactish'",
        (_points(), "can", {"likelihood": "exactish"}),
    ),
    Cell(
        "fusion-type",
        "fusion given as a string",
        "ValueError",
        "fusion must be a FusionConfig, got str",
        (_points(), "can", {"fusion": "cluster"}),
    ),
    Cell(
        "fusion-needs-likelihood",
        "likelihood 'none' with likelihood fusion",
        "ValueError",
        "fusion 'likelihood' needs likelihood",
        (_points(), "can", {"likelihood": "none"}),
    ),
    Cell(
        "generator",
        "a seed int as generator",
        "ValueError",
        "generator must be a torch.Generator or None, got int",
        (_points(), "can", {"generator": 0}),
    ),
]

ACCEPTED = [
    Cell(
        "float32", "float32 points", "accepted: finite estimate", "", _points().astype(np.float32)
    ),
    Cell("list", "a list of [x, y, z] lists", "accepted: finite estimate", "", _points().tolist()),
    Cell("tensor", "a torch tensor", "accepted: finite estimate", "", torch.from_numpy(_points())),
]

# case: (points_cam, categories)
BATCH = [
    Cell(
        "lengths",
        "2 clouds, 1 category",
        "ValueError",
        "got 2 point clouds but 1 categories",
        ([_points(), _points()], ["can"]),
    ),
    Cell("none", "no objects", "ValueError", "estimate_batch needs at least one object", ([], [])),
    Cell(
        "string-categories",
        "categories as one string",
        "ValueError",
        "categories must be a sequence of names, got the string 'can'",
        ([_points()], "can"),
    ),
    Cell(
        "single-array",
        "one (N, 3) array instead of a list",
        "ValueError",
        "got a single array of shape (300, 3)",
        (_points(), ["can"] * 300),
    ),
    Cell(
        "not-sequences",
        "a number for points_cam",
        "ValueError",
        "points_cam and categories must be sequences",
        (5, ["can"]),
    ),
    Cell(
        "second-bad",
        "the second object in millimetres",
        "ValueError",
        "object 1: points_cam reach",
        ([_points(), _points() * 1000], ["can", "box"]),
    ),
]


def _checkpoint_dir(tmp_path: Path, estimator: PoseEstimator) -> Path:
    save_checkpoint(tmp_path / "ckpt", model=estimator.model, meta=estimator.meta)
    return tmp_path / "ckpt"


def _edit_config(edit):
    def corrupt(ckpt: Path) -> Path:
        config = json.loads((ckpt / "config.json").read_text())
        edit(config)
        (ckpt / "config.json").write_text(json.dumps(config))
        return ckpt

    return corrupt


def _write(name: str, data: bytes | str):
    def corrupt(ckpt: Path) -> Path:
        target = ckpt / name
        target.write_bytes(data) if isinstance(data, bytes) else target.write_text(data)
        return ckpt

    return corrupt


def _truncate(ckpt: Path) -> Path:
    weights = ckpt / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    return ckpt


def _replace_weights(ckpt: Path, write) -> None:
    # The loaded tensors map the file: write a new one beside it, then swap it in.
    tensors = {k: v.clone() for k, v in load_file(ckpt / "model.safetensors").items()}
    write(tensors, ckpt / "new")
    (ckpt / "new").replace(ckpt / "model.safetensors")


def _pickle(ckpt: Path) -> Path:
    _replace_weights(ckpt, torch.save)
    return ckpt


def _nan_weights(ckpt: Path) -> Path:
    def write(tensors: dict, path: Path) -> None:
        name = sorted(tensors)[0]
        tensors[name] = torch.full_like(tensors[name], float("nan"))
        save_file(tensors, path)

    _replace_weights(ckpt, write)
    return ckpt


def _pt_file(ckpt: Path) -> Path:
    torch.save({}, ckpt / "model.pt")
    return ckpt / "model.pt"


def _directory_for_config(ckpt: Path) -> Path:
    (ckpt / "config.json").unlink()
    (ckpt / "config.json").mkdir()
    return ckpt


def _pop(key: str):
    return _edit_config(lambda config: config.pop(key))


def _set_model(key: str, value):
    return _edit_config(lambda config: config["model"].__setitem__(key, value))


# case: a function (checkpoint dir) -> the path to load
CHECKPOINT = [
    Cell(
        "missing",
        "a checkpoint directory that does not exist",
        "FileNotFoundError",
        "checkpoint file not found: ",
        lambda ckpt: ckpt.parent / "nope",
    ),
    Cell(
        "config-is-dir",
        "a directory where config.json should be",
        "FileNotFoundError",
        "checkpoint file not found: ",
        _directory_for_config,
    ),
    Cell(
        "truncated",
        "a truncated model.safetensors",
        "ValueError",
        "model.safetensors: not a readable safetensors file",
        _truncate,
    ),
    Cell(
        "empty-weights",
        "an empty model.safetensors",
        "ValueError",
        "not a readable safetensors file (Error while deserializing header",
        _write("model.safetensors", b""),
    ),
    Cell(
        "pickle",
        "a pickled torch file named model.safetensors",
        "ValueError",
        "a truncated copy or a pickled torch file? Checkpoints are never unpickled",
        _pickle,
    ),
    Cell(
        "pt-path",
        "a .pt file given as the checkpoint",
        "ValueError",
        "model.pt is neither a checkpoint directory nor a .safetensors/.json file",
        _pt_file,
    ),
    Cell(
        "nan-weights",
        "NaN weights (a diverged run)",
        "ValueError",
        "holds NaN or infinite values",
        _nan_weights,
    ),
    Cell(
        "not-json",
        "config.json that is not JSON",
        "ValueError",
        "config.json: not valid JSON (Expecting value at line 1)",
        _write("config.json", "model: ["),
    ),
    Cell(
        "binary-config",
        "config.json holding binary bytes",
        "ValueError",
        "config.json: not a text file",
        _write("config.json", b"\xff\xfe\x00"),
    ),
    Cell(
        "json-list",
        "config.json holding a list",
        "ValueError",
        "config.json: expected a JSON object, got list",
        _write("config.json", "[1, 2]"),
    ),
    Cell(
        "no-categories",
        "config.json without 'categories'",
        "ValueError",
        "config.json: checkpoint config lacks the key(s) ['categories']",
        _pop("categories"),
    ),
    Cell(
        "no-method",
        "config.json without 'method'",
        "ValueError",
        "lacks the key(s) ['method']",
        _pop("method"),
    ),
    Cell(
        "format-version",
        "an unknown format_version",
        "ValueError",
        "unsupported checkpoint format_version 7",
        _edit_config(lambda c: c.__setitem__("format_version", 7)),
    ),
    Cell(
        "categories-type",
        "categories that are not a list of names",
        "ValueError",
        "checkpoint 'categories' must be a list of names",
        _edit_config(lambda c: c.__setitem__("categories", "can")),
    ),
    Cell(
        "model-key",
        "a model config without num_categories",
        "ValueError",
        "malformed checkpoint 'model' or 'symmetries' entry",
        _edit_config(lambda c: c["model"].pop("num_categories")),
    ),
    Cell(
        "method",
        "an unknown method",
        "ValueError",
        "unknown method 'gan'",
        _edit_config(lambda c: c.__setitem__("method", "gan")),
    ),
    Cell(
        "metric-scale",
        "a negative metric_scale",
        "ValueError",
        "model metric_scale must be a positive number, got -0.1",
        _set_model("metric_scale", -0.1),
    ),
    Cell(
        "num-points",
        "num_points given as a string",
        "ValueError",
        "model num_points must be a positive integer, got 'abc'",
        _set_model("num_points", "abc"),
    ),
    Cell(
        "shape",
        "weights of another architecture",
        "ValueError",
        "has shape",
        _set_model("field_hidden", 32),
    ),
]

# case: TrainConfig keyword arguments
TRAIN_CONFIG = [
    Cell(
        "steps",
        "steps=-1",
        "ValueError",
        "these options must be >= 1: {'steps': -1}",
        {"steps": -1},
    ),
    Cell("batch", "batch_objects=0", "ValueError", "'batch_objects': 0", {"batch_objects": 0}),
    Cell("lr", "lr=0", "ValueError", "lr must be in (0, inf), got 0", {"lr": 0.0}),
    Cell("lr-nan", "lr=NaN", "ValueError", "lr must be in (0, inf), got nan", {"lr": float("nan")}),
    Cell(
        "decay",
        "decay_fraction=2",
        "ValueError",
        "decay_fraction must be in [0, 1], got 2",
        {"decay_fraction": 2.0},
    ),
    Cell("ema", "ema_decay=1", "ValueError", "ema_decay must be in [0, 1)", {"ema_decay": 1.0}),
    Cell(
        "dropout",
        "max_dropout=1 (every point dropped)",
        "ValueError",
        "max_dropout must be in [0, 1)",
        {"max_dropout": 1.0},
    ),
    Cell("method", "an unknown method", "ValueError", "unknown method 'gan'", {"method": "gan"}),
    Cell(
        "encoder",
        "no encoder widths",
        "ValueError",
        "encoder_dims must be positive widths",
        {"encoder_dims": ()},
    ),
    Cell(
        "train-dirs",
        "no training split",
        "ValueError",
        "train_dirs needs at least one split directory",
        {"train_dirs": ()},
    ),
    Cell("late-bias", "late_bias=-2", "ValueError", "late_bias must be > -1", {"late_bias": -2.0}),
]

TRAIN_STATE = [
    Cell(
        "missing",
        "no train state in the run directory",
        "FileNotFoundError",
        "train state file not found",
        None,
    ),
    Cell(
        "not-json",
        "a train_state.json that is not JSON",
        "ValueError",
        "train_state.json: not valid JSON",
        "{",
    ),
    Cell(
        "keys",
        "a train_state.json without its keys",
        "ValueError",
        "train state lacks the key(s) ['state', 'param_groups', 'optim_scalars']",
        "{}",
    ),
]

MATRIX = [
    ("PoseEstimator.estimate", "test_estimate_refuses", ESTIMATE),
    ("PoseEstimator.estimate (accepted inputs)", "test_estimate_accepts", ACCEPTED),
    ("PoseEstimator.estimate_batch", "test_estimate_batch_refuses", BATCH),
    ("load_checkpoint / PoseEstimator.from_checkpoint", "test_load_checkpoint_refuses", CHECKPOINT),
    ("TrainConfig (perception.training.train)", "test_train_config_refuses", TRAIN_CONFIG),
    ("load_train_state (train --resume)", "test_load_train_state_refuses", TRAIN_STATE),
    (
        "PoseEstimator.estimate_batch, random inputs (hypothesis)",
        "test_any_batch_gives_a_value_error_or_a_finite_estimate",
        [
            Cell(
                "",
                "1-3 clouds, each with at most one random defect (shape, count, dtype, spread, "
                "a NaN/inf anywhere)",
                "ValueError exactly when a cloud is defective, else finite estimates",
                "",
                None,
            )
        ],
    ),
]


_ERRORS = {"ValueError": ValueError, "FileNotFoundError": FileNotFoundError}


@pytest.mark.parametrize("cell", params(ESTIMATE))
def test_estimate_refuses(tiny_estimator, cell):
    points, category, kwargs = cell.case
    with pytest.raises(_ERRORS[cell.response]) as info:
        tiny_estimator.estimate(points, category, **{"num_candidates": 4, **kwargs})
    assert cell.message in str(info.value)


@pytest.mark.parametrize("cell", params(ACCEPTED))
def test_estimate_accepts(tiny_estimator, cell):
    est = tiny_estimator.estimate(cell.case, "box", num_candidates=4, steps=3)
    assert np.isfinite(est.T_cam_obj).all() and np.isfinite(est.size).all()
    # The fused pose sits near the cloud, so the points were read as metres, unscaled.
    assert np.linalg.norm(est.T_cam_obj[:3, 3] - _points().mean(axis=0)) < 1.0


@pytest.mark.parametrize("cell", params(BATCH))
def test_estimate_batch_refuses(tiny_estimator, cell):
    points, categories = cell.case
    with pytest.raises(_ERRORS[cell.response]) as info:
        tiny_estimator.estimate_batch(points, categories, num_candidates=4)
    assert cell.message in str(info.value)


@pytest.mark.parametrize("cell", params(CHECKPOINT))
def test_load_checkpoint_refuses(tmp_path, tiny_estimator, cell):
    path = cell.case(_checkpoint_dir(tmp_path, tiny_estimator))
    with pytest.raises(_ERRORS[cell.response]) as info:
        PoseEstimator.from_checkpoint(path)
    assert cell.message in str(info.value)
    if cell.response == "ValueError" and cell.id != "shape":
        assert str(path) in str(info.value)  # says where, not only what


@pytest.mark.parametrize("cell", params(TRAIN_CONFIG))
def test_train_config_refuses(cell):
    with pytest.raises(_ERRORS[cell.response]) as info:
        TrainConfig(**cell.case)
    assert cell.message in str(info.value)


@pytest.mark.parametrize("cell", params(TRAIN_STATE))
def test_load_train_state_refuses(tmp_path, tiny_estimator, cell):
    if cell.case is not None:
        save_file({}, tmp_path / "train_state.safetensors")
        (tmp_path / "train_state.json").write_text(cell.case)
    model = tiny_estimator.model
    optimizer = torch.optim.AdamW(model.parameters())
    with pytest.raises(_ERRORS[cell.response]) as info:
        load_train_state(tmp_path, model=model, optimizer=optimizer)
    assert cell.message in str(info.value)


def test_a_valid_checkpoint_still_loads(tmp_path, tiny_estimator):
    # The control for the cells above: the unedited checkpoint loads and matches.
    model, meta = load_checkpoint(_checkpoint_dir(tmp_path, tiny_estimator))
    assert meta == tiny_estimator.meta


_DEFECTS = [None, None, None, "shape", "few", "dtype", "integers", "scale", "nonfinite"]


@st.composite
def _clouds(draw) -> tuple[np.ndarray, bool | None]:
    """A cloud with at most one random defect (shape, count, dtype, spread, a NaN/inf at a
    random place) and whether it is a valid input (None for integer coordinates, whose
    validity depends on how the cast rounds)."""
    defect = draw(st.sampled_from(_DEFECTS))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    cloud = _points(draw(st.integers(32, 200)), seed=int(rng.integers(1000)))
    if defect == "shape":
        shape = draw(
            st.one_of(
                st.tuples(st.integers(32, 80), st.sampled_from([1, 2, 4, 5])),
                st.tuples(st.integers(0, 300)),
                st.tuples(st.integers(1, 3), st.integers(32, 60), st.just(3)),
            )
        )
        cloud = rng.normal(size=shape) * 0.03 + 0.7
    elif defect == "few":
        cloud = cloud[: draw(st.integers(0, 31))]
    elif defect == "dtype":
        cloud = cloud.astype(draw(st.sampled_from([np.bool_, np.complex128, str, "datetime64[s]"])))
    elif defect == "integers":
        cloud = cloud.astype(draw(st.sampled_from([np.int64, np.int16, np.uint8])))
        return cloud, None
    elif defect == "scale":
        spread = draw(st.sampled_from([1e-6, 3.0, 1e3, 1e30]))
        cloud = (cloud - cloud.mean(axis=0)) * spread / 0.03 + cloud.mean(axis=0)
    elif defect == "nonfinite":
        cloud.flat[draw(st.integers(0, cloud.size - 1))] = draw(
            st.sampled_from([np.nan, np.inf, -np.inf])
        )
    else:
        cloud = cloud.astype(draw(st.sampled_from([np.float64, np.float32, object])))
    return cloud, defect is None


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(clouds=st.lists(_clouds(), min_size=1, max_size=3))
def test_any_batch_gives_a_value_error_or_a_finite_estimate(tiny_estimator, clouds):
    arrays, valid = [c for c, _ in clouds], [v for _, v in clouds]
    categories = ["can", "box", "mug"][: len(arrays)]
    try:
        estimates = tiny_estimator.estimate_batch(arrays, categories, num_candidates=3, steps=2)
    except ValueError as err:
        assert not all(v is True for v in valid), f"a valid batch was refused: {err}"
        event("refused")
        return
    event("estimated")
    assert not any(v is False for v in valid), "an invalid cloud was accepted"
    for est in estimates:
        assert np.isfinite(est.T_cam_obj).all() and np.isfinite(est.size).all()
        assert (est.size > 0).all()
