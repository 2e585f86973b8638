"""RGB-D captures: the one reader and writer of colour + depth + intrinsics on disk.

``read_capture(path)`` validates at the boundary and returns one ``Capture`` (colour, depth in
metres, intrinsics, optional pose, mask and categories), so no other code sees a path, a unit
or a naming variant. Layouts read (the writer writes the first, with ``depth.png``):

- a folder: ``color.png`` (8-bit RGB; or .jpg), one depth file, ``meta.json``, optionally
  ``mask.png`` and ``categories.json``;
- the GenPose++ / Omni6DPose naming: the same files as ``PREFIX_color.png``,
  ``PREFIX_depth.exr``, ``PREFIX_mask.exr``, ``PREFIX_meta.json``. Pass ``DIR/PREFIX`` (or
  any of its files, or ``DIR`` if it holds one prefix only);
- a ``.npz`` (contact_graspnet's keys): ``depth`` (H, W) metres, ``K`` (3, 3), optional
  ``rgb`` (H, W, 3) uint8 (mid-grey if absent) and ``segmap`` (H, W) instance ids.

Depth files: ``depth.png`` 16-bit integers, ``depth.npy`` / ``depth.exr`` floats. A stored
value times ``depth_scale`` (metres per unit) is metres; ``meta.json``'s ``depth_scale``
defaults to 0.001 (millimetres) for PNG and 1 for NPY / EXR; graspnet's ``factor_depth``
(units per metre) is read as ``1 / depth_scale``. 0 is no reading; so are NaN / inf when
fewer than half the pixels hold them, and values beyond 1000 m (rendered backgrounds, as
GenPose++ reads them). ``meta.json``: ``fx, fy, cx, cy`` (pixels), ``width, height``, or the
same under ``intrinsics`` or ``camera.intrinsics`` (Omni6DPose); optional ``depth_scale`` /
``factor_depth`` and ``T_world_cam`` (4 x 4 nested list); other keys are ignored, except that
an Omni6DPose ``objects`` table names the categories of the mask ids it lists. Masks: 8- or
16-bit PNG ids, or an EXR storing id / 255 (Omni6DPose); 0 is background.
``categories.json``: ``{"id": "category"}``, every id present in the mask.

A folder of numbered frames sharing one ``meta.json`` is a sequence, read by
``perception.frames.capture_sequence`` with this module's per-frame reading.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from perception.frames import capture_io
from perception.frames.capture_io import CaptureError
from perception.frames.capture_layout import (
    Meta,
    capture_files,
    check_categories,
    check_rigid,
    parse_meta,
    read_depth,
    read_mask,
    read_npz,
)

__all__ = ["Capture", "CaptureError", "Intrinsics", "read_capture", "write_capture"]

DEPTH_FORMATS = ("png", "npy", "exr")
_WRITTEN = ("color.png", "meta.json", "mask.png", "categories.json", "gt.json") + tuple(
    f"depth.{ext}" for ext in DEPTH_FORMATS
)


FOV_RANGE_DEG = (10.0, 170.0)
"""Fields of view an RGB-D camera's intrinsics may give (each axis, degrees): consumer and
industrial depth cameras see about 30-120 degrees (a crop of one, down to about 15); the
margins refuse only the impossible, e.g. a focal length off by a factor of ten."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera: focal lengths and principal point in pixels, image size."""

    fx: float
    fy: float
    cx: float
    """Principal point column, pixels (pixel centres at integers)."""
    cy: float
    """Principal point row, pixels."""
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise CaptureError(f"intrinsics {name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise CaptureError(f"intrinsics {name} must be finite, got {value}")
        for name in ("width", "height"):
            value = getattr(self, name)
            number = isinstance(value, (int, float, np.number)) and not isinstance(value, bool)
            if not number or not float(value).is_integer() or value < 1:
                raise CaptureError(f"intrinsics {name} must be a positive integer, got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.fx <= 0 or self.fy <= 0:
            raise CaptureError(
                f"focal lengths must be positive pixels, got fx={self.fx}, fy={self.fy}"
            )
        fov = self.fov_deg
        if not FOV_RANGE_DEG[0] <= min(fov) <= max(fov) <= FOV_RANGE_DEG[1]:
            # fx x 10 (6 degrees) gave confident poses of objects squeezed to a tenth of
            # their width; fx = 1e-9 was blamed on millimetre depth.
            typical = 0.5 * self.width / math.tan(math.radians(30.0))
            raise CaptureError(
                f"intrinsics fx={self.fx:g}, fy={self.fy:g} give a {fov[0]:.1f} x {fov[1]:.1f} "
                f"degree field of view for the {self.width}x{self.height} image, outside the "
                f"{FOV_RANGE_DEG[0]:g}-{FOV_RANGE_DEG[1]:g} degrees of any RGB-D camera; fx, fy "
                f"are pixels at this image size (a 60 degree camera has fx = {typical:.0f})"
            )
        if not (0 <= self.cx <= self.width and 0 <= self.cy <= self.height):
            raise CaptureError(
                f"principal point ({self.cx}, {self.cy}) lies outside the {self.width}x"
                f"{self.height} image; cx, cy are pixels from the top-left corner"
            )

    @property
    def fov_deg(self) -> tuple[float, float]:
        """(horizontal, vertical) field of view, degrees."""
        return (
            math.degrees(2 * math.atan(0.5 * self.width / self.fx)),
            math.degrees(2 * math.atan(0.5 * self.height / self.fy)),
        )

    @property
    def K(self) -> np.ndarray:
        """(3, 3) OpenCV camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """JSON-ready ``{fx, fy, cx, cy, width, height}``."""
        return {k: float(getattr(self, k)) for k in ("fx", "fy", "cx", "cy")} | {
            "width": self.width,
            "height": self.height,
        }

    @classmethod
    def from_dict(cls, data, *, where: str = "intrinsics") -> Intrinsics:
        """From a mapping with ``fx, fy, cx, cy, width, height``; CaptureError naming
        ``where`` if a key is missing or a value is bad."""
        keys = ("fx", "fy", "cx", "cy", "width", "height")
        if not isinstance(data, dict):
            raise CaptureError(f"{where}: intrinsics must be a JSON object, got {data!r}")
        missing = [k for k in keys if k not in data]
        if missing:
            raise CaptureError(f"{where}: intrinsics lack {missing}; need {list(keys)} (pixels)")
        try:
            return cls(**{k: data[k] for k in keys})
        except (CaptureError, TypeError, ValueError) as err:
            raise CaptureError(f"{where}: {err}") from None


@dataclass
class Capture:
    """One RGB-D frame. H, W = image size; the camera frame is OpenCV's (x right, y down,
    z forward)."""

    color: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) float32 depth along the optical axis, metres; 0 = no reading."""
    intrinsics: Intrinsics
    T_world_cam: np.ndarray | None = None
    """(4, 4) rigid camera pose, if known."""
    mask: np.ndarray | None = None
    """(H, W) int32 instance ids, 0 = background."""
    categories: dict[int, str] | None = None
    """Instance id -> category name (ids present in ``mask``)."""
    source: str = ""
    """Where it was read from (for messages)."""
    files: dict[str, str] = field(default_factory=dict, repr=False)
    """Role (color, depth, mask, meta, categories) -> the file (or array) it was read from."""
    depth_units: str = ""
    """How the depth file's unit was read, e.g. '0.001 m per unit (depth_scale 1000 read as
    units per metre ...)'; '' for the file type's default."""

    def __post_init__(self) -> None:
        prefix = f"{self.source}: " if self.source else ""
        roles = ("color", "depth", "mask", "meta", "categories")
        _validate(self, {role: self.files.get(role, f"{prefix}{role}") for role in roles})

    def points_cam(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) float64 camera-frame points, metres, of the pixels with depth > 0 (and in
        ``mask``, (H, W) bool), in row-major pixel order."""
        return deproject(self.depth, self.intrinsics.K, mask)


def deproject(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) float64 camera-frame points, metres, of the pixels of ``depth`` ((H, W)
    metres) with depth > 0 (and in ``mask``, (H, W) bool), in row-major pixel order; K:
    (3, 3) pinhole intrinsics."""
    valid = depth > 0
    if mask is not None:
        valid &= np.asarray(mask, dtype=bool)
    v, u = np.nonzero(valid)
    z = depth[v, u].astype(np.float64)
    return np.column_stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])


def _validate(capture: Capture, names: dict[str, str]) -> None:
    """Check and normalise ``capture``'s arrays in place; CaptureError naming ``names[role]``
    (role: color, depth, mask, meta, categories)."""
    color = np.asarray(capture.color)
    if color.dtype != np.uint8 or color.ndim != 3 or color.shape[2] != 3:
        raise CaptureError(
            f"{names['color']}: colour must be (H, W, 3) uint8 RGB, got {color.shape} {color.dtype}"
        )
    h, w = color.shape[:2]
    depth = np.asarray(capture.depth)
    if depth.dtype.kind != "f" or depth.shape != (h, w):
        raise CaptureError(
            f"{names['depth']}: depth must be ({h}, {w}) float metres like the colour image, "
            f"got {depth.shape} {depth.dtype}"
        )
    depth = depth.astype(np.float32, copy=False)
    if not np.isfinite(depth).all() or (depth < 0).any():
        raise CaptureError(f"{names['depth']}: depth must be finite and >= 0 (0 = no reading)")
    intrinsics = capture.intrinsics
    if not isinstance(intrinsics, Intrinsics):
        raise CaptureError(f"{names['meta']}: intrinsics must be an Intrinsics, got {intrinsics!r}")
    if (intrinsics.width, intrinsics.height) != (w, h):
        raise CaptureError(
            f"{names['meta']}: intrinsics are for {intrinsics.width}x{intrinsics.height} images "
            f"but {names['color']} is {w}x{h}; give the size the images were taken at"
        )
    capture.color, capture.depth = color, depth
    if capture.T_world_cam is not None:
        capture.T_world_cam = check_rigid(capture.T_world_cam, names["meta"])
    if capture.mask is not None:
        mask = np.asarray(capture.mask)
        if mask.dtype.kind not in "ui" or mask.shape != (h, w):
            raise CaptureError(
                f"{names['mask']}: the mask must be ({h}, {w}) integer instance ids like the "
                f"colour image, got {mask.shape} {mask.dtype}"
            )
        if (mask < 0).any() or mask.max() > np.iinfo(np.int32).max:
            raise CaptureError(f"{names['mask']}: instance ids must be >= 0 (0 = background)")
        capture.mask = mask.astype(np.int32)
    if capture.categories is not None:
        capture.categories = check_categories(capture.categories, capture.mask, names)


def read_capture(path: str | Path) -> Capture:
    """Read the capture at ``path`` (a folder, ``DIR/PREFIX``, one of its files, or a
    ``.npz``; see the module docstring); CaptureError naming the file and the fix."""
    path = Path(path)
    if path.suffix == ".npz" and path.is_file():
        fields = read_npz(path)
        intrinsics = Intrinsics.from_dict(fields.pop("intrinsics"), where=str(path))
        return Capture(intrinsics=intrinsics, source=str(path), **fields)
    files = capture_files(path)
    meta = parse_meta(capture_io.read_json(files["meta"]), files["meta"])
    return capture_from_files(files, meta, source=str(path))


def capture_from_files(files: dict[str, Path | None], meta: Meta, *, source: str) -> Capture:
    """The ``Capture`` of one frame's files (role -> file, ``capture_layout``'s lookup) read
    as ``meta`` (its parsed ``meta.json``) says; ``source`` names it in messages. A
    sequence's frames are read here too, each with the sequence's meta and its own pose."""
    names = {role: str(p) for role, p in files.items() if p is not None}
    categories = meta.categories
    if files.get("categories") is not None:
        categories = capture_io.read_json(files["categories"])
    mask = read_mask(files["mask"]) if files.get("mask") is not None else None
    if files.get("categories") is None and categories:
        # An Omni6DPose table may list objects the mask does not show: keep those it does.
        present = set() if mask is None else set(np.unique(mask).tolist())
        categories = {k: v for k, v in categories.items() if k in present} or None
    color = capture_io.read_color(files["color"])
    depth = read_depth(files["depth"], meta.depth_scale)
    names.setdefault("categories", names["meta"])
    for role, image in (("depth", depth), ("mask", mask)):
        if image is not None and image.shape != color.shape[:2]:
            raise CaptureError(
                f"{names[role]}: {image.shape[1]}x{image.shape[0]} pixels, but {names['color']} "
                f"is {color.shape[1]}x{color.shape[0]}; save both at the same size"
            )
    return Capture(
        color=color,
        depth=depth,
        intrinsics=Intrinsics.from_dict(meta.intrinsics, where=names["meta"]),
        T_world_cam=meta.T_world_cam,
        mask=mask,
        categories=categories,
        source=source,
        files=names,
        depth_units=meta.depth_units
        or "no depth_scale: the file type's default (0.001 m per unit for integers, metres "
        "for floats)",
    )


def write_capture(
    directory: str | Path,
    capture: Capture,
    *,
    depth_format: str = "png",
    gt: dict | None = None,
    extra_meta: dict | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``capture`` into ``directory`` in the folder layout; returns the folder.

    Args:
        depth_format: 'png' (uint16 millimetres, depth_scale 0.001; depth is rounded to the
            millimetre), 'npy' or 'exr' (float32 metres, exact).
        gt: if given, written as ``gt.json`` (the ground truth; the reader ignores it).
        extra_meta: more JSON-ready keys for ``meta.json`` (provenance; the reader ignores
            keys it does not know).
        overwrite: replace the capture files already in ``directory`` instead of raising
            FileExistsError (other files are left alone).
    """
    check_writable(capture, depth_format)
    directory = Path(directory)
    existing = [directory / n for n in _WRITTEN if (directory / n).exists()]
    if existing and not overwrite:
        names = ", ".join(p.name for p in existing)
        raise FileExistsError(f"{directory} already holds a capture ({names}); pass overwrite")
    meta = meta_of(capture.intrinsics, depth_format)
    if capture.T_world_cam is not None:
        meta["T_world_cam"] = np.asarray(capture.T_world_cam, dtype=float).tolist()
    clash = sorted(set(extra_meta or {}) & set(meta))
    if clash:
        raise ValueError(f"extra_meta may not redefine {clash}")
    for path in existing:
        path.unlink()
    directory.mkdir(parents=True, exist_ok=True)
    write_frame_files(directory, capture, depth_format=depth_format)
    (directory / "meta.json").write_text(json.dumps(meta | (extra_meta or {}), indent=2))
    if gt is not None:
        (directory / "gt.json").write_text(json.dumps(gt, indent=2))
    return directory


def check_writable(capture: Capture, depth_format: str) -> None:
    """A ValueError unless ``capture`` fits the files ``depth_format`` writes."""
    if depth_format not in DEPTH_FORMATS:
        raise ValueError(f"unknown depth_format {depth_format!r}; expected one of {DEPTH_FORMATS}")
    if not isinstance(capture, Capture):
        raise ValueError(f"write_capture needs a Capture, got {type(capture).__name__}")
    if depth_format == "png" and capture.depth.max() > 65.535:
        raise ValueError("depth beyond 65.535 m does not fit a uint16 millimetre PNG; use npy")
    if capture.mask is not None and capture.mask.max() > 65535:
        raise ValueError("instance ids above 65535 do not fit a 16-bit mask PNG")


def meta_of(intrinsics: Intrinsics, depth_format: str) -> dict:
    """``meta.json``'s intrinsics and ``depth_scale`` for depth written as ``depth_format``."""
    return intrinsics.to_dict() | {"depth_scale": 0.001 if depth_format == "png" else 1.0}


def write_frame_files(
    directory: Path, capture: Capture, *, depth_format: str, prefix: str = ""
) -> None:
    """Write the colour, depth, mask and categories of ``capture`` (checked by
    ``check_writable``) as ``PREFIXcolor.png``, ... into ``directory``; no ``meta.json``."""
    capture_io.write_png(directory / f"{prefix}color.png", capture.color)
    depth_path = directory / f"{prefix}depth.{depth_format}"
    if depth_format == "png":
        capture_io.write_png(depth_path, np.round(capture.depth * 1000.0).astype(np.uint16))
    elif depth_format == "npy":
        np.save(depth_path, capture.depth.astype(np.float32))
    else:
        capture_io.write_exr(depth_path, capture.depth)
    if capture.mask is not None:
        dtype = np.uint8 if capture.mask.max() <= 255 else np.uint16
        capture_io.write_png(directory / f"{prefix}mask.png", capture.mask.astype(dtype))
    if capture.categories:
        categories = {str(k): v for k, v in sorted(capture.categories.items())}
        (directory / f"{prefix}categories.json").write_text(json.dumps(categories, indent=2))
