"""Detector training: focal loss on centre heatmaps, L1 on log sizes and offsets (CenterNet), AdamW,
periodic AP on held-out frames, checkpoints, resume; and the ONNX export with its metadata."""

from __future__ import annotations

from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
import torch.nn.functional as F

from semkp_rs._core import InvalidParameterError
from semkp_rs.datasets.bop import BOP_MIN_VISIB, BopDataset, find_split
from semkp_rs.errors import DatasetError, ModelFileError
from semkp_rs.metrics import AP_SCORE_FLOOR, detection_ap
from semkp_rs.model_info import METADATA_KEY
from semkp_rs.object_detector import (
    DetectorClass,
    DetectorModelInfo,
    decode_detections,
    letterbox,
    warp_image,
)
from semkp_rs.training import engine
from semkp_rs.training.configs import DetectorTrainConfig, parse_id_range  # their home has no torch
from semkp_rs.training.detector_data import DetectorAugmentation, FrameSampler
from semkp_rs.training.detector_model import CenterNetDetector, DetectorConfig
from semkp_rs.training.encoder import FROZEN_BLOCKS, freeze_stem, load_pretrained_encoder
from semkp_rs.training.engine import check_exportable, check_parity, read_checkpoint, write_checkpoint

OPSET = 18


def focal_loss(logits: torch.Tensor, target: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss (α = 2, β = 4), summed and divided by the peaks."""
    pos = target >= 1.0
    log_p = F.logsigmoid(logits)
    log_1mp = F.logsigmoid(-logits)
    p = torch.sigmoid(logits)
    pos_loss = ((1 - p) ** 2 * log_p)[pos].sum()
    neg_loss = ((1 - target) ** 4 * p**2 * log_1mp * keep)[~pos].sum()
    return -(pos_loss + neg_loss) / pos.sum().clamp(min=1)


def detector_loss(outputs, batch, cfg: DetectorTrainConfig) -> tuple[torch.Tensor, dict]:
    logits, size, offset = outputs
    heat, size_t, offset_t, mask, keep = batch
    lh = focal_loss(logits, heat, keep)
    m = mask[:, None]
    n = mask.sum().clamp(min=1)
    ls = (torch.abs(size - size_t) * m).sum() / (2 * n)
    lo = (torch.abs(offset - offset_t) * m).sum() / (2 * n)
    total = lh + cfg.size_weight * ls + cfg.offset_weight * lo
    return total, {"heatmap": lh.item(), "size": ls.item(), "offset": lo.item()}


def _load(root: str) -> BopDataset:
    # Every instance, however occluded: the barely visible ones become ignore regions.
    return BopDataset(root, split=find_split(root), min_visib=0.0)


def model_info_for(datasets: list[BopDataset], cfg: DetectorTrainConfig) -> DetectorModelInfo:
    """The detector's classes: the union of the datasets' objects, in id order."""
    names: dict[int, str] = {}
    for ds in datasets:
        for o in ds.object_ids:
            names.setdefault(o, ds.object_name(o))
    classes = tuple(DetectorClass(o, n) for o, n in sorted(names.items()))
    info = DetectorModelInfo(cfg.width, cfg.height, classes, score_threshold=cfg.score_threshold)
    info.check()
    return info


@torch.no_grad()
def evaluate_frames(model: CenterNetDetector, sampler: FrameSampler, device, batch_size: int = 16) -> dict:
    """AP@0.5 per class and its mean over ``sampler``'s frames, letterboxed as inference does."""
    info = sampler.info
    model.eval()
    dets: dict[int, list] = {c.id: [] for c in info.classes}
    gts: dict[int, dict] = {c.id: {} for c in info.classes}
    input_hw = (info.height, info.width)
    for b0 in range(0, len(sampler), batch_size):
        idx = list(range(b0, min(len(sampler), b0 + batch_size)))
        images = [BopDataset.load_rgb(sampler.frames[i][0].image_path) for i in idx]
        matrices = [letterbox(im.shape[:2], input_hw) for im in images]
        frames = [warp_image(im, m, input_hw) for im, m in zip(images, matrices)]
        x = torch.from_numpy(info.normalise(np.stack(frames))).to(device)
        heat, size, offset = (t.float().cpu().numpy() for t in model(x))
        for j, i in enumerate(idx):
            insts = sampler.frames[i]
            shape = images[j].shape[:2]
            found = decode_detections(
                heat[j], size[j], offset[j], matrices[j], shape, info.object_ids, AP_SCORE_FLOOR
            )
            for d in found:
                dets[d.obj_id].append((i, d.score, d.box))
            for inst in insts:
                gts[inst.obj_id].setdefault(i, []).append((inst.bbox_visib, inst.visib_fract < BOP_MIN_VISIB))
    model.train()
    per_class = {}
    for c in info.classes:
        s = detection_ap(dets[c.id], gts[c.id], 0.5, info.score_threshold)
        per_class[c.name] = asdict(s)
    aps = [v["ap"] for v in per_class.values() if v["num_gt"]]
    return {"map50": float(np.mean(aps)) if aps else float("nan"), "classes": per_class}


def save_checkpoint(path: Path, model, optimizer, step, cfg, info, rng, history) -> None:
    write_checkpoint(path, model, optimizer, step, cfg, "detector_info", info, rng, history)


def load_checkpoint(path: str | Path) -> dict:
    """A detector checkpoint as plain data (``weights_only=True``, no pickle)."""
    return read_checkpoint(path, "detector_info", DetectorModelInfo.from_json, "semkp detector checkpoint")


def model_from_checkpoint(state: dict) -> CenterNetDetector:
    model = CenterNetDetector(DetectorConfig(**state["model_config"]))
    model.load_state_dict(state["model"])
    return model.eval()


class DetectorTask(engine.TrainingTask):
    """The engine's view of the detector: frames drawn from ``samplers`` in proportions ``mix``,
    CenterNet's loss, AP@0.5 on ``val_sampler``."""

    info_key = "detector_info"

    def __init__(self, cfg, info, samplers, mix, val_sampler, device, resume_state):
        self.cfg, self.info, self.device = cfg, info, device
        self.samplers, self.mix, self.val_sampler = samplers, mix, val_sampler
        self.aug = DetectorAugmentation(**cfg.augmentation)
        model = CenterNetDetector(
            DetectorConfig(info.num_classes, cfg.width, cfg.height, cfg.decoder_channels)
        )
        if resume_state is not None:
            theirs = resume_state["detector_info"].classes
            if resume_state["model_config"] != model.config.to_dict() or theirs != info.classes:
                raise ModelFileError(
                    f"checkpoint {resume_state['path']} is of another detector "
                    f"({resume_state['model_config']}, classes {[c.name for c in theirs]}) than this run's"
                )
            engine.check_resumable(resume_state, cfg, {"pretrained": True})
        elif cfg.pretrained:
            load_pretrained_encoder(model)
        # The stem is frozen only on ImageNet weights: frozen random filters would never learn.
        self.frozen = freeze_stem(model.encoder, FROZEN_BLOCKS) if cfg.pretrained else []
        self.model = model.to(device).to(memory_format=torch.channels_last)

    def optimizer(self) -> torch.optim.Optimizer:
        params = [p for p in self.model.parameters() if p.requires_grad]
        return torch.optim.AdamW(params, lr=self.cfg.lr, weight_decay=self.cfg.weight_decay)

    def batch(self, rng: np.random.Generator) -> tuple:
        samples = engine.draw_samples(self.samplers, self.mix, self.cfg.batch_size, self.aug, rng)
        x = torch.from_numpy(self.info.normalise(np.stack([s[0] for s in samples]))).to(self.device)
        targets = [torch.from_numpy(np.stack([s[i] for s in samples])).to(self.device) for i in range(1, 6)]
        return x.contiguous(memory_format=torch.channels_last), targets

    def loss(self, batch: tuple) -> tuple[torch.Tensor, dict]:
        x, targets = batch
        return detector_loss(self.model.forward_logits(x), targets, self.cfg)

    def validate(self) -> dict | None:
        if self.val_sampler is None or not len(self.val_sampler):
            return None
        return evaluate_frames(self.model, self.val_sampler, self.device)

    def describe(self, val: dict) -> str:
        return f"val mAP@0.5 {val['map50']:.3f}"


def train_detector(cfg: DetectorTrainConfig, resume: str | Path | None = None, progress: bool = True) -> dict:
    """Train (or resume) and return the last validation result; writes ``last.pt``, ``history.json``."""
    engine.check_config(cfg)
    engine.check_out(cfg.out, resume)
    if not cfg.datasets:
        raise DatasetError("detector training needs at least one dataset")
    id_ranges = list(cfg.image_ids) if cfg.image_ids is not None else [None] * len(cfg.datasets)
    state = load_checkpoint(resume) if resume else None
    device, rng = engine.start(cfg)
    datasets = [_load(r) for r in cfg.datasets]
    val_ds = _load(cfg.val_dataset) if cfg.val_dataset else None
    info = model_info_for(datasets + ([val_ds] if val_ds else []), cfg)
    samplers = [FrameSampler(ds, info, parse_id_range(ids)) for ds, ids in zip(datasets, id_ranges)]
    mix = np.array(cfg.mix if cfg.mix is not None else [len(s) for s in samplers], np.float64)
    mix = np.where([len(s) > 0 for s in samplers], mix, 0.0)
    if mix.sum() <= 0:
        raise DatasetError("no training frames (every dataset is empty or has mix weight 0)")
    val_sampler = FrameSampler(val_ds, info, parse_id_range(cfg.val_image_ids)) if val_ds else None
    task = DetectorTask(cfg, info, samplers, mix / mix.sum(), val_sampler, device, state)
    return engine.run(task, cfg, rng, state, progress, desc="train detector")


class _Exported(torch.nn.Module):
    """Sigmoid heatmaps, sizes and offsets: the three outputs the ONNX file promises."""

    def __init__(self, model: CenterNetDetector):
        super().__init__()
        self.model = model

    def forward(self, image):
        return self.model(image)


def export_detector(checkpoint: str | Path, out: str | Path, score_threshold: float | None = None) -> float:
    """Checkpoint → self-describing ONNX (dynamic batch); returns max |ORT − PyTorch| on heatmaps."""
    state = load_checkpoint(checkpoint)
    model = model_from_checkpoint(state).float()
    check_exportable(model, checkpoint)
    info: DetectorModelInfo = state["detector_info"]
    if score_threshold is not None:
        if (
            isinstance(score_threshold, bool)
            or not isinstance(score_threshold, (int, float))
            or not (0.0 < score_threshold < 1.0)
        ):
            raise InvalidParameterError(
                f"invalid score_threshold: must lie in (0, 1), got {score_threshold!r}"
            )
        info = replace(info, score_threshold=float(score_threshold))
    wrapped = _Exported(model).eval()
    example = torch.randn(2, 3, info.height, info.width, generator=torch.Generator().manual_seed(0))
    program = torch.onnx.export(
        wrapped, (example,), dynamo=True, opset_version=OPSET, input_names=["image"],
        output_names=["heatmaps", "sizes", "offsets"],
        dynamic_shapes={"image": {0: torch.export.Dim("batch")}}, external_data=False, verbose=False,
    )  # fmt: skip
    proto = program.model_proto
    entry = proto.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, info.to_json()
    proto.doc_string = "semkp CenterNet object detector (EfficientNet-Lite0 encoder)"
    onnx.checker.check_model(proto)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(proto, str(out))
    probe = torch.randn(1, 3, info.height, info.width, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        expected = wrapped(probe)[0].numpy()
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    got = session.run(None, {"image": probe.numpy()})[0]
    return check_parity(float(np.abs(got - expected).max()), out)
