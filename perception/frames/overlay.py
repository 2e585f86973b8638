"""Poses drawn over a capture: oriented 3D boxes, object axes, tinted instance masks, labels.

``draw_overlay(capture, objects)`` returns a new (H, W, 3) uint8 RGB image; ``save_png`` writes
one. An object is anything with ``T_cam_obj`` ((4, 4), object frame -> OpenCV camera frame)
and ``size`` ((3,) box extents, metres, box centred at the object frame's origin), and
optionally ``id``, ``category``, ``category_confidence`` and ``label`` (the text drawn, in
place of id, category and confidence: a track's name): a mapping with those keys or an
object with those attributes (an estimate, a ``gt.json`` entry). ``image_strip`` tiles
several such images (a sequence's frames) into one. Whatever lies closer than
``near`` to the camera (behind it included) is clipped away, never projected.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from perception.frames.capture import Capture
from perception.frames.capture_io import write_png

PALETTE = (
    (230, 25, 75),
    (60, 180, 75),
    (255, 225, 25),
    (0, 130, 200),
    (245, 130, 48),
    (145, 30, 180),
    (70, 240, 240),
    (240, 50, 230),
    (210, 245, 60),
    (250, 190, 212),
)
"""RGB colour of instance id k: ``PALETTE[(k - 1) % len(PALETTE)]``."""
AXIS_COLOURS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))
"""x red, y green, z blue."""
_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
_SHIFT = 4  # sub-pixel bits of cv2's drawing calls


def colour_of(instance_id: int) -> tuple[int, int, int]:
    """The RGB colour drawn for instance ``instance_id`` (its box, label and mask tint)."""
    return PALETTE[(int(instance_id) - 1) % len(PALETTE)]


def draw_overlay(
    capture: Capture,
    objects,
    *,
    labels: np.ndarray | None = None,
    near: float = 0.01,
    tint: float = 0.45,
) -> np.ndarray:
    """(H, W, 3) uint8 RGB: ``capture.color`` with each object's box, axes and label.

    Args:
        objects: sequence of objects (see the module docstring); an object without ``id``
            is numbered by its position, from 1.
        labels: optional (H, W) int instance ids (0 = background) to tint, each id in its
            object's colour.
        near: depth of the clipping plane, metres.
        tint: opacity of the mask tint in [0, 1].
    """
    image = capture.color.copy()
    h, w = image.shape[:2]
    if labels is not None:
        labels = np.asarray(labels)
        if labels.shape != (h, w) or labels.dtype.kind not in "iu":
            raise ValueError(f"labels must be ({h}, {w}) integer ids, got {labels.shape}")
        for k in np.unique(labels[labels > 0]):
            region = labels == k
            blend = (1 - tint) * image[region] + tint * np.asarray(colour_of(k), float)
            image[region] = np.round(blend).astype(np.uint8)
    K = capture.intrinsics.K
    thickness = max(1, round(h / 240))
    for index, obj in enumerate(objects):
        instance_id, text, T_cam_obj, size = _fields(obj, index)
        colour = colour_of(instance_id)
        signs = np.array([[(c >> i) & 1 for i in range(3)] for c in range(8)]) - 0.5
        corners = (signs * size) @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
        for a, b in _EDGES:
            _segment(image, K, corners[a], corners[b], colour, thickness, near)
        origin, length = T_cam_obj[:3, 3], 0.5 * float(size.max())
        for axis in range(3):
            tip = origin + length * T_cam_obj[:3, axis]
            _segment(image, K, origin, tip, AXIS_COLOURS[axis], thickness + 1, near)
        ahead = corners[corners[:, 2] > near]
        if len(ahead):
            uv = _project(K, ahead)
            _label(image, text, uv[np.argmin(uv[:, 1])], colour)
    return image


def _fields(obj, index: int):
    def get(key, default=None):
        if isinstance(obj, Mapping):
            return obj.get(key, default)
        return getattr(obj, key, default)

    T = np.asarray(get("T_cam_obj"), dtype=float)
    size = np.asarray(get("size"), dtype=float)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"object {index}: T_cam_obj must be a finite (4, 4) matrix")
    if size.shape != (3,) or not np.isfinite(size).all() or (size < 0).any():
        raise ValueError(f"object {index}: size must be 3 extents >= 0 (metres)")
    instance_id = get("id")
    instance_id = index + 1 if instance_id is None else int(instance_id)
    text = get("label")
    if text is None:
        text = f"{instance_id} {get('category') or ''}".strip()
        if get("category_confidence") is not None:
            text += f" {float(get('category_confidence')):.2f}"
    return instance_id, str(text), T, size


def _project(K: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2) pixel coordinates of (N, 3) camera-frame points with z > 0."""
    uv = points @ K.T
    # Keeps cv2's fixed-point coordinates in int32 for points far outside the image.
    return np.clip(uv[:, :2] / uv[:, 2:], -1e6, 1e6)


def _segment(image, K, p, q, colour, thickness: int, near: float) -> None:
    """Draw the part of 3D segment p-q (camera frame) in front of the plane z = near."""
    if p[2] < near and q[2] < near:
        return
    if p[2] < near or q[2] < near:
        inside, outside = (p, q) if p[2] >= near else (q, p)
        t = (inside[2] - near) / (inside[2] - outside[2])
        p, q = inside, inside + t * (outside - inside)
    a, b = np.round(_project(K, np.stack([p, q])) * (1 << _SHIFT)).astype(np.int64)
    cv2.line(image, tuple(map(int, a)), tuple(map(int, b)), colour, thickness, cv2.LINE_AA, _SHIFT)


def _label(image: np.ndarray, text: str, anchor: np.ndarray, colour) -> None:
    """``text`` on a dark box just above ``anchor`` (u, v), kept inside the image."""
    h, w = image.shape[:2]
    scale = max(0.35, h / 700)
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    u = int(np.clip(anchor[0] - tw / 2, 0, max(0, w - tw - 2)))
    v = int(np.clip(anchor[1] - 4, th + 2, h - base - 1))
    cv2.rectangle(image, (u, v - th - 2), (u + tw + 2, v + base), (20, 20, 20), cv2.FILLED)
    cv2.putText(image, text, (u + 1, v), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def image_strip(
    images, *, columns: int = 4, titles: list[str] | None = None, gap: int = 4
) -> np.ndarray:
    """(H', W', 3) uint8 RGB: ``images`` ((H, W, 3) uint8 RGB, all one size) tiled left to
    right in rows of ``columns``, ``gap`` pixels apart on black, each with its title (if
    ``titles``) in its top-left corner."""
    images = [np.asarray(image) for image in images]
    if not images:
        raise ValueError("image_strip needs at least one image")
    h, w = images[0].shape[:2]
    if any(image.shape != (h, w, 3) or image.dtype != np.uint8 for image in images):
        raise ValueError(f"image_strip needs ({h}, {w}, 3) uint8 RGB images, all one size")
    columns = max(1, min(int(columns), len(images)))
    rows = -(-len(images) // columns)
    strip = np.zeros((rows * h + (rows - 1) * gap, columns * w + (columns - 1) * gap, 3), np.uint8)
    for k, image in enumerate(images):
        top, left = (k // columns) * (h + gap), (k % columns) * (w + gap)
        tile = image.copy()
        if titles is not None:
            _label(tile, titles[k], np.array([0.0, 0.0]), (255, 255, 255))
        strip[top : top + h, left : left + w] = tile
    return strip


def save_png(path: str | Path, image: np.ndarray) -> Path:
    """Write (H, W, 3) uint8 RGB ``image`` to PNG ``path`` (folders made); returns it."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"save_png needs (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_png(path, image)
    return path
