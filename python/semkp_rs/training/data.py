"""Training crops from BOP instances: augmentation and heatmap targets (numpy/OpenCV, in process).

Data work stays in the training process: on 2 cores a DataLoader worker beside 2 torch threads
slows training several-fold (see the project's notes on CPU training).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from semkp_rs.datasets.bop import BopDataset, BopInstance
from semkp_rs.model_info import KeypointModelInfo
from semkp_rs.viewpoints import mirrored_viewpoint


@dataclass(frozen=True)
class Augmentation:
    """Ranges of the random perturbations; ``Augmentation.none()`` for validation crops."""

    obj_box_prob: float = 0.3  # use the whole-object box instead of the visible-part box
    shift: float = 0.08  # centre jitter, fraction of the box size (σ)
    log_scale: float = 0.15  # σ of log(scale)
    rotation_deg: float = 25.0  # uniform in ±, applied with probability rotation_prob
    rotation_prob: float = 0.5
    colour: float = 0.3  # brightness/contrast/saturation jitter
    hue_deg: float = 8.0
    blur_prob: float = 0.2
    noise_prob: float = 0.3
    noise_sigma: float = 8.0
    occluder_prob: float = 0.4
    # Horizontal flip with the mirror-paired channels exchanged; only for items whose keypoints
    # have mirror pairs (laterally symmetric classes), never for an asymmetric object.
    flip_prob: float = 0.0
    # Another training object pasted over the crop (its whole-object box, 25–60 % of the crop's
    # side, under a feathered ellipse: the objects carry no masks), as LM-O's objects occlude one
    # another; and random erasing (a rectangle 10–40 % of the side of one random colour, after the
    # colour jitter). Both off by default: ablations (docs/keypoints.md) decide.
    object_occluder_prob: float = 0.0
    erase_prob: float = 0.0

    @classmethod
    def none(cls) -> Augmentation:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


class CropSource:
    """Makes (crop, target heatmaps, keypoints in heatmap coordinates) for items that each have an
    image (decoded once, kept in memory), two boxes (whole object, visible part), image keypoints
    and the network channels they go to; the subclasses fill these from their source."""

    def __init__(
        self,
        info: KeypointModelInfo,
        images: dict,
        image_of: list,
        boxes: list,
        keypoints: list,
        channels: list,
        mirrors: list | None = None,
        azimuths: list | None = None,
    ):
        """``mirrors``: per item its keypoints' mirror partners (None: never flipped);
        ``azimuths``: per item the viewpoint azimuth in degrees (None: unlabelled)."""
        self.info = info
        self.codec = info.codec
        self._mirrors = mirrors if mirrors is not None else [None] * len(image_of)
        self._azimuths = azimuths if azimuths is not None else [None] * len(image_of)
        self._images = images
        self._image_of = image_of
        self._boxes = boxes
        self._keypoints = keypoints
        self._channels = channels

    def __len__(self) -> int:
        return len(self._image_of)

    def channels_of(self, index: int):
        """The network channels (:class:`~semkp_rs.model_info.ObjectChannels`) of item ``index``."""
        return self._channels[index]

    def sample(self, index: int, aug: Augmentation, rng: np.random.Generator):
        """One training example: crop (S,S,3) uint8 RGB, targets (K,h,w) float32, keypoints (p,2)
        in heatmap coordinates, and the azimuth (degrees) the crop shows (NaN: unlabelled)."""
        info, codec = self.info, self.codec
        box_obj, box_visib = self._boxes[index]
        box = box_obj if rng.random() < aug.obj_box_prob else box_visib
        crop_tf = codec.crop(
            box,
            rotation_deg=rng.uniform(-aug.rotation_deg, aug.rotation_deg)
            if rng.random() < aug.rotation_prob
            else 0.0,
            scale=float(np.exp(rng.normal(0.0, aug.log_scale))) if aug.log_scale else 1.0,
            shift=tuple(rng.normal(0.0, aug.shift, size=2)) if aug.shift else (0.0, 0.0),
        )
        crop = crop_tf.warp(self._images[self._image_of[index]])
        kp_heat = codec.to_heatmap(crop_tf, self._keypoints[index])
        pairs = self._mirrors[index]
        azimuth = self._azimuths[index]
        azimuth = float("nan") if azimuth is None else float(azimuth)
        if aug.flip_prob and pairs is not None and rng.random() < aug.flip_prob:
            # The mirror image: x → S − x (pixel j covers [j, j+1)), and each channel is taught
            # where its mirror partner went.
            crop = np.ascontiguousarray(crop[:, ::-1])
            kp_heat = kp_heat.copy()
            kp_heat[:, 0] = info.heatmap_size - kp_heat[:, 0]
            kp_heat = kp_heat[pairs]
            azimuth = mirrored_viewpoint(azimuth, 0.0, 0.0)[0]
        crop = self._photometric(crop, aug, rng)
        chans = self._channels[index]
        targets = np.zeros((info.num_heatmaps, info.heatmap_size, info.heatmap_size), np.float32)
        targets[chans.start : chans.stop] = codec.targets(kp_heat)
        return crop, targets, kp_heat, azimuth

    def _photometric(self, crop: np.ndarray, aug: Augmentation, rng: np.random.Generator) -> np.ndarray:
        if aug.occluder_prob and rng.random() < aug.occluder_prob:
            crop = self._occlude(crop, rng)
        if aug.object_occluder_prob and rng.random() < aug.object_occluder_prob:
            crop = self._paste_object(crop, rng)
        crop = jitter_photometric(crop, aug, rng)
        if aug.erase_prob and rng.random() < aug.erase_prob:
            crop = erase_rectangle(crop, rng)
        return crop

    def _paste_object(self, crop: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Another item's object (its whole-object box cut from its image), 25–60 % of the crop's
        side, pasted at a random place under a feathered ellipse."""
        k = int(rng.integers(len(self._image_of)))
        src = self._images[self._image_of[k]]
        x, y, w, h = (int(round(v)) for v in self._boxes[k][0])
        x0, y0 = max(0, x), max(0, y)
        x1, y1 = min(src.shape[1], x + max(1, w)), min(src.shape[0], y + max(1, h))
        if x1 - x0 < 2 or y1 - y0 < 2:
            return crop
        s = crop.shape[0]
        side = max(2, int(rng.uniform(0.25, 0.6) * s))
        aspect = (x1 - x0) / (y1 - y0)
        pw, ph = (side, max(2, int(side / aspect))) if aspect >= 1 else (max(2, int(side * aspect)), side)
        patch = cv2.resize(src[y0:y1, x0:x1], (pw, ph), interpolation=cv2.INTER_AREA).astype(np.float32)
        yy, xx = np.mgrid[0:ph, 0:pw]
        r = ((xx + 0.5 - pw / 2) / (pw / 2)) ** 2 + ((yy + 0.5 - ph / 2) / (ph / 2)) ** 2
        alpha = np.clip((1.0 - r) / 0.3, 0.0, 1.0)[..., None]  # 1 inside, fading over the rim
        cx, cy = int(rng.integers(-pw // 2, s - pw // 2)), int(rng.integers(-ph // 2, s - ph // 2))
        ax0, ay0, ax1, ay1 = max(0, cx), max(0, cy), min(s, cx + pw), min(s, cy + ph)
        out = crop.astype(np.float32)
        a = alpha[ay0 - cy : ay1 - cy, ax0 - cx : ax1 - cx]
        region = out[ay0:ay1, ax0:ax1]
        out[ay0:ay1, ax0:ax1] = a * patch[ay0 - cy : ay1 - cy, ax0 - cx : ax1 - cx] + (1 - a) * region
        return np.clip(out, 0, 255).astype(np.uint8)

    def _occlude(self, crop: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Paste a patch cut from another training image (real clutter), 15–45 % of the crop side."""
        s = crop.shape[0]
        ph, pw = (rng.uniform(0.15, 0.45, size=2) * s).astype(int) + 1
        src = self._images[self._image_of[rng.integers(len(self._image_of))]]
        ph, pw = min(ph, src.shape[0] - 1), min(pw, src.shape[1] - 1)
        y0 = rng.integers(0, src.shape[0] - ph)
        x0 = rng.integers(0, src.shape[1] - pw)
        y1, x1 = rng.integers(0, s - ph), rng.integers(0, s - pw)
        out = crop.copy()
        out[y1 : y1 + ph, x1 : x1 + pw] = src[y0 : y0 + ph, x0 : x0 + pw]
        return out


class CropSampler(CropSource):
    """Crops of a BOP dataset's instances (LM-O: 150 frames, ~140 MB in memory)."""

    def __init__(self, dataset: BopDataset, instances: list[BopInstance], info: KeypointModelInfo):
        self.dataset = dataset
        self.instances = instances
        super().__init__(
            info,
            {p: BopDataset.load_rgb(p) for p in sorted({i.image_path for i in instances})},
            [i.image_path for i in instances],
            [(i.bbox_obj, i.bbox_visib) for i in instances],
            [dataset.keypoints_2d(i) for i in instances],
            [info.object(i.obj_id) for i in instances],
        )


class ClassCropSampler(CropSource):
    """Crops of class renders (:mod:`semkp_rs.render.class_renders`; 15 900 renders of 224 px:
    ~2.4 GB in memory): each render's keypoints go to its class's channels, the class being an
    "object" of the network's metadata. ``items`` are (render set, render) pairs, so one sampler
    may draw from several sets."""

    def __init__(self, items: list, info: KeypointModelInfo, mirror_pairs: dict | None = None):
        """``mirror_pairs``: class → its keypoints' mirror partners (:func:`semkp_rs.mirror.mirror_pairs`),
        for the flip augmentation; classes without an entry are never flipped."""
        self.renders = [r for _, r in items]
        by_name = {o.name: o for o in info.objects}
        pairs = mirror_pairs or {}
        super().__init__(
            info,
            {(rs.root, r.image): rs.load_rgb(r) for rs, r in items},
            [(rs.root, r.image) for rs, r in items],
            [(r.box, r.box_visib if r.box_visib[2] > 0 else r.box) for r in self.renders],
            [rs.image_keypoints(r) for rs, r in items],
            [by_name[r.cls] for r in self.renders],
            [pairs.get(r.cls) for r in self.renders],
            [rs.image_azimuth(r) for rs, r in items],
        )
        self.labels = self._keypoints  # what each render's image shows (validation scores against it)


def erase_rectangle(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Random erasing: a rectangle 10–40 % of the image's side each way, of one random colour."""
    h, w = img.shape[:2]
    eh, ew = max(1, int(rng.uniform(0.1, 0.4) * h)), max(1, int(rng.uniform(0.1, 0.4) * w))
    y0, x0 = int(rng.integers(0, h - eh + 1)), int(rng.integers(0, w - ew + 1))
    out = img.copy()
    out[y0 : y0 + eh, x0 : x0 + ew] = rng.integers(0, 256, size=3, dtype=np.uint8)
    return out


def jitter_photometric(img: np.ndarray, aug, rng: np.random.Generator) -> np.ndarray:
    """Colour (hue, saturation, contrast, brightness), blur and noise jitter of a uint8 RGB image.

    ``aug`` is any augmentation with ``colour``, ``hue_deg``, ``blur_prob``, ``noise_prob`` and
    ``noise_sigma`` (keypoint crops and detector frames share it).
    """
    if aug.colour or aug.hue_deg:
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV).astype(np.float32)
        hsv[..., 0] = (hsv[..., 0] + rng.uniform(-aug.hue_deg, aug.hue_deg) / 2.0) % 180.0
        hsv[..., 1] *= rng.uniform(1 - aug.colour, 1 + aug.colour)
        out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
        out = (out - out.mean()) * rng.uniform(1 - aug.colour, 1 + aug.colour) + out.mean()
        out *= rng.uniform(1 - aug.colour, 1 + aug.colour)
        img = np.clip(out, 0, 255).astype(np.uint8)
    if aug.blur_prob and rng.random() < aug.blur_prob:
        img = cv2.GaussianBlur(img, (5, 5), rng.uniform(0.3, 1.5))
    if aug.noise_prob and rng.random() < aug.noise_prob:
        noise = rng.normal(0.0, rng.uniform(0, aug.noise_sigma), size=img.shape)
        img = np.clip(img + noise, 0, 255).astype(np.uint8)
    return img
