"""Object classes: ``semkp class-models``, ``semkp evaluate-classes``, ``semkp predict-class``."""

from __future__ import annotations

import argparse
from pathlib import Path

from semkp_rs.cli.common import (
    UsageError,
    parse_floats,
    parse_intrinsics,
)
from semkp_rs.files import read_image


def class_models(args: argparse.Namespace) -> int:
    """List the bundled (or a file's) class shape models, or build them from CAD keypoints."""
    from semkp_rs import class_models as cm

    if args.pascal3d is None and args.keypointnet is None:
        if args.out:
            raise UsageError("--out needs --pascal3d and/or --keypointnet to build from")
        models = cm.load_class_models(args.file)
        for name, line in zip(sorted(models), cm.describe(models)):
            only = name not in SHIPPED_CLASSES
            print(line + (" [shape model only: the shipped class network has no keypoints for it]" * only))
        usable = [c for c in SHIPPED_CLASSES if c in models]
        print(f"predict-class (shipped class network) knows: {', '.join(usable) or 'none of these'}")
        return 0
    if not args.out:
        raise UsageError("building class models needs --out (the .json file to write)")
    models, left_out = cm.build_bundled(args.pascal3d, args.keypointnet)
    cm.save_class_models(args.out, models, left_out)
    print("\n".join(cm.describe(models)))
    for name, why in left_out.items():
        print(f"{name}: left out ({why})")
    print(f"wrote {len(models)} class models to {args.out}")
    return 0


def evaluate_classes_cmd(args: argparse.Namespace) -> int:
    """The paper's Table II rows on renders of held-out CAD models."""
    from semkp_rs.evaluation.classes import LAYOUT, KeypointCorruption, evaluate_classes, format_table
    from semkp_rs.evaluation.report import Report

    summary = evaluate_classes(
        args.renders, args.model, args.cad, args.out,
        KeypointCorruption(args.noise, args.drop, args.outliers),
        overlays_per_class=args.overlays, seed=args.seed, threads=args.threads,
    )  # fmt: skip
    print(format_table(summary), end="")
    print(Report(args.out, LAYOUT).describe())
    return 0


#: The classes of the shipped class network (``ClassPoseEstimator().classes``; a test keeps the two
#: equal), listed in predict-class's help without loading the network.
SHIPPED_CLASSES = (
    "aeroplane", "bicycle", "boat", "bottle", "bus", "car", "chair", "motorbike", "sofa", "train",
    "tvmonitor",
)  # fmt: skip


def predict_class(args: argparse.Namespace) -> int:
    """The viewpoint of an object of a known class in a box of one image."""
    from semkp_rs import predict_outputs as po
    from semkp_rs.class_pose import ClassPoseEstimator
    from semkp_rs.viz import method_colour, overlay

    box = parse_floats(args.box, (4,), "--box x,y,w,h")
    image = read_image(args.image, color="rgb")
    K = parse_intrinsics(args.K)
    est = ClassPoseEstimator(args.model, args.class_models, threads=args.threads)
    stem = Path(args.image).stem
    run = po.RunFiles(Path(args.out), f"{stem}_{args.cls}.json", po.CLASS_COMMAND, image=str(args.image))
    if args.cls in est.classes:  # an unknown class is the estimator's error, with the known ones
        run.previous()  # a foreign file of the JSON's name is refused before any work
    pose = est.estimate(image, box, args.cls, K, planar=args.planar, return_heatmaps=True)
    a, e, th = pose.viewpoint
    print(
        f"{pose.cls}: azimuth {a:.1f}°, elevation {e:.1f}°, in-plane {th:.1f}° "
        f"({pose.method}, {pose.status}, residual {pose.residual:.3g})"
    )
    model = est.classes[pose.cls][1]
    drawn = po.draw_class_shape(image, model, pose, K, method_colour(pose.method))
    label = f"fitted {pose.cls} shape ({pose.method}" + (")" if K is not None else ", no K: orthographic)")
    png = overlay(
        image, pose.crop, pose.keypoints, pose.confidences, pose.heatmaps, meshes=[(label, drawn)],
        title=pose.cls,
    )  # fmt: skip
    result = {
        "image": args.image, "box": box, "K": K, "class": pose.cls, "viewpoint_deg": list(pose.viewpoint),
        "R": pose.R, "t": pose.t, "scale": pose.scale, "translation_2d": pose.translation_2d,
        "method": pose.method, "status": pose.status, "residual_px2": pose.residual, "coeffs": pose.coeffs,
        "shape_3d": po.class_shape_points(model, pose), "keypoints": pose.keypoints,
        "confidences": pose.confidences,
    }  # fmt: skip
    written = run.write(result, {f"{stem}_{pose.cls}.png": png})
    print(f"wrote {', '.join(written)} to {run.out}/")
    return 0


def add_commands(sub) -> None:
    """Register this family's commands on the subparsers ``sub``."""
    c = sub.add_parser(
        "class-models", help="list the class shape models (PCA over CAD keypoints), or build them"
    )
    c.add_argument("--file", default=None, help="class-models .json to list (default: the bundled one)")
    c.add_argument("--pascal3d", default=None, help="PASCAL3D+ CAD folder with pascal3d_cad_keypoints.json")
    c.add_argument("--keypointnet", default=None, help="KeypointNet annotation file (e.g. chair.json)")
    c.add_argument("--out", default=None, help="the .json file to write when building")
    c.set_defaults(func=class_models)

    ec = sub.add_parser(
        "evaluate-classes", help="the paper's Table II rows on renders of held-out CAD models"
    )
    ec.add_argument("--renders", required=True, help="class-render folder of held-out models (--split test)")
    ec.add_argument(
        "--cad", required=True, help="PASCAL3D+ CAD folder: the PCA bases are built from its training models"
    )
    ec.add_argument("--out", required=True, help="output folder")
    ec.add_argument("--model", default=None, help="class network .onnx (default: the shipped one)")
    ec.add_argument(
        "--noise", type=float, default=0.02, help="GT keypoint noise σ, share of the box side (0.02)"
    )
    ec.add_argument("--drop", type=float, default=0.1, help="share of GT keypoints dropped (0.1)")
    ec.add_argument(
        "--outliers", type=float, default=0.1, help="share of GT keypoints moved anywhere in the box (0.1)"
    )
    ec.add_argument("--overlays", type=int, default=2, help="overlay PNGs per class (default 2)")
    ec.add_argument("--seed", type=int, default=0)
    ec.add_argument("--threads", type=int, default=None, help="ONNX Runtime threads (default: its choice)")
    ec.set_defaults(func=evaluate_classes_cmd)

    pc = sub.add_parser(
        "predict-class", help="viewpoint of an object of a known class in a box",
        description=f"The shipped class network knows: {', '.join(SHIPPED_CLASSES)}.",
    )  # fmt: skip
    pc.add_argument("image", help="image file")
    pc.add_argument("--box", required=True, help="x,y,w,h of the object in pixels")
    pc.add_argument(
        "--class", dest="cls", required=True,
        help=f"object class, one of the shipped network's: {', '.join(SHIPPED_CLASSES)}",
    )  # fmt: skip
    pc.add_argument("--K", default=None, help="intrinsics fx,fy,cx,cy: full perspective")
    pc.add_argument(
        "--planar",
        default="prior",
        choices=("prior", "residual"),
        help="a planar shape's two poses: the one in the viewpoint prior, or the lower residual",
    )
    pc.add_argument("--model", default=None, help="class network .onnx (default: the shipped one)")
    pc.add_argument("--class-models", default=None, help="class-models .json (default: the bundled one)")
    pc.add_argument("--threads", type=int, default=None, help="ONNX Runtime threads (default: its choice)")
    pc.add_argument(
        "--out", default="semkp-predict-class",
        help="folder for the overlay PNG and the pose JSON (default: semkp-predict-class)",
    )  # fmt: skip
    pc.set_defaults(func=predict_class)
