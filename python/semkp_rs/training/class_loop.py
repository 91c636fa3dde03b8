"""Training the class-level keypoint network on class renders (:mod:`semkp_rs.render.class_renders`).

One network for every class: its "objects" are the classes (ids 1, 2, … in name order), each
with its channel range of the class's keypoints — the mechanism the instance network has. The
optimisation, checkpoints and export are the instance trainer's (:func:`run_training`).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from semkp_rs._core import InvalidParameterError
from semkp_rs.datasets.class_renders import ClassRenderSet, load_class_renders
from semkp_rs.errors import DatasetError
from semkp_rs.mirror import class_mirror_pairs
from semkp_rs.model_info import KeypointModelInfo
from semkp_rs.training import engine
from semkp_rs.training.configs import ClassTrainConfig  # its home (no torch there); importable from here
from semkp_rs.training.data import Augmentation, ClassCropSampler
from semkp_rs.training.loop import info_for_objects, run_training, score_keypoints
from semkp_rs.viewpoints import azimuth_bin_centres, azimuth_bins


def class_model_info(sets: list[ClassRenderSet], cfg: ClassTrainConfig) -> KeypointModelInfo:
    """The network's objects: the classes of ``sets`` (ids 1, 2, … in name order)."""
    names: dict[str, list[str]] = {}
    for rs in sets:
        for cls in rs.classes:
            kp = rs.keypoint_names(cls)
            if names.setdefault(cls, kp) != kp:
                raise DatasetError(f"class {cls}: the keypoints of {rs.root} differ from another set's")
    triples = [(i + 1, cls, names[cls]) for i, cls in enumerate(sorted(names))]
    return info_for_objects(cfg, triples)


def split_renders(rs: ClassRenderSet, val_fraction: float) -> tuple[list, list]:
    """(training, validation) renders: the validation renders are the last image indices."""
    if not 0.0 <= val_fraction < 1.0:
        raise InvalidParameterError(f"val_fraction must lie in [0, 1), got {val_fraction}")
    n_val = int(round(val_fraction * len(rs.renders)))
    order = sorted(rs.renders, key=lambda r: r.index)
    return order[: len(order) - n_val], order[len(order) - n_val :]


def validate_classes(model, sampler: ClassCropSampler, device: torch.device, batch_size: int = 32) -> dict:
    """:func:`score_keypoints` per class on un-augmented crops of the whole-object box (the
    benchmark's box)."""

    def truth(i):
        labels = sampler.labels[i]  # what the image shows (a body of revolution's turned keypoints)
        return sampler.renders[i].box, lambda pred: labels

    whole_box = replace(Augmentation.none(), obj_box_prob=1.0)
    result = score_keypoints(model, sampler, device, whole_box, truth, batch_size)
    if getattr(model, "viewpoint", None) is not None:
        scored = score_viewpoints(model, sampler, device, whole_box, batch_size)
        if scored is not None:
            result["viewpoint"] = scored
    return result


@torch.no_grad()
def score_viewpoints(
    model, sampler: ClassCropSampler, device, aug: Augmentation, batch_size: int = 32
) -> dict | None:
    """The viewpoint head's azimuth-bin accuracy, and the share of predictions at least 90° off
    (front/back and left/right confusions), on ``sampler``'s crops made with ``aug``."""
    bins = model.config.viewpoint_bins
    rng = np.random.default_rng(0)
    hit, far = [], []
    model.eval()
    for b0 in range(0, len(sampler), batch_size):
        samples = [sampler.sample(i, aug, rng) for i in range(b0, min(len(sampler), b0 + batch_size))]
        x = torch.from_numpy(sampler.info.normalise(np.stack([s[0] for s in samples])))
        _, logits = model.logits(x.to(device).contiguous(memory_format=torch.channels_last))
        azimuth = np.array([s[3] for s in samples])
        labelled = np.isfinite(azimuth)  # a body of revolution's crops have no azimuth
        pred = logits.argmax(dim=1).cpu().numpy()[labelled]
        hit += (pred == azimuth_bins(azimuth[labelled], bins)).tolist()
        gap = np.abs(azimuth_bin_centres(bins)[pred] - azimuth[labelled]) % 360.0
        far += (np.minimum(gap, 360.0 - gap) >= 90.0).tolist()
    model.train()
    if not hit:  # every crop of a body of revolution: nothing to score
        return None
    return {"bin_accuracy": float(np.mean(hit)), "off_90": float(np.mean(far))}


def train_classes(cfg: ClassTrainConfig, resume: str | Path | None = None, progress: bool = True) -> dict:
    """Train (or resume) the class network; writes ``last.pt`` and ``history.json`` under ``cfg.out``."""
    engine.check_config(cfg)
    engine.check_out(cfg.out, resume)
    roots = [cfg.renders] if isinstance(cfg.renders, (str, Path)) else list(cfg.renders)
    if not roots:
        raise DatasetError("training needs at least one class-render folder")
    sets = [load_class_renders(r) for r in roots]
    info = class_model_info(sets, cfg)
    samplers, weights, val = [], [], []
    pairs = class_mirror_pairs(sets)
    for rs in sets:
        train, held = split_renders(rs, cfg.val_fraction)
        if train:
            samplers.append(ClassCropSampler([(rs, r) for r in train], info, pairs))
            weights.append(float(len(train)))
        val += [(rs, r) for r in held]
    val_sampler = ClassCropSampler(val, info) if val else None
    return run_training(cfg, info, samplers, weights, val_sampler, validate_classes, resume, progress)


__all__ = [
    "ClassTrainConfig", "class_model_info", "score_viewpoints", "split_renders", "train_classes",
    "validate_classes",
]  # fmt: skip
