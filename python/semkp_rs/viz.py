"""Overlays (PNG) people look at: crop, summed heatmaps, keypoints by confidence, projected meshes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from semkp_rs.camera import project
from semkp_rs.crop import DEFAULT_MARGIN, CropTransform

PANEL = 256
_GREEN, _RED, _BLUE = (60, 220, 60), (230, 60, 60), (70, 130, 255)


def draw_mesh(image: np.ndarray, verts, faces, R, t, K, colour=_GREEN) -> np.ndarray:
    """The mesh's silhouette (tinted) and outline under pose (R, t), drawn on a copy of ``image``."""
    out = image.copy()
    if np.any(verts @ np.asarray(R)[2] + np.asarray(t)[2] <= 1e-6):
        return out
    uv = project(verts, R, t, K) - 0.5  # OpenCV draws in pixel-centre coordinates
    mask = np.zeros(image.shape[:2], np.uint8)
    tris = np.round(uv[faces] * 8).astype(np.int32)
    cv2.fillPoly(mask, list(tris), 255, cv2.LINE_8, 3)
    tint = np.array(colour, np.float32)
    sel = mask > 0
    out[sel] = (0.55 * out[sel] + 0.45 * tint).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, colour, 1, cv2.LINE_AA)
    return out


def draw_boxes(image: np.ndarray, boxes, labels, gt_boxes=()) -> np.ndarray:
    """Boxes ``[x, y, w, h]`` with their labels (e.g. "driller 0.93") on a copy of ``image``;
    ``gt_boxes`` in blue beside them."""
    out = image.copy()
    for box in gt_boxes:
        x, y, w, h = np.asarray(box, float)
        cv2.rectangle(out, (round(x), round(y)), (round(x + w) - 1, round(y + h) - 1), _BLUE, 1, cv2.LINE_AA)
    for box, text in zip(boxes, labels):
        x, y, w, h = np.asarray(box, float)
        p0, p1 = (round(x), round(y)), (round(x + w) - 1, round(y + h) - 1)
        cv2.rectangle(out, p0, p1, _GREEN, 2, cv2.LINE_AA)
        (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        top = max(p0[1] - th - 4, 0)
        cv2.rectangle(out, (p0[0], top), (p0[0] + tw + 4, top + th + 4), _GREEN, -1)
        cv2.putText(
            out, text, (p0[0] + 2, top + th + 1), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
        )
    return out


def _label(panel: np.ndarray, text: str) -> np.ndarray:
    cv2.rectangle(panel, (0, 0), (PANEL, 18), (0, 0, 0), -1)
    cv2.putText(panel, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return panel


def overlay(
    image: np.ndarray,
    box,
    keypoints: np.ndarray,
    confidences: np.ndarray,
    heatmaps: np.ndarray | None = None,
    gt_keypoints: np.ndarray | None = None,
    meshes: list[tuple[str, np.ndarray]] | None = None,
    title: str = "",
    margin: float = DEFAULT_MARGIN,
) -> np.ndarray:
    """A row of 256-px panels around ``box`` (RGB uint8): the crop with the summed heatmaps; the
    keypoints coloured by confidence (blue low → red high) with the ground truth as green crosses;
    then each ``(label, image with mesh drawn)`` of ``meshes`` (e.g. WP and FP side by side).
    ``margin`` must be the network's crop margin for the heatmaps to line up."""
    crop_tf = CropTransform.from_box(box, PANEL, margin=margin)
    crop = crop_tf.warp(image)
    panels = []
    heat_panel = crop.copy()
    if heatmaps is not None and len(heatmaps):
        total = np.clip(np.maximum(heatmaps, 0).sum(axis=0), 0, 1)
        # The heatmaps are over the network's crop, which has the same box and margin.
        total = cv2.resize((total * 255).astype(np.uint8), (PANEL, PANEL), interpolation=cv2.INTER_LINEAR)
        colour = cv2.cvtColor(cv2.applyColorMap(total, cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)
        heat_panel = (0.5 * crop + 0.5 * colour).astype(np.uint8)
    panels.append(_label(heat_panel, f"{title} heatmaps"))
    kp_panel = crop.copy()
    if gt_keypoints is not None:
        for u, v in crop_tf.to_crop(gt_keypoints) - 0.5:
            cv2.drawMarker(kp_panel, (int(round(u)), int(round(v))), _GREEN, cv2.MARKER_CROSS, 9, 2)
    cmax = max(float(np.max(confidences)), 1e-6) if len(confidences) else 1.0
    for (u, v), c in zip(crop_tf.to_crop(keypoints) - 0.5, confidences):
        a = float(np.clip(c / cmax, 0, 1))
        col = tuple(int(x) for x in (1 - a) * np.array(_BLUE) + a * np.array(_RED))
        cv2.circle(kp_panel, (int(round(u)), int(round(v))), 4, col, -1, cv2.LINE_AA)
    panels.append(_label(kp_panel, "keypoints (colour = confidence), GT +"))
    for label, drawn in meshes or []:
        panels.append(_label(crop_tf.warp(drawn), label))
    return np.hstack(panels)


_PALETTE = ((220, 50, 50), (40, 120, 220), (40, 170, 60), (230, 150, 20), (140, 60, 200))


def line_plot(
    curves, xlabel: str, ylabel: str, x_max: float, size=(640, 420), from_origin: bool = True, title: str = ""
) -> np.ndarray:
    """A plain line chart (RGB uint8) of ``(label, x, y)`` curves, y in [0, 1], x clipped to x_max.

    ``from_origin`` starts every curve at (0, 0), as a CDF does; ``title`` is printed top right.
    """
    w, h = size
    left, right, top, bottom = 60, 20, 20, 50
    img = np.full((h, w, 3), 255, np.uint8)
    pw, ph = w - left - right, h - top - bottom

    def to_px(x, y):
        return left + np.clip(np.asarray(x) / x_max, 0, 1) * pw, top + (1 - np.asarray(y)) * ph

    for k in range(6):  # grid and ticks
        gx = left + k * pw / 5
        gy = top + k * ph / 5
        cv2.line(img, (int(gx), top), (int(gx), top + ph), (225, 225, 225), 1)
        cv2.line(img, (left, int(gy)), (left + pw, int(gy)), (225, 225, 225), 1)
        font = cv2.FONT_HERSHEY_SIMPLEX
        cv2.putText(
            img, f"{x_max * k / 5:g}", (int(gx) - 10, top + ph + 18), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA
        )
        cv2.putText(img, f"{1 - k / 5:.1f}", (left - 32, int(gy) + 4), font, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (left + pw, top + ph), (0, 0, 0), 1)
    cv2.putText(
        img, xlabel, (left + pw // 2 - 60, h - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA
    )
    cv2.putText(img, ylabel, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    if title:
        cv2.putText(img, title, (w // 2 - 40, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (label, x, y) in enumerate(curves):
        colour = _PALETTE[i % len(_PALETTE)]
        start = [0] if from_origin else []
        px, py = to_px(np.concatenate([start, x]), np.concatenate([start, y]))
        pts = np.stack([px, py], axis=1).round().astype(np.int32)
        cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        ly = top + 20 + 18 * i
        cv2.line(img, (left + pw - 130, ly - 4), (left + pw - 105, ly - 4), colour, 2)
        cv2.putText(
            img, label, (left + pw - 100, ly), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
        )
    return img


def save_png(path: str | Path, rgb: np.ndarray) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"cannot write {path}")
