"""Gaussian targets and peak decoding."""

import numpy as np
import pytest

from semkp_rs.heatmaps import decode_heatmaps, gaussian_heatmaps


@pytest.mark.parametrize("smooth", [None, 1.0])
def test_decoding_recovers_subpixel_centres(rng, smooth):
    centres = rng.uniform(1.5, 30.5, size=(400, 2))
    maps = gaussian_heatmaps(centres, (32, 32))
    pos, conf = decode_heatmaps(maps, smooth_sigma=smooth)
    assert np.abs(pos - centres).max() < 0.1
    # The confidence is the peak value: ≥ exp(-(½² + ½²)/2) for a unit Gaussian sampled at pixel centres.
    assert np.all(conf > np.exp(-0.25)) and np.all(conf <= 1.0)


def test_decoding_of_noisy_and_scaled_peaks(rng):
    centres = rng.uniform(2.0, 30.0, size=(300, 2))
    maps = 0.6 * gaussian_heatmaps(centres, (32, 32), sigma=1.5)
    maps += rng.normal(scale=0.01, size=maps.shape).astype(np.float32)
    pos, conf = decode_heatmaps(maps)
    assert np.median(np.linalg.norm(pos - centres, axis=1)) < 0.05
    assert np.allclose(conf, 0.6, atol=0.1)


def test_decoding_keeps_batch_shape_and_handles_borders(rng):
    maps = np.zeros((2, 3, 16, 16), np.float32)
    maps[0, 0, 0, 0] = 1.0  # peak in a corner: no step off the map
    maps[1, 2, 15, 7] = 0.5
    pos, conf = decode_heatmaps(maps)
    assert pos.shape == (2, 3, 2) and conf.shape == (2, 3)
    assert np.allclose(pos[0, 0], [0.5, 0.5])
    assert np.allclose(pos[1, 2], [7.5, 15.5], atol=0.5)
    assert conf[1, 2] == pytest.approx(0.5)
    assert np.all(np.isfinite(pos))


def test_flat_and_negative_heatmaps_decode_to_finite_low_confidence():
    maps = np.full((2, 8, 8), -0.2, np.float32)
    maps[1] = 0.0
    pos, conf = decode_heatmaps(maps)
    assert np.all(np.isfinite(pos)) and np.all(conf <= 0.0)


def test_targets_are_empty_outside_the_map_and_for_hidden_keypoints():
    centres = np.array([[5.2, 7.9], [-0.1, 3.0], [3.0, 32.0], [10.0, 10.0]])
    maps = gaussian_heatmaps(centres, (32, 32), visible=[True, True, True, False])
    assert maps.shape == (4, 32, 32) and maps.dtype == np.float32
    assert maps[1:].max() == 0.0
    y, x = np.unravel_index(maps[0].argmax(), maps[0].shape)
    assert (x, y) == (5, 7)
    # σ = 1 heatmap pixel: the value one pixel from the centre along x.
    assert maps[0, 7, 6] / maps[0, 7, 5] == pytest.approx(np.exp(-(1.3**2 - 0.3**2) / 2), rel=1e-5)
