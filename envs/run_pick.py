"""One seeded pick on the shipped model: ``python envs/run_pick.py [--seed S] [--objects N]``.

The same program as ``flowgrasp pick``; ``--help`` lists every option. ``--task place``
(first) runs ``flowgrasp place`` instead: pick one object and set it down upright at a
target (``python envs/run_pick.py --task place --seed S``).
"""

import os
import sys

# Run as a script, this file's folder heads sys.path and its modules (camera, shapes, ...)
# would shadow top-level ones; the package is imported as ``envs`` instead.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

from flowgrasp.cli import main  # noqa: E402  (after the sys.path fix above)

TASKS = {"pick": "pick", "place": "place"}
"""``--task`` -> the flowgrasp subcommand it runs."""


def _command(argv: list[str]) -> list[str]:
    """The flowgrasp command line of this script's arguments: ``--task T`` (or
    ``--task=T``) chooses the subcommand, 'pick' by default; the rest is passed on."""
    task, rest, i = "pick", [], 0
    while i < len(argv):
        arg = argv[i]
        if arg == "--task" or arg.startswith("--task="):
            value = (
                arg.partition("=")[2] if "=" in arg else (argv[i + 1] if i + 1 < len(argv) else "")
            )
            i += 1 if "=" in arg else 2
            if value not in TASKS:
                raise SystemExit(f"--task must be one of {', '.join(TASKS)}, got {value!r}")
            task = value
            continue
        rest.append(arg)
        i += 1
    return [TASKS[task], *rest]


if __name__ == "__main__":
    sys.exit(main(_command(sys.argv[1:])))
