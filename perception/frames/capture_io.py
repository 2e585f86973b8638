"""Decoding and encoding of the single files a capture is made of (PNG/JPEG, EXR, NPY, JSON).

Only ``perception.frames.capture`` uses these; every failure to read is a ``CaptureError`` that
names the file. EXR goes through the OpenEXR package (the ASWF's official bindings), since
OpenCV's wheels from 5.0 on are built without OpenEXR and 4.x ones read it only when an
environment variable was set before the first EXR call.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np


class CaptureError(ValueError):
    """A capture file that cannot be used as it is; the message names it and the fix."""


def read_json(path: Path) -> Any:
    """The parsed content of JSON file ``path``."""
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise CaptureError(
            f"{path}: malformed JSON at line {err.lineno}, column {err.colno} ({err.msg})"
        ) from None
    except (OSError, UnicodeDecodeError) as err:
        raise CaptureError(f"{path}: cannot be read as text ({err})") from None


def read_image(path: Path) -> np.ndarray:
    """The pixels of PNG/JPEG ``path`` as stored: (H, W) or (H, W, C) in OpenCV's BGR(A)
    order, uint8 or uint16."""
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise CaptureError(f"{path}: cannot be read ({err})") from None
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise CaptureError(f"{path}: cannot be decoded as an image (truncated, or not a PNG/JPEG)")
    return image


def read_color(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an 8-bit colour image (an alpha channel is dropped)."""
    image = read_image(path)
    if image.dtype != np.uint8:
        raise CaptureError(
            f"{path}: the colour image is {image.dtype} ({8 * image.itemsize}-bit); save it as "
            "8-bit RGB"
        )
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        channels = 1 if image.ndim == 2 else image.shape[2]
        raise CaptureError(
            f"{path}: the colour image has {channels} channel(s); save it as 3-channel RGB"
        )
    return np.ascontiguousarray(image[..., 2::-1])


def _openexr(path: Path):
    try:
        import OpenEXR
    except ImportError:
        raise CaptureError(
            f"{path}: EXR files need the OpenEXR package: pip install OpenEXR (or save the "
            "depth as depth.npy, float32 metres)"
        ) from None
    return OpenEXR


def read_exr(path: Path) -> dict[str, np.ndarray]:
    """Channel name -> (H, W) array of EXR file ``path`` (half floats widened to float32)."""
    openexr = _openexr(path)
    try:
        with openexr.File(str(path), separate_channels=True) as exr:
            channels = {name: np.asarray(ch.pixels) for name, ch in exr.channels().items()}
    except Exception as err:  # the bindings raise bare RuntimeErrors and others for bad files
        raise CaptureError(f"{path}: cannot be read as an EXR image ({err})") from None
    return {k: v.astype(np.float32) if v.dtype == np.float16 else v for k, v in channels.items()}


def exr_channel(path: Path, channels: dict[str, np.ndarray], preferred: tuple[str, ...]):
    """The one channel of a single-channel EXR, else the first of ``preferred`` present."""
    if len(channels) == 1:
        return next(iter(channels.values()))
    for name in preferred:
        if name in channels:
            return channels[name]
    raise CaptureError(
        f"{path}: none of the channels {sorted(channels)} is one of {list(preferred)}; write "
        "a single-channel EXR"
    )


def write_exr(path: Path, image: np.ndarray) -> None:
    """Write (H, W) float32 ``image`` as a single-channel ('Y', OpenCV's grey) EXR."""
    openexr = _openexr(path)
    header = {"compression": openexr.ZIP_COMPRESSION, "type": openexr.scanlineimage}
    openexr.File(header, {"Y": np.ascontiguousarray(image, dtype=np.float32)}).write(str(path))


def read_npy(path: Path) -> np.ndarray:
    """The array stored in ``.npy`` file ``path`` (pickled objects refused)."""
    try:
        return np.load(path, allow_pickle=False)
    except ValueError:
        raise CaptureError(
            f"{path}: holds pickled Python objects, which are never loaded; save the depth "
            "as a plain float32 array (np.save), or a capture as .npz (np.savez)"
        ) from None
    except (OSError, EOFError) as err:
        raise CaptureError(f"{path}: cannot be read as a .npy array ({err})") from None


def write_png(path: Path, image: np.ndarray) -> None:
    """Write (H, W) uint8/uint16, or (H, W, 3) uint8 RGB ``image`` as PNG."""
    if image.ndim == 3:
        image = np.ascontiguousarray(image[..., ::-1])
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: OpenCV could not write the PNG")
