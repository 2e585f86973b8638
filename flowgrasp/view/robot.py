"""The Panda for the viewer: pybullet_data's ``panda.urdf`` through yourdfpy.

The URDF names its meshes ``package://meshes/...`` relative to its own folder. The folder
is found through ``importlib`` so that the UI never imports (or starts) PyBullet itself.
"""

from __future__ import annotations

import functools
import importlib.util
from pathlib import Path

import numpy as np
import trimesh
import yourdfpy

from flowgrasp.view.snapshot import PANDA_JOINT_NAMES

_PACKAGE_PREFIX = "package://"


def panda_urdf_path() -> Path:
    """Path of ``franka_panda/panda.urdf`` inside the installed ``pybullet_data``."""
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or spec.origin is None:
        raise FileNotFoundError("pybullet_data is not installed; it ships the Panda's URDF")
    path = Path(spec.origin).parent / "franka_panda" / "panda.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"no Panda URDF at {path}")
    return path


def _resolve(fname: str, *, root: Path) -> str:
    if fname.startswith(_PACKAGE_PREFIX):
        return str(root / fname[len(_PACKAGE_PREFIX) :])
    return yourdfpy.filename_handler_relative(fname, dir=str(root))


def load_panda() -> yourdfpy.URDF:
    """A fresh Panda model with its visual meshes (~0.5 s).

    Fresh per viewer: yourdfpy keeps the joint configuration inside the model object.
    """
    path = panda_urdf_path()
    urdf = yourdfpy.URDF.load(
        str(path),
        build_scene_graph=True,
        load_meshes=True,
        build_collision_scene_graph=False,
        load_collision_meshes=False,
        filename_handler=functools.partial(_resolve, root=path.parent),
    )
    # Each visual mesh carries its own copy of a 1024x1024 palette texture (~40 copies for a
    # browser without a GPU to decode, and for each exported page to repeat), and the
    # material-less ones export as glTF's default, fully metallic, which renders black
    # without an environment map. Every mesh is one part of one colour of the palette:
    # a flat, non-metallic material of that colour looks the same and costs nothing.
    for mesh in urdf.scene.geometry.values():
        if isinstance(mesh.visual, trimesh.visual.TextureVisuals):
            mesh.visual = mesh.visual.to_color()
        rgba = np.round(mesh.visual.vertex_colors.mean(axis=0)).astype(np.uint8)
        mesh.visual = trimesh.visual.TextureVisuals(
            material=trimesh.visual.material.PBRMaterial(
                baseColorFactor=rgba, metallicFactor=0.0, roughnessFactor=0.6
            )
        )
    return urdf


def panda_configuration(urdf: yourdfpy.URDF, joint_positions: np.ndarray) -> np.ndarray:
    """(9,) joints in ``PANDA_JOINT_NAMES`` order -> the URDF's actuated configuration.

    The URDF drives the second finger from the first (``<mimic>``); the simulation moves
    both, so the first finger shows their mean opening.
    """
    q = dict(zip(PANDA_JOINT_NAMES, np.asarray(joint_positions, dtype=np.float64)))
    q["panda_finger_joint1"] = 0.5 * (q["panda_finger_joint1"] + q["panda_finger_joint2"])
    return np.array([q[name] for name in urdf.actuated_joint_names])
