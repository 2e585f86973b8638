"""Checks of the options that many commands share, each written once with its message.

A command's config calls them in its ``__post_init__``, so a bad value stops the command
with one line naming the flag and its range, before any work starts.
"""

from __future__ import annotations

import os
import socket
import tempfile
from pathlib import Path
from typing import Literal

__all__ = [
    "DEFAULT_CANDIDATES",
    "MAX_OBJECTS",
    "MAX_SEED",
    "PerceptionName",
    "check_candidates",
    "check_host",
    "check_output_file",
    "check_port",
    "check_scene_options",
    "check_seed",
]

PerceptionName = Literal["predicted", "oracle"]
"""Where a pipeline's instance masks and categories come from (``flowgrasp.perceivers``):
'predicted' (the frame's segmentation and the category head) or 'oracle' (the simulator's).
Declared here, with the options, so that a command's options load no model code."""
DEFAULT_CANDIDATES = 50
"""Pose candidates per object that every command draws unless told otherwise."""
MAX_OBJECTS = 8
"""Most objects a scene holds (``envs.placement.MAX_OBJECTS``, spelled out so the options
load no simulation code)."""
MAX_SEED = 2**63 - 1
"""The largest seed: seeds reach torch's and numpy's generators and the records as int64."""


def check_seed(seed: object, *, span: int = 1, flag: str = "--seed") -> None:
    """A ValueError unless ``seed`` (an int) and the ``span - 1`` seeds after it (the
    episodes or frames of a run: ``seed + k``) lie in 0 to :data:`MAX_SEED`."""
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"{flag} must be an integer, got {seed!r}")
    last = MAX_SEED - max(span - 1, 0)
    if not 0 <= seed <= last:
        also = "" if span <= 1 else f" (its {span} runs use seeds {flag[2:]} + 0 .. {span - 1})"
        raise ValueError(f"{flag} must be an integer in 0-{last}{also}, got {seed}")


def check_candidates(num_candidates: int) -> None:
    """A ValueError unless ``num_candidates`` (pose candidates per object) lies in 1 to
    ``perception.estimator.MAX_CANDIDATES``, the most the estimator draws."""
    if num_candidates < 1:
        raise ValueError(f"num_candidates must be >= 1, got {num_candidates}")
    from perception.estimator import MAX_CANDIDATES  # here: the options load no model code

    if num_candidates > MAX_CANDIDATES:
        raise ValueError(
            f"num_candidates must be 1-{MAX_CANDIDATES} (pose samples per object), "
            f"got {num_candidates}"
        )


def check_scene_options(objects: int, num_candidates: int) -> None:
    """The objects of a pick scene (1-8) and the pose candidates (:func:`check_candidates`):
    a ValueError if not."""
    if not 1 <= objects <= MAX_OBJECTS:
        raise ValueError(f"objects must be 1-{MAX_OBJECTS}, got {objects}")
    check_candidates(num_candidates)


def check_port(port: int, *, name: str = "port") -> None:
    """A ValueError unless ``port`` is a TCP port number, 1-65535.

    viser's server thread dies on a number outside that range and never says so: the
    command would wait for it forever.
    """
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ValueError(f"{name} must be an integer in 1-65535, got {port!r}")


def check_host(host: str, *, name: str = "host") -> None:
    """A ValueError unless this machine can listen on ``host`` (an address or a name).

    viser retries a host it cannot bind on 1000 ports and then waits forever; binding a
    throw-away socket first turns that into an error.
    """
    if not isinstance(host, str) or not host:
        raise ValueError(f"{name} must be an address or a host name, got {host!r}")
    try:
        family, kind, _, _, address = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)[0]
    except (OSError, UnicodeError) as err:
        raise ValueError(f"{name} {host!r} is not an address or a known host name") from err
    try:
        with socket.socket(family, kind) as probe:
            probe.bind((address[0], 0))
    except OSError as err:
        raise ValueError(
            f"cannot listen on {name} {host!r} ({err.strerror}): it is not an address of this "
            "computer; use 127.0.0.1, or 0.0.0.0 for every interface"
        ) from err


def check_output_file(path: str | Path | None, *, flag: str) -> None:
    """A ValueError unless the file ``path`` (None: nothing to write) can be written when
    the command ends: not a directory, and its folder writable (or creatable in the
    nearest folder that exists). A throw-away file is made there and removed; nothing else
    is created, so a refused command leaves no trace."""
    if path is None:
        return
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path} is a directory; give a file name")
    folder = path.parent if str(path.parent) else Path(".")
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ValueError(f"cannot write {flag} {path}: {existing} is a file, not a folder")
    try:
        fd, probe = tempfile.mkstemp(prefix=".flowgrasp-probe-", dir=existing)
    except OSError as err:
        what = "its folder" if existing == folder else f"its folder {folder} would be made in"
        raise ValueError(
            f"cannot write {flag} {path}: {what} {existing} does not take new files "
            f"({err.strerror or err})"
        ) from None
    os.close(fd)
    os.unlink(probe)
