"""Geometry and colours of the UI's glyphs: wire boxes, gripper outlines, a colormap.

Pure numpy, so the shapes can be tested without a server. Line glyphs are arrays of
segments ``(S, 2, 3)``: start and end point of each of S segments.
"""

from __future__ import annotations

import numpy as np
import viser.transforms as vtf

# Viridis at nine evenly spaced stops: perceptually uniform and readable on white, and
# far from the highlight colours below, so a highlighted glyph never looks like a score.
_VIRIDIS = np.array(
    [
        [68, 1, 84],
        [71, 44, 122],
        [59, 81, 139],
        [44, 113, 142],
        [33, 144, 141],
        [39, 173, 129],
        [92, 200, 99],
        [170, 220, 50],
        [253, 231, 37],
    ],
    dtype=np.float64,
)

CHOSEN_GRASP_RGB = (255, 0, 255)
FUSED_POSE_RGB = (230, 25, 25)
TRUE_POSE_RGB = (20, 20, 20)
PLACE_TARGET_RGB = (255, 140, 0)
SLIDE_RGB = (0, 190, 255)
WRONG_CATEGORY_RGB = (200, 0, 0)

# Mask colours of instances 1, 2, ...: saturated, and each at least 40 away in some channel
# from the viridis stops and the highlight colours above, so a mask never reads as a score.
INSTANCE_PALETTE: tuple[tuple[int, int, int], ...] = (
    (0, 114, 255),
    (0, 200, 80),
    (255, 60, 160),
    (0, 220, 230),
    (120, 0, 255),
    (0, 0, 160),
    (0, 90, 60),
    (170, 120, 255),
)

# Panda finger geometry (panda.urdf): fingertip pads reach about 5 cm past the palm.
_FINGER_LENGTH = 0.05
_STEM_LENGTH = 0.04


def colormap(values: np.ndarray) -> np.ndarray:
    """(K,) values -> (K, 3) uint8 viridis colours, lowest dark purple, highest yellow.

    Values are normalised to their own finite range; equal values, and NaN (an estimate
    made without likelihoods), get the middle colour.
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    finite = values[np.isfinite(values)]
    s = np.full_like(values, 0.5)
    if finite.size and finite.max() - finite.min() > 1e-12:
        lo, hi = finite.min(), finite.max()
        s = np.where(np.isfinite(values), (values - lo) / (hi - lo), 0.5)
    x = s * (len(_VIRIDIS) - 1)
    i = np.clip(np.floor(x).astype(int), 0, len(_VIRIDIS) - 2)
    w = (x - i)[:, None]
    return np.round((1 - w) * _VIRIDIS[i] + w * _VIRIDIS[i + 1]).astype(np.uint8)


def instance_color(instance_id: int) -> tuple[int, int, int]:
    """The mask colour of instance ``instance_id`` (1, 2, ...): the palette, repeating."""
    return INSTANCE_PALETTE[(int(instance_id) - 1) % len(INSTANCE_PALETTE)]


def track_color(track_id: int) -> tuple[int, int, int]:
    """The colour of track ``track_id`` (0, 1, ...): the instance palette, as the track
    overlays colour track k like instance k + 1."""
    return instance_color(int(track_id) + 1)


def box_edges(size: np.ndarray) -> np.ndarray:
    """(3,) extents -> (12, 2, 3) edges of the box centred on the origin."""
    half = 0.5 * np.asarray(size, dtype=np.float64)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half
    # Corner index bits are (x, y, z); an edge joins corners that differ in one bit.
    pairs = [(a, a | bit) for bit in (4, 2, 1) for a in range(8) if not a & bit]
    return corners[np.array(pairs)]


def arrow_segments(start: np.ndarray, end: np.ndarray, head: float = 0.03) -> np.ndarray:
    """(3,) start and end -> (3, 2, 3): the shaft and two barbs at ``end``, 30 deg off the
    shaft in the horizontal plane (a drag over the table), ``head`` metres long."""
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    back = start - end
    back[2] = 0.0
    norm = float(np.linalg.norm(back))
    back = back / norm if norm > 1e-9 else np.array([-1.0, 0.0, 0.0])
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    barbs = [
        np.array([c * back[0] - k * s * back[1], k * s * back[0] + c * back[1], 0.0])
        for k in (1, -1)
    ]
    return np.stack([np.stack([start, end]), *(np.stack([end, end + head * b]) for b in barbs)])


def gripper_edges(widths: np.ndarray) -> np.ndarray:
    """(G,) openings -> (G, 4, 2, 3) U-shaped gripper outlines in their grasp frames.

    Two fingers along -z from the fingertips at y = +-width/2, the palm joining them, and
    a stem towards the wrist (see :class:`~flowgrasp.view.snapshot.GraspCandidates`).
    """
    half = 0.5 * np.asarray(widths, dtype=np.float64).reshape(-1, 1)
    zeros = np.zeros_like(half)
    palm_z = np.full_like(half, -_FINGER_LENGTH)

    def point(y: np.ndarray, z: np.ndarray) -> np.ndarray:
        return np.concatenate([zeros, y, z], axis=1)

    tip_l, tip_r = point(half, zeros), point(-half, zeros)
    palm_l, palm_r = point(half, palm_z), point(-half, palm_z)
    palm_c, wrist = point(zeros, palm_z), point(zeros, palm_z - _STEM_LENGTH)
    segments = [(tip_l, palm_l), (tip_r, palm_r), (palm_l, palm_r), (palm_c, wrist)]
    return np.stack([np.stack(pair, axis=1) for pair in segments], axis=1)


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """(..., 4, 4) transforms applied to (..., K, 3) points -> (..., K, 3)."""
    return points_b @ np.swapaxes(T_a_b[..., :3, :3], -1, -2) + T_a_b[..., None, :3, 3]


def posed_segments(T_world_local: np.ndarray, segments_local: np.ndarray) -> np.ndarray:
    """(M, 4, 4) poses and (M, S, 2, 3) or (S, 2, 3) segments -> (M * S, 2, 3) world segments."""
    M = len(T_world_local)
    segments = np.broadcast_to(segments_local, (M, *np.shape(segments_local)[-3:]))
    flat = segments.reshape(M, -1, 3)
    return transform_points(T_world_local, flat).reshape(-1, 2, 3)


def segment_colors(rgb_per_glyph: np.ndarray, segments_per_glyph: int) -> np.ndarray:
    """(M, 3) colours -> (M * S, 2, 3): every segment of glyph m in colour m."""
    rgb = np.asarray(rgb_per_glyph, dtype=np.uint8)
    return (
        np.repeat(rgb[:, None, None, :], segments_per_glyph, axis=1)
        .repeat(2, axis=2)
        .reshape(-1, 2, 3)
    )


def wxyz_position(T_parent_child: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) transform -> viser's (quat_wxyz (4,), position (3,))."""
    return vtf.SO3.from_matrix(T_parent_child[:3, :3]).wxyz, T_parent_child[:3, 3].copy()
