"""The colour sensor's noise: its statistics are its parameters', seeded, bad input refused."""

from __future__ import annotations

import numpy as np
import pytest

from envs.colour_sensor import ColourNoise, make_colour_noise


@pytest.mark.parametrize("name", ["indoor", "dim"])
@pytest.mark.parametrize("level", [20, 128, 220])
def test_the_noise_on_a_grey_plane_has_the_models_statistics(name, level):
    model = make_colour_noise(name)
    grey = np.full((200, 300, 3), level, np.uint8)
    noisy = model.apply(grey, np.random.default_rng(0)).astype(float)
    assert abs(noisy.mean() - level) < 0.1
    assert noisy.std() == pytest.approx(float(model.sigma(level)), rel=0.05)


def test_shot_noise_grows_with_the_signal_and_the_same_seed_gives_the_same_image():
    model = ColourNoise.indoor()
    assert model.sigma(20) < model.sigma(128) < model.sigma(220)
    rgb = np.random.default_rng(1).integers(0, 256, (40, 50, 3)).astype(np.uint8)
    a = model.apply(rgb, np.random.default_rng(5))
    b = model.apply(rgb, np.random.default_rng(5))
    assert np.array_equal(a, b) and not np.array_equal(a, rgb)
    assert make_colour_noise("none") is None


@pytest.mark.parametrize("sigma", [2, 4, 8])
def test_the_fixed_conditions_have_their_sigma_at_every_level(sigma):
    model = make_colour_noise(f"sigma{sigma}")
    for level in (40, 200):
        grey = np.full((200, 300, 3), level, np.uint8)
        noisy = model.apply(grey, np.random.default_rng(sigma)).astype(float)
        assert noisy.std() == pytest.approx(sigma, rel=0.05)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="unknown colour noise 'kinect'"):
        make_colour_noise("kinect")
    with pytest.raises(ValueError, match="read_sigma must be a finite number >= 0"):
        ColourNoise(read_sigma=-1.0)
    with pytest.raises(ValueError, match=r"rgb must be \(H, W, 3\) uint8"):
        ColourNoise().apply(np.zeros((4, 4), np.uint8), np.random.default_rng(0))
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        ColourNoise().apply(np.zeros((4, 4, 3), np.uint8), 0)
