"""Detector training images: whole frames, zoomed, shifted and flipped, with CenterNet targets.

Boxes follow the project's one convention (``semkp_rs.crop``): ``[x, y, w, h]`` spans
``[x, x+w) × [y, y+h)`` in continuous pixel coordinates. Targets are the ``bbox_visib`` boxes:
the visible part is what the keypoint crop needs, and what BOP scores detections against.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semkp_rs.datasets.bop import BOP_MIN_VISIB, BopDataset, BopInstance
from semkp_rs.object_detector import STRIDE, DetectorModelInfo, letterbox, warp_image
from semkp_rs.training.data import jitter_photometric

#: A box cut by the augmented frame's border stays a positive if this share of it remains.
MIN_KEPT_AREA = 0.4
#: Boxes narrower than this (input pixels) after augmentation are ignored, not taught.
MIN_BOX_SIDE = 2.0
#: Spread of a centre's Gaussian relative to its box's sides (TTFNet's elliptical Gaussian, α = 0.54).
GAUSSIAN_ALPHA = 0.54


@dataclass(frozen=True)
class DetectorAugmentation:
    """Ranges of the random perturbations; ``DetectorAugmentation.none()`` for validation frames."""

    log_zoom: float = 0.3  # σ of log(zoom) around the letterboxed frame, clipped to ±2σ
    shift: float = 0.15  # σ of the frame's shift, as a fraction of the input size
    flip_prob: float = 0.5
    colour: float = 0.3
    hue_deg: float = 8.0
    blur_prob: float = 0.2
    noise_prob: float = 0.3
    noise_sigma: float = 8.0

    @classmethod
    def none(cls) -> DetectorAugmentation:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def gaussian_targets(
    boxes: np.ndarray, classes: np.ndarray, num_classes: int, out_hw: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """CenterNet targets for boxes in input pixels.

    Returns heatmaps (C,h,w) with a peak of 1 at each box centre's cell, log box sizes (2,h,w),
    sub-cell centre offsets (2,h,w) and a regression mask (h,w) that is 1 at the centre cells.
    """
    h, w = out_hw
    heat = np.zeros((num_classes, h, w), np.float32)
    size = np.zeros((2, h, w), np.float32)
    offset = np.zeros((2, h, w), np.float32)
    mask = np.zeros((h, w), np.float32)
    ys, xs = np.arange(h, dtype=np.float32), np.arange(w, dtype=np.float32)
    # Smaller boxes last: where two centres share a cell, the smaller (usually the occluded) one wins.
    for k in np.argsort(-(boxes[:, 2] * boxes[:, 3]), kind="stable"):
        x, y, bw, bh = boxes[k]
        cx, cy = (x + bw / 2) / STRIDE, (y + bh / 2) / STRIDE
        ix, iy = min(int(cx), w - 1), min(int(cy), h - 1)
        sx = max(GAUSSIAN_ALPHA * bw / STRIDE / 6, 0.5)
        sy = max(GAUSSIAN_ALPHA * bh / STRIDE / 6, 0.5)
        g = np.exp(-((ys[:, None] - iy) ** 2) / (2 * sy**2) - ((xs[None, :] - ix) ** 2) / (2 * sx**2))
        c = int(classes[k])
        np.maximum(heat[c], g, out=heat[c])
        heat[c, iy, ix] = 1.0
        size[:, iy, ix] = np.log([bw, bh])
        offset[:, iy, ix] = (cx - ix, cy - iy)
        mask[iy, ix] = 1.0
    return heat, size, offset, mask


class FrameSampler:
    """Augmented frames and targets from the images of one BOP dataset (optionally a subset of ids)."""

    def __init__(self, dataset: BopDataset, info: DetectorModelInfo, image_ids: set[int] | None = None):
        self.dataset = dataset
        self.info = info
        frames: dict[tuple[int, int], list[BopInstance]] = {}
        for inst in dataset.instances:
            if image_ids is None or inst.im_id in image_ids:
                frames.setdefault((inst.scene_id, inst.im_id), []).append(inst)
        self.frames = [frames[k] for k in sorted(frames)]

    def __len__(self) -> int:
        return len(self.frames)

    def sample(self, index: int, aug: DetectorAugmentation, rng: np.random.Generator):
        """One example: image (H,W,3) uint8, and the targets of :func:`gaussian_targets` plus an
        ignore mask (C,h,w) that is 0 where the heatmap loss must not look."""
        info = self.info
        insts = self.frames[index]
        image = BopDataset.load_rgb(insts[0].image_path)
        matrix = letterbox(image.shape[:2], (info.height, info.width))
        if aug.log_zoom:
            zoom = float(np.exp(np.clip(rng.normal(0, aug.log_zoom), -2 * aug.log_zoom, 2 * aug.log_zoom)))
            matrix = matrix * zoom
            # Zoom about the input's centre.
            matrix[:, 2] += np.array([info.width, info.height]) / 2 * (1 - zoom)
        if aug.shift:
            matrix[:, 2] += rng.normal(0, aug.shift, 2) * [info.width, info.height]
        if aug.flip_prob and rng.random() < aug.flip_prob:
            matrix = np.array([[-1, 0, info.width], [0, 1, 0]]) @ np.vstack([matrix, [0, 0, 1]])
        frame = warp_image(image, matrix, (info.height, info.width))
        frame = jitter_photometric(frame, aug, rng)

        boxes, classes, ignore = [], [], []
        # Instances under BOP_MIN_VISIB visible are neither positives nor negatives: their boxes
        # are left out of the heatmap loss.
        for inst in insts:
            box = transform_box(inst.bbox_visib, matrix)
            kept = clip_box(box, info.width, info.height)
            area = box[2] * box[3]
            cls = info.class_index(inst.obj_id)
            if cls is None:
                continue
            positive = (
                inst.visib_fract >= BOP_MIN_VISIB
                and kept[2] * kept[3] >= MIN_KEPT_AREA * area
                and min(kept[2], kept[3]) >= MIN_BOX_SIDE
            )
            if positive:
                boxes.append(kept)
                classes.append(cls)
            elif kept[2] > 0 and kept[3] > 0:
                ignore.append((cls, kept))
        out_hw = (info.height // STRIDE, info.width // STRIDE)
        boxes_a = np.array(boxes, np.float64).reshape(-1, 4)
        heat, size, offset, mask = gaussian_targets(boxes_a, np.array(classes, int), info.num_classes, out_hw)
        keep = np.ones_like(heat)
        for cls, (x, y, bw, bh) in ignore:
            x0, y0 = int(x // STRIDE), int(y // STRIDE)
            x1, y1 = int(np.ceil((x + bw) / STRIDE)), int(np.ceil((y + bh) / STRIDE))
            region = keep[cls, y0:y1, x0:x1]
            region[heat[cls, y0:y1, x0:x1] < 1.0] = 0.0  # a positive centre in the region stays taught
        return frame, heat, size, offset, mask, keep


def transform_box(box: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """An axis-aligned box under a zoom + shift (+ horizontal flip) map, as ``[x, y, w, h]``."""
    x, y, w, h = box
    corners = np.array([[x, y], [x + w, y + h]]) @ matrix[:, :2].T + matrix[:, 2]
    lo, hi = corners.min(0), corners.max(0)
    return np.array([lo[0], lo[1], hi[0] - lo[0], hi[1] - lo[1]])


def clip_box(box: np.ndarray, width: float, height: float) -> np.ndarray:
    x0, y0 = max(box[0], 0.0), max(box[1], 0.0)
    x1, y1 = min(box[0] + box[2], width), min(box[1] + box[3], height)
    return np.array([x0, y0, max(x1 - x0, 0.0), max(y1 - y0, 0.0)])
