"""Held-out seeds and instances: what the published figures are measured on, and nothing else.

Everything an evaluation draws at random comes from one of two ranges:

- development: episode seeds below :data:`HELDOUT_FIRST_SEED` and test-stream instances
  below :data:`HELDOUT_INSTANCE_OFFSET`. Tuning, the validation split watched in training,
  the pose sets ``dev_*``, the README's example picks and the tests use these.
- held-out: episode seeds from :data:`HELDOUT_FIRST_SEED` on, and test-stream instances
  from :data:`HELDOUT_INSTANCE_OFFSET` on. The published pose sets (``clean``, ``clutter``,
  ``occluded``, ``noisy``) and grasp tables use these, and nothing is tuned on them.

Train instances come from their own stream (even seeds), so neither range was trained on.
"""

from __future__ import annotations

HELDOUT_FIRST_SEED = 1_000_000
"""The first held-out episode seed; published grasp evaluations run seeds from here on."""
HELDOUT_INSTANCE_OFFSET = 1_000
"""The first held-out test-stream instance index (development pools stay below it)."""
EPISODE_INSTANCES = 100
"""Instances per category a pick episode draws from (within its range)."""


def is_heldout(seed: int) -> bool:
    """Whether episode ``seed`` lies in the held-out range."""
    return int(seed) >= HELDOUT_FIRST_SEED


def episode_instance_offset(seed: int) -> int:
    """The first instance index of the pool that episode ``seed`` draws its objects from."""
    return HELDOUT_INSTANCE_OFFSET if is_heldout(seed) else 0


def seed_range_name(seeds) -> str:
    """'held-out', 'development' or 'mixed' for an iterable of episode seeds."""
    kinds = {is_heldout(s) for s in seeds}
    if kinds == {True}:
        return "held-out"
    if kinds == {False}:
        return "development"
    return "mixed" if kinds else "none"
