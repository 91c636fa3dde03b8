"""Renders: ``semkp render`` (BOP datasets of the objects), ``semkp render-classes`` (CAD renders)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from semkp_rs.cli.common import (
    UsageError,
    add_engine_args,
    check_address,
    parse_floats,
    parse_id_range,
    parse_intrinsics,
    parse_pair,
    render_workers,
)

#: ``--engine ray`` for the renderers.
RENDER_ON_RAY = "a Ray cluster's actors, one CPU each, --out on a filesystem every node sees; the same files"


def engine_options(args: argparse.Namespace) -> dict:
    """The renderers' ``workers``/``engine``/``address`` from the command line."""
    check_address(args)
    if args.engine == "ray":
        if args.workers is not None:
            raise UsageError("--workers applies to --engine local (Ray runs one actor per CPU)")
        from semkp_rs.engines.ray_engine import import_ray

        import_ray()  # the missing extra is a one-line error before any work
    return {"workers": render_workers(args.workers), "engine": args.engine, "address": args.address}


def render(args: argparse.Namespace) -> int:
    """Render a domain-randomised synthetic BOP dataset of a dataset's objects (needs semkp[render])."""
    from semkp_rs.render.synthesis import SynthesisConfig, dataset_like, write_dataset

    models = Path(args.models) if args.models else (Path(args.like) / "models" if args.like else None)
    if models is None:
        raise UsageError("give --models (a folder of obj_NNNNNN meshes) or --like (a BOP dataset)")
    keypoints = args.keypoints or (str(Path(args.like) / "kpts3d.json") if args.like else None)
    if keypoints is None:
        raise UsageError("give --keypoints (kpts3d.json) or --like (a BOP dataset with one)")
    cfg = SynthesisConfig(**dataset_like(args.like)) if args.like else SynthesisConfig()
    if args.K:
        cfg.K = parse_intrinsics(args.K).tolist()
    # Ranges (size, depths, elevations, shares) are checked once, by write_dataset.
    if args.size:
        w, h = parse_pair(args.size, "--size (WxH)", sep="x")
        if w != int(w) or h != int(h) or w < 1 or h < 1:
            raise UsageError(f"--size needs two positive integers WxH, got '{args.size}'")
        cfg.width, cfg.height = int(w), int(h)
    if args.depth:
        cfg.depth_range = parse_pair(args.depth, "--depth (near:far)")
    cfg.views = args.views
    if args.elevation and args.views != "upper":
        raise UsageError("--elevation applies to --views upper")
    if args.elevation:
        cfg.elevation_deg = parse_pair(args.elevation, "--elevation (lo:hi degrees)")
    cfg.background_photo_prob = args.photo_prob
    cfg.real_background_prob = args.real_background_prob
    objects = None
    if args.objects:
        ids = parse_floats(args.objects, tuple(range(1, 1000)), "--objects")
        if np.any(ids != np.round(ids)) or np.any(ids < 0):
            raise UsageError(f"--objects needs non-negative integer ids, got '{args.objects}'")
        objects = [int(o) for o in ids]
    write_dataset(
        args.out, models, keypoints, args.frames, cfg, backgrounds=args.backgrounds,
        real_dataset=args.real_backgrounds,
        real_image_ids=parse_id_range(args.real_image_ids, "--real-image-ids"),
        object_ids=objects, seed=args.seed, **engine_options(args),
    )  # fmt: skip
    print(f"wrote {args.frames} frames to {args.out}/train (BOP format)")
    return 0


def render_classes(args: argparse.Namespace) -> int:
    """Render CAD models of object classes, one per image (needs semkp[render])."""
    from semkp_rs.render.class_renders import ClassRenderConfig, write_class_renders

    classes = [c.strip() for c in args.classes.split(",") if c.strip()] if args.classes else None
    cfg = ClassRenderConfig()
    if args.size is not None:
        cfg.size = args.size
    if args.elevation:
        cfg.elevation_deg = parse_pair(args.elevation, "--elevation (lo:hi degrees)")
    rs = write_class_renders(
        args.out, args.cad, args.per_model, cfg, classes=classes, split=args.split,
        backgrounds=args.backgrounds, seed=args.seed, **engine_options(args),
    )  # fmt: skip
    models = sum(len(e["models"]) for e in rs.classes.values())
    print(f"wrote {len(rs.renders)} images of {models} CAD models ({len(rs.classes)} classes) to {args.out}")
    return 0


def add_commands(sub) -> None:
    """Register this family's commands on the subparsers ``sub``."""
    r = sub.add_parser("render", help="render a synthetic BOP dataset of the objects (needs semkp[render])")
    r.add_argument("--out", required=True, help="output dataset folder (BOP format, split 'train')")
    r.add_argument("--frames", type=int, default=1000, help="frames to render (default 1000)")
    r.add_argument(
        "--like", default=None, help="BOP dataset whose camera, image size, depths and models to use"
    )
    r.add_argument("--models", default=None, help="folder of obj_NNNNNN.ply/.obj/.off meshes")
    r.add_argument("--keypoints", default=None, help="kpts3d.json with the objects' 3D keypoints")
    r.add_argument("--objects", default=None, help="object ids to render, e.g. 1,5,6 (default: all)")
    r.add_argument("--K", default=None, help="intrinsics fx,fy,cx,cy (default: --like's, else LM-O's)")
    r.add_argument("--size", default=None, help="image size WxH (default: --like's, else 640x480)")
    r.add_argument("--depth", default=None, help="object depth range near:far in model units")
    r.add_argument(
        "--views",
        choices=["sphere", "upper"],
        default="sphere",
        help="sphere: rotations uniform on SO(3); upper: camera above the model's xy-plane (z up), "
        "every azimuth (default: sphere)",
    )
    r.add_argument("--elevation", default=None, help="camera elevation lo:hi in degrees (--views upper)")
    r.add_argument("--backgrounds", default=None, help="folder of background photos")
    r.add_argument(
        "--photo-prob",
        type=float,
        default=0.7,
        help="share of frames on a photo (default 0.7; rest procedural)",
    )
    r.add_argument(
        "--real-backgrounds",
        default=None,
        help="BOP dataset whose frames (objects painted over) are backgrounds",
    )
    r.add_argument("--real-image-ids", default=None, help="image ids lo:hi of --real-backgrounds to use")
    r.add_argument(
        "--real-background-prob", type=float, default=0.25, help="share of frames on a real background (0.25)"
    )
    r.add_argument("--workers", type=int, default=None, help="render processes (default: 2, or 1 on 1 CPU)")
    r.add_argument("--seed", type=int, default=0)
    add_engine_args(r, RENDER_ON_RAY)
    r.set_defaults(func=render)

    rc = sub.add_parser(
        "render-classes",
        help="render PASCAL3D+ CAD models, one per image, for the class network (semkp[render])",
    )
    rc.add_argument(
        "--cad", required=True, help="PASCAL3D+ CAD folder (<class>/<NN>.off, pascal3d_cad_keypoints.json)"
    )
    rc.add_argument("--out", required=True, help="new folder to write")
    rc.add_argument("--per-model", type=int, default=300, help="images per CAD model (default 300)")
    rc.add_argument(
        "--split", default="train", choices=("train", "test", "all"),
        help="CAD models to render: training ones, held-out ones (every 4th of a class), or all",
    )  # fmt: skip
    rc.add_argument("--classes", default=None, help="comma-separated classes (default: every class)")
    rc.add_argument("--backgrounds", default=None, help="folder of background photos")
    rc.add_argument("--size", type=int, default=None, help="image side in px (default 224)")
    rc.add_argument("--elevation", default=None, help="camera elevations lo:hi degrees (default -10:40)")
    rc.add_argument("--workers", type=int, default=None, help="render processes (default: 2, or 1 on 1 CPU)")
    rc.add_argument("--seed", type=int, default=0)
    add_engine_args(rc, RENDER_ON_RAY)
    rc.set_defaults(func=render_classes)
