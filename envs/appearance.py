"""Renders like a camera's: surface patterns, lighting, white balance and exposure.

PyBullet draws every object in one flat colour under one light. A camera sees printed
labels and bands, stripes and blotchy prints on real objects, light from changing
directions with shadows, and a white balance and exposure that drift between frames. The
camera ``realistic`` (``CameraModel.realistic()``) renders all of that; ``ideal`` is the
flat render, kept for the ablation.

Patterns are functions of the point on the object's surface in its canonical frame, so
they stay fixed to the surface from any viewpoint and as the object moves. They are applied
after rendering (the tiny renderer's textures need UV coordinates our meshes lack): each
object pixel's shading is its rendered colour over the object's flat colour, and the
pattern's albedo is multiplied by that shading. The simulator's masks and poses are read
here, on the camera's side, to draw the image; perception never sees them.

Each object's pattern is drawn from its instance (the same object always looks the same);
the light, white balance and exposure from the frame's seed.
"""

from __future__ import annotations

import colorsys
import math
import zlib
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

from geometry.rigid import invert
from perception.frames.capture import deproject

CameraName = Literal["ideal", "realistic"]
CAMERAS: tuple[str, ...] = ("ideal", "realistic")
PATTERNS: tuple[str, ...] = ("plain", "label", "stripes", "print")


@dataclass(frozen=True)
class Lighting:
    """One frame's light (PyBullet's tiny renderer): direction, strength and shadows."""

    direction: tuple[float, float, float]
    """Towards the light, world frame (unit)."""
    ambient: float
    """Ambient coefficient (PyBullet's default 0.6)."""
    diffuse: float
    """Diffuse coefficient (PyBullet's default 0.35)."""
    shadow: bool = True
    """Cast shadows."""

    def render_kwargs(self) -> dict:
        """Keyword arguments of ``pybullet.getCameraImage``."""
        return dict(
            lightDirection=list(self.direction),
            lightAmbientCoeff=self.ambient,
            lightDiffuseCoeff=self.diffuse,
            shadow=int(self.shadow),
        )


@dataclass(frozen=True)
class CameraModel:
    """How a frame's colour is made beyond the flat render; see the module docstring."""

    patterns: bool = True
    """Draw each object's surface pattern (``pattern_for``)."""
    pattern_weights: tuple[float, float, float, float] = (0.25, 0.3, 0.2, 0.25)
    """Probabilities of 'plain', 'label', 'stripes', 'print'."""
    light_elevation: tuple[float, float] = (math.radians(30.0), math.radians(85.0))
    """Range of the light's elevation above the table, rad (azimuth uniform)."""
    ambient: tuple[float, float] = (0.45, 0.75)
    """Range of the ambient coefficient."""
    diffuse: tuple[float, float] = (0.25, 0.55)
    """Range of the diffuse coefficient."""
    exposure_sigma: float = 0.15
    """Standard deviation of log exposure gain (one gain on all channels)."""
    white_balance: float = 0.08
    """Half-width of the uniform red and blue gains about 1 (green fixed), the residual of
    a camera's automatic white balance."""

    @classmethod
    def realistic(cls) -> CameraModel:
        return cls()

    def lighting(self, rng: np.random.Generator) -> Lighting:
        elevation = rng.uniform(*self.light_elevation)
        azimuth = rng.uniform(-math.pi, math.pi)
        direction = (
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        )
        return Lighting(direction, rng.uniform(*self.ambient), rng.uniform(*self.diffuse))

    def gains(self, rng: np.random.Generator) -> np.ndarray:
        """(3,) per-channel gains: exposure times white balance."""
        exposure = math.exp(rng.normal(0.0, self.exposure_sigma))
        red, blue = rng.uniform(1 - self.white_balance, 1 + self.white_balance, 2)
        return exposure * np.array([red, 1.0, blue])

    def to_dict(self) -> dict:
        return {"model": "realistic", **asdict(self)}


def make_camera_model(name: str) -> CameraModel | None:
    """The camera called ``name`` (None for 'ideal'); a ValueError for another name."""
    if name == "ideal":
        return None
    if name == "realistic":
        return CameraModel.realistic()
    raise ValueError(f"unknown camera {name!r}; expected one of {CAMERAS}")


@dataclass(frozen=True)
class Pattern:
    """An object's surface pattern in its canonical frame (coordinates normalised by the
    bbox extents to [0, 1])."""

    kind: str
    """One of ``PATTERNS``."""
    colours: np.ndarray
    """(C, 3) albedos in [0, 1]; row 0 is the object's own colour."""
    axis: int = 2
    """Axis the bands, stripes or print vary along."""
    band: tuple[float, float] = (0.3, 0.7)
    """'label': the band's extent along ``axis`` (normalised)."""
    period: float = 0.03
    """'stripes' / 'print': wavelength, metres."""
    waves: np.ndarray | None = None
    """'print': (4, 4) wave vectors (3, metres^-1) and phase of the blotches."""

    def albedo(self, q_obj: np.ndarray, size: np.ndarray) -> np.ndarray:
        """(N, 3) albedo in [0, 1] at (N, 3) canonical-frame surface points, metres."""
        u = q_obj / np.maximum(size, 1e-6) + 0.5
        index = np.zeros(len(q_obj), dtype=np.intp)
        if self.kind == "label":
            inside = (u[:, self.axis] >= self.band[0]) & (u[:, self.axis] <= self.band[1])
            index[inside] = 1
            # Lines of "print" on the label: dark blocks on a grid around the object.
            angle = np.arctan2(q_obj[:, 1], q_obj[:, 0])
            rows = np.floor((u[:, self.axis] - self.band[0]) / 0.06).astype(int)
            cols = np.floor(angle / 0.12).astype(int)
            text = inside & ((rows % 2) == 1) & (((cols * 7 + rows * 3) % 5) < 3)
            index[text] = 2
        elif self.kind == "stripes":
            phase = np.floor(q_obj[:, self.axis] / self.period).astype(int)
            index = phase % len(self.colours)
        elif self.kind == "print":
            field = np.zeros(len(q_obj))
            for k, c, s, phi in self.waves:
                field += np.sin(q_obj @ np.array([k, c, s]) + phi)
            index = (field > 0.6).astype(np.intp) + (field < -1.2)
            index = np.minimum(index, len(self.colours) - 1)
        return self.colours[index]


def pattern_for(instance, weights=CameraModel().pattern_weights) -> Pattern:
    """The surface pattern of ``instance`` (an ``envs.categories.ObjectInstance``), drawn
    from its identity: the same object always carries the same one."""
    identity = f"{instance.key}|{tuple(round(c, 4) for c in instance.rgba)}"
    rng = np.random.default_rng([zlib.crc32(identity.encode()), 41])
    base = np.asarray(instance.rgba[:3], dtype=float)
    kind = PATTERNS[int(rng.choice(len(PATTERNS), p=np.asarray(weights) / sum(weights)))]
    colours = np.stack([base, _colour(rng), _colour(rng, value=(0.05, 0.3))])
    if kind == "stripes":
        colours = np.stack([base] + [_colour(rng) for _ in range(int(rng.integers(1, 4)))])
    lo = rng.uniform(0.15, 0.45)
    waves = None
    if kind == "print":
        direction = rng.normal(size=(4, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        k = 2 * math.pi / rng.uniform(0.02, 0.08, size=(4, 1))
        waves = np.concatenate([k * direction, rng.uniform(0, 2 * math.pi, (4, 1))], axis=1)
    return Pattern(
        kind=kind,
        colours=colours,
        axis=int(rng.integers(3)) if kind == "stripes" else 2,
        band=(lo, lo + rng.uniform(0.25, 0.45)),
        period=float(rng.uniform(0.015, 0.05)),
        waves=waves,
    )


def _colour(rng: np.random.Generator, value=(0.35, 0.95)) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(rng.uniform(), rng.uniform(0.0, 0.9), rng.uniform(*value)))


def paint(rgbd, scene, model: CameraModel, rng: np.random.Generator) -> np.ndarray:
    """(H, W, 3) uint8: the rendered ``rgbd.rgb`` with every object's pattern (if the model
    draws them) and the frame's exposure and white balance drawn from ``rng``.

    Reads ``rgbd.depth`` (the exact render's, before any sensor noise) and ``rgbd.seg`` to
    find each pattern's surface point; ``scene`` gives the objects and their poses.
    """
    out = rgbd.rgb.astype(np.float32)
    if model.patterns:
        T_cam_world = invert(rgbd.T_world_cam)
        K = rgbd.intrinsics.K
        for obj in scene.objects:
            pattern = pattern_for(obj.instance, model.pattern_weights)
            if pattern.kind == "plain":
                continue
            mask = (rgbd.seg == obj.body_id) & (rgbd.depth > 0)
            if not mask.any():
                continue
            points_cam = deproject(rgbd.depth, K, mask)
            T_obj_cam = invert(T_cam_world @ scene.T_world_obj(obj.body_id))
            q = points_cam @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]
            base = pattern.colours[0]
            # The renderer drew albedo x shading: the shading is what the flat colour gave.
            shading = out[mask] @ base / max(float(base @ base), 1e-6)
            out[mask] = shading[:, None] * pattern.albedo(q, obj.size)
    out *= model.gains(rng)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
