"""The UI's Place button on the real pipeline: after a pick holds its object, the place
target is drawn as a ghost of the estimated box and the object is set down there."""

from __future__ import annotations

import numpy as np

from flowgrasp.pick_controller import make_controller
from flowgrasp.view.config import ViewConfig


def test_the_ui_sets_down_what_the_pick_holds_where_its_ghost_shows():
    controller = make_controller(ViewConfig(seed=9, objects=1))
    controller.new_scene(seed=9, category=None, num_objects=1, kind="single")
    refused = controller.place(on_step=lambda _: None)  # nothing held yet
    assert refused.place is None and "nothing held" in refused.panel.notes["place"]
    controller.run_perception(num_candidates=50)
    controller.plan()
    assert controller.execute(on_step=lambda _: None).panel.success
    steps = []
    placed = controller.place(on_step=steps.append)
    assert steps and steps[0].place is not None  # the ghost shows before the arm moves
    assert placed.panel.outcome == "placed" and placed.panel.success, placed.panel.notes
    ghost = placed.place.T_world_target
    body = placed.objects[0].T_world_obj
    assert np.linalg.norm(body[:2, 3] - ghost[:2, 3]) < 0.02  # it landed on its ghost
    assert body[2, 2] > 0.98  # upright
    again = controller.place(on_step=lambda _: None)  # released: nothing held any more
    assert "nothing held" in again.panel.notes["place"]
