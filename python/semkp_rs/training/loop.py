"""Keypoint-network training: Adam on the architecture's heatmap loss, periodic validation,
checkpoints, resume; for the ``hourglass`` (from scratch) and ``lite0`` (ImageNet encoder, early
stages frozen, a lower learning rate for the encoder) architectures of :mod:`.model`."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from semkp_rs._core import InvalidParameterError, ShapeModel
from semkp_rs.datasets.bop import BopDataset, BopInstance, find_split, nearest_copy
from semkp_rs.errors import DatasetError, ModelFileError
from semkp_rs.evaluation.diagnostics import (
    KEYPOINT_FAR_PX,
    KEYPOINT_NEAR_PX,
    diagnosis_row,
    spread_ratio,
    subsample,
)
from semkp_rs.evaluation.records import PoseRecord, metric_record, object_facts
from semkp_rs.fitting import fit_object, fit_options
from semkp_rs.mesh import read_ply
from semkp_rs.metrics import ADD_FRACTION
from semkp_rs.model_info import KeypointModelInfo, TrainingRecord
from semkp_rs.poses import Method, Weighting
from semkp_rs.training import engine, onnx_init
from semkp_rs.training.configs import FROZEN_BLOCKS, TrainConfig, network_config_for  # no torch there
from semkp_rs.training.data import Augmentation, CropSampler
from semkp_rs.training.encoder import freeze_stem, load_pretrained_encoder
from semkp_rs.training.engine import param_groups, read_checkpoint, write_checkpoint
from semkp_rs.training.model import build_network, network_config
from semkp_rs.viewpoints import azimuth_bins

#: PCK threshold, as a fraction of the box's longer side.
PCK_ALPHA = 0.1


def model_info_for(datasets: BopDataset | list[BopDataset], cfg: TrainConfig) -> KeypointModelInfo:
    """The network's objects: the union over ``datasets``, whose keypoints must agree by name and place."""
    datasets = datasets if isinstance(datasets, list) else [datasets]
    objects: dict[int, tuple[str, list[str], np.ndarray]] = {}
    for ds in datasets:
        for o in ds.object_ids:
            entry = (ds.object_name(o), ds.keypoint_names[o], ds.keypoints_3d[o])
            seen = objects.setdefault(o, entry)
            if seen[1] != entry[1] or seen[2].shape != entry[2].shape or not np.allclose(seen[2], entry[2]):
                raise DatasetError(
                    f"object {o}: the keypoints of {ds.root} differ from another training dataset's"
                )
    triples = [(o, name, names) for o, (name, names, _) in sorted(objects.items())]
    return info_for_objects(cfg, triples)


def info_for_objects(cfg, triples) -> KeypointModelInfo:
    """The model file's metadata for ``(id, name, keypoint names)`` objects under ``cfg``'s network."""
    net = network_config_for(cfg, max(1, sum(len(names) for _, _, names in triples)))
    return KeypointModelInfo.for_objects(
        cfg.input_size, cfg.crop_margin, triples, cfg.width, net.stacks, arch=cfg.arch,
        viewpoint_bins=getattr(net, "viewpoint_bins", 0),
    )  # fmt: skip


def _datasets(cfg: TrainConfig) -> tuple[list[BopDataset], list, BopDataset, list, list[float]]:
    """Datasets, their training instances, the validation dataset and instances, the mix weights."""
    roots = [cfg.dataset] if isinstance(cfg.dataset, (str, Path)) else list(cfg.dataset)
    if not roots:
        raise DatasetError("training needs at least one dataset")

    def load(root) -> BopDataset:
        return BopDataset(root, split=cfg.split or find_split(root), min_visib=cfg.min_visib)

    datasets = [load(r) for r in roots]
    val_root = cfg.val_dataset or roots[0]
    same = [i for i, r in enumerate(roots) if Path(r).resolve() == Path(val_root).resolve()]
    val_ds = datasets[same[0]] if same else load(val_root)
    held_in, val_set = val_ds.split_by_image_id(cfg.val_fraction)
    train_sets = [held_in if i in same else ds.instances for i, ds in enumerate(datasets)]
    mix = list(cfg.mix) if cfg.mix is not None else [float(len(t)) for t in train_sets]
    if not same:
        datasets.append(val_ds)  # its objects join the network; its frames are never trained on
        mix.append(0.0)
    return datasets, train_sets, val_ds, val_set, mix


@torch.no_grad()
def score_keypoints(
    model, sampler, device: torch.device, aug: Augmentation, truth, batch_size: int = 32, observe=None
) -> dict:
    """PCK@0.1 (of the box's longer side), mean pixel error and the share of keypoints that land
    on another keypoint (:func:`on_another_keypoint`) per object of ``sampler``'s items,
    on crops made with ``aug`` (un-augmented: ``Augmentation.none()`` or its whole-object-box
    variant). ``truth(i)`` gives item ``i``'s crop box and a function from the prediction to its
    true keypoints (a symmetric object's nearest copy). Only keypoints that fall inside the crop
    count: the network cannot place the others. Both trainers validate with it. ``observe(i,
    keypoints, confidences)``, when given, sees every item's decoded keypoints."""
    info, codec = sampler.info, sampler.info.codec
    model.eval()
    per_obj: dict[tuple[int, str], dict[str, list]] = {}
    rng = np.random.default_rng(0)
    for b0 in range(0, len(sampler), batch_size):
        idx = range(b0, min(len(sampler), b0 + batch_size))
        x = torch.from_numpy(info.normalise(np.stack([sampler.sample(i, aug, rng)[0] for i in idx])))
        heat = model(x.to(device).contiguous(memory_format=torch.channels_last)).float().cpu().numpy()
        for i, h in zip(idx, heat):
            ch = sampler.channels_of(i)
            box, truth_of = truth(i)
            crop_tf = codec.crop(box)
            pred, conf = codec.decode(crop_tf, h[ch.start : ch.stop])
            if observe is not None:
                observe(i, pred, conf)
            gt = truth_of(pred)
            inside = codec.inside(codec.to_heatmap(crop_tf, gt))
            radius = PCK_ALPHA * np.max(box[2:])
            err = np.linalg.norm(pred - gt, axis=1)[inside]
            d = per_obj.setdefault((ch.id, ch.name), {"err": [], "hit": [], "other": [], "spread": []})
            d["err"] += err.tolist()
            d["hit"] += (err < radius).tolist()
            d["other"] += on_another_keypoint(pred, gt, radius)[inside].tolist()
            # Over all the keypoints, as the evaluation's and the calibration's spread ratio.
            d["spread"].append(spread_ratio(pred, gt))
    model.train()
    table = {name: _keypoint_scores(v) for (_, name), v in sorted(per_obj.items())}
    keys = ("err", "hit", "other", "spread")
    overall = _keypoint_scores({k: sum((v[k] for v in per_obj.values()), []) for k in keys})
    del overall["keypoints"]
    return {**overall, "objects": table}


def _keypoint_scores(v: dict) -> dict:
    """One row of :func:`score_keypoints` from its lists (errors, hits, swaps, spread ratios):
    PCK, mean and median error, the evaluation's keypoint shares and spread ratio
    (:mod:`semkp_rs.evaluation.diagnostics`), so a run's history shows its bias."""

    def mean(x):
        return float(np.mean(x)) if len(x) else float("nan")

    err, spread = np.asarray(v["err"], float), np.asarray(v["spread"], float)
    return {
        "pck": mean(v["hit"]),
        "px_error": mean(err),
        "px_median": float(np.median(err)) if err.size else float("nan"),
        "within_3px": mean(err <= KEYPOINT_NEAR_PX),
        "beyond_15px": mean(err > KEYPOINT_FAR_PX),
        "spread_ratio": float(np.nanmedian(spread)) if np.isfinite(spread).any() else float("nan"),
        "on_other_keypoint": mean(v["other"]),
        "keypoints": int(err.size),
    }


def on_another_keypoint(pred: np.ndarray, truth: np.ndarray, radius: float) -> np.ndarray:
    """Per predicted keypoint: whether it missed its own true position (by ``radius`` or more)
    and lies within ``radius`` of another keypoint's — the left/right and front/back swaps that
    a class network makes, counted apart from plain misses."""
    d = np.linalg.norm(pred[:, None, :] - truth[None, :, :], axis=2)
    own = np.diag(d).copy()
    np.fill_diagonal(d, np.inf)
    return (own >= radius) & (d.min(axis=1) < radius)


def validate(
    model: torch.nn.Module, sampler: CropSampler, device: torch.device, batch_size: int = 32
) -> dict:
    """:func:`score_keypoints` on un-augmented crops of the visible boxes; a symmetric object's
    prediction is scored against the nearest symmetric copy."""

    def truth(i):
        inst: BopInstance = sampler.instances[i]
        copies = sampler.dataset.keypoints_2d_copies(inst)
        return inst.bbox_visib, lambda pred: nearest_copy(pred, copies)

    poses = _ValidationPoses(sampler)
    result = score_keypoints(model, sampler, device, Augmentation.none(), truth, batch_size, poses.observe)
    result["pose"] = poses.rows()
    return result


class _ValidationPoses:
    """A validation's poses: each instance's keypoints through the full-perspective fit (robust
    default, one fit: no hypotheses) with its true K, scored and diagnosed by ``semkp evaluate``'s
    own record (:func:`~semkp_rs.evaluation.records.metric_record`: ADD(-S), depth error, ADD(-S)
    with the true rotation or translation put in)."""

    def __init__(self, sampler: CropSampler):
        self.sampler, self.dataset = sampler, sampler.dataset
        self.options = fit_options()
        self.objects: dict[int, tuple[ShapeModel, np.ndarray, tuple]] = {}
        #: Per validation item: its object and its record (None: the heatmaps were not finite).
        self.records: dict[int, tuple[int, PoseRecord | None]] = {}

    def _object(self, obj_id: int) -> tuple[ShapeModel, np.ndarray, tuple]:
        """The object's rigid shape model, the vertices ADD(-S) is computed over (the mesh's, as
        many as a diagnosis uses, ADD-S being quadratic in them; else its keypoints) and its facts."""
        if obj_id not in self.objects:
            points = self.dataset.keypoints_3d[obj_id]
            folder = self.dataset.models_info.folder
            mesh = folder / f"obj_{obj_id:06d}.ply" if folder is not None else None
            verts = read_ply(mesh)[0] if mesh is not None and mesh.is_file() else points
            self.objects[obj_id] = (
                ShapeModel(points),
                subsample(verts),
                object_facts(self.dataset, obj_id, points),
            )
        return self.objects[obj_id]

    def observe(self, i: int, keypoints: np.ndarray, confidences: np.ndarray) -> None:
        inst: BopInstance = self.sampler.instances[i]
        if not (np.isfinite(keypoints).all() and np.isfinite(confidences).all()):
            # A diverging network's heatmaps: no pose (the engine stops the run on its loss).
            self.records[i] = (inst.obj_id, None)
            return
        model, verts, facts = self._object(inst.obj_id)
        pose = fit_object(
            inst.obj_id, model, keypoints, confidences, K=inst.K, dist=None, method=Method.FP,
            weighting=Weighting.CONFIDENCE, options=self.options,
        )  # fmt: skip
        # The box the keypoints were found in: metric_record diagnoses poses that have one.
        pose = replace(pose, box=inst.bbox_visib)
        record = metric_record(
            (inst.scene_id, inst.im_id, inst.gt_index), str(inst.obj_id), "fp", pose, (inst.R, inst.t), verts,
            inst.K, facts, 0.0, keypoints_3d=self.dataset.keypoints_3d[inst.obj_id],
        )  # fmt: skip
        self.records[i] = (inst.obj_id, record)

    def rows(self) -> dict:
        """Per object (by name) and over all: :func:`diagnosis_row` and ADD(-S)@0.1d."""
        names = {ch.id: ch.name for ch in self.sampler.info.objects}

        def row(items) -> dict:
            diameters = [self._object(o)[2][0] for o, _ in items]
            r = diagnosis_row([rec.diagnosis if rec else None for _, rec in items], diameters)
            # NaN (no metric pose) compares False: a miss.
            r["add_01d"] = float(np.mean([rec is not None and rec.add < ADD_FRACTION * d
                                          for (_, rec), d in zip(items, diameters)]))  # fmt: skip
            return r

        items = list(self.records.values())
        objects = {names[o]: row([x for x in items if x[0] == o]) for o in sorted({x[0] for x in items})}
        return {**row(items), "objects": objects} if items else {}


def save_checkpoint(path: Path, model, optimizer, step: int, cfg: TrainConfig, info, rng, history) -> None:
    write_checkpoint(path, model, optimizer, step, cfg, "model_info", info, rng, history)


def load_checkpoint(path: str | Path) -> dict:
    """A keypoint-network checkpoint as plain data (see :func:`read_checkpoint`)."""
    return read_checkpoint(path, "model_info", KeypointModelInfo.from_json)


def model_from_checkpoint(state: dict) -> torch.nn.Module:
    """The network of a checkpoint (either architecture), in eval mode."""
    try:
        model = build_network(state["model_config"])
    except (ValueError, TypeError) as e:
        raise ModelFileError(f"the checkpoint's network is not one semkp builds: {e}") from None
    model.load_state_dict(state["model"])
    return model.eval()


#: Training batches whose statistics restore the batch normalisation of an ONNX initial network.
INIT_STATISTICS_BATCHES = 16


def _load_initial_weights(
    model: torch.nn.Module, path: str | Path, info: KeypointModelInfo, draw
) -> TrainingRecord | None:
    """Fine-tuning: the weights of a checkpoint, or of an exported ONNX network (the shipped
    file itself; its batch statistics restored from ``draw()``'s training batches), with the same
    architecture and objects; returns their training record (None: unknown)."""
    if onnx_init.is_onnx_file(path):
        theirs, tensors = onnx_init.read_onnx_network(path)
        _check_same_network({"model_config": _network_of(theirs), "model_info": theirs}, model, info, path)
        batches = [draw() for _ in range(INIT_STATISTICS_BATCHES)]
        onnx_init.load_onnx_weights(model, path, tensors, batches)
        return theirs.training
    state = load_checkpoint(path)  # ModelFileError when missing or not a checkpoint
    _check_same_network(state, model, info, path)
    model.load_state_dict(state["model"])
    return engine.cumulative_record(state, "model_info")


def _network_of(info: KeypointModelInfo) -> dict:
    """The architecture a model file's metadata describes, as a checkpoint's ``model_config``."""
    config = {"arch": info.arch, "num_heatmaps": info.num_heatmaps, "input_size": info.input_size,
              "width": info.width}  # fmt: skip
    if info.arch == "hourglass":
        config["stacks"] = info.stacks
    if info.viewpoint_bins:
        config["viewpoint_bins"] = info.viewpoint_bins
    return config


def _check_same_network(state: dict, model: torch.nn.Module, info: KeypointModelInfo, path) -> None:
    """A checkpoint's architecture and objects (ids, keypoints) must be this run's."""
    try:
        theirs_net = network_config(state["model_config"]).to_dict()
    except (ValueError, TypeError):
        theirs_net = state["model_config"]
    if theirs_net != model.config.to_dict():
        raise InvalidParameterError(
            f"{path} holds the architecture {theirs_net}, this run {model.config.to_dict()}"
        )
    theirs = [(o.id, o.keypoint_names) for o in state["model_info"].objects]
    ours = [(o.id, o.keypoint_names) for o in info.objects]
    if theirs != ours:
        raise InvalidParameterError(f"{path} was trained for other objects or keypoints")


class KeypointTask(engine.TrainingTask):
    """The engine's view of a keypoint network (either architecture): crops drawn from
    ``samplers`` in proportion to ``weights``, the architecture's heatmap loss, ``validate_fn``."""

    info_key = "model_info"

    def __init__(self, cfg, info: KeypointModelInfo, samplers, weights, val_sampler, validate_fn, device,
                 resume_state: dict | None = None):  # fmt: skip
        self.cfg, self.info, self.device = cfg, info, device
        self.samplers, self.val_sampler, self.validate_fn = samplers, val_sampler, validate_fn
        weights = np.asarray(weights, dtype=np.float64)
        if not samplers or weights.sum() <= 0:
            raise DatasetError("no training instances (every source is empty or has weight 0)")
        self.weights = weights / weights.sum()
        self.aug = Augmentation(**cfg.augmentation)
        model = build_network(network_config_for(cfg, info.num_heatmaps))
        # The record of the weights this run starts from (exported with this run added to it).
        prior = TrainingRecord(0, 0, 0.0, 0)
        if cfg.init:
            # Its own generator: the run's draws are those of a run without init.
            init_rng = np.random.default_rng([cfg.seed, 1])
            prior = _load_initial_weights(model, cfg.init, info, lambda: self._samples(init_rng)[1])
        if resume_state is not None:
            prior = resume_state["model_info"].training
        self.info = info = replace(info, training=prior)
        if resume_state is not None:
            _check_same_network(resume_state, model, info, resume_state["path"])
            if cfg.arch == "lite0":
                engine.check_resumable(
                    resume_state,
                    cfg,
                    {"pretrained": True, "frozen_blocks": FROZEN_BLOCKS, "encoder_lr_scale": 0.3},
                )
        self.encoder = getattr(model, "encoder", None)
        self.frozen = []
        if self.encoder is not None and cfg.pretrained:
            if not cfg.init and resume_state is None:
                load_pretrained_encoder(model)
            # Frozen only on ImageNet weights: frozen random filters would never learn.
            self.frozen = freeze_stem(self.encoder, cfg.frozen_blocks)
        self.model = model.to(device).to(memory_format=torch.channels_last)

    def optimizer(self) -> torch.optim.Optimizer:
        # The lower rate keeps pretrained features; a random encoder learns at the decoder's.
        scale = self.cfg.encoder_lr_scale if self.cfg.pretrained else 1.0
        groups = param_groups(self.model, self.encoder, scale)
        return torch.optim.Adam(groups, lr=self.cfg.lr)

    def _samples(self, rng: np.random.Generator) -> tuple[list, torch.Tensor]:
        """One batch of augmented training samples and its crops, normalised."""
        samples = engine.draw_samples(self.samplers, self.weights, self.cfg.batch_size, self.aug, rng)
        return samples, torch.from_numpy(self.info.normalise(np.stack([s[0] for s in samples])))

    def batch(self, rng: np.random.Generator) -> tuple:
        samples, x = self._samples(rng)
        x = x.to(self.device)
        y = torch.from_numpy(np.stack([s[1] for s in samples])).to(self.device)
        azimuths = np.array([s[3] for s in samples])
        return x.contiguous(memory_format=torch.channels_last), y, azimuths

    def loss(self, batch: tuple) -> tuple[torch.Tensor, dict]:
        x, y, azimuths = batch
        bins = getattr(self.model.config, "viewpoint_bins", 0)
        if not bins:
            return self.model.loss(self.model.forward_all(x), y, self.cfg.foreground_weight), {}
        heat, view = self.model.logits(x)
        loss = self.model.loss([heat], y, self.cfg.foreground_weight)
        labels = torch.from_numpy(azimuth_bins(azimuths, bins)).to(self.device)
        if not bool((labels >= 0).any()):  # no labelled crop in this batch: no viewpoint term
            return loss, {}
        view_loss = F.cross_entropy(view, labels, ignore_index=-1)
        return loss + self.cfg.viewpoint_weight * view_loss, {"viewpoint_loss": view_loss.item()}

    def validate(self) -> dict | None:
        if self.val_sampler is None:
            return None
        return self.validate_fn(self.model, self.val_sampler, self.device)

    def describe(self, val: dict) -> str:
        text = (
            f"val PCK@0.1 {val['pck']:.3f}, error {val['px_error']:.2f} px (median {val['px_median']:.2f}), "
            f"spread ratio {val['spread_ratio']:.3f}, {val['on_other_keypoint']:.1%} on another keypoint"
        )
        if "viewpoint" in val:
            v = val["viewpoint"]
            text += f", azimuth bin {v['bin_accuracy']:.1%} right, {v['off_90']:.1%} ≥ 90° off"
        return text


def train(cfg: TrainConfig, resume: str | Path | None = None, progress: bool = True) -> dict:
    """Train (or resume) and return the last validation result; writes ``last.pt`` and ``history.json``."""
    engine.check_config(cfg)
    engine.check_out(cfg.out, resume)
    datasets, train_sets, val_ds, val_set, mix = _datasets(cfg)
    info = model_info_for(datasets, cfg)
    samplers = [CropSampler(ds, t, info) for ds, t in zip(datasets, train_sets) if t]
    weights = [w for w, t in zip(mix, train_sets) if t]
    val_sampler = CropSampler(val_ds, val_set, info) if val_set else None
    return run_training(cfg, info, samplers, weights, val_sampler, validate, resume, progress)


def run_training(cfg, info: KeypointModelInfo, samplers, weights, val_sampler, validate_fn, resume, progress):
    """The engine's run of a keypoint network (BOP instances, class renders): see
    :class:`KeypointTask`; ``cfg`` is a :class:`TrainConfig` or any config with its optimisation
    and network fields."""
    if cfg.init and resume:
        raise InvalidParameterError("give either init (fine-tune from weights) or resume (continue a run)")
    state = load_checkpoint(resume) if resume else None
    device, rng = engine.start(cfg)
    task = KeypointTask(cfg, info, samplers, weights, val_sampler, validate_fn, device, state)
    return engine.run(task, cfg, rng, state, progress, desc=f"train {cfg.arch}")
