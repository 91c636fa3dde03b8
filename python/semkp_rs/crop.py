"""Box ↔ crop transforms: one affine map from image pixels to a square network input.

Coordinates are continuous with pixel ``i`` covering ``[i, i+1)`` (its centre at ``i + 0.5``): the
convention of BOP's intrinsics and boxes, so a box ``[x, y, w, h]`` spans ``[x, x+w) × [y, y+h)``
and ``K @ X`` gives keypoints in the same frame. OpenCV's ``warpAffine`` puts pixel centres at
integers; :meth:`CropTransform.warp` does that half-pixel shift, nothing else needs it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from semkp_rs.errors import InvalidBoxError, InvalidImageError

#: Side of the square crop relative to the box's longer side (the box plus a margin of context).
DEFAULT_MARGIN = 1.3


def check_image(image: np.ndarray) -> np.ndarray:
    """Return ``image`` if it is an H×W×3 uint8 array, else raise :class:`InvalidImageError`."""
    if not isinstance(image, np.ndarray):
        raise InvalidImageError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InvalidImageError(f"image must be uint8, got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise InvalidImageError(f"image must be H×W×3, got shape {image.shape}")
    return image


def check_box(box, image_shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Validate one ``[x, y, w, h]`` box (finite, positive size, overlapping the image)."""
    b = np.asarray(box, dtype=np.float64)
    if b.shape != (4,):
        raise InvalidBoxError(f"a box must be [x, y, w, h], got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise InvalidBoxError(f"box {b.tolist()} has non-finite values")
    if b[2] <= 0 or b[3] <= 0:
        raise InvalidBoxError(f"box {b.tolist()} has zero or negative size")
    if image_shape is not None:
        h, w = image_shape[:2]
        if b[0] >= w or b[1] >= h or b[0] + b[2] <= 0 or b[1] + b[3] <= 0:
            raise InvalidBoxError(f"box {b.tolist()} lies outside the {w}×{h} image")
    return b


@dataclass(frozen=True)
class CropTransform:
    """Affine map ``q = A @ [p, 1]`` from image to crop coordinates (both continuous, see module)."""

    matrix: np.ndarray  # (2, 3)
    size: int

    @classmethod
    def from_box(
        cls,
        box,
        size: int,
        margin: float = DEFAULT_MARGIN,
        rotation_deg: float = 0.0,
        scale: float = 1.0,
        shift: tuple[float, float] = (0.0, 0.0),
    ) -> CropTransform:
        """Square crop centred on the box, side ``margin·max(w, h)·scale``, rotated in plane.

        ``shift`` moves the centre by fractions of the box size (augmentation only).
        """
        x, y, w, h = check_box(box)
        side = margin * max(w, h) * scale
        cx = x + w * (0.5 + shift[0])
        cy = y + h * (0.5 + shift[1])
        zoom = size / side
        a = np.deg2rad(rotation_deg)
        rot = zoom * np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])
        offset = np.array([size / 2.0, size / 2.0]) - rot @ np.array([cx, cy])
        return cls(np.hstack([rot, offset[:, None]]), size)

    def resized(self, size: int) -> CropTransform:
        """The same crop (the same image region) at ``size``×``size`` pixels, e.g. a network's
        crop drawn as a larger panel."""
        return CropTransform(self.matrix * (size / self.size), size)

    @property
    def zoom(self) -> float:
        """Crop pixels per image pixel."""
        return float(np.sqrt(abs(np.linalg.det(self.matrix[:, :2]))))

    def to_crop(self, points: np.ndarray) -> np.ndarray:
        """Image coordinates (n,2) → crop coordinates (n,2)."""
        return points @ self.matrix[:, :2].T + self.matrix[:, 2]

    def to_image(self, points: np.ndarray) -> np.ndarray:
        """Crop coordinates (n,2) → image coordinates (n,2)."""
        lin = self.matrix[:, :2]
        return (points - self.matrix[:, 2]) @ np.linalg.inv(lin).T

    def warp(self, image: np.ndarray) -> np.ndarray:
        """The crop of ``image`` (bilinear, black outside the image), ``size×size×3``."""
        m = self.matrix.copy()
        # OpenCV maps integer pixel centres: q_cv = q - ½ and p_cv = p - ½.
        m[:, 2] += self.matrix[:, :2] @ np.array([0.5, 0.5]) - 0.5
        return cv2.warpAffine(
            image, m, (self.size, self.size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
        )
