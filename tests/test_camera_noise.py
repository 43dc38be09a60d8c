"""The simulated camera's noise: N(0, std) per pixel, saturated, reproducible from the seed, fresh per frame."""
from __future__ import annotations

import numpy as np
import pytest

from vs_sim.camera_noise import SensorNoise


def test_noise_is_gaussian_white_saturated_and_the_image_is_kept():
    image = np.full((240, 320, 3), 128, np.uint8)
    noise = SensorNoise(2.0, seed=3)
    frames = [noise.apply(image).astype(float) - 128 for _ in range(4)]
    quantised = np.sqrt(2.0 ** 2 + 1 / 12)  # whole grey levels add a uniform rounding error's variance
    for f in frames:
        assert abs(f.mean()) < 0.02 and abs(f.std() - quantised) < 0.01
        # white: neighbours along a row and across channels are uncorrelated
        assert abs(np.corrcoef(f[:, :-1].ravel(), f[:, 1:].ravel())[0, 1]) < 0.01
        assert abs(np.corrcoef(f[..., 0].ravel(), f[..., 1].ravel())[0, 1]) < 0.01
    # consecutive frames differ: a camera's noise is not a fixed pattern
    assert all(abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 0.05 for a, b in zip(frames, frames[1:]))
    # saturated at 0 and 255, never wrapped
    dark, bright = np.zeros((60, 80), np.uint8), np.full((60, 80), 255, np.uint8)
    assert noise.apply(dark).max() > 0 and noise.apply(bright).min() < 255
    assert np.mean(noise.apply(dark) == 0) > 0.4 and np.mean(noise.apply(bright) == 255) > 0.4
    assert (noise.apply(dark) < 20).all() and (noise.apply(bright) > 235).all()
    assert np.array_equal(image, np.full((240, 320, 3), 128, np.uint8))  # the input is not written


def test_the_same_seed_gives_the_same_frames_and_no_noise_is_the_image_itself():
    image = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    a, b = SensorNoise(2.0, seed=7), SensorNoise(2.0, seed=7)
    assert all(np.array_equal(a.apply(image), b.apply(image)) for _ in range(3))
    assert not np.array_equal(SensorNoise(2.0, seed=8).apply(image), SensorNoise(2.0, seed=7).apply(image))
    assert SensorNoise(0.0, seed=7).apply(image) is image
    # a large std needs more than int8's range
    wide = SensorNoise(40.0, seed=1).apply(np.full((100, 100), 128, np.uint8)).astype(float) - 128
    assert abs(wide.std() - 40.0) < 1.0


@pytest.mark.parametrize("std", [-1.0, float("nan")])
def test_a_negative_or_nan_std_is_refused(std):
    with pytest.raises(ValueError, match="std"):
        SensorNoise(std, seed=0)
