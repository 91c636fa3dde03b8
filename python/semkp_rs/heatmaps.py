"""Heatmaps ↔ keypoints: Gaussian targets and peak decoding with a sub-pixel step.

Heatmap coordinates are continuous with pixel ``j`` covering ``[j, j+1)`` (see :mod:`semkp_rs.crop`).
"""

from __future__ import annotations

import cv2
import numpy as np

#: σ of the Gaussian targets, in heatmap pixels (the paper's).
TARGET_SIGMA = 1.0

_LOG_FLOOR = 1e-10


def gaussian_heatmaps(
    centres: np.ndarray, size: tuple[int, int], sigma: float = TARGET_SIGMA, visible: np.ndarray | None = None
) -> np.ndarray:
    """Targets (p, h, w) float32: ``exp(-‖x - c‖²/2σ²)`` at pixel centres; empty for hidden rows.

    A centre outside the heatmap gives an empty map, so keypoints outside the crop teach nothing.
    """
    h, w = size
    c = np.asarray(centres, dtype=np.float64).reshape(-1, 2)
    inside = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
    if visible is not None:
        inside &= np.asarray(visible, dtype=bool)
    xs = np.arange(w) + 0.5
    ys = np.arange(h) + 0.5
    gx = np.exp(-((xs[None, :] - c[:, :1]) ** 2) / (2 * sigma**2))
    gy = np.exp(-((ys[None, :] - c[:, 1:2]) ** 2) / (2 * sigma**2))
    maps = gy[:, :, None] * gx[:, None, :]
    maps[~inside] = 0.0
    return maps.astype(np.float32)


def _smooth(maps: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of every map, rescaled to keep each map's maximum (DARK's modulation)."""
    flat = maps.reshape(-1, *maps.shape[-2:]).astype(np.float32)
    out = np.empty_like(flat)
    k = 2 * int(np.ceil(3 * sigma)) + 1
    for i, m in enumerate(flat):
        out[i] = cv2.GaussianBlur(m, (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
    peak_in = flat.reshape(len(flat), -1).max(axis=1)
    peak_out = np.maximum(out.reshape(len(out), -1).max(axis=1), _LOG_FLOOR)
    out *= (np.maximum(peak_in, 0.0) / peak_out)[:, None, None]
    return out.reshape(maps.shape)


def decode_heatmaps(
    maps: np.ndarray, smooth_sigma: float | None = TARGET_SIGMA
) -> tuple[np.ndarray, np.ndarray]:
    """Peaks of heatmaps (..., h, w) → (positions (..., 2) in heatmap coordinates, confidences (...)).

    The position is the argmax refined by one Newton step on the log-heatmap (DARK, Zhang et al.
    2020): exact for a Gaussian peak. The step is skipped on an axis where the peak touches the
    border or the log-heatmap is not concave there, and it is clipped to one pixel.
    The confidence is the peak value, the weight the fit gives the keypoint.
    ``smooth_sigma`` blurs the maps first so network outputs look Gaussian (None: no blur).
    """
    maps = np.asarray(maps)
    lead, (h, w) = maps.shape[:-2], maps.shape[-2:]
    flat = maps.reshape(-1, h, w).astype(np.float64)
    n = len(flat)
    idx = flat.reshape(n, -1).argmax(axis=1)
    py, px = np.divmod(idx, w)
    conf = flat.reshape(n, -1)[np.arange(n), idx]
    work = _smooth(flat, smooth_sigma).astype(np.float64) if smooth_sigma else flat
    logm = np.log(np.maximum(work, _LOG_FLOOR))
    pad = np.pad(logm, ((0, 0), (1, 1), (1, 1)), mode="edge")
    r = np.arange(n)
    yy, xx = py + 1, px + 1

    def at(dy, dx):
        return pad[r, yy + dy, xx + dx]

    gx = 0.5 * (at(0, 1) - at(0, -1))
    gy = 0.5 * (at(1, 0) - at(-1, 0))
    hxx = at(0, 1) - 2 * at(0, 0) + at(0, -1)
    hyy = at(1, 0) - 2 * at(0, 0) + at(-1, 0)
    hxy = 0.25 * (at(1, 1) - at(1, -1) - at(-1, 1) + at(-1, -1))
    det = hxx * hyy - hxy**2
    joint = (hxx < 0) & (det > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        dx = np.where(joint, -(hyy * gx - hxy * gy) / det, np.where(hxx < 0, -gx / hxx, 0.0))
        dy = np.where(joint, -(hxx * gy - hxy * gx) / det, np.where(hyy < 0, -gy / hyy, 0.0))
    dx = np.where((px > 0) & (px < w - 1) & np.isfinite(dx), np.clip(dx, -1.0, 1.0), 0.0)
    dy = np.where((py > 0) & (py < h - 1) & np.isfinite(dy), np.clip(dy, -1.0, 1.0), 0.0)
    pos = np.stack([px + 0.5 + dx, py + 0.5 + dy], axis=1)
    return pos.reshape(*lead, 2), conf.reshape(lead)
