"""A colour camera's noise applied to a rendered RGB image (the renderer draws none).

``ColourNoise.apply(rgb, rng)`` adds the per-pixel, per-channel noise of a linear image
sensor, in 8-bit levels: read noise (constant) and shot noise (variance growing with the
signal), the photon-transfer model of EMVA Standard 1288: variance = read^2 + K * level.
The presets are for a consumer RGB-D camera's colour stream at indoor light: a few levels
at mid-grey (more in the dark, where the camera's gain is higher). A level is clipped to
0-255 after the noise, as the camera's output is.

``make_colour_noise(name)``: 'none' (the exact render), 'indoor' or 'dim'; 'sigma2',
'sigma4' and 'sigma8' add a constant Gaussian noise of that many levels (no shot noise),
the evaluation's fixed conditions.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np

ColourNoiseName = Literal["none", "indoor", "dim", "sigma2", "sigma4", "sigma8"]
COLOUR_NOISES: tuple[str, ...] = ("none", "indoor", "dim", "sigma2", "sigma4", "sigma8")


@dataclass(frozen=True)
class ColourNoise:
    """Read + shot noise of a colour sensor, in 8-bit levels of the output image."""

    read_sigma: float = 1.5
    """Standard deviation of the signal-independent noise, levels."""
    shot_gain: float = 0.06
    """K: levels of variance per level of signal (the system gain); at mid-grey (128) the
    shot noise alone is sqrt(128 K) levels."""

    def __post_init__(self) -> None:
        for name in ("read_sigma", "shot_gain"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")

    @classmethod
    def indoor(cls) -> ColourNoise:
        """About 2.5 levels at mid-grey: a consumer camera under office light."""
        return cls(read_sigma=1.5, shot_gain=0.03)

    @classmethod
    def dim(cls) -> ColourNoise:
        """About 5 levels at mid-grey: the gain a camera raises in a dim room."""
        return cls(read_sigma=3.0, shot_gain=0.13)

    def sigma(self, level: np.ndarray | float) -> np.ndarray:
        """Noise standard deviation at ``level`` (8-bit), levels."""
        return np.sqrt(self.read_sigma**2 + self.shot_gain * np.asarray(level, dtype=float))

    def apply(self, rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(H, W, 3) uint8: ``rgb`` (H, W, 3) uint8 with the noise drawn from ``rng``."""
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        level = rgb.astype(np.float32)
        noise = rng.standard_normal(rgb.shape, dtype=np.float32) * self.sigma(level)
        return np.clip(np.rint(level + noise), 0, 255).astype(np.uint8)

    def to_dict(self) -> dict:
        return asdict(self)


def make_colour_noise(name: str) -> ColourNoise | None:
    """The colour model called ``name`` (None for 'none'); a ValueError for another name."""
    if name == "none":
        return None
    if name == "indoor":
        return ColourNoise.indoor()
    if name == "dim":
        return ColourNoise.dim()
    if name in ("sigma2", "sigma4", "sigma8"):
        return ColourNoise(read_sigma=float(name[5:]), shot_gain=0.0)
    raise ValueError(f"unknown colour noise {name!r}; expected one of {COLOUR_NOISES}")
