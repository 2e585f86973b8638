"""The control panel's widgets. Only builds them; the app wires their callbacks."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import viser

from flowgrasp.options import MAX_OBJECTS
from flowgrasp.view.config import (
    AUTO_KIND,
    SCENE_KINDS,
    SEQUENCE_KINDS,
    UI_MAX_CANDIDATES,
    UI_MAX_FRAMES,
    ViewConfig,
)
from flowgrasp.view.layers import LAYERS

ANY_CATEGORY = "any"
"""Category dropdown entry that mixes categories (``category=None``)."""
NO_OBJECT = "(none)"
"""Object dropdown entry while no object has a pose distribution."""
PLAY, PAUSE = "Play", "Pause"
"""The labels of the sequence's play button, stopped and playing."""


@dataclass(frozen=True)
class Controls:
    """Handles of the panel's widgets."""

    panel: viser.GuiMarkdownHandle
    seed: viser.GuiNumberHandle[int]
    category: viser.GuiDropdownHandle[str]
    num_objects: viser.GuiNumberHandle[int]
    kind: viser.GuiDropdownHandle[str]
    new_scene: viser.GuiButtonHandle
    num_candidates: viser.GuiSliderHandle[int]
    run_perception: viser.GuiButtonHandle
    plan: viser.GuiButtonHandle
    execute: viser.GuiButtonHandle
    place: viser.GuiButtonHandle
    sequence_kind: viser.GuiDropdownHandle[str]
    frames: viser.GuiNumberHandle[int]
    track_sequence: viser.GuiButtonHandle
    frame: viser.GuiSliderHandle[int]
    play: viser.GuiButtonHandle
    selected: viser.GuiDropdownHandle[str]
    layers: dict[str, viser.GuiCheckboxHandle]
    export: viser.GuiButtonHandle

    @property
    def actions(self) -> tuple[viser.GuiButtonHandle, ...]:
        """The buttons that start a pipeline call (disabled while one runs)."""
        return (
            self.new_scene,
            self.run_perception,
            self.plan,
            self.execute,
            self.place,
            self.track_sequence,
        )


def build_controls(gui: viser.GuiApi, *, cfg: ViewConfig, categories: Sequence[str]) -> Controls:
    """Add the panel's widgets, initialised from ``cfg``."""
    panel = gui.add_markdown("Starting...")
    with gui.add_folder("Scene"):
        seed = gui.add_number("Seed", initial_value=int(cfg.seed), step=1)
        options = (ANY_CATEGORY, *categories)
        category = gui.add_dropdown(
            "Category",
            options=options,
            initial_value=cfg.category if cfg.category in options else ANY_CATEGORY,
        )
        num_objects = gui.add_number(
            "Objects", initial_value=int(cfg.objects), min=1, max=MAX_OBJECTS, step=1
        )
        kind = gui.add_dropdown(
            "Scene kind",
            options=(AUTO_KIND, *SCENE_KINDS),
            initial_value=cfg.scene or AUTO_KIND,
            hint="auto: single for one object, clutter for more; packed: upright and tight; "
            "pile: dropped in a heap",
        )
        new_scene = gui.add_button("New scene", icon=viser.Icon.REFRESH)
    with gui.add_folder("Pick"):
        num_candidates = gui.add_slider(
            "Candidates",
            min=1,
            max=UI_MAX_CANDIDATES,
            step=1,
            initial_value=int(cfg.num_candidates),
        )
        run_perception = gui.add_button("Run perception", icon=viser.Icon.EYE)
        plan = gui.add_button("Plan", icon=viser.Icon.ROUTE)
        execute = gui.add_button("Execute", icon=viser.Icon.PLAYER_PLAY)
        place = gui.add_button(
            "Place",
            icon=viser.Icon.ARROW_DOWN,
            hint="Set the object the pick holds down upright at a target on the table",
        )
    with gui.add_folder("Sequence"):
        sequence_kind = gui.add_dropdown(
            "Motion",
            options=SEQUENCE_KINDS,
            initial_value=cfg.sequence_kind or SEQUENCE_KINDS[0],
            hint="turntable: the objects turn; orbit: the camera circles them; slide: they "
            "slide to and fro; occluder: they turn while a board passes in front; pushed: "
            "the arm pushes one across the table; held: the arm lifts and carries one",
        )
        frames = gui.add_number(
            "Frames", initial_value=int(cfg.frames), min=1, max=UI_MAX_FRAMES, step=1
        )
        track_sequence = gui.add_button(
            "Track sequence",
            icon=viser.Icon.MOVIE,
            hint="Play the motion on this scene and track every object through it",
        )
        frame = gui.add_slider(
            "Frame", min=0, max=1, step=1, initial_value=0, disabled=True, hint="Frame shown"
        )
        play = gui.add_button(PLAY, icon=viser.Icon.PLAYER_PLAY, disabled=True)
    with gui.add_folder("Layers"):
        selected = gui.add_dropdown(
            "Candidates of", options=(NO_OBJECT,), hint="Object whose pose candidates are shown"
        )
        layers = {
            layer.key: gui.add_checkbox(layer.label, initial_value=layer.visible)
            for layer in LAYERS
        }
    with gui.add_folder("Share"):
        export = gui.add_button(
            "Export HTML",
            icon=viser.Icon.DOWNLOAD,
            hint="Save the scene as a standalone page that opens without a server",
        )
    return Controls(
        panel=panel,
        seed=seed,
        category=category,
        num_objects=num_objects,
        kind=kind,
        new_scene=new_scene,
        num_candidates=num_candidates,
        run_perception=run_perception,
        plan=plan,
        execute=execute,
        place=place,
        sequence_kind=sequence_kind,
        frames=frames,
        track_sequence=track_sequence,
        frame=frame,
        play=play,
        selected=selected,
        layers=layers,
        export=export,
    )
