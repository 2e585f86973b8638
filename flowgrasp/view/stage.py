"""The stage every view shares: theme, up direction, lights and where browsers look from."""

from __future__ import annotations

import numpy as np
import viser

from flowgrasp.view.snapshot import Snapshot

# Where the view looks from, relative to the objects, when nobody chose a viewpoint:
# from beyond the table, a little to the side and above, with the robot behind them.
_CAMERA_OFFSET = np.array([0.75, -0.55, 0.55])


def set_up(server: viser.ViserServer, *, fov_deg: float) -> None:
    """z up, no share button (it would open a public tunnel), cheap lights."""
    server.gui.configure_theme(show_share_button=False, control_width="medium")
    server.scene.set_up_direction("+z")
    # viser's default image-based lighting takes a browser without a GPU ~10 s to prepare
    # (and again for every exported page); a sky light and an ambient light look nearly
    # the same at no cost.
    server.scene.configure_environment_map(None)
    server.scene.add_light_hemisphere(
        "/lights/sky", sky_color=(255, 255, 255), ground_color=(110, 100, 90), intensity=1.0
    )
    server.scene.add_light_ambient("/lights/ambient", intensity=0.5)
    server.initial_camera.fov = np.deg2rad(fov_deg)


def aim_camera(
    server: viser.ViserServer, *, position_world: np.ndarray, look_at_world: np.ndarray
) -> None:
    """Start browsers' cameras at (3,) ``position_world`` looking at (3,) ``look_at_world``."""
    position, look_at = np.asarray(position_world), np.asarray(look_at_world)
    camera = server.initial_camera
    camera.position = position
    camera.look_at = look_at
    camera.up = (0.0, 0.0, 1.0)
    # The initial camera only applies to browsers that connect later: move the others.
    for client in server.get_clients().values():
        client.camera.position = position
        client.camera.look_at = look_at


def aim_at_objects(server: viser.ViserServer, snapshot: Snapshot) -> None:
    """Aim browsers' cameras at the centre of the snapshot's objects."""
    centre = np.mean([o.T_world_obj[:3, 3] for o in snapshot.objects], axis=0)
    aim_camera(server, position_world=centre + _CAMERA_OFFSET, look_at_world=centre)
