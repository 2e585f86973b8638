"""The ``flowgrasp`` command: one subcommand per job, each generated from a typed config.

``flowgrasp SUBCOMMAND [--config FILE.yaml] [--field value ...]``: the YAML file (if any)
sets the config's defaults, flags override them. ``flowgrasp SUBCOMMAND --help`` lists every
option with its docstring.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import sys
import typing
from pathlib import Path

import tyro
import yaml

# subcommand -> (module, config class); every module exposes ``run(cfg)``.
SUBCOMMANDS: dict[str, tuple[str, str, str]] = {
    "datagen": ("envs.datagen", "DatagenConfig", "Render a split of training or test data."),
    "train": ("perception.train", "TrainConfig", "Train the pose estimator (or a baseline)."),
    "eval-pose": ("flowgrasp.eval_pose", "EvalPoseConfig", "Pose metrics on a test set."),
    "eval-grasp": ("flowgrasp.eval_grasp", "EvalGraspConfig", "Grasp success-rate evaluation."),
    "bench": ("flowgrasp.bench", "BenchConfig", "Latency of the estimator and the planner."),
    "pick": ("flowgrasp.pick", "PickConfig", "One seeded pick: observe, estimate, plan, execute."),
    "view": ("flowgrasp.view", "ViewConfig", "Serve the viser web UI on a ready scene."),
}


def _usage() -> str:
    lines = ["usage: flowgrasp SUBCOMMAND [--config FILE.yaml] [options]", "", "subcommands:"]
    lines += [f"  {name:<11} {help_}" for name, (_, _, help_) in SUBCOMMANDS.items()]
    lines += ["", "flowgrasp SUBCOMMAND --help lists its options."]
    return "\n".join(lines)


def _from_dict(cls: type, values: dict, where: str) -> typing.Any:
    """Build dataclass ``cls`` from a (nested) dict, naming unknown keys in the error."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise SystemExit(f"{where}: unknown option(s) {unknown} for {cls.__name__}")
    kwargs = {}
    for key, value in values.items():
        field_type = hints[key]
        if dataclasses.is_dataclass(field_type) and isinstance(value, dict):
            value = _from_dict(field_type, value, f"{where}.{key}")
        elif isinstance(value, list):
            value = tuple(value) if typing.get_origin(field_type) is tuple else value
        kwargs[key] = value
    return cls(**kwargs)


def load_config(cls: type, path: str | Path) -> typing.Any:
    """A ``cls`` instance whose fields come from the YAML file at ``path``."""
    path = Path(path)
    if not path.is_file():
        raise SystemExit(f"config file not found: {path}")
    values = yaml.safe_load(path.read_text()) or {}
    if not isinstance(values, dict):
        raise SystemExit(f"{path}: expected a mapping of option names to values")
    return _from_dict(cls, values, str(path))


def _pop_config(args: list[str]) -> tuple[str | None, list[str]]:
    for i, arg in enumerate(args):
        if arg == "--config":
            if i + 1 >= len(args):
                raise SystemExit("--config needs a file name")
            return args[i + 1], args[:i] + args[i + 2 :]
        if arg.startswith("--config="):
            return arg.split("=", 1)[1], args[:i] + args[i + 1 :]
    return None, args


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"flowgrasp: unknown subcommand {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, cls_name, help_ = SUBCOMMANDS[name]
    module = importlib.import_module(module_name)
    cls = getattr(module, cls_name)
    config_path, rest = _pop_config(rest)
    default = load_config(cls, config_path) if config_path else None
    cfg = tyro.cli(cls, args=rest, default=default, prog=f"flowgrasp {name}", description=help_)
    try:
        result = module.run(cfg)
    except (ValueError, FileNotFoundError) as err:
        # Bad input (an unknown category, a missing checkpoint, ...) is reported, not
        # dumped as a traceback; FLOWGRASP_DEBUG=1 shows the traceback.
        if os.environ.get("FLOWGRASP_DEBUG"):
            raise
        print(f"flowgrasp {name}: error: {err}", file=sys.stderr)
        return 2
    return int(result) if isinstance(result, int) else 0


if __name__ == "__main__":
    raise SystemExit(main())
