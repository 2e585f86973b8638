"""Touching pairs: two objects of one colour in contact, the hardest frames to segment.

A frame of ``touching_pairs`` holds two pairs at two places on the table. Each pair is
coloured alike (and, in the realistic camera, carries one pattern) and either stands side by
side with a gap of 0 to 5 mm, both upright and the pair turned by a random yaw, or is a
stack: a box lying on its widest face with the other object standing on its top. The
objects are placed and let settle; a pair that comes apart doing so (an object toppling)
is not counted as touching.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pybullet as p

from envs.categories import ObjectInstance, random_rgba
from envs.scene import TABLE_TOP_Z, TabletopScene
from geometry.rigid import make_T, rot_z

PAIR_CENTRES = ((0.47, -0.11), (0.53, 0.11))
"""Where on the table the two pairs stand, world (x, y), metres."""
MAX_GAP = 0.005
"""Side-by-side pairs stand 0 to this far apart, metres."""
STACKED = 0.25
"""Share of the pairs stacked, where the first object is a box."""


def touching_pairs(
    scene: TabletopScene, instances: list[ObjectInstance], rng: np.random.Generator
) -> list[tuple[int, int]]:
    """Place ``instances`` (4: two pairs) in ``scene`` (reset to an empty table first), the
    pairs recoloured alike, and let them settle; return the body ids of each pair still in
    contact (within ``MAX_GAP``, plus a millimetre) afterwards."""
    if len(instances) != 4:
        raise ValueError(f"touching pairs need 4 objects (two pairs), got {len(instances)}")
    scene.reset(None)
    pairs = []
    for (cx, cy), (a, b) in zip(PAIR_CENTRES, (instances[:2], instances[2:])):
        rgba = random_rgba(rng)
        a, b = dataclasses.replace(a, rgba=rgba), dataclasses.replace(b, rgba=rgba)
        yaw = rng.uniform(-math.pi, math.pi)
        R = rot_z(yaw)
        if a.category == "box" and rng.random() < STACKED and _fits_on(b, a):
            bottom = TABLE_TOP_Z + a.size[2] / 2 + 5e-4
            first = scene.add_object(a, make_T(R, [cx, cy, bottom]))
            top = TABLE_TOP_Z + a.size[2] + b.size[2] / 2 + 1e-3
            second = scene.add_object(b, make_T(R, [cx, cy, top]))
        else:
            gap = rng.uniform(0.0, MAX_GAP)
            # Side by side along the pair's y axis (a mug's handle points along +x).
            half_a, half_b = a.size[1] / 2, b.size[1] / 2
            along = R[:, 1]
            centre = np.array([cx, cy, 0.0])
            pa = centre - (half_a + gap / 2) * along
            pb = centre + (half_b + gap / 2) * along
            first = scene.add_object(
                a, make_T(R, [pa[0], pa[1], TABLE_TOP_Z + a.size[2] / 2 + 5e-4])
            )
            second = scene.add_object(
                b, make_T(R, [pb[0], pb[1], TABLE_TOP_Z + b.size[2] / 2 + 5e-4])
            )
        pairs.append((first.body_id, second.body_id))
    scene.settle()
    # A pair that came apart while settling (a bottle that toppled) is no touching pair.
    return [(a, b) for a, b in pairs if _gap(scene, a, b) <= MAX_GAP + 1e-3]


def _gap(scene: TabletopScene, a: int, b: int) -> float:
    """The distance between bodies ``a`` and ``b``, metres (up to 5 cm; beyond: 5 cm)."""
    points = p.getClosestPoints(a, b, 0.05, physicsClientId=scene.client)
    return min((q[8] for q in points), default=0.05)


def _fits_on(upper: ObjectInstance, box: ObjectInstance) -> bool:
    """Whether ``upper``'s footprint fits within the top of ``box`` (both upright)."""
    return bool(upper.size[0] <= box.size[0] and upper.size[1] <= box.size[1])
