"""Training and export: ``semkp train``, ``export``, ``train-detector``, ``export-detector``,
``train-classes``."""

from __future__ import annotations

import argparse
from pathlib import Path

from semkp_rs.cli.common import (
    UsageError,
    parse_floats,
    training_module,
)

#: The optimisation options every trainer takes, once: (option, type, help); a trainer gives its
#: own defaults for ``steps`` and ``val_every`` (the rest are shared). Each trainer's config checks
#: them with :func:`semkp_rs.training.engine.check_optimisation` before any data is loaded.
OPTIMISATION_OPTIONS = (
    ("--steps", int, "optimiser steps"),
    ("--batch-size", int, "crops (keypoints) or frames (detector) per step"),
    ("--lr", float, "peak {optimiser} learning rate (cosine decay)"),
    ("--val-every", int, "validate and checkpoint every N steps"),
    ("--seed", int, "seed of the sampling, augmentation and initial weights"),
    ("--threads", int, "torch CPU threads (default: torch's)"),
    ("--device", str, "cpu, cuda, … (default: CUDA when present)"),
)
#: Their shared defaults.
OPTIMISATION_DEFAULTS = {"batch_size": 16, "lr": 1e-3, "seed": 0, "threads": None, "device": None}


def add_optimisation_args(p: argparse.ArgumentParser, steps: int, val_every: int, optimiser: str) -> None:
    """The :data:`OPTIMISATION_OPTIONS` on a trainer's parser, and ``--resume``."""
    defaults = {**OPTIMISATION_DEFAULTS, "steps": steps, "val_every": val_every}
    for option, kind, text in OPTIMISATION_OPTIONS:
        default = defaults[option[2:].replace("-", "_")]
        shown = "" if default is None else f" (default {default})"
        p.add_argument(option, type=kind, default=default, help=text.format(optimiser=optimiser) + shown)
    p.add_argument("--resume", default=None, help="checkpoint to resume from (its step and optimiser)")


def optimisation_options(args: argparse.Namespace) -> dict:
    """The trainer config's optimisation fields from the parsed :data:`OPTIMISATION_OPTIONS`."""
    return {
        option[2:].replace("-", "_"): getattr(args, option[2:].replace("-", "_"))
        for option, _, _ in OPTIMISATION_OPTIONS
    }


def train(args: argparse.Namespace) -> int:
    """Train the keypoint network on a BOP-format dataset (needs the ``train`` extra)."""
    loop = training_module("loop", "training")
    mix = None
    if args.mix is not None:
        mix = [float(w) for w in parse_floats(args.mix, (len(args.dataset),), "--mix")]
    cfg = loop.TrainConfig(
        dataset=args.dataset,
        out=args.out,
        split=args.split,
        mix=mix,
        val_dataset=args.val_dataset,
        init=args.init,
        val_fraction=args.val_fraction,
        foreground_weight=args.foreground_weight,
        **optimisation_options(args),
        **_arch_options(args),
    )
    result = loop.train(cfg, resume=args.resume)
    if result["val"]:
        print(f"validation PCK@0.1 {result['val']['pck']:.3f}, mean error {result['val']['px_error']:.2f} px")
    return 0


def export(args: argparse.Namespace) -> int:
    """Export a checkpoint to a self-describing ONNX file (needs the ``train`` extra)."""
    exporter = training_module("export", "export")
    if not Path(args.checkpoint).is_file():
        raise UsageError(f"checkpoint not found: {args.checkpoint}")
    diff = exporter.export_onnx(args.checkpoint, args.out)
    print(f"wrote {args.out} (max |ONNX Runtime − PyTorch| over its outputs: {diff:.2e})")
    return 0


def train_detector(args: argparse.Namespace) -> int:
    """Train the object detector on BOP-format datasets (needs the ``train`` extra)."""
    loop = training_module("detector_loop", "detector training")
    n = len(args.dataset)
    mix = [float(w) for w in parse_floats(args.mix, (n,), "--mix")] if args.mix is not None else None
    ranges = args.image_ids
    if ranges is not None and len(ranges) != n:
        raise UsageError(f"give one --image-ids per --dataset (got {len(ranges)} for {n}); 'all' for none")
    if ranges is not None:
        ranges = [None if r == "all" else r for r in ranges]
        for r in ranges:
            loop.parse_id_range(r)  # InvalidParameterError names a bad range before any loading
    if args.val_image_ids is not None:
        loop.parse_id_range(args.val_image_ids)
    cfg = loop.DetectorTrainConfig(
        datasets=args.dataset, out=args.out, image_ids=ranges, mix=mix, val_dataset=args.val_dataset,
        val_image_ids=args.val_image_ids, width=args.width, height=args.height, pretrained=args.pretrained,
        **optimisation_options(args),
    )  # fmt: skip
    result = loop.train_detector(cfg, resume=args.resume)
    if result["val"]:
        print(f"validation mean AP@0.5 {100 * result['val']['map50']:.1f} %")
    return 0


def export_detector(args: argparse.Namespace) -> int:
    """Export a detector checkpoint to a self-describing ONNX file (needs the ``train`` extra)."""
    loop = training_module("detector_loop", "export")
    if not Path(args.checkpoint).is_file():
        raise UsageError(f"checkpoint not found: {args.checkpoint}")
    diff = loop.export_detector(args.checkpoint, args.out, score_threshold=args.score_threshold)
    print(f"wrote {args.out} (max |ONNX Runtime − PyTorch| over its outputs: {diff:.2e})")
    return 0


def train_classes(args: argparse.Namespace) -> int:
    """Train the class-level keypoint network on class renders (needs the ``train`` extra)."""
    loop = training_module("class_loop", "training")
    cfg = loop.ClassTrainConfig(
        renders=args.renders, out=args.out, val_fraction=args.val_fraction, init=args.init,
        **optimisation_options(args),
        viewpoint_bins=args.viewpoint_bins, viewpoint_weight=args.viewpoint_weight, **_arch_options(args),
    )  # fmt: skip
    result = loop.train_classes(cfg, resume=args.resume)
    if result["val"]:
        print(f"validation PCK@0.1 {result['val']['pck']:.3f}, mean error {result['val']['px_error']:.2f} px")
    return 0


def _arch_args(p: argparse.ArgumentParser) -> None:
    """The network options both keypoint trainers take."""
    p.add_argument(
        "--arch", choices=["hourglass", "lite0"], default="hourglass",
        help="hourglass: the paper's stacked hourglass from scratch; lite0: ImageNet-pretrained "
        "EfficientNet-Lite0 encoder + pyramid decoder (default: hourglass)",
    )  # fmt: skip
    p.add_argument(
        "--input-size", type=int, default=128,
        help="network input side: 16·2ⁿ for hourglass, a multiple of 32 for lite0 (default 128)",
    )  # fmt: skip
    p.add_argument("--width", type=int, default=128, help="channels of the hourglass or lite0 decoder (128)")
    p.add_argument(
        "--frozen-blocks", type=int, default=3,
        help="lite0: encoder blocks frozen after the stem, batch statistics too (default 3: to stride 4)",
    )  # fmt: skip
    p.add_argument(
        "--encoder-lr-scale", type=float, default=0.3, help="lite0: encoder learning rate / --lr (0.3)"
    )
    p.add_argument(
        "--no-pretrained", dest="pretrained", action="store_false",
        help="lite0: random encoder weights instead of ImageNet's (nothing frozen)",
    )  # fmt: skip


def _arch_options(args: argparse.Namespace) -> dict:
    return {
        "arch": args.arch, "input_size": args.input_size, "width": args.width,
        "frozen_blocks": args.frozen_blocks, "encoder_lr_scale": args.encoder_lr_scale,
        "pretrained": args.pretrained,
    }  # fmt: skip


def add_commands(sub) -> None:
    """Register this family's commands on the subparsers ``sub``."""
    t = sub.add_parser(
        "train", help="train the keypoint network on a BOP-format dataset (needs semkp[train])"
    )
    t.add_argument(
        "--dataset",
        action="append",
        required=True,
        help="BOP dataset folder with kpts3d.json at its root (repeat to mix, e.g. renders and real frames)",
    )
    t.add_argument("--out", required=True, help="folder for checkpoints (last.pt) and history.json")
    t.add_argument("--split", default=None, help="split folder to read (default: each dataset's only one)")
    t.add_argument(
        "--mix", default=None, help="sampling weight of each --dataset, e.g. 0.6,0.4 (default: by size)"
    )
    t.add_argument(
        "--val-dataset", default=None, help="dataset whose last image ids validate (default: the first)"
    )
    t.add_argument(
        "--val-fraction", type=float, default=0.2, help="last fraction of each scene's image ids held out"
    )
    t.add_argument("--init", default=None, help="checkpoint whose weights start the run (fine-tuning)")
    _arch_args(t)
    t.add_argument(
        "--foreground-weight",
        type=float,
        default=20.0,
        help="α of the per-pixel L2 weight 1 + α·target (0: plain mean squared error; default 20)",
    )
    add_optimisation_args(t, steps=4000, val_every=500, optimiser="Adam")
    t.set_defaults(func=train)

    x = sub.add_parser("export", help="export a checkpoint to ONNX with its metadata (needs semkp[train])")
    x.add_argument("checkpoint", help="a last.pt written by semkp train")
    x.add_argument("out", help="the .onnx file to write")
    x.set_defaults(func=export)

    td = sub.add_parser(
        "train-detector", help="train the object detector on BOP datasets (needs semkp[train])"
    )
    td.add_argument(
        "--dataset",
        action="append",
        required=True,
        help="BOP dataset folder (repeat to mix renders and real frames)",
    )
    td.add_argument(
        "--image-ids", action="append", default=None,
        help="image ids lo:hi of each --dataset to train on, or 'all' (one per --dataset; default: all)",
    )  # fmt: skip
    td.add_argument("--mix", default=None, help="sampling weight of each --dataset (default: by frames)")
    td.add_argument("--val-dataset", default=None, help="dataset whose frames validate (AP@0.5)")
    td.add_argument("--val-image-ids", default=None, help="image ids lo:hi of --val-dataset")
    td.add_argument("--out", required=True, help="folder for checkpoints (last.pt) and history.json")
    td.add_argument("--width", type=int, default=320, help="network input width (default 320)")
    td.add_argument("--height", type=int, default=240, help="network input height (default 240)")
    td.add_argument(
        "--no-pretrained", dest="pretrained", action="store_false",
        help="start the encoder from random weights, not ImageNet's",
    )  # fmt: skip
    add_optimisation_args(td, steps=4800, val_every=400, optimiser="AdamW")
    td.set_defaults(func=train_detector)

    xd = sub.add_parser("export-detector", help="export a detector checkpoint to ONNX (needs semkp[train])")
    xd.add_argument("checkpoint", help="a last.pt written by semkp train-detector")
    xd.add_argument("out", help="the .onnx file to write")
    xd.add_argument(
        "--score-threshold", type=float, default=None, help="operating detection score stored in the file"
    )
    xd.set_defaults(func=export_detector)

    tc = sub.add_parser("train-classes", help="train the class-level keypoint network (needs semkp[train])")
    tc.add_argument("--renders", action="append", required=True, help="class-render folder (repeat to mix)")
    tc.add_argument("--out", required=True, help="folder for checkpoints (last.pt) and history.json")
    tc.add_argument(
        "--val-fraction", type=float, default=0.03, help="last share of each folder's images held out"
    )
    tc.add_argument("--init", default=None, help="checkpoint whose weights start the run (fine-tuning)")
    _arch_args(tc)
    tc.add_argument(
        "--viewpoint-bins", type=int, default=0,
        help="lite0: an azimuth classifier with this many bins beside the heatmaps (0: none)",
    )  # fmt: skip
    tc.add_argument(
        "--viewpoint-weight", type=float, default=0.01,
        help="weight of the azimuth classifier's cross-entropy against the heatmap loss (0.01)",
    )  # fmt: skip
    add_optimisation_args(tc, steps=12000, val_every=1000, optimiser="Adam")
    tc.set_defaults(func=train_classes)
