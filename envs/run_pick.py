"""One seeded pick on the shipped model: ``python envs/run_pick.py [--seed S] [--objects N]``.

The same program as ``flowgrasp pick``; ``--help`` lists every option.
"""

import os
import sys

# Run as a script, this file's folder heads sys.path and its modules (camera, shapes, ...)
# would shadow top-level ones; the package is imported as ``envs`` instead.
_here = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _here]

from flowgrasp.cli import main  # noqa: E402  (after the sys.path fix above)

if __name__ == "__main__":
    sys.exit(main(["pick", *sys.argv[1:]]))
