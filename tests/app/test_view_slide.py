"""The UI's Execute on a flat box refused as it lies, with the slide pre-grasp: the push is
drawn as an arrow from where the fingertips press to where the drag ends, then the box is
picked from the frame after it (the real pipeline and physics)."""

from __future__ import annotations

import numpy as np

from flowgrasp.pick_controller import make_controller
from flowgrasp.view.config import ViewConfig

SEED = 18
"""A development seed whose box lies flat, wider than the opening both ways."""


def test_the_ui_shows_the_slide_and_picks_the_box_after_it():
    controller = make_controller(ViewConfig(seed=SEED, objects=1, pre_grasp="slide"))
    controller.new_scene(seed=SEED, category="box", num_objects=1, kind="single")
    controller.run_perception(num_candidates=50)
    planned = controller.plan()
    assert planned.panel.notes["plan"].startswith("NOT_GRASPABLE_AS_PLACED")
    assert planned.slide is None
    steps = []
    done = controller.execute(on_step=steps.append)
    sliding = [s for s in steps if s.slide is not None]
    assert sliding, "the slide is shown while the arm drags the box"
    first = sliding[0].slide
    assert first.contact_world[2] > 0.01, "it presses on the box's top"
    assert 0.1 < first.distance < 0.8
    assert abs(first.end_world[2] - first.contact_world[2]) < 1e-9, "a level drag"
    # The box ends near the edge it was slid to, and is then picked.
    assert done.slide is not None and done.panel.notes["slides"] == "1"
    assert done.panel.outcome == "success", done.panel.notes
    (box,) = done.objects
    assert box.T_world_obj[2, 3] > 0.1, "held up in the hand"
    edge = 0.45 * np.sign(first.end_world[1] - first.contact_world[1])
    assert abs(first.end_world[1] - edge) < 0.1
