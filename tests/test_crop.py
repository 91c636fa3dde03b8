"""Box ↔ crop transforms and their pixel convention."""

import numpy as np
import pytest

from semkp_rs.crop import CropTransform, check_box, check_image
from semkp_rs.errors import InvalidBoxError, InvalidImageError


def test_round_trip_and_box_mapping(rng):
    for _ in range(50):
        box = np.array([*rng.uniform(0, 400, 2), *rng.uniform(5, 200, 2)])
        tf = CropTransform.from_box(box, 128, margin=1.3, rotation_deg=rng.uniform(-30, 30), scale=1.1)
        pts = rng.uniform(0, 640, size=(20, 2))
        assert np.allclose(tf.to_image(tf.to_crop(pts)), pts, atol=1e-9)
    tf = CropTransform.from_box([100, 50, 40, 20], 128, margin=1.0)
    # The box's longer side fills the crop; its centre lands in the crop's centre.
    assert np.allclose(
        tf.to_crop(np.array([[120.0, 60.0], [100.0, 60.0], [140.0, 60.0]])), [[64, 64], [0, 64], [128, 64]]
    )
    assert tf.zoom == pytest.approx(128 / 40)


def test_warp_follows_the_half_pixel_convention():
    img = np.zeros((60, 80, 3), np.uint8)
    img[21, 33] = 255  # pixel (33, 21) covers [33, 34) × [21, 22): centre (33.5, 21.5)
    tf = CropTransform.from_box([20, 10, 30, 30], 120, margin=1.0)  # zoom 4, exact pixel blocks
    crop = tf.warp(img)
    centre = tf.to_crop(np.array([[33.5, 21.5]]))[0]
    ys, xs = np.nonzero(crop[..., 0] > 0)
    w = crop[ys, xs, 0].astype(float)
    # The intensity-weighted centroid of the warped pixel sits at its mapped centre (cell centres at +½).
    assert np.allclose([np.average(xs + 0.5, weights=w), np.average(ys + 0.5, weights=w)], centre, atol=0.05)


@pytest.mark.parametrize(
    "box, image_shape, message",
    [
        ([1, 2, 3], None, "x, y, w, h"),
        ([0, 0, 0, 5], None, "zero or negative size"),
        ([0, 0, np.nan, 5], None, "non-finite"),
        ([700, 10, 20, 20], (480, 640, 3), "outside"),
        ([-50, 10, 20, 20], (480, 640, 3), "outside"),
    ],
)
def test_bad_boxes(box, image_shape, message):
    with pytest.raises(InvalidBoxError, match=message):
        check_box(box, image_shape)


@pytest.mark.parametrize(
    "image, message",
    [
        (np.zeros((10, 10, 3), np.float32), "uint8"),
        (np.zeros((10, 10), np.uint8), "H×W×3"),
        (np.zeros((10, 10, 4), np.uint8), "H×W×3"),
        ([[1, 2, 3]], "numpy array"),
    ],
)
def test_bad_images(image, message):
    with pytest.raises(InvalidImageError, match=message):
        check_image(image)


def test_a_resized_crop_is_the_same_region(rng):
    tf = CropTransform.from_box([100, 50, 40, 20], 128, margin=1.3, rotation_deg=12.0)
    big = tf.resized(256)
    pts = rng.uniform(0, 640, size=(20, 2))
    assert big.size == 256 and np.allclose(big.to_crop(pts), 2 * tf.to_crop(pts), atol=1e-9)
    same = CropTransform.from_box([100, 50, 40, 20], 256, margin=1.3, rotation_deg=12.0)
    assert np.allclose(big.matrix, same.matrix, atol=1e-12)
