"""The heatmap codec: the one crop/target/decode path that inference and both trainers share."""

from __future__ import annotations

import numpy as np
import pytest

from semkp_rs.codec import HeatmapCodec
from semkp_rs.crop import DEFAULT_MARGIN
from semkp_rs.model_info import KeypointModelInfo


@pytest.mark.parametrize("size,heat", [(128, 32), (256, 64), (64, 16)])
def test_targets_decode_back_to_the_image_points(size, heat, rng):
    codec = HeatmapCodec(size, heat)
    assert codec.stride == size / heat and codec.crop_margin == DEFAULT_MARGIN
    box = np.array([40.0, 30.0, 90.0, 60.0])
    crop = codec.crop(box)
    # Points well inside the crop, off the pixel grid.
    pts = np.array([box[0], box[1]]) + rng.uniform(0.15, 0.85, size=(6, 2)) * box[2:]
    on_heat = codec.to_heatmap(crop, pts)
    assert codec.inside(on_heat).all()
    back, conf = codec.decode(crop, codec.targets(on_heat))
    # A Gaussian target decodes to its centre (DARK's step is exact for a Gaussian), in image px.
    assert np.abs(back - pts).max() < 0.02 * codec.stride * max(box[2:]) / size + 1e-6
    assert np.allclose(conf, 1.0, atol=0.2) and (conf >= 0).all()
    np.testing.assert_allclose(codec.to_image(crop, on_heat), pts, atol=1e-9)


def test_points_off_the_crop_are_outside_and_have_empty_targets():
    codec = HeatmapCodec(128, 32)
    crop = codec.crop([100, 100, 50, 50])
    far = codec.to_heatmap(crop, np.array([[0.0, 0.0], [125.0, 125.0]]))
    assert codec.inside(far).tolist() == [False, True]
    maps = codec.targets(far)
    assert maps[0].max() == 0.0 and maps[1].max() > 0.7  # its centre lies between 4 pixels


def test_the_metadata_gives_its_codec():
    info = KeypointModelInfo.for_objects(128, 1.5, [(1, "a", ["x", "y"])], 32, 1, arch="lite0")
    assert info.codec == HeatmapCodec(128, 32, 1.5)
    assert info.codec.crop([0, 0, 10, 20]).size == 128
