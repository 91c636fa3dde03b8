"""The trainers' configs and their checks, without torch: :class:`TrainConfig` (keypoints),
:class:`ClassTrainConfig` (classes), :class:`DetectorTrainConfig` (the detector), the keypoint
architectures' configs, and what they share — :class:`OptimisationConfig` (the optimisation every
trainer runs) and :class:`KeypointNetworkConfig` (the network both keypoint trainers train).

Each field is an :func:`~semkp_rs.config_fields.option` with its help text, from which ``semkp
train``, ``train-classes`` and ``train-detector`` generate their options
(:mod:`semkp_rs.cli.options`); so ``semkp --help`` and option generation import no torch. Each
config checks every field in ``__post_init__`` (:class:`InvalidParameterError` naming the field),
before any data is loaded; the device, which needs torch to check, is checked when a run starts
(:func:`semkp_rs.training.engine.check_config`). The loops re-export their config
(``semkp_rs.training.loop.TrainConfig`` is this module's).

A trainer's own fields come first (its required inputs), then the shared groups: the dataclasses
take their fields base class by base class from the last base, and the fields without a default
must precede the rest.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, asdict, dataclass, fields
from os import PathLike
from typing import ClassVar

from semkp_rs import limits
from semkp_rs._core import InvalidParameterError
from semkp_rs.config_fields import option
from semkp_rs.crop import DEFAULT_MARGIN
from semkp_rs.model_info import MAX_VIEWPOINT_BINS
from semkp_rs.object_detector import STRIDE
from semkp_rs.training.data import Augmentation
from semkp_rs.training.detector_data import DetectorAugmentation

#: MBConv blocks of the EfficientNet-Lite0 encoder (``encoder.NUM_BLOCKS``, from its stage table;
#: a test keeps the two equal).
ENCODER_BLOCKS = 16
#: Encoder blocks kept frozen by default (with the stem and their batch statistics): the stride-2/4
#: layers cost half the backward pass, and their ImageNet edge filters need no tuning.
FROZEN_BLOCKS = 3
#: Heatmap stride of every keypoint architecture: S/4 × S/4 heatmaps for S × S crops.
HEATMAP_STRIDE = 4


# --- the checks -------------------------------------------------------------------------------


def finite_non_negative(cfg, *names: str) -> None:
    """Each named option of ``cfg`` a finite number ≥ 0; else :class:`InvalidParameterError`."""
    for name in names:
        v = getattr(cfg, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise InvalidParameterError(f"invalid {name}: must be a finite number >= 0, got {v!r}")


def check_device_name(name) -> None:
    """``None`` or a non-empty string; whether torch has that device is
    :func:`semkp_rs.training.engine.check_device`'s question (it needs torch)."""
    if name is not None and (not isinstance(name, str) or not name.strip()):
        raise InvalidParameterError(
            f"invalid device: {name!r} is not a torch device (e.g. cpu, cuda, cuda:1, mps)"
        )


def check_optimisation(cfg) -> None:
    """The optimisation fields of ``cfg`` (:class:`OptimisationConfig`'s), each in its domain;
    else :class:`InvalidParameterError` naming the option."""

    for name, lo in (("steps", 1), ("val_every", 1), ("warmup_steps", 0)):
        limits.check_integer(getattr(cfg, name), InvalidParameterError, name, lo)
    limits.check_integer(
        cfg.batch_size, InvalidParameterError, "batch_size", 1, limits.MAX_BATCH_SIZE, "memory per crop"
    )
    limits.check_threads(cfg.threads, InvalidParameterError)
    limits.check_seed(cfg.seed, InvalidParameterError)
    finite_non_negative(cfg, "lr")
    if cfg.lr <= 0:
        raise InvalidParameterError(f"invalid lr: must be > 0, got {cfg.lr!r}")
    check_device_name(cfg.device)


def check_mix(mix, n: int) -> None:
    """``None`` or one finite weight ≥ 0 per dataset (``n``), not all zero."""
    if mix is None:
        return
    ok = isinstance(mix, (list, tuple)) and len(mix) == n
    ok = ok and all(not isinstance(w, bool) and isinstance(w, (int, float)) and math.isfinite(w) for w in mix)
    if not ok or min(mix) < 0 or sum(mix) <= 0:
        raise InvalidParameterError(
            f"mix needs one finite non-negative weight per dataset ({n}), not all zero; got {mix!r}"
        )


def check_val_fraction(cfg) -> None:
    """``cfg.val_fraction`` in [0, 1); else :class:`InvalidParameterError`."""
    v = cfg.val_fraction
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 1.0:
        raise InvalidParameterError(f"val_fraction must lie in [0, 1), got {v!r}")


def check_augmentation(options) -> Augmentation:
    """A config's augmentation dict as an :class:`Augmentation`: known fields, finite values,
    probabilities in [0, 1]; else :class:`InvalidParameterError` naming the field."""
    try:
        aug = Augmentation(**options)
    except TypeError as e:
        raise InvalidParameterError(f"invalid augmentation: {e}") from None
    limits.check_finite_fields(aug, InvalidParameterError)
    for f in fields(aug):
        v = getattr(aug, f.name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            raise InvalidParameterError(f"invalid augmentation {f.name}: must be a number >= 0, got {v!r}")
        if f.name.endswith("_prob") and v > 1:
            raise InvalidParameterError(f"invalid augmentation {f.name}: a probability in [0, 1], got {v!r}")
    return aug


def check_network_options(cfg) -> None:
    """The keypoint network's fields of ``cfg`` (:class:`KeypointNetworkConfig`'s, and a class
    network's viewpoint head), each in its domain and together an architecture's; else
    :class:`InvalidParameterError` naming the option."""
    if cfg.arch not in ARCHITECTURE_CONFIGS:
        known = ", ".join(ARCHITECTURE_CONFIGS)
        raise InvalidParameterError(f"invalid arch: must be one of {known}, got {cfg.arch!r}")
    v = cfg.frozen_blocks
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= ENCODER_BLOCKS:
        raise InvalidParameterError(
            f"invalid frozen_blocks: must be an integer in [0, {ENCODER_BLOCKS}] (the encoder's blocks), "
            f"got {v!r}"
        )
    if not isinstance(cfg.pretrained, bool):
        raise InvalidParameterError(f"invalid pretrained: must be True or False, got {cfg.pretrained!r}")
    finite_non_negative(cfg, "foreground_weight", "encoder_lr_scale")
    if hasattr(cfg, "viewpoint_bins"):
        bins = cfg.viewpoint_bins
        limits.check_integer(bins, InvalidParameterError, "viewpoint_bins", 0, MAX_VIEWPOINT_BINS)
        finite_non_negative(cfg, "viewpoint_weight")
    limits.check_integer(cfg.width, InvalidParameterError, "width", 8, limits.MAX_NETWORK_WIDTH)
    limits.check_integer(cfg.stacks, InvalidParameterError, "stacks", 1, limits.MAX_STACKS)
    limits.check_side(cfg.input_size, InvalidParameterError, "input_size", limits.MAX_NETWORK_INPUT, lower=16)
    network_config_for(cfg, 1)  # input_size, width, stacks in the architecture's domain


def check_keypoint_options(cfg) -> None:
    """The options both keypoint trainers share (the optimisation fields, the network's, the
    augmentation, the validation share), each in its domain, before any data is loaded; else
    :class:`InvalidParameterError` naming the option."""
    check_optimisation(cfg)
    check_network_options(cfg)
    check_augmentation(cfg.augmentation)
    check_val_fraction(cfg)


def parse_id_range(text: str | None, name: str | None = None) -> set[int] | None:
    """``"lo:hi"`` (inclusive) → the set of ids (within each scene); ``None`` → no restriction.
    A malformed range is an :class:`InvalidParameterError` (naming the option ``name`` if given)."""
    if text is None:
        return None
    what = f"invalid {name}: " if name else ""
    try:
        lo, hi = (int(v) for v in str(text).split(":"))
    except ValueError:
        raise InvalidParameterError(
            f"{what}an id range must be 'lo:hi' with integers, got {text!r}"
        ) from None
    if lo > hi or lo < 0:
        raise InvalidParameterError(f"{what}an id range must have 0 ≤ lo ≤ hi, got {text!r}")
    return set(range(lo, hi + 1))


def check_detector_config(cfg) -> None:
    """Every option of a :class:`DetectorTrainConfig` in its domain, before any data is loaded;
    else :class:`InvalidParameterError`."""

    def bad(name, why):
        return InvalidParameterError(f"invalid {name}: {why}, got {getattr(cfg, name)!r}")

    check_optimisation(cfg)
    limits.check_integer(
        cfg.decoder_channels, InvalidParameterError, "decoder_channels", 8, limits.MAX_NETWORK_WIDTH
    )
    for name in ("width", "height"):
        limits.check_side(getattr(cfg, name), InvalidParameterError, name, limits.MAX_NETWORK_INPUT, lower=32)
        if getattr(cfg, name) % STRIDE:
            raise bad(name, f"must be a multiple of {STRIDE}")
    finite_non_negative(cfg, "weight_decay", "size_weight", "offset_weight")
    if not (isinstance(cfg.score_threshold, (int, float)) and 0.0 < cfg.score_threshold < 1.0):
        raise bad("score_threshold", "must lie in (0, 1)")
    if not isinstance(cfg.pretrained, bool):
        raise bad("pretrained", "must be True or False")
    n = 1 if isinstance(cfg.datasets, (str, PathLike)) else len(cfg.datasets)
    check_mix(cfg.mix, n)
    if cfg.image_ids is not None:
        if not isinstance(cfg.image_ids, (list, tuple)) or len(cfg.image_ids) != n:
            raise InvalidParameterError(f"image_ids needs one entry per dataset ({n})")
        for ids in cfg.image_ids:
            parse_id_range(ids, "image_ids")
    parse_id_range(cfg.val_image_ids, "val_image_ids")
    if cfg.val_image_ids is not None and cfg.val_dataset is None:
        raise InvalidParameterError("val_image_ids needs val_dataset")


# --- the keypoint architectures ---------------------------------------------------------------


class _ArchitectureConfig:
    """What every keypoint architecture's config has: its heatmap size and its plain-data form
    (``arch`` plus the dataclass fields), which checkpoints store."""

    arch: ClassVar[str]

    @property
    def heatmap_size(self) -> int:
        return self.input_size // HEATMAP_STRIDE

    def to_dict(self) -> dict:
        return {"arch": self.arch, **asdict(self)}


@dataclass(frozen=True)
class HourglassConfig(_ArchitectureConfig):
    """Architecture. ``input_size`` must be 16·2ⁿ so the hourglass pools H/4 down to 4×4."""

    arch: ClassVar[str] = "hourglass"
    num_heatmaps: int
    input_size: int = 128
    width: int = 128
    stacks: int = 2

    def __post_init__(self):
        levels = math.log2(self.input_size / 16) if self.input_size >= 32 else -1
        if levels < 1 or levels != int(levels):
            raise ValueError(f"input_size must be 16·2ⁿ (32, 64, 128, 256, …), got {self.input_size}")
        if self.width < 8 or self.width % 2:
            raise ValueError(f"width must be an even number ≥ 8, got {self.width}")
        if self.num_heatmaps < 1 or self.stacks < 1:
            raise ValueError("num_heatmaps and stacks must be ≥ 1")

    @property
    def depth(self) -> int:
        """Poolings from H/4 to the 4×4 lowest resolution."""
        return int(math.log2(self.heatmap_size / 4))


@dataclass(frozen=True)
class Lite0KeypointConfig(_ArchitectureConfig):
    """Architecture: EfficientNet-Lite0 encoder, a pyramid decoder of ``width`` channels from its
    strides 4–32 to stride 4, two separable 3×3 layers and a 1×1 head. ``input_size`` must be a
    multiple of 32 (the encoder's deepest stride). ``viewpoint_bins`` > 0 adds a head on the
    pooled deepest features that classifies the azimuth into that many bins (a global
    orientation cue for class networks, whose keypoints alone confuse front, back, left, right)."""

    arch: ClassVar[str] = "lite0"
    num_heatmaps: int
    input_size: int = 128
    width: int = 128
    viewpoint_bins: int = 0

    def __post_init__(self):
        if self.input_size < 64 or self.input_size % 32:
            raise ValueError(f"input_size must be a multiple of 32 and ≥ 64, got {self.input_size}")
        if self.width < 8:
            raise ValueError(f"width must be ≥ 8, got {self.width}")
        if self.num_heatmaps < 1:
            raise ValueError("num_heatmaps must be ≥ 1")
        if not 0 <= self.viewpoint_bins <= MAX_VIEWPOINT_BINS:
            raise ValueError(
                f"viewpoint_bins must lie in [0, {MAX_VIEWPOINT_BINS}], got {self.viewpoint_bins}"
            )

    @property
    def stacks(self) -> int:
        return 1


#: Architecture name → its config class (:data:`semkp_rs.training.model.ARCHITECTURES` adds the
#: networks).
ARCHITECTURE_CONFIGS = {"hourglass": HourglassConfig, "lite0": Lite0KeypointConfig}


def network_config(config: dict):
    """A plain-data architecture (a checkpoint's ``model_config``: ``arch`` and its fields; no
    ``arch`` means the hourglass, as checkpoints written before there were two) → its config."""
    values = dict(config)
    arch = values.pop("arch", "hourglass")
    if arch not in ARCHITECTURE_CONFIGS:
        raise ValueError(f"unknown architecture {arch!r} (known: {', '.join(ARCHITECTURE_CONFIGS)})")
    return ARCHITECTURE_CONFIGS[arch](**values)


def network_config_for(cfg, num_heatmaps: int):
    """The architecture config of a training config (``arch``, ``input_size``, ``width``,
    ``stacks``); :class:`InvalidParameterError` when its values are not that architecture's."""
    values = {
        "arch": cfg.arch,
        "num_heatmaps": num_heatmaps,
        "input_size": cfg.input_size,
        "width": cfg.width,
    }
    if cfg.arch == "hourglass":
        values["stacks"] = cfg.stacks
    bins = getattr(cfg, "viewpoint_bins", 0)  # class networks only
    if bins:
        if cfg.arch != "lite0":
            raise InvalidParameterError(f"viewpoint_bins needs arch lite0, not {cfg.arch}")
        values["viewpoint_bins"] = bins
    try:
        return network_config(values)
    except (ValueError, TypeError) as e:
        raise InvalidParameterError(f"invalid {cfg.arch} network: {e}") from None


# --- the shared groups ------------------------------------------------------------------------


@dataclass
class OptimisationConfig:
    """The optimisation every trainer runs (:func:`semkp_rs.training.engine.run`): ``steps`` of
    the optimiser on batches of ``batch_size``, its learning rate ``lr`` after ``warmup_steps`` of
    linear warm-up (cosine decay to 1 %), validation and a checkpoint every ``val_every`` steps,
    the ``seed`` of everything random, torch's CPU ``threads`` and the ``device``. The defaults
    are the keypoint trainer's; the other trainers give their own ``steps``, ``val_every``,
    ``warmup_steps`` (:func:`shared`)."""

    steps: int = option(4000, "optimiser steps")
    batch_size: int = option(16, "crops (keypoints) or frames (detector) per step")
    lr: float = option(1e-3, "peak Adam learning rate (cosine decay)")
    warmup_steps: int = option(100, "steps of linear learning-rate warm-up")
    val_every: int = option(500, "validate and checkpoint every N steps")
    seed: int = option(0, "seed of the sampling, augmentation and initial weights")
    threads: int | None = option(None, "torch CPU threads", default_help="torch's")
    device: str | None = option(None, "cpu, cuda, …", default_help="CUDA when present")

    def __post_init__(self):
        # Checked when made, by the config's own check (a trainer's config, whose first base this
        # is, checks all its fields), and again when a run starts: a config may change in between.
        self.check()

    def check(self) -> None:
        """Every field in its domain; else :class:`InvalidParameterError` naming it."""
        check_optimisation(self)


def shared(name: str, default=MISSING, **metadata):
    """:class:`OptimisationConfig`'s field ``name`` with a trainer's own ``default`` and/or
    metadata (e.g. another ``help``), for that trainer's class body."""
    f = OptimisationConfig.__dataclass_fields__[name]
    return option(f.default if default is MISSING else default, **{**f.metadata, **metadata})


@dataclass
class KeypointNetworkConfig:
    """The keypoint network both keypoint trainers train (:mod:`semkp_rs.training.model`'s
    architectures) and the weight of its loss's foreground."""

    arch: str = option(
        "hourglass", "hourglass: the paper's stacked hourglass from scratch; lite0: ImageNet-pretrained "
        "EfficientNet-Lite0 encoder + pyramid decoder", choices=tuple(ARCHITECTURE_CONFIGS),
    )  # fmt: skip
    input_size: int = option(128, "network input side: 16·2ⁿ for hourglass, a multiple of 32 for lite0")
    width: int = option(128, "channels of the hourglass or lite0 decoder")
    stacks: int = option(2, "hourglass stacks (each supervised)")
    frozen_blocks: int = option(
        FROZEN_BLOCKS,
        "lite0: encoder blocks frozen after the stem, batch statistics too; 3 freezes to stride 4",
    )
    encoder_lr_scale: float = option(0.3, "lite0: encoder learning rate / --lr")
    pretrained: bool = option(
        True, "lite0: random encoder weights instead of ImageNet's (nothing frozen)",
        flag="--no-pretrained", action="store_false",
    )  # fmt: skip
    crop_margin: float = option(DEFAULT_MARGIN, "crop side over the box's longer side")
    foreground_weight: float = option(
        20.0, "α of the per-pixel L2 weight 1 + α·target, 0 for a plain mean squared error"
    )  # plain MSE sits at the all-zero output for hundreds of steps

    def __post_init__(self):
        self.check()

    def check(self) -> None:
        """Every field in its domain; else :class:`InvalidParameterError` naming it."""
        check_network_options(self)


# --- the trainers -----------------------------------------------------------------------------

OUT_HELP = "folder for checkpoints (last.pt) and history.json"
INIT_HELP = (
    "checkpoint (.pt) or exported network (.onnx, e.g. the shipped one) whose weights start the run "
    "(fine-tuning)"
)


@dataclass
class _TrainInputs:
    """:class:`TrainConfig`'s own fields: its base classes' fields come after these."""

    dataset: str | list[str] = option(
        help="BOP dataset folder with kpts3d.json at its root (repeat to mix, e.g. renders and real frames)",
        action="append",
    )
    out: str = option(help=OUT_HELP)
    split: str | None = option(None, "split folder to read", default_help="each dataset's only one")
    mix: list[float] | None = option(
        None, "sampling weight of each --dataset, e.g. 0.6,0.4", default_help="by size", parse="weights",
        per="dataset",
    )  # fmt: skip
    val_dataset: str | None = option(None, "dataset whose last image ids validate", default_help="the first")
    val_fraction: float = option(0.2, "last fraction of each scene's image ids held out")
    init: str | None = option(None, INIT_HELP)
    min_visib: float = option(0.1, "least visible fraction of an instance trained on")


@dataclass
class TrainConfig(OptimisationConfig, KeypointNetworkConfig, _TrainInputs):
    """One training run. ``dataset`` is one BOP folder or a list of them (e.g. renders + real frames),
    sampled per crop in the proportions ``mix`` (default: in proportion to their instance counts).

    Validation uses the last ``val_fraction`` of the image ids of ``val_dataset`` (default: the
    first dataset); when that dataset is also trained on, only its earlier ids are. ``init`` starts
    from a checkpoint's weights (fine-tuning), with a fresh optimiser and schedule. The network's
    fields are :class:`KeypointNetworkConfig`'s, the optimisation's :class:`OptimisationConfig`'s.
    """

    augmentation: dict = option(
        help="the crops' random perturbations (Augmentation's fields)", factory=lambda: asdict(Augmentation())
    )

    def check(self) -> None:
        """Every field in its domain; else :class:`InvalidParameterError` naming it."""
        check_keypoint_options(self)
        check_mix(self.mix, 1 if isinstance(self.dataset, (str, PathLike)) else len(self.dataset))


@dataclass
class _ClassTrainInputs:
    """:class:`ClassTrainConfig`'s inputs: its base classes' fields come after these."""

    renders: str | list[str] = option(help="class-render folder (repeat to mix)", action="append")
    out: str = option(help=OUT_HELP)
    val_fraction: float = option(0.03, "last share of each folder's images held out")
    init: str | None = option(None, INIT_HELP)


@dataclass
class ClassTrainConfig(OptimisationConfig, KeypointNetworkConfig, _ClassTrainInputs):
    """One class-network run on one or more class-render folders (their classes' keypoints must
    agree). Validation: the last ``val_fraction`` of each folder's images (same CAD models, other
    views); the held-out CAD models are for the benchmark, never for training or selection."""

    steps: int = shared("steps", 12000)
    val_every: int = shared("val_every", 1000)
    # lite0: an azimuth-bin classifier on the pooled deepest features (0: none), its
    # cross-entropy weighed against the heatmap loss (≈ 0.03 at the start).
    viewpoint_bins: int = option(
        0, "lite0: an azimuth classifier with this many bins beside the heatmaps, 0 for none"
    )
    viewpoint_weight: float = option(
        0.01, "weight of the azimuth classifier's cross-entropy against the heatmap loss"
    )
    # Benchmark boxes are whole-object boxes; half the crops train on them. Half the crops are
    # mirrored, with the geometric mirror pairs' channels exchanged (left/right confusions).
    augmentation: dict = option(
        help="the crops' random perturbations (Augmentation's fields)",
        factory=lambda: asdict(Augmentation(obj_box_prob=0.5, flip_prob=0.5)),
    )

    def check(self) -> None:
        """Every field in its domain; else :class:`InvalidParameterError` naming it."""
        check_keypoint_options(self)


@dataclass
class _DetectorTrainInputs:
    """:class:`DetectorTrainConfig`'s inputs and network: the optimisation fields come after these."""

    datasets: list[str] = option(
        help="BOP dataset folder (repeat to mix renders and real frames)", flag="--dataset", action="append"
    )
    out: str = option(help=OUT_HELP)
    image_ids: list[str | None] | None = option(
        None, "image ids lo:hi of each dataset to train on, None for all", default_help="all"
    )
    mix: list[float] | None = option(
        None, "sampling weight of each --dataset", default_help="by frames", parse="weights", per="datasets"
    )
    val_dataset: str | None = option(None, "dataset whose frames validate (AP@0.5)")
    val_image_ids: str | None = option(None, "image ids lo:hi of --val-dataset")
    width: int = option(320, "network input width")
    height: int = option(240, "network input height")
    decoder_channels: int = option(64, "channels of the pyramid decoder")
    pretrained: bool = option(
        True, "start the encoder from random weights, not ImageNet's", flag="--no-pretrained",
        action="store_false",
    )  # fmt: skip


@dataclass
class DetectorTrainConfig(OptimisationConfig, _DetectorTrainInputs):
    """One detector run. ``datasets`` are BOP folders sampled per frame in the proportions ``mix``
    (default: their frame counts); ``image_ids`` optionally restricts each to ``"lo:hi"`` ids (e.g.
    the real frames' training range). Validation frames come from ``val_dataset`` restricted to
    ``val_image_ids`` and are never trained on when they are disjoint from the training ids."""

    steps: int = shared("steps", 4800)
    lr: float = shared("lr", help="peak AdamW learning rate (cosine decay)")
    warmup_steps: int = shared("warmup_steps", 200)
    val_every: int = shared("val_every", 400)
    weight_decay: float = option(1e-4, "AdamW's weight decay")
    size_weight: float = option(1.0, "weight of the L1 loss on log box sizes")
    offset_weight: float = option(1.0, "weight of the L1 loss on centre offsets")
    score_threshold: float = option(0.3, "operating detection score stored in the model file")
    augmentation: dict = option(
        help="the frames' random perturbations (DetectorAugmentation's fields)",
        factory=lambda: asdict(DetectorAugmentation()),
    )

    def check(self) -> None:
        """Every field in its domain; else :class:`InvalidParameterError` naming it."""
        check_detector_config(self)


__all__ = [
    "ARCHITECTURE_CONFIGS", "ENCODER_BLOCKS", "FROZEN_BLOCKS", "HEATMAP_STRIDE", "ClassTrainConfig",
    "DetectorTrainConfig", "HourglassConfig", "KeypointNetworkConfig", "Lite0KeypointConfig",
    "OptimisationConfig", "TrainConfig", "check_augmentation", "check_detector_config", "check_device_name",
    "check_keypoint_options", "check_mix", "check_network_options", "check_optimisation",
    "check_val_fraction", "finite_non_negative", "network_config", "network_config_for", "parse_id_range",
    "shared",
]  # fmt: skip
