"""A tracked frame's tracks, drawn in the scene, each in its track's colour: its candidates
(layer "Pose candidates"), its fused pose as a box and axes (layer "Fused pose"), its label
above it (layer "Tracks") and, where the truth knows its object, that object's true pose
(layer "Ground truth")."""

from __future__ import annotations

import numpy as np
import viser

from flowgrasp.view import glyphs
from flowgrasp.view.tracked import TrackView

LABEL_LIFT = 0.03
"""Height of a track's label above its fused box's top, metres."""


def track_nodes(track_id: int) -> dict[str, str]:
    """The scene-node names of track ``track_id``'s glyphs, by part."""
    return {
        "candidates": f"/candidates/tracks/{track_id}",
        "fused": f"/fused/tracks/{track_id}/box",
        "axes": f"/fused/tracks/{track_id}/axes",
        "label": f"/tracks/{track_id}/label",
        "truth": f"/truth/tracks/{track_id}",
    }


def label_position(track: TrackView) -> np.ndarray:
    """(3,) where a track's label sits: above its fused box's highest corner."""
    corners = glyphs.posed_segments(track.T_world_fused[None], glyphs.box_edges(track.size))
    return np.array([*track.T_world_fused[:2, 3], corners[..., 2].max() + LABEL_LIFT])


class TrackGlyphs:
    """The scene nodes of the tracks on screen."""

    def __init__(self, scene: viser.SceneApi) -> None:
        self._scene = scene
        self._nodes: list[viser.SceneNodeHandle] = []

    def draw(self, tracks: tuple[TrackView, ...]) -> None:
        """Replace the drawn tracks with ``tracks``."""
        for node in self._nodes:
            node.remove()
        self._nodes = []
        for track in tracks:
            self._draw_one(track)

    def _draw_one(self, track: TrackView) -> None:
        nodes = track_nodes(track.track_id)
        edges = glyphs.box_edges(track.size)
        add = self._nodes.append
        if len(track.samples_T_world_obj):
            add(
                self._scene.add_line_segments(
                    nodes["candidates"],
                    points=glyphs.posed_segments(track.samples_T_world_obj, edges),
                    colors=track.color,
                    thickness=0.0012,
                )
            )
        add(
            self._scene.add_line_segments(
                nodes["fused"],
                points=glyphs.posed_segments(track.T_world_fused[None], edges),
                colors=track.color,
                thickness=0.004,
            )
        )
        wxyz, position = glyphs.wxyz_position(track.T_world_fused)
        add(
            self._scene.add_frame(
                nodes["axes"], axes_length=0.04, axes_radius=0.002, wxyz=wxyz, position=position
            )
        )
        add(
            self._scene.add_label(
                nodes["label"],
                text=track.label,
                position=label_position(track),
                anchor="bottom-center",
            )
        )
        if track.T_world_true is not None:
            add(
                self._scene.add_line_segments(
                    nodes["truth"],
                    points=glyphs.posed_segments(track.T_world_true[None], edges),
                    colors=glyphs.TRUE_POSE_RGB,
                    thickness=0.002,
                )
            )
