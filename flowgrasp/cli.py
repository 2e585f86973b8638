"""The ``flowgrasp`` command: one subcommand per job, each generated from a typed config.

``flowgrasp SUBCOMMAND [--config FILE.yaml] [--field value ...]``: the YAML file (if any)
sets the config's defaults, flags override them. ``flowgrasp SUBCOMMAND --help`` lists every
option with its docstring.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import os
import sys
import tempfile
import types
import typing
from pathlib import Path, PurePath

import tyro
import yaml

# subcommand -> (module, config class); every module exposes ``run(cfg)``.
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "datagen": (
        "flowgrasp.datagen",
        "DatagenCommandConfig",
        "Render a split of training or test data.",
    ),
    "train": (
        "perception.training.train",
        "TrainConfig",
        "Train the pose estimator (or a baseline).",
    ),
    "train-category": (
        "flowgrasp.train_category",
        "TrainCategoryConfig",
        "Fit the category head on the estimator's point encoder.",
    ),
    "train-boundary": (
        "flowgrasp.train_boundary",
        "TrainBoundaryConfig",
        "Train the network that finds boundaries between touching objects.",
    ),
    "train-centres": (
        "flowgrasp.train_centres",
        "TrainCentresConfig",
        "Train the network that votes for each object pixel's object centre.",
    ),
    "eval-pose": ("flowgrasp.eval.eval_pose", "EvalPoseConfig", "Pose metrics on a test set."),
    "eval-perception": (
        "flowgrasp.eval.eval_perception",
        "EvalPerceptionConfig",
        "Segmentation, categories and poses from rendered frames.",
    ),
    "eval-category": (
        "flowgrasp.eval.eval_category",
        "EvalCategoryConfig",
        "Category head: accuracy, calibration, unknown-shape rejection.",
    ),
    "eval-place": (
        "flowgrasp.eval.eval_place",
        "EvalPlaceConfig",
        "Pick-and-place success rate over seeded episodes.",
    ),
    "eval-track": (
        "flowgrasp.eval.eval_track",
        "EvalTrackConfig",
        "Tracking against per-frame estimation on scripted sequences.",
    ),
    "eval-grasp": (
        "flowgrasp.eval.eval_grasp",
        "EvalGraspConfig",
        "Grasp success-rate evaluation.",
    ),
    "bench": ("flowgrasp.bench", "BenchConfig", "Latency of the estimator and the planner."),
    "pick": ("flowgrasp.pick", "PickConfig", "One seeded pick: observe, estimate, plan, execute."),
    "place": (
        "flowgrasp.place",
        "PlaceTaskConfig",
        "Pick one object and set it down upright at a target.",
    ),
    "estimate": (
        "flowgrasp.estimate",
        "EstimateConfig",
        "Objects and poses of an RGB-D capture from files.",
    ),
    "track": (
        "flowgrasp.track",
        "TrackCaptureConfig",
        "Track every object of an RGB-D capture sequence from files.",
    ),
    "export-capture": (
        "flowgrasp.export_capture",
        "ExportCaptureConfig",
        "Write a simulated frame or sequence as captures (with the truth).",
    ),
    "view": ("flowgrasp.view", "ViewConfig", "Serve the viser web UI on a ready scene."),
    "soak": (
        "flowgrasp.eval.soak",
        "SoakConfig",
        "Many seeded episodes, workers killed on purpose.",
    ),
    "bench-collision": (
        "flowgrasp.bench_collision",
        "CollisionBenchConfig",
        "Convex decompositions against meshes with known concavities.",
    ),
}


def _usage() -> str:
    lines = ["usage: flowgrasp SUBCOMMAND [--config FILE.yaml] [options]", "", "subcommands:"]
    lines += [f"  {name:<15} {help_}" for name, (_, _, help_) in SUBCOMMANDS.items()]
    lines += ["", "flowgrasp SUBCOMMAND --help lists its options."]
    return "\n".join(lines)


def _from_dict(cls: type, values: dict, where: str) -> typing.Any:
    """Build dataclass ``cls`` from a (nested) YAML mapping, checking every value against the
    field's type hint (tyro does not check defaults): a ValueError naming the key otherwise."""
    kwargs = _coerced(cls, values, where)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from err


def _coerced(cls: type, values: dict, where: str) -> dict:
    """The mapping's values as the types of ``cls``'s fields; a ValueError naming the key
    for an unknown option or a value of the wrong type."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(str(k) for k in set(values) - names)
    if unknown:
        raise ValueError(f"{where}: unknown option(s) {unknown} for {cls.__name__}")
    return {key: _coerce(value, hints[key], f"{where}: {key}") for key, value in values.items()}


def _required(cls: type) -> list[str]:
    """The fields of ``cls`` without a default (a command's required flags)."""
    return [
        f.name
        for f in dataclasses.fields(cls)
        if f.init and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]


def _coerce(value: typing.Any, hint: typing.Any, where: str) -> typing.Any:
    """``value`` (as YAML gives it) as an instance of type ``hint``; ValueError if it is not."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, arg, where)
            except ValueError:
                continue
        raise _type_error(value, hint, where)
    if origin is typing.Literal:
        # 1 == True: compare types too, so that `flag: 1` does not pass for Literal[True].
        if any(value == a and type(value) is type(a) for a in args):
            return value
        raise _type_error(value, hint, where)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise _type_error(value, hint, where)
        items = args[:1] * len(value) if len(args) == 2 and args[1] is Ellipsis else args
        if len(items) != len(value):
            raise _type_error(value, hint, where)
        return tuple(_coerce(v, t, f"{where}[{i}]") for i, (v, t) in enumerate(zip(value, items)))
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise _type_error(value, hint, where)
        return _from_dict(hint, value, where)
    if hint is bool:
        ok = isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif hint is float:
        # PyYAML reads 1e-3 (no dot) as a string: take any string float() reads.
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise _type_error(value, hint, where) from None
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        ok = ok and math.isfinite(value)
        value = float(value) if ok else value
    elif hint is str:
        ok = isinstance(value, str)
    elif isinstance(hint, type) and issubclass(hint, PurePath):
        ok = isinstance(value, (str, PurePath)) and str(value) != ""
        value = hint(value) if ok else value
    else:
        ok = True  # a type these configs do not use: left to the config's own checks
    if not ok:
        raise _type_error(value, hint, where)
    return value


def _describe(hint: typing.Any) -> str:
    """A type hint in words: 'an integer', 'a list of 2 numbers', 'a path or null', ..."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        words = [_describe(a) for a in args if a is not type(None)]
        return " or ".join(words + (["null"] if type(None) in args else []))
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(args[0])}"
        return f"a list of {len(args)} {_plural(args[0])}" if len(set(args)) == 1 else "a list"
    if dataclasses.is_dataclass(hint):
        return f"a mapping of {hint.__name__} options"
    words = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    if hint in words:
        return words[hint]
    if isinstance(hint, type) and issubclass(hint, PurePath):
        return "a path"
    return getattr(hint, "__name__", str(hint))


def _plural(hint: typing.Any) -> str:
    words = {int: "integers", float: "numbers", str: "strings", bool: "booleans"}
    return words.get(hint, _describe(hint))


def _type_error(value: typing.Any, hint: typing.Any, where: str) -> ValueError:
    got = f"{value!r} ({type(value).__name__})"
    return ValueError(f"{where}: expected {_describe(hint)}, got {got}")


def load_config(cls: type, path: str | Path) -> typing.Any:
    """A ``cls`` instance whose fields come from the YAML file at ``path``.

    Raises FileNotFoundError if there is no such file, ValueError (naming the file and the
    key) for unreadable or invalid YAML, a top level that is not a mapping, unknown keys and
    values of the wrong type.
    """
    return _from_dict(cls, _read_yaml(path), str(path))


def _config_parser(cls: type, path: str) -> type:
    """The class the command line is parsed into under ``--config path``: the file's values
    are its defaults, so flags override them and complete them (a required option the file
    leaves out stays a required flag). A file that holds every required option is checked
    alone first, its errors named by the file."""
    values = _coerced(cls, _read_yaml(path), path)
    if all(name in values for name in _required(cls)):
        _from_dict(cls, values, path)
    return _lenient(cls, defaults=values)


def _read_yaml(path: str | Path) -> dict:
    """The top-level mapping of the YAML file at ``path`` (see :func:`load_config`)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"config {path} is a directory, not a YAML file")
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        values = yaml.safe_load(path.read_text())
    except OSError as err:
        raise ValueError(f"cannot read config file {path}: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not a text file ({err.reason} at byte {err.start})") from err
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        at = "" if mark is None else f" at line {mark.line + 1}, column {mark.column + 1}"
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ValueError(f"{path}: not valid YAML ({problem}{at})") from err
    values = {} if values is None else values
    if not isinstance(values, dict):
        raise ValueError(
            f"{path}: expected a mapping of option names to values, got {type(values).__name__}"
        )
    return values


def _pop_config(args: list[str]) -> tuple[str | None, list[str]]:
    for i, arg in enumerate(args):
        if arg == "--config":
            if i + 1 >= len(args):
                raise ValueError("--config needs a file name")
            return args[i + 1], args[:i] + args[i + 2 :]
        if arg.startswith("--config="):
            return arg.split("=", 1)[1], args[:i] + args[i + 1 :]
    return None, args


def _lenient(cls: type, defaults: dict | None = None) -> type:
    """``cls`` without its ``__post_init__`` checks, for tyro to parse into; ``defaults``
    (field name -> value) replace the defaults of those fields.

    tyro draws a config's own ValueError as a multi-line box; parsing into this subclass
    and then building ``cls`` (:func:`_validated`) reports it on one line like every other
    bad input. Field docstrings and the help text are inherited unchanged.
    """
    attrs = {
        "__post_init__": lambda self: None,
        "__doc__": cls.__doc__,
        "__module__": cls.__module__,
        "__qualname__": cls.__qualname__,
    }
    if not defaults:
        return type(cls.__name__, (cls,), attrs)
    hints = typing.get_type_hints(cls)
    fields = [
        # A factory for every value: dataclasses refuse an unhashable default (a nested config).
        (name, hints[name], dataclasses.field(default_factory=lambda v=value: v))
        for name, value in defaults.items()
    ]
    frozen = cls.__dataclass_params__.frozen
    # kw_only: a field given a default here may precede a required one in ``cls``.
    return dataclasses.make_dataclass(
        cls.__name__, fields, bases=(cls,), namespace=attrs, frozen=frozen, kw_only=True
    )


def _validated(cls: type, parsed: typing.Any) -> typing.Any:
    """The ``cls`` instance holding ``parsed``'s fields, checked by ``cls.__post_init__``."""
    return cls(**{f.name: getattr(parsed, f.name) for f in dataclasses.fields(cls) if f.init})


def _import_pybullet_quietly() -> None:
    """Import pybullet (if installed) without its C-level build banner on stderr.

    pybullet prints "pybullet build time: ..." to file descriptor 2 on import, which would
    make every error of a simulation subcommand two lines. Anything else it prints there
    is passed on.
    """
    if "pybullet" in sys.modules:
        return
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            importlib.import_module("pybullet")
        except ImportError:
            pass
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        captured.seek(0)
        lines = captured.read().decode(errors="replace").splitlines()
    rest = [line for line in lines if not line.startswith("pybullet build time")]
    if rest:
        print("\n".join(rest), file=sys.stderr)


def _report(name: str, message: object) -> None:
    # A progress bar the run left open would share the terminal line with the message:
    # close it first, so that the error starts a line of its own.
    from tqdm import tqdm

    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()
    # One line whatever the message holds (a library's multi-line text, a path's newline).
    text = " ".join(str(message).split())
    print(f"flowgrasp {name}: error: {text}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run ``flowgrasp SUBCOMMAND ...``; returns the exit status.

    Bad input (an unknown category, a missing or corrupt file, a YAML value of the wrong
    type, an option out of range) ends with one line on stderr and status 2, not a
    traceback; tyro's own parse errors (an unknown flag, a value that is not an int) keep
    its box, also with status 2. FLOWGRASP_DEBUG=1 shows the traceback instead.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"flowgrasp: unknown subcommand {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, cls_name, help_ = SUBCOMMANDS[name]
    _import_pybullet_quietly()
    module = importlib.import_module(module_name)
    cls = getattr(module, cls_name)
    debug = bool(os.environ.get("FLOWGRASP_DEBUG"))
    try:
        config_path, rest = _pop_config(rest)
        parser = _config_parser(cls, config_path) if config_path else _lenient(cls)
        parsed = tyro.cli(parser, args=rest, prog=f"flowgrasp {name}", description=help_)
        result = module.run(_validated(cls, parsed))
    except (ValueError, OSError) as err:
        # OSError: an unreadable path, a directory where a file is expected, a file where
        # a directory is, a host that cannot be bound.
        if debug:
            raise
        _report(name, err)
        return 2
    except SystemExit as exit_:
        # Apps stop on bad input with SystemExit(message), which would exit with status 1;
        # tyro exits with an int status after printing (2 for a parse error, 0 for --help).
        if not isinstance(exit_.code, str):
            return 0 if exit_.code is None else int(exit_.code)
        if debug:
            raise
        _report(name, exit_.code)
        return 2
    return int(result) if isinstance(result, int) else 0


if __name__ == "__main__":
    raise SystemExit(main())
