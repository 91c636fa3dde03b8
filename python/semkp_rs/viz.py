"""Overlays (PNG) people look at: crop, summed heatmaps, keypoints by confidence, projected meshes."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from semkp_rs._core import InvalidParameterError
from semkp_rs.camera import project
from semkp_rs.crop import CropTransform
from semkp_rs.files import write_atomically

PANEL = 256
_GREEN, _RED, _BLUE = (60, 220, 60), (230, 60, 60), (70, 130, 255)
#: The ground truth's colour in every overlay (its pose outline, keypoint crosses and boxes).
GT_COLOUR = (255, 215, 0)
#: Detected / given boxes: a neutral colour, not one of a method's.
BOX_COLOUR = (245, 245, 245)
#: One colour per fit method (overlays' meshes, CDF curves): the same in every plot.
METHOD_COLOURS = {
    "fp": (220, 50, 50),
    "wp": (40, 120, 220),
    "epnp": (40, 160, 60),
    "fp-uniform": (150, 70, 200),
    # The class benchmark's variants (basis + method).
    "cad_wp": (40, 120, 220),
    "pca_wp": (0, 170, 180),
    "pca_uniform_wp": (150, 70, 200),
    "cad_fp": (220, 50, 50),
    "pca_fp": (230, 120, 20),
}
_PALETTE = ((120, 120, 120), (200, 60, 140), (120, 90, 40), (90, 90, 200), (0, 120, 90))


#: One colour per object in a batch job's overlays (by object id), so neighbours tell apart.
OBJECT_COLOURS = (
    (230, 60, 60), (60, 200, 80), (70, 130, 255), (240, 180, 30), (200, 80, 220), (40, 200, 210),
    (250, 120, 40), (150, 220, 60), (255, 105, 180), (120, 100, 255), (180, 140, 90), (0, 160, 120),
)  # fmt: skip


def object_colour(obj_id: int) -> tuple[int, int, int]:
    """The overlay colour of object ``obj_id`` (:data:`OBJECT_COLOURS`, cycling)."""
    return OBJECT_COLOURS[int(obj_id) % len(OBJECT_COLOURS)]


def method_colour(label: str, fallback: int = 0) -> tuple[int, int, int]:
    """The RGB colour of a method label (``fp``, ``wp``, ``epnp``, ``fp-uniform``, a class
    benchmark variant); other labels get the ``fallback``-th of a palette of unused colours."""
    return METHOD_COLOURS.get(str(getattr(label, "value", label)), _PALETTE[fallback % len(_PALETTE)])


def orthographic_camera(R, scale: float, translation_2d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A camera pose and intrinsics ``(R, t, K)`` that draw a weak-perspective pose
    (``u = scale · (R X)[:2] + translation_2d``) without the real K: a pinhole so far away and so
    long (f = 10⁹ px) that its projection is the weak-perspective one to a small fraction of a pixel."""
    f = 1e9
    u, v = np.asarray(translation_2d, float)
    # The principal point at the model origin's image: the error is then (R X)_z / depth of the
    # offset from it, not of the pixel coordinates.
    K = np.array([[f, 0.0, u], [0.0, f, v], [0.0, 0.0, 1.0]])
    return np.asarray(R, float), np.array([0.0, 0.0, f / float(scale)]), K


def _in_front(points, R, t) -> bool:
    return bool(np.all(np.asarray(points, float) @ np.asarray(R, float)[2] + np.asarray(t, float)[2] > 1e-6))


def draw_mesh(
    image: np.ndarray, verts, faces, R, t, K, colour=_GREEN, fill: bool = True, thickness: int = 1
) -> np.ndarray:
    """The mesh's silhouette (tinted, unless ``fill`` is False) and outline under pose (R, t),
    drawn on a copy of ``image`` (the ground truth: outline only, beside the estimate)."""
    out = image.copy()
    if not _in_front(verts, R, t):
        return out
    uv = project(verts, R, t, K) - 0.5  # OpenCV draws in pixel-centre coordinates
    mask = np.zeros(image.shape[:2], np.uint8)
    tris = np.round(np.clip(uv[faces], -1e5, 1e5) * 8).astype(np.int32)
    cv2.fillPoly(mask, list(tris), 255, cv2.LINE_8, 3)
    if fill:
        tint = np.array(colour, np.float32)
        sel = mask > 0
        out[sel] = (0.55 * out[sel] + 0.45 * tint).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, colour, thickness, cv2.LINE_AA)
    return out


def _line(img, a, b, colour, thickness=1) -> None:
    p, q = (tuple(int(round(c * 16)) for c in np.clip(x - 0.5, -1e5, 1e5)) for x in (a, b))
    cv2.line(img, p, q, colour, thickness, cv2.LINE_AA, 4)


def draw_wireframe(image: np.ndarray, points, edges, R, t, K, colour=_GREEN, dots: bool = True) -> np.ndarray:
    """3D ``points`` (p, 3) joined by ``edges`` (index pairs) under pose (R, t), on a copy of
    ``image``: a box, a skeleton of keypoints."""
    out = image.copy()
    points = np.asarray(points, float)
    if not _in_front(points, R, t):
        return out
    uv = project(points, R, t, K)
    for i, j in edges:
        _line(out, uv[i], uv[j], colour, 2)
    if dots:
        for u, v in uv - 0.5:
            cv2.circle(out, (int(round(u)), int(round(v))), 3, colour, -1, cv2.LINE_AA)
    return out


#: The 12 edges of a box whose 8 corners are indexed by bits (x, y, z) = (k & 1, k & 2, k & 4).
BOX_EDGES = tuple((a, a | b) for a in range(8) for b in (1, 2, 4) if not a & b)


def box_corners(points) -> np.ndarray:
    """The 8 corners (8, 3) of the axis-aligned box around ``points`` (model frame)."""
    lo, hi = np.min(points, axis=0), np.max(points, axis=0)
    return np.array([[(hi if k & m else lo)[a] for a, m in enumerate((1, 2, 4))] for k in range(8)])


def draw_box3d(image: np.ndarray, points, R, t, K, colour=_GREEN, axes: bool = True) -> np.ndarray:
    """The model-frame box around ``points`` under pose (R, t), and (``axes``) the model's axes
    x, y, z in red, green, blue from its origin, half the box's size long."""
    corners = box_corners(points)
    out = draw_wireframe(image, corners, BOX_EDGES, R, t, K, colour, dots=False)
    if axes and _in_front(corners, R, t):
        out = draw_axes(out, 0.5 * float(np.max(np.ptp(corners, axis=0))), R, t, K)
    return out


#: The model axes x, y, z: red, green, blue.
AXIS_COLOURS = ((230, 40, 40), (40, 200, 40), (40, 80, 240))


def draw_axes(image: np.ndarray, size: float, R, t, K) -> np.ndarray:
    """The model's axes x, y, z (:data:`AXIS_COLOURS`), ``size`` long from its origin, under pose
    (R, t), drawn on ``image`` (in place, returned); nothing when they are not all in front."""
    pts = np.vstack([np.zeros(3), np.eye(3) * size])
    if not _in_front(pts, R, t):
        return image
    uv = project(pts, R, t, K)
    for k, c in enumerate(AXIS_COLOURS):
        _line(image, uv[0], uv[k + 1], c, 2)
    return image


def knn_edges(points, k: int = 2) -> list[tuple[int, int]]:
    """A skeleton of 3D ``points``: each joined to its ``k`` nearest (a wireframe without edges
    given, e.g. of a class model's keypoints)."""
    points = np.asarray(points, float)
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    np.fill_diagonal(d, np.inf)
    edges = set()
    for i, row in enumerate(d):
        for j in np.argsort(row)[: min(k, len(points) - 1)]:
            edges.add((min(i, int(j)), max(i, int(j))))
    return sorted(edges)


_FONT, _FONT_SCALE = cv2.FONT_HERSHEY_SIMPLEX, 0.45


def _overlaps(a, b) -> bool:
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _place_label(size, box, taken, shape) -> tuple[int, int, int, int]:
    """Where a label of ``size`` (w, h) goes beside ``box`` (x0, y0, x1, y1): above it, below it,
    inside its top, at either corner, then further up or down, never over a label in ``taken``
    nor off the image (the first candidate if all are taken)."""
    w, h = size
    x0, y0, x1, y1 = box
    H, W = shape[:2]
    xs = [x0, x1 - w]
    ys = [y0 - h, y1 + 1, y0 + 2]
    ys += [y for k in range(1, 12) for y in (y0 - h - k * h, y1 + 1 + k * h)]
    first = None
    for y in ys:
        for x in xs:
            x = int(min(max(x, 0), max(W - w, 0)))
            y = int(min(max(y, 0), max(H - h, 0)))
            rect = (x, y, x + w, y + h)
            if first is None:
                first = rect
            if not any(_overlaps(rect, r) for r in taken):
                return rect
    return first


def draw_boxes(image: np.ndarray, boxes, labels, gt_boxes=(), colour=BOX_COLOUR) -> np.ndarray:
    """Boxes ``[x, y, w, h]`` with their labels (e.g. "driller 0.93") on a copy of ``image``,
    labels placed so that none covers another; ``gt_boxes`` in the ground truth's colour."""
    out = image.copy()
    for box in gt_boxes:
        x, y, w, h = np.asarray(box, float)
        p0, p1 = (round(x), round(y)), (round(x + w) - 1, round(y + h) - 1)
        cv2.rectangle(out, p0, p1, GT_COLOUR, 1, cv2.LINE_AA)
    rects = []
    for box in boxes:
        x, y, w, h = np.asarray(box, float)
        p0, p1 = (round(x), round(y)), (round(x + w) - 1, round(y + h) - 1)
        cv2.rectangle(out, p0, p1, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.rectangle(out, p0, p1, colour, 1, cv2.LINE_AA)
        rects.append((*p0, *p1))
    taken: list[tuple[int, int, int, int]] = []
    for rect, text in zip(rects, labels):
        (tw, th), _ = cv2.getTextSize(text, _FONT, _FONT_SCALE, 1)
        x, y, x2, y2 = _place_label((tw + 4, th + 6), rect, taken, out.shape)
        taken.append((x, y, x2, y2))
        cv2.rectangle(out, (x, y), (x2 - 1, y2 - 1), colour, -1)
        ink = (0, 0, 0) if sum(colour) > 380 else (255, 255, 255)
        cv2.putText(out, text, (x + 2, y2 - 4), _FONT, _FONT_SCALE, ink, 1, cv2.LINE_AA)
    return out


def _label(panel: np.ndarray, text: str) -> np.ndarray:
    cv2.rectangle(panel, (0, 0), (PANEL, 18), (0, 0, 0), -1)
    cv2.putText(panel, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return panel


def overlay(
    image: np.ndarray,
    crop: CropTransform,
    keypoints: np.ndarray,
    confidences: np.ndarray,
    heatmaps: np.ndarray | None = None,
    gt_keypoints: np.ndarray | None = None,
    meshes: list[tuple[str, np.ndarray]] | None = None,
    title: str = "",
) -> np.ndarray:
    """A row of 256-px panels of the network's ``crop`` (a pose's
    :attr:`~semkp_rs.poses.ObjectPose.crop`; RGB uint8): the crop with the summed heatmaps; the
    keypoints coloured by confidence (blue low → red high) with the ground truth as green
    crosses; then each ``(label, image with mesh drawn)`` of ``meshes`` (e.g. WP and FP side by
    side)."""
    if crop is None:
        raise InvalidParameterError("overlay needs the network's crop (a fit of given keypoints has none)")
    crop_tf = crop.resized(PANEL)
    panel = crop_tf.warp(image)
    panels = []
    heat_panel = panel.copy()
    if heatmaps is not None and len(heatmaps):
        total = np.clip(np.maximum(heatmaps, 0).sum(axis=0), 0, 1)
        # The heatmaps cover the network's crop: the panel's region.
        total = cv2.resize((total * 255).astype(np.uint8), (PANEL, PANEL), interpolation=cv2.INTER_LINEAR)
        colour = cv2.cvtColor(cv2.applyColorMap(total, cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)
        heat_panel = (0.5 * panel + 0.5 * colour).astype(np.uint8)
    panels.append(_label(heat_panel, f"{title} heatmaps"))
    kp_panel = panel.copy()
    if gt_keypoints is not None:
        for u, v in crop_tf.to_crop(gt_keypoints) - 0.5:
            cv2.drawMarker(kp_panel, (int(round(u)), int(round(v))), GT_COLOUR, cv2.MARKER_CROSS, 9, 2)
    cmax = max(float(np.max(confidences)), 1e-6) if len(confidences) else 1.0
    for (u, v), c in zip(crop_tf.to_crop(keypoints) - 0.5, confidences):
        a = float(np.clip(c / cmax, 0, 1))
        col = tuple(int(x) for x in (1 - a) * np.array(_BLUE) + a * np.array(_RED))
        cv2.circle(kp_panel, (int(round(u)), int(round(v))), 4, col, -1, cv2.LINE_AA)
    gt = ", GT +" if gt_keypoints is not None else ""
    panels.append(_label(kp_panel, f"keypoints (colour = confidence){gt}"))
    for label, drawn in meshes or []:
        panels.append(_label(crop_tf.warp(drawn), label))
    return np.hstack(panels)


def line_plot(
    curves, xlabel: str, ylabel: str, x_max: float, size=(640, 420), from_origin: bool = True, title: str = ""
) -> np.ndarray:
    """A plain line chart (RGB uint8) of ``(label, x, y)`` curves, y in [0, 1], x clipped to x_max.

    ``from_origin`` starts every curve at (0, 0), as a CDF does; ``title`` is printed on top. Each
    curve has its method's colour (:func:`method_colour`); the legend sits right of the plot,
    where it covers no curve.
    """
    w, h = size
    legend_w = max([cv2.getTextSize(str(c[0]), _FONT, _FONT_SCALE, 1)[0][0] for c in curves] + [0])
    left, right, top, bottom = 60, (legend_w + 50 if len(curves) else 20), 20, 50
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
        tw = cv2.getTextSize(title, _FONT, _FONT_SCALE, 1)[0][0]
        cv2.putText(img, title, (left + (pw - tw) // 2, 14), _FONT, _FONT_SCALE, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (label, x, y) in enumerate(curves):
        colour = method_colour(label, i)
        start = [0] if from_origin else []
        px, py = to_px(np.concatenate([start, x]), np.concatenate([start, y]))
        pts = np.stack([px, py], axis=1).round().astype(np.int32)
        cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        ly = top + 10 + 18 * i
        cv2.line(img, (left + pw + 10, ly - 4), (left + pw + 32, ly - 4), colour, 2)
        cv2.putText(img, str(label), (left + pw + 38, ly), _FONT, _FONT_SCALE, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def save_png(path: str | Path, rgb: np.ndarray) -> None:
    """Write an RGB image as PNG, atomically (a reader never sees half a file)."""
    path = Path(path)
    ok, data = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise OSError(f"cannot encode {path} as PNG")
    write_atomically(path, lambda f: f.write(data.tobytes()), binary=True)
