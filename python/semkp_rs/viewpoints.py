"""PASCAL3D+'s viewpoint convention: (azimuth, elevation, in-plane) ↔ a model → camera rotation.

PASCAL3D+'s CAD models stand with +z up and their front towards −y. The viewpoint is the
camera's position on a sphere around the object, looking at it: this is the rotation of an
object seen along the viewing ray through it (weak perspective's frame); for an object off the
image centre, the camera-frame rotation differs from it by the ray's turn
(:func:`semkp_rs.poses.ray_rotation`).
"""

from __future__ import annotations

import math

import numpy as np


def viewpoint_rotation(azimuth_deg: float, elevation_deg: float, inplane_deg: float = 0.0) -> np.ndarray:
    """Model → camera rotation of PASCAL3D+'s viewpoint (model +z up, front towards −y).

    Azimuth 0 looks at the front, 90° at the model's +x side; positive elevation looks down on
    the model; the in-plane angle turns the image clockwise. Camera axes: x right, y down, z
    forward.
    """
    a, e, th = np.deg2rad([azimuth_deg, elevation_deg, inplane_deg])
    eye = np.array([math.cos(e) * math.sin(a), -math.cos(e) * math.cos(a), math.sin(e)])
    forward = -eye
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    look = np.stack([right, down, forward])
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ look


def viewpoint_of(R: np.ndarray) -> tuple[float, float, float]:
    """(azimuth, elevation, in-plane) in degrees of a model → camera rotation; inverse of
    :func:`viewpoint_rotation` (azimuth in [0, 360))."""
    forward = np.asarray(R, float)[2]  # the camera's z axis in model coordinates
    eye = -forward
    e = math.degrees(math.asin(float(np.clip(eye[2], -1.0, 1.0))))
    a = math.degrees(math.atan2(eye[0], -eye[1])) % 360.0
    look = viewpoint_rotation(a, e, 0.0)
    spin = np.asarray(R, float) @ look.T
    th = math.degrees(math.atan2(spin[1, 0], spin[0, 0]))
    return a, e, th


def azimuth_bins(azimuth_deg: np.ndarray, bins: int) -> np.ndarray:
    """The bin of each azimuth (degrees) among ``bins`` equal bins, the first centred on 0°; NaN
    azimuths (no label) give −1, which the viewpoint loss ignores."""
    az = np.asarray(azimuth_deg, dtype=np.float64)
    out = np.full(az.shape, -1, dtype=np.int64)
    ok = np.isfinite(az)
    out[ok] = np.floor(np.mod(az[ok] + 180.0 / bins, 360.0) / (360.0 / bins)).astype(np.int64) % bins
    return out


def azimuth_bin_centres(bins: int) -> np.ndarray:
    """The centre (degrees) of each of :func:`azimuth_bins`' bins."""
    return np.arange(bins) * (360.0 / bins)


def mirrored_viewpoint(
    azimuth_deg: float, elevation_deg: float, inplane_deg: float
) -> tuple[float, float, float]:
    """The viewpoint of a laterally symmetric model (mirror plane x = 0) in the horizontally
    flipped image: the azimuth and in-plane angle change sign."""
    return (-azimuth_deg) % 360.0, elevation_deg, -inplane_deg


__all__ = ["azimuth_bin_centres", "azimuth_bins", "mirrored_viewpoint", "viewpoint_of", "viewpoint_rotation"]
