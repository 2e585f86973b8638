"""What the UI's buttons call: the pipeline implements this protocol, the viewer only calls it.

Every call runs in the viewer's single worker thread, one at a time, never in a browser's
request: a browser that closes mid-call changes nothing, and the call's result is drawn
for every connected browser.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

from flowgrasp.view.snapshot import Snapshot
from flowgrasp.view.tracked import TrackedSequence


@runtime_checkable
class ViewController(Protocol):
    """The pick pipeline as the UI sees it. Each call returns the snapshot to draw."""

    categories: Sequence[str]
    """Category names offered in the new-scene dropdown."""

    def new_scene(
        self, *, seed: int, category: str | None, num_objects: int, kind: str | None = None
    ) -> Snapshot:
        """Build a fresh seeded scene. ``category`` None mixes categories; ``kind`` is the
        scene kind ('single', 'clutter', 'packed', 'pile'; None: from the object count)."""
        ...

    def run_perception(self, *, num_candidates: int) -> Snapshot:
        """Observe the scene and estimate the objects' pose distributions."""
        ...

    def plan(self) -> Snapshot:
        """Plan a grasp on the target from the current pose distribution."""
        ...

    def execute(self, *, on_step: Callable[[Snapshot], None]) -> Snapshot:
        """Run the chosen grasp; call ``on_step`` with intermediate snapshots as it moves.

        Returns the final snapshot, with the outcome in its panel.
        """
        ...

    def place(self, *, on_step: Callable[[Snapshot], None]) -> Snapshot:
        """Set the object the last pick holds down upright at a target on the table: the
        target shown first (``Snapshot.place``), then the arm's motion through ``on_step``;
        returns the final snapshot, the result in its panel (or why there is no place)."""
        ...

    def track_sequence(self, *, kind: str, frames: int) -> TrackedSequence:
        """Play ``frames`` frames of motion ``kind`` on the current scene (from its first
        view) and track every object through them, every frame before the first is shown;
        the scene is left as it was at frame 0."""
        ...
