"""Fingerprints of evaluation records: every setting that decides a result, by name.

Each record an evaluation appends carries ``fingerprint`` (a flat dict of named settings:
content hashes of the checkpoint and the test set, seeds, sampler and scene options) and
``fingerprint_hash`` (a short digest of it). A rerun into the same records file resumes a
column only when its fingerprint is the same; otherwise ``check_resume`` refuses with one
line naming each differing setting with its old and new value, so stale records are never
reported under a new label.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

HASH_CHARS = 16
"""Hex digits kept of a fingerprint's sha256 (64 bits: collisions are not a concern here)."""


def sha256_of_files(*paths: str | Path) -> str:
    """Hex sha256 over the bytes of ``paths`` in order (each prefixed by its length, so two
    files cannot trade bytes and hash alike)."""
    digest = hashlib.sha256()
    for path in paths:
        data = Path(path).read_bytes()
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()


def checkpoint_sha256(checkpoint: str | Path) -> str:
    """Content hash of a checkpoint: its weights file and its config json, so a model
    retrained into the same folder gets another hash."""
    from perception.checkpoint import checkpoint_paths

    weights, config = checkpoint_paths(checkpoint)
    for path in (weights, config):
        if not path.is_file():
            raise FileNotFoundError(f"checkpoint file not found: {path}")
    return sha256_of_files(weights, config)


def category_head_sha256(checkpoint: str | Path) -> str | None:
    """Content hash of the category head stored beside a checkpoint (weights and config),
    None when it has none."""
    from perception.category.head import category_head_paths

    paths = category_head_paths(checkpoint)
    if not all(path.is_file() for path in paths):
        return None
    return sha256_of_files(*paths)


def boundary_sha256() -> str:
    """Content hash of the shipped boundary network (weights and settings), which decides
    the 'boundary' grouping's masks."""
    from perception.frames.boundary import SHIPPED_BOUNDARY

    return sha256_of_files(SHIPPED_BOUNDARY, SHIPPED_BOUNDARY.with_suffix(".json"))


def centres_sha256() -> str:
    """Content hash of the shipped centre-vote network (weights and settings), which
    decides the 'votes' grouping's masks."""
    from perception.frames.centres import SHIPPED_CENTRES

    return sha256_of_files(SHIPPED_CENTRES, SHIPPED_CENTRES.with_suffix(".json"))


def digest(fingerprint: dict) -> str:
    """Short hex digest of a fingerprint (keys sorted, so the order of settings is moot)."""
    text = json.dumps(fingerprint, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:HASH_CHARS]


def stamp(record: dict, fingerprint: dict) -> dict:
    """``record`` with ``fingerprint`` and ``fingerprint_hash`` added (a new dict)."""
    return {**record, "fingerprint": fingerprint, "fingerprint_hash": digest(fingerprint)}


def differences(old: dict, new: dict) -> list[str]:
    """'name: old -> new' for every setting that differs (a missing one reads 'absent')."""
    out = []
    for name in sorted(set(old) | set(new)):
        a, b = old.get(name, "absent"), new.get(name, "absent")
        if _canonical(a) != _canonical(b):
            out.append(f"{name}: {_show(a)} -> {_show(b)}")
    return out


def check_resume(
    records: list[dict], *, column: str, fingerprint: dict, path: Path, key: str = "column"
) -> None:
    """Refuse (SystemExit, one line) when a record of ``column`` in ``records`` was made
    with another fingerprint, or before fingerprints were recorded."""
    for rec in records:
        if rec.get(key) != column:
            continue
        old = rec.get("fingerprint")
        if old is None:
            why = "was made before fingerprints were recorded"
        elif _canonical(old) != _canonical(fingerprint):
            why = "was made with other settings (" + "; ".join(differences(old, fingerprint)) + ")"
        else:
            continue
        raise SystemExit(
            f"{path}: column {column!r} {why}: pass --overwrite to discard those records, "
            "or another --json"
        )


def output_paths(
    json: Path | None, default: str, *, overwrite: bool, beside: tuple[str, ...] = (".md",)
) -> tuple[Path, Path]:
    """An evaluation's summary file (``json``, or ``default`` when None; its folder made)
    and its records file beside it (``.records.jsonl``). With ``overwrite`` the records,
    the summary and the files of the ``beside`` suffixes are discarded first."""
    out = Path(json or default)
    out.parent.mkdir(parents=True, exist_ok=True)
    records = out.with_suffix(".records.jsonl")
    if overwrite:
        discard(records, out, *(out.with_suffix(suffix) for suffix in beside))
    return out, records


def discard(*paths: Path) -> None:
    """Delete the files that exist among ``paths`` (what ``--overwrite`` throws away)."""
    for path in paths:
        path.unlink(missing_ok=True)


def _canonical(value):
    # JSON round trip: a tuple read back from a records file is a list, 1.0 stays 1.0.
    return json.loads(json.dumps(value, sort_keys=True))


def _show(value) -> str:
    if isinstance(value, str) and len(value) == 64:
        return value[:12]  # a sha256: its first digits name it well enough in a message
    return json.dumps(value)
