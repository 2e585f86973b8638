"""The Panda hand in the grasp frame: the geometry the scoring probes and sweeps.

Grasp frame = the URDF's ``panda_grasptarget`` link, 0.105 m along ``panda_hand``'s z:

- z: approach, from the palm towards the fingertips (into the object);
- y: closing, the finger travel direction (left finger at +y, right finger at -y; each
  finger travels 0-0.04 m, so the opening is 0-0.08 m);
- x = y cross z: across the finger pads;
- origin: on the closing line between the pads, about 7 mm short of the fingertips.

The numbers below are the bounds of the URDF's collision meshes (``finger.obj`` spans
z 0.0584-0.1122 m, x +-0.0105 m and 0-0.026 m outward from its inner face in
``panda_hand``; ``hand.obj`` spans z -0.026-0.066 m, x +-0.032 m, y +-0.104 m), moved into
the grasp frame.
"""

from __future__ import annotations

import numpy as np

MAX_OPENING = 0.08
"""Largest finger opening, metres."""
FINGER_HALF_WIDTH = 0.0105
"""Half extent of a finger along grasp x, metres."""
FINGER_THICKNESS = 0.027
"""Extent of a finger outward from its inner face along grasp y, metres."""
FINGER_Z = (-0.047, 0.007)
"""Finger extent along grasp z (base, tip), metres."""
PALM_Z = -0.039
"""Grasp-frame z of the hand's front face (nothing may reach past it towards the palm)."""
HAND_HALF_EXTENTS = (0.032, 0.104)
"""Half extents of the hand body along grasp x and y, metres."""
HAND_DEPTH = 0.092
"""Extent of the hand body along grasp z behind ``PALM_Z``, metres."""

SEGMENT_SAMPLES = 25
"""Probe points on the closing line: 1.5 mm apart at a rim pinch's 3.5 cm opening, so a
3 mm wall always holds at least one (3.3 mm at the full 8 cm, around a body)."""


def closing_line_u() -> np.ndarray:
    """(S,) positions of the closing-line probes as fractions of half the opening, -1..1."""
    return np.linspace(-1.0, 1.0, SEGMENT_SAMPLES)


def probe_basis() -> tuple[np.ndarray, np.ndarray, int, int]:
    """The gripper's probe points as an affine function of the opening.

    A probe at opening w sits at ``base + 0.5 * w * shift`` in the grasp frame: the closing
    line (S points spanning the gap between the fingers), both fingers' inner faces over
    their whole length and width plus their tips (F points), and the hand's front face
    between and beside the fingers (P points, which do not move with the opening).

    Returns:
        base: (S + F + P, 3) metres; shift: (S + F + P, 3); S; F.
    """
    u = closing_line_u()
    line_base = np.zeros((len(u), 3))
    line_shift = np.stack([np.zeros_like(u), u, np.zeros_like(u)], axis=-1)

    x = np.array([-FINGER_HALF_WIDTH, FINGER_HALF_WIDTH])
    z = np.linspace(FINGER_Z[0], FINGER_Z[1], 4)
    xx, zz = np.meshgrid(x, z, indexing="ij")
    face = np.stack([xx.ravel(), np.zeros(xx.size), zz.ravel()], axis=-1)
    tip = np.stack([x, np.full(2, 0.5 * FINGER_THICKNESS), np.full(2, FINGER_Z[1])], axis=-1)
    left = np.concatenate([face, tip])
    right = left * np.array([1.0, -1.0, 1.0])
    finger_base = np.concatenate([left, right])
    finger_shift = np.zeros_like(finger_base)
    finger_shift[: len(left), 1] = 1.0
    finger_shift[len(left) :, 1] = -1.0

    px = np.array([-HAND_HALF_EXTENTS[0], 0.0, HAND_HALF_EXTENTS[0]])
    py = np.linspace(-HAND_HALF_EXTENTS[1], HAND_HALF_EXTENTS[1], 5)
    pxx, pyy = np.meshgrid(px, py, indexing="ij")
    palm = np.stack([pxx.ravel(), pyy.ravel(), np.full(pxx.size, PALM_Z)], axis=-1)

    base = np.concatenate([line_base, finger_base, palm])
    shift = np.concatenate([line_shift, finger_shift, np.zeros_like(palm)])
    return base, shift, len(u), len(finger_base)


def swept_boxes(opening: np.ndarray, approach_distance: float, margin: float) -> np.ndarray:
    """(C, 3, 2, 3) axis-aligned boxes (min, max corners) in the grasp frame covering the hand
    and the two open fingers on their way from the pre-grasp to the grasp.

    Args:
        opening: (C,) finger openings, metres.
        approach_distance: the pre-grasp sits this far back along -z, so every box is
            stretched by that much towards -z, metres.
        margin: inflates every box, metres.
    """
    h = 0.5 * np.asarray(opening, dtype=float)
    hx, hy = HAND_HALF_EXTENTS
    z0 = FINGER_Z[0] - approach_distance
    boxes = np.zeros((len(h), 3, 2, 3))
    boxes[:, 0] = [[-hx, -hy, PALM_Z - HAND_DEPTH - approach_distance], [hx, hy, PALM_Z]]
    for box, sign in ((1, 1.0), (2, -1.0)):
        inner, outer = sign * h, sign * (h + FINGER_THICKNESS)
        boxes[:, box, 0] = np.stack(
            [np.full_like(h, -FINGER_HALF_WIDTH), np.minimum(inner, outer), np.full_like(h, z0)], -1
        )
        boxes[:, box, 1] = np.stack(
            [
                np.full_like(h, FINGER_HALF_WIDTH),
                np.maximum(inner, outer),
                np.full_like(h, FINGER_Z[1]),
            ],
            -1,
        )
    boxes[:, :, 0] -= margin
    boxes[:, :, 1] += margin
    return boxes
