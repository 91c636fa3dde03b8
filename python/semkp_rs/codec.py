"""The heatmap codec: box → network crop, image keypoints → heatmap targets, heatmaps → image
keypoints and confidences — one object that inference, both trainers' crops and validation, and
the overlays share, so the crop margin, the stride and the pixel convention are written once.

Coordinates follow :mod:`semkp_rs.crop` (pixel ``j`` covers ``[j, j+1)``) in the image, the crop
and the heatmap alike; heatmap coordinates are crop coordinates divided by the stride.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semkp_rs.crop import DEFAULT_MARGIN, CropTransform
from semkp_rs.heatmaps import TARGET_SIGMA, decode_heatmaps, gaussian_heatmaps


@dataclass(frozen=True)
class HeatmapCodec:
    """A network's geometry: crops of ``input_size`` (the box's longer side × ``crop_margin``)
    and heatmaps of ``heatmap_size``."""

    input_size: int
    heatmap_size: int
    crop_margin: float = DEFAULT_MARGIN
    #: The network's keypoint-scale calibration: heatmap positions are spread by this factor
    #: about the crop's centre on their way to the image (and drawn in by it on the way back),
    #: undoing a network's shrink of its keypoints toward the object (1: none; training uses 1).
    keypoint_scale: float = 1.0

    @classmethod
    def of(cls, info) -> HeatmapCodec:
        """The codec of a network's metadata (:class:`~semkp_rs.model_info.KeypointModelInfo`)."""
        scale = info.keypoint_scale.factor if info.keypoint_scale is not None else 1.0
        return cls(info.input_size, info.heatmap_size, info.crop_margin, scale)

    @property
    def stride(self) -> float:
        """Crop pixels per heatmap pixel."""
        return self.input_size / self.heatmap_size

    def crop(
        self, box, rotation_deg: float = 0.0, scale: float = 1.0, shift: tuple[float, float] = (0.0, 0.0)
    ) -> CropTransform:
        """The crop of ``box`` ``[x, y, w, h]`` (rotated, scaled and shifted for augmentation)."""
        return CropTransform.from_box(
            box, self.input_size, margin=self.crop_margin, rotation_deg=rotation_deg, scale=scale, shift=shift
        )

    def to_heatmap(self, crop: CropTransform, points: np.ndarray) -> np.ndarray:
        """Image points (p, 2) → heatmap coordinates."""
        if self.keypoint_scale == 1.0:  # the same operations as without a calibration, to the bit
            return crop.to_crop(points) / self.stride
        centre = self.input_size / 2
        return (centre + (crop.to_crop(points) - centre) / self.keypoint_scale) / self.stride

    def to_image(self, crop: CropTransform, points: np.ndarray) -> np.ndarray:
        """Heatmap coordinates (p, 2) → image points."""
        if self.keypoint_scale == 1.0:
            return crop.to_image(np.asarray(points) * self.stride)
        centre = self.input_size / 2
        return crop.to_image(centre + self.keypoint_scale * (np.asarray(points) * self.stride - centre))

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Per heatmap-coordinate point: whether it lies on the heatmap (the network can place it)."""
        points = np.asarray(points)
        return np.all((points >= 0) & (points < self.heatmap_size), axis=1)

    def targets(self, points: np.ndarray, sigma: float = TARGET_SIGMA) -> np.ndarray:
        """Gaussian targets (p, h, w) of heatmap-coordinate points; empty maps off the heatmap."""
        return gaussian_heatmaps(points, (self.heatmap_size, self.heatmap_size), sigma)

    def decode(self, crop: CropTransform, maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One crop's heatmaps (p, h, w) → image keypoints (p, 2) and confidences (p,) ≥ 0 (the
        peak values; a network's linear output may dip below 0)."""
        pos, conf = decode_heatmaps(maps)
        return self.to_image(crop, pos), np.clip(conf, 0.0, None)


__all__ = ["HeatmapCodec"]
