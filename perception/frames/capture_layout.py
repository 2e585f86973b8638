"""Where a capture's files are and what their numbers mean: file lookup (plain and
``PREFIX_`` naming), ``meta.json`` variants, depth units, mask encodings.

The conventions are documented in ``perception.frames.capture`` and, for a folder of
numbered frames, ``perception.frames.capture_sequence`` (the only users of this module).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from perception.frames import capture_io
from perception.frames.capture_io import CaptureError

_EXTENSIONS = {
    "color": (".png", ".jpg", ".jpeg"),
    "depth": (".png", ".npy", ".exr"),
    "meta": (".json",),
    "mask": (".png", ".exr"),
    "categories": (".json",),
}
_REQUIRED = ("color", "depth", "meta")
_ROLE_FILE = re.compile(r"^(?:(.+)_)?(color|depth|meta|mask|categories)\.[a-z]+$")
FRAME_FILE = re.compile(r"^(\d+)_(color|depth|meta|mask|categories)\.[A-Za-z]+$")
"""A sequence's frame file: (number, role)."""
FAR_SENTINEL_M = 1000.0
"""Depth beyond this is a rendered background, not a reading (GenPose++ reads it so)."""
MAX_MEDIAN_M = 20.0
"""A median reading beyond this is a tabletop seen in the wrong unit (millimetres)."""
MIN_MAX_M = 0.01
"""All readings within this of the camera: a unit error (metres stored as integers)."""


@dataclass
class Meta:
    """What ``meta.json`` says: intrinsics (a mapping, checked by ``Intrinsics.from_dict``),
    metres per depth unit (None: the format's default), pose, categories by mask id."""

    intrinsics: object
    depth_scale: float | None
    T_world_cam: object | None
    categories: dict[int, str] | None
    depth_units: str = ""
    """How the depth's unit was read ('' : the file type's default)."""


def capture_files(path: Path) -> dict[str, Path | None]:
    """Role -> file of the capture at ``path`` (a folder, ``DIR/PREFIX`` or one of its
    files); None for an absent optional file."""
    if path.is_file():
        match = _ROLE_FILE.match(path.name)
        if match is None:
            raise CaptureError(
                f"{path}: not a capture file; pass the capture's folder, DIR/PREFIX or a .npz"
            )
        return _files(path.parent, f"{match.group(1)}_" if match.group(1) else "")
    if path.is_dir():
        if any((path / f"color{ext}").is_file() for ext in _EXTENSIONS["color"]):
            return _files(path, "")
        prefixes = sorted(
            {m.group(1) for p in path.iterdir() if (m := _ROLE_FILE.match(p.name)) and m.group(1)}
        )
        if len(prefixes) == 1:
            return _files(path, f"{prefixes[0]}_")
        if len(prefixes) > 1:
            shown = ", ".join(prefixes[:8]) + (", ..." if len(prefixes) > 8 else "")
            raise CaptureError(
                f"{path}: holds {len(prefixes)} captures ({shown}); pass one as "
                f"{path / prefixes[0]}"
            )
        return _files(path, "")
    if path.parent.is_dir() and any(
        p.name.startswith(f"{path.name}_") for p in path.parent.iterdir()
    ):
        return _files(path.parent, f"{path.name}_")
    raise CaptureError(f"{path}: no such capture folder, DIR/PREFIX or .npz file")


def _files(
    directory: Path, prefix: str, required: tuple[str, ...] = _REQUIRED
) -> dict[str, Path | None]:
    files: dict[str, Path | None] = {}
    for role, extensions in _EXTENSIONS.items():
        found = [directory / f"{prefix}{role}{e}" for e in extensions]
        found = [p for p in found if p.is_file()]
        if len(found) > 1:
            raise CaptureError(
                f"{directory}: {len(found)} {role} files ({', '.join(p.name for p in found)}); "
                "keep one"
            )
        files[role] = found[0] if found else None
    missing = [r for r in required if files[r] is None]
    if missing:
        wanted = "; ".join(
            f"{r}: {' or '.join(prefix + r + e for e in _EXTENSIONS[r])}" for r in missing
        )
        listing = sorted(p.name for p in directory.iterdir() if p.name.startswith(prefix))
        shown = ", ".join(listing[:12]) + (", ..." if len(listing) > 12 else "") or "nothing"
        raise CaptureError(f"{directory}: missing {wanted} (found: {shown})")
    return files


def sequence_files(path: Path) -> tuple[Path, list[tuple[int, dict[str, Path | None]]]]:
    """(the one ``meta.json``, [(frame number, role -> file)] in frame order) of the capture
    sequence folder ``path``: frames ``NNNNNN_color`` and ``NNNNNN_depth`` (optional
    ``NNNNNN_mask``, ``NNNNNN_categories``), numbered consecutively."""
    if not path.is_dir():
        if path.exists():
            raise CaptureError(
                f"{path}: not a folder; a capture sequence is a folder of NNNNNN_color.png, "
                "NNNNNN_depth.png, ... and one meta.json"
            )
        raise CaptureError(f"{path}: no such capture sequence folder")
    spelled: dict[int, set[str]] = {}
    for entry in sorted(path.iterdir()):
        match = FRAME_FILE.match(entry.name)
        if match is None:
            continue
        if match.group(2) == "meta":
            raise CaptureError(
                f"{entry}: a sequence's frames share one meta.json; write the intrinsics "
                "there (and each frame's pose under camera_poses), not per frame"
            )
        spelled.setdefault(int(match.group(1)), set()).add(match.group(1))
    if not spelled:
        if any((path / f"color{ext}").is_file() for ext in _EXTENSIONS["color"]):
            raise CaptureError(
                f"{path}: holds one capture (color, depth, meta.json), not a sequence; name "
                "a sequence's frames 000000_color.png, 000000_depth.png, 000001_color.png, ..."
            )
        listing = sorted(p.name for p in path.iterdir())
        shown = ", ".join(listing[:12]) + (", ..." if len(listing) > 12 else "") or "nothing"
        raise CaptureError(
            f"{path}: no frames; a sequence holds 000000_color.png, 000000_depth.png, "
            f"000001_color.png, ... and one meta.json (found: {shown})"
        )
    twice = {n: sorted(s) for n, s in spelled.items() if len(s) > 1}
    if twice:
        number, names = next(iter(sorted(twice.items())))
        raise CaptureError(
            f"{path}: frame {number} is numbered both {' and '.join(names)}; give every file "
            "of a frame the same number, zero-padded alike"
        )
    numbers = sorted(spelled)
    gaps = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
    if gaps:
        shown = ", ".join(str(n) for n in gaps[:8]) + (", ..." if len(gaps) > 8 else "")
        raise CaptureError(
            f"{path}: frames {numbers[0]} to {numbers[-1]} lack {len(gaps)} number(s) "
            f"({shown}); number the frames consecutively"
        )
    meta = path / "meta.json"
    if not meta.is_file():
        raise CaptureError(
            f"{path}: missing meta.json (the intrinsics and depth scale every frame shares)"
        )
    frames = [(n, _files(path, f"{next(iter(spelled[n]))}_", ("color", "depth"))) for n in numbers]
    return meta, frames


def camera_poses(data: dict, path: Path, numbers: list[int]) -> dict[int, np.ndarray | None]:
    """Frame number -> (4, 4) ``T_world_cam`` (None: not known) of a sequence's parsed
    ``meta.json`` ``data``: ``camera_poses`` (frame number -> 4 x 4, every frame named),
    or one ``T_world_cam`` for every frame (a camera that stays), or neither."""
    poses = data.get("camera_poses")
    if poses is None:
        fixed = data.get("T_world_cam")
        pose = None if fixed is None else check_rigid(fixed, f"{path}: T_world_cam")
        return dict.fromkeys(numbers, pose)
    if "T_world_cam" in data:
        raise CaptureError(
            f"{path}: holds both T_world_cam (one camera pose for every frame) and "
            "camera_poses (one per frame); keep one"
        )
    if not isinstance(poses, dict):
        raise CaptureError(
            f'{path}: camera_poses must map frame numbers to 4x4 poses ({{"000000": [[...]]}})'
        )
    out: dict[int, np.ndarray] = {}
    for key, T in poses.items():
        if not (isinstance(key, str) and key.isdigit()):
            raise CaptureError(f"{path}: camera_poses key {key!r} is not a frame number")
        out[int(key)] = check_rigid(T, f"{path}: camera_poses[{key}]")
    missing, extra = sorted(set(numbers) - set(out)), sorted(set(out) - set(numbers))
    if missing or extra:
        what = f"lack frames {missing[:8]}" if missing else f"name frames {extra[:8]} not held"
        raise CaptureError(f"{path}: camera_poses {what}; give one pose per frame")
    return {n: out[n] for n in numbers}


def parse_meta(data, path: Path) -> Meta:
    """The ``Meta`` of parsed ``meta.json`` ``data`` (flat, or Omni6DPose's nesting)."""
    if not isinstance(data, dict):
        raise CaptureError(f"{path}: must hold a JSON object, got {type(data).__name__}")
    camera = data.get("camera")
    if isinstance(camera, dict) and "intrinsics" in camera:
        intrinsics = camera["intrinsics"]
    else:
        intrinsics = data.get("intrinsics", data)
    scale = _positive(data, "depth_scale", path)
    factor = _positive(data, "factor_depth", path)
    units = "" if scale is None else f"depth_scale {scale:g} read as metres per unit"
    if scale is not None and scale > 1.0:
        # Metres per unit, as RealSense reports it, is at most 1 for any depth camera (0.001
        # for millimetres); above 1 it can only be units per metre (Open3D's depth_scale).
        units = f"depth_scale {scale:g} read as units per metre (Open3D's convention)"
        scale = 1.0 / scale
    if factor is not None:
        if scale is not None and not math.isclose(scale * factor, 1.0, rel_tol=1e-6):
            raise CaptureError(
                f"{path}: depth_scale {scale:g} m/unit and factor_depth {factor} units/m "
                "disagree; keep one"
            )
        scale = 1.0 / factor
        units = f"factor_depth {factor:g} read as units per metre"
    return Meta(
        intrinsics,
        scale,
        data.get("T_world_cam"),
        _object_categories(data, path),
        depth_units=f"{scale:g} m per unit ({units})" if units else "",
    )


def _positive(data: dict, key: str, path: Path) -> float | None:
    value = data.get(key)
    if value is None:
        return None
    if isinstance(value, list) and len(value) == 1:  # graspnet stores [[1000.0]] as a matrix
        return _positive({key: value[0]}, key, path)
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or value <= 0:
        raise CaptureError(f"{path}: {key} must be a positive number, got {value!r}")
    return float(value)


def _object_categories(data: dict, path: Path) -> dict[int, str] | None:
    """Mask id -> class name from an Omni6DPose ``objects`` table (a dict keyed
    ``"MASKID_..."`` or a list with ``mask_id``), if there is one."""
    objects = data.get("objects")
    if objects is None:
        return None
    if isinstance(objects, dict):
        items = [(str(k).split("_")[0], v) for k, v in objects.items()]
    elif isinstance(objects, list):
        items = [(o.get("mask_id") if isinstance(o, dict) else None, o) for o in objects]
    else:
        raise CaptureError(f"{path}: objects must be a table or a list of objects")
    out = {}
    for key, obj in items:
        try:
            out[int(key)] = str(obj["meta"]["class_name"])
        except (KeyError, TypeError, ValueError):
            raise CaptureError(
                f"{path}: object {key!r} needs a mask id and meta.class_name"
            ) from None
    return out


def check_rigid(T, where: str) -> np.ndarray:
    """(4, 4) float64 ``T`` if it is a rigid transform; CaptureError naming ``where``."""
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise CaptureError(f"{where}: T_world_cam must be a 4x4 matrix of numbers") from None
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise CaptureError(f"{where}: T_world_cam must be a finite 4x4 matrix, got {T.shape}")
    R = T[:3, :3]
    if (
        not np.allclose(R.T @ R, np.eye(3), atol=1e-4)
        or np.linalg.det(R) < 0
        or not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9)
    ):
        raise CaptureError(
            f"{where}: T_world_cam is not a rigid transform (its rotation block must be "
            "orthonormal with det +1, its last row [0, 0, 0, 1]; translation in metres)"
        )
    return T


def check_categories(categories, mask, names: dict[str, str]) -> dict[int, str]:
    """Instance id -> name, every id >= 1 and in ``mask``; CaptureError naming the files."""
    where = names["categories"]
    if mask is None:
        raise CaptureError(f"{where}: categories name mask ids, but the capture has no mask")
    if not isinstance(categories, dict):
        raise CaptureError(f"{where}: categories must map instance ids to names")
    out = {}
    for key, name in categories.items():
        ok = isinstance(key, (int, np.integer)) or (isinstance(key, str) and key.isdigit())
        if not ok or int(key) < 1 or not isinstance(name, str) or not name:
            raise CaptureError(
                f'{where}: entry {key!r}: {name!r} is not "id": "category" with id >= 1'
            )
        out[int(key)] = name.strip().lower()  # 'BOWL' and ' bowl' name the category bowl
    absent = sorted(set(out) - set(np.unique(mask).tolist()))
    if absent:
        raise CaptureError(
            f"{where}: ids {absent} are not in {names['mask']} (which holds "
            f"{sorted(set(np.unique(mask).tolist()) - {0})}); list only ids the mask has"
        )
    return out


def read_npz(path: Path) -> dict:
    """The fields of a contact_graspnet-style ``.npz`` capture: color, depth, intrinsics (a
    mapping), mask and files (for ``Capture``)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError) as err:
        raise CaptureError(f"{path}: cannot be read as a plain .npz ({err})") from None
    missing = [k for k in ("depth", "K") if k not in arrays]
    if missing:
        raise CaptureError(f"{path}: lacks {missing}; a .npz capture needs depth (metres) and K")
    depth = read_depth(path, 1.0, raw=np.squeeze(arrays["depth"]))
    K = np.asarray(arrays["K"], dtype=np.float64)
    if K.shape != (3, 3):
        raise CaptureError(f"{path}: K must be (3, 3), the camera matrix in pixels, got {K.shape}")
    h, w = depth.shape
    intrinsics = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    files = {"color": f"{path}: rgb", "depth": f"{path}: depth", "mask": f"{path}: segmap"}
    return {
        "color": arrays.get("rgb", np.full((h, w, 3), 128, np.uint8)),
        "depth": depth,
        "intrinsics": intrinsics | {"width": w, "height": h},
        "mask": arrays.get("segmap"),
        "files": files | {"meta": f"{path}: K"},
    }


def read_depth(path: Path, scale: float | None, *, raw: np.ndarray | None = None) -> np.ndarray:
    """(H, W) float32 metres (0 = no reading) of depth file ``path`` (or of the ``raw`` array
    read from it), ``scale`` metres per stored unit (None: the file type's default)."""
    if raw is None:
        if path.suffix == ".png":
            raw = capture_io.read_image(path)
            if raw.dtype != np.uint16:
                raise CaptureError(
                    f"{path}: depth PNG is {raw.dtype}; it must be 16-bit (uint16 millimetres, "
                    "or set depth_scale in meta.json)"
                )
        elif path.suffix == ".npy":
            raw = capture_io.read_npy(path)
        else:
            raw = capture_io.exr_channel(path, capture_io.read_exr(path), ("Z", "Y", "R", "depth"))
    if scale is None:
        scale = 0.001 if raw.dtype.kind in "ui" else 1.0
    raw = raw[..., 0] if raw.ndim == 3 and raw.shape[2] == 1 else raw
    if raw.ndim != 2:
        raise CaptureError(f"{path}: depth must be one channel (H, W), got shape {raw.shape}")
    if raw.dtype.kind not in "uif":
        raise CaptureError(f"{path}: depth must be numbers, got dtype {raw.dtype}")
    depth = raw.astype(np.float64) * scale
    finite = np.isfinite(depth)
    if (~finite).sum() * 2 > depth.size:
        raise CaptureError(
            f"{path}: {(~finite).mean():.0%} of the depth is NaN or infinite; mark missing "
            "readings with 0"
        )
    depth[~finite] = 0.0
    if (depth < 0).any():
        raise CaptureError(
            f"{path}: negative depth (min {depth.min():.4g} m); depth is the distance along "
            "the optical axis, >= 0 (0 = no reading)"
        )
    far = depth > FAR_SENTINEL_M
    depth[far] = 0.0
    valid = depth > 0
    if not valid.any():
        if far.any():
            raise CaptureError(
                f"{path}: every reading lies beyond {FAR_SENTINEL_M:.0f} m; is the depth in "
                f"millimetres? {_unit_fix(path, raw)}"
            )
        raise CaptureError(f"{path}: the depth is all zero (no pixel has a reading)")
    median, top = float(np.median(depth[valid])), float(depth[valid].max())
    if median > MAX_MEDIAN_M:
        raise CaptureError(
            f"{path}: the median reading is {median:.4g} m at {scale:g} m per unit; it looks "
            f"like millimetres read as metres. {_unit_fix(path, raw)}"
        )
    if top <= MIN_MAX_M:
        raise CaptureError(
            f"{path}: every reading is within {100 * MIN_MAX_M:g} cm of the camera (max "
            f"{top:.4g} m at {scale:g} m per unit); were metres stored as integers? "
            f"{_unit_fix(path, raw)}"
        )
    return depth.astype(np.float32)


def _unit_fix(path: Path, raw: np.ndarray) -> str:
    if raw.dtype.kind in "ui":
        return (
            "Store uint16 millimetres, or set depth_scale (metres per unit) in meta.json, or "
            "save float32 metres as depth.npy"
        )
    return (
        f"{path.name} must hold metres: divide millimetres by 1000 (or set depth_scale 0.001 "
        "in meta.json)"
    )


def read_mask(path: Path) -> np.ndarray:
    """(H, W) int32 instance ids of mask file ``path`` (0 = background)."""
    if path.suffix == ".png":
        mask = capture_io.read_image(path)
        if mask.ndim != 2:
            raise CaptureError(
                f"{path}: the mask has {mask.shape[2]} channels (a colour or palette PNG?); "
                "save instance ids as a single-channel 8- or 16-bit PNG"
            )
        return mask.astype(np.int32)
    values = capture_io.exr_channel(path, capture_io.read_exr(path), ("R", "Y", "mask"))
    values = values.astype(np.float64)
    if not np.isfinite(values).all() or (values < 0).any():
        raise CaptureError(f"{path}: mask values must be finite and >= 0")
    if values.max() <= 1.0:
        values = values * 255.0  # Omni6DPose stores id / 255
    ids = np.round(values)
    if np.abs(values - ids).max() > 1e-3:
        raise CaptureError(
            f"{path}: mask values are not instance ids (integers, or id / 255 in [0, 1])"
        )
    return ids.astype(np.int32)
