"""The ``semkp`` command line: demo, predict, evaluate, train, export.

Errors a user can cause (missing files, bad boxes, unknown objects, malformed K) end the command
with a one-line message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

import numpy as np

import semkp_rs as sk
from semkp_rs.files import asset_path
from semkp_rs.pipeline import DIST_LENGTHS


class UsageError(sk.SemkpError):
    """A command-line value that cannot be parsed."""


def _floats(text: str, n: tuple[int, ...], what: str) -> np.ndarray:
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise UsageError(f"{what} must be comma-separated numbers, got '{text}'") from None
    if len(values) not in n or not np.all(np.isfinite(values)):
        raise UsageError(f"{what} needs {' or '.join(map(str, n))} finite numbers, got '{text}'")
    return values


def _intrinsics(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    fx, fy, cx, cy = _floats(text, (4,), "--K (fx,fy,cx,cy)")
    if fx <= 0 or fy <= 0:
        raise UsageError(f"--K needs positive focal lengths, got '{text}'")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def sample_dataset() -> Path:
    """The three bundled LM-O frames (held out from the shipped network's training)."""
    return asset_path("lmo_sample")


def _print_table(summary: dict, variants=("fp", "epnp", "wp")) -> None:
    print(f"{'method':<12}{'object':<13}{'n':>3}{'rot. med °':>11}{'trans. med mm':>15}{'ADD(-S)@0.1d':>14}")
    for label in (v for v in variants if v in summary["variants"]):
        for obj, row in summary["variants"][label].items():
            tm = "—" if row["trans_median"] is None else f"{row['trans_median']:.1f}"
            add = "—" if row["add_01d"] is None else f"{100 * row['add_01d']:.0f} %"
            print(f"{label:<12}{obj:<13}{row['n']:>3}{row['rot_median']:>11.1f}{tm:>15}{add:>14}")
    print("time per object (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in summary["stage_ms"].items()))


def demo(args: argparse.Namespace) -> int:
    """The shipped network and fits on the bundled LM-O frames: overlays, poses, errors against GT."""
    from semkp_rs.evaluation import evaluate

    estimator = sk.PoseEstimator.from_files(args.model, threads=args.threads, object_detector=args.detector)
    summary = evaluate(sample_dataset(), args.out, estimator, overlays=args.overlays)
    print("With the ground-truth visible boxes:")
    _print_table(summary)
    print(f"overlays, results.csv, summary.md and error CDFs written to {args.out}/")
    if estimator.object_detector is None:
        return 0
    # The image-only path: the object detector finds the boxes.
    detected = Path(args.out) / "detected"
    summary = evaluate(sample_dataset(), detected, estimator, boxes="detect", overlays=args.overlays)
    print("\nImage only (boxes from the object detector):")
    _print_table(summary)
    row = summary["detection"]["objects"]["all"]
    print(f"detection: mean AP@0.5 {100 * row['ap50']:.1f} %, recall {100 * row['recall']:.1f} %")
    print(f"the same files, detections.json and whole-image overlays written to {detected}/")
    return 0


def _read_bgr(name: str) -> np.ndarray:
    """An image file as OpenCV reads it (BGR), or a one-line error."""
    import cv2

    path = Path(name)
    if not path.is_file():
        raise UsageError(f"image not found: {path}")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise UsageError(f"cannot read image {path} (not an image file?)")
    return bgr


def predict(args: argparse.Namespace) -> int:
    """Pose of the objects in the given boxes of one image: JSON on stdout and in --out, overlay PNGs."""
    import cv2

    from semkp_rs.viz import draw_boxes, draw_mesh, overlay, save_png

    path = Path(args.image)
    bgr = _read_bgr(args.image)
    n_box, n_obj = len(args.box or []), len(args.object or [])
    if n_box != n_obj:
        raise UsageError(f"give one --object per --box (got {n_box} boxes, {n_obj} objects)")
    boxes = [_floats(b, (4,), "--box (x,y,w,h)") for b in args.box] if n_box else None
    K = _intrinsics(args.K)
    dist = _floats(args.dist, DIST_LENGTHS, "--dist") if args.dist else None
    if dist is not None and K is None:
        raise UsageError("--dist needs --K")
    if args.score_threshold is not None and boxes is not None:
        raise UsageError("--score-threshold applies to detection, i.e. without --box")
    if args.mesh and boxes is None:
        raise UsageError("--mesh draws one object's mesh: give its --box and --object")
    estimator = sk.PoseEstimator.from_files(
        args.model, args.keypoints, threads=args.threads, object_detector=args.detector, robust=args.robust
    )
    if boxes is None and estimator.object_detector is None:
        raise UsageError("without --box, predict needs an object detector: give --detector")
    poses = estimator.estimate(
        bgr, boxes, args.object if boxes is not None else None, color="bgr", K=K, dist=dist,
        method=args.method, weighting=args.weighting, return_heatmaps=True,
        score_threshold=args.score_threshold,
    )  # fmt: skip
    out = Path(args.out)
    records = []
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    mesh = None
    if args.mesh:
        from semkp_rs.mesh import read_ply

        mesh = read_ply(args.mesh)
    written = []
    if boxes is None:
        labels = [f"{estimator.detector.objects[p.obj_id].name} {p.score:.2f}" for p in poses]
        save_png(out / f"{path.stem}_boxes.png", draw_boxes(rgb, [p.box for p in poses], labels))
        written.append(f"{path.stem}_boxes.png")
    for k, pose in enumerate(poses):
        records.append(
            {
                "object": pose.obj_id,
                "name": estimator.detector.objects[pose.obj_id].name,
                "box": pose.box.tolist(),
                "score": pose.score,
                "method": pose.method,
                "R": None if pose.R is None else pose.R.tolist(),
                "t": None if pose.t is None else pose.t.tolist(),
                "scale": pose.scale,
                "translation_2d": None if pose.translation_2d is None else pose.translation_2d.tolist(),
                "keypoints": pose.keypoints.tolist(),
                "confidences": pose.confidences.tolist(),
                "residual_px2": pose.residual,
                "converged": pose.converged,
                "status": pose.status,
                "inliers": None if pose.inliers is None else pose.inliers.tolist(),
                "failure": pose.failure,
                "timing_ms": pose.timing_ms,
            }
        )
        meshes = []
        if mesh is not None and pose.R is not None and pose.t is not None:
            meshes.append((f"{pose.method} pose", draw_mesh(rgb, *mesh, pose.R, pose.t, K)))
        panel = overlay(
            rgb, pose.box, pose.keypoints, pose.confidences, pose.heatmaps, meshes=meshes,
            title=records[-1]["name"], margin=estimator.detector.info.crop_margin,
        )  # fmt: skip
        save_png(out / f"{path.stem}_{k}_{pose.obj_id}.png", panel)
        written.append(f"{path.stem}_{k}_{pose.obj_id}.png")
    text = json.dumps(
        {"image": str(path), "K": None if K is None else K.tolist(), "objects": records}, indent=2
    )
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{path.stem}.json").write_text(text)
    print(text)
    if boxes is None and not poses:
        print(f"semkp: no object found in {path}", file=sys.stderr)
    return 0


def evaluate_cmd(args: argparse.Namespace) -> int:
    """Every BOP'19 target of a dataset: results.csv, summary.md, CDF plots, overlays."""
    from semkp_rs.evaluation import evaluate, written_outputs

    ids = _id_range(args.image_ids, "--image-ids")
    if args.detector and args.boxes != "detect":
        raise UsageError("--detector applies to --boxes detect")
    estimator = sk.PoseEstimator.from_files(
        args.model, args.keypoints, threads=args.threads, robust=args.robust,
        object_detector=args.detector if args.boxes == "detect" else None,
    )  # fmt: skip
    summary = evaluate(
        args.dataset, args.out, estimator, boxes=args.boxes, jitter=args.jitter, split=args.split,
        image_ids=ids, overlays=args.overlays, methods=tuple(args.method) if args.method else None,
    )  # fmt: skip
    _print_table(summary, ("fp", "epnp", "fp-uniform", "wp"))
    if "detection" in summary:
        row = summary["detection"]["objects"]["all"]
        print(f"detection: mean AP@0.5 {100 * row['ap50']:.1f} %, recall {100 * row['recall']:.1f} %")
    print(f"{', '.join(written_outputs(args.out))} written to {args.out}/")
    return 0


def _robust_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--robust", action=argparse.BooleanOptionalAction, default=True,
        help="robust loss that drops wrong keypoints (default: on; --no-robust for least squares)",
    )  # fmt: skip


def _pair(text: str, what: str, sep: str = ":") -> tuple[float, float]:
    """Two numbers written ``a<sep>b`` (``lo:hi``, ``WxH``)."""
    a, b = _floats(text.replace(sep, ","), (2,), what)
    return float(a), float(b)


def _id_range(text: str | None, what: str) -> tuple[int, int] | None:
    if not text:
        return None
    lo, hi = _pair(text, f"{what} (lo:hi)")
    if lo != int(lo) or hi != int(hi) or lo < 0 or lo > hi:
        raise UsageError(f"{what} must be integers lo:hi with 0 <= lo <= hi, got '{text}'")
    return int(lo), int(hi)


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
        cfg.K = _intrinsics(args.K).tolist()
    # Ranges (size, depths, elevations, shares) are checked once, by write_dataset.
    if args.size:
        w, h = _pair(args.size, "--size (WxH)", sep="x")
        if w != int(w) or h != int(h) or w < 1 or h < 1:
            raise UsageError(f"--size needs two positive integers WxH, got '{args.size}'")
        cfg.width, cfg.height = int(w), int(h)
    if args.depth:
        cfg.depth_range = _pair(args.depth, "--depth (near:far)")
    cfg.views = args.views
    if args.elevation and args.views != "upper":
        raise UsageError("--elevation applies to --views upper")
    if args.elevation:
        cfg.elevation_deg = _pair(args.elevation, "--elevation (lo:hi degrees)")
    cfg.background_photo_prob = args.photo_prob
    cfg.real_background_prob = args.real_background_prob
    objects = None
    if args.objects:
        ids = _floats(args.objects, tuple(range(1, 1000)), "--objects")
        if np.any(ids != np.round(ids)) or np.any(ids < 0):
            raise UsageError(f"--objects needs non-negative integer ids, got '{args.objects}'")
        objects = [int(o) for o in ids]
    write_dataset(
        args.out, models, keypoints, args.frames, cfg, backgrounds=args.backgrounds,
        real_dataset=args.real_backgrounds, real_image_ids=_id_range(args.real_image_ids, "--real-image-ids"),
        object_ids=objects, workers=args.workers, seed=args.seed,
    )  # fmt: skip
    print(f"wrote {args.frames} frames to {args.out}/train (BOP format)")
    return 0


def _training_module(name: str, what: str):
    """``semkp_rs.training.<name>``, or a one-line error when the ``train`` extra is missing."""
    try:
        return importlib.import_module(f"semkp_rs.training.{name}")
    except ImportError as exc:
        raise sk.SemkpError(f"{what} needs PyTorch and onnx: pip install 'semkp[train]' ({exc})") from None


def train(args: argparse.Namespace) -> int:
    """Train the keypoint network on a BOP-format dataset (needs the ``train`` extra)."""
    loop = _training_module("loop", "training")
    mix = None
    if args.mix is not None:
        mix = [float(w) for w in _floats(args.mix, (len(args.dataset),), "--mix")]
    cfg = loop.TrainConfig(
        dataset=args.dataset,
        out=args.out,
        split=args.split,
        mix=mix,
        val_dataset=args.val_dataset,
        init=args.init,
        val_fraction=args.val_fraction,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        foreground_weight=args.foreground_weight,
        val_every=args.val_every,
        seed=args.seed,
        threads=args.threads,
        device=args.device,
        **_arch_options(args),
    )
    result = loop.train(cfg, resume=args.resume)
    if result["val"]:
        print(f"validation PCK@0.1 {result['val']['pck']:.3f}, mean error {result['val']['px_error']:.2f} px")
    return 0


def export(args: argparse.Namespace) -> int:
    """Export a checkpoint to a self-describing ONNX file (needs the ``train`` extra)."""
    exporter = _training_module("export", "export")
    if not Path(args.checkpoint).is_file():
        raise UsageError(f"checkpoint not found: {args.checkpoint}")
    diff = exporter.export_onnx(args.checkpoint, args.out)
    print(f"wrote {args.out} (max |ONNX Runtime − PyTorch| on heatmaps: {diff:.2e})")
    return 0


def train_detector(args: argparse.Namespace) -> int:
    """Train the object detector on BOP-format datasets (needs the ``train`` extra)."""
    loop = _training_module("detector_loop", "detector training")
    n = len(args.dataset)
    mix = [float(w) for w in _floats(args.mix, (n,), "--mix")] if args.mix is not None else None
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
        steps=args.steps, batch_size=args.batch_size, lr=args.lr, val_every=args.val_every, seed=args.seed,
        threads=args.threads, device=args.device,
    )  # fmt: skip
    result = loop.train_detector(cfg, resume=args.resume)
    if result["val"]:
        print(f"validation mean AP@0.5 {100 * result['val']['map50']:.1f} %")
    return 0


def export_detector(args: argparse.Namespace) -> int:
    """Export a detector checkpoint to a self-describing ONNX file (needs the ``train`` extra)."""
    loop = _training_module("detector_loop", "export")
    if not Path(args.checkpoint).is_file():
        raise UsageError(f"checkpoint not found: {args.checkpoint}")
    diff = loop.export_detector(args.checkpoint, args.out, score_threshold=args.score_threshold)
    print(f"wrote {args.out} (max |ONNX Runtime − PyTorch| on heatmaps: {diff:.2e})")
    return 0


def class_models(args: argparse.Namespace) -> int:
    """List the bundled (or a file's) class shape models, or build them from CAD keypoints."""
    from semkp_rs import class_models as cm

    if args.pascal3d is None and args.keypointnet is None:
        if args.out:
            raise UsageError("--out needs --pascal3d and/or --keypointnet to build from")
        models = cm.load_class_models(args.file)
        print("\n".join(cm.describe(models)))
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


def render_classes(args: argparse.Namespace) -> int:
    """Render CAD models of object classes, one per image (needs semkp[render])."""
    from semkp_rs.render.class_renders import ClassRenderConfig, write_class_renders

    classes = [c.strip() for c in args.classes.split(",") if c.strip()] if args.classes else None
    cfg = ClassRenderConfig()
    if args.size is not None:
        cfg.size = args.size
    if args.elevation:
        cfg.elevation_deg = _pair(args.elevation, "--elevation (lo:hi degrees)")
    rs = write_class_renders(
        args.out, args.cad, args.per_model, cfg, classes=classes, split=args.split,
        backgrounds=args.backgrounds, workers=args.workers, seed=args.seed,
    )  # fmt: skip
    models = sum(len(e["models"]) for e in rs.classes.values())
    print(f"wrote {len(rs.renders)} images of {models} CAD models ({len(rs.classes)} classes) to {args.out}")
    return 0


def train_classes(args: argparse.Namespace) -> int:
    """Train the class-level keypoint network on class renders (needs the ``train`` extra)."""
    loop = _training_module("class_loop", "training")
    cfg = loop.ClassTrainConfig(
        renders=args.renders, out=args.out, val_fraction=args.val_fraction, steps=args.steps,
        batch_size=args.batch_size, lr=args.lr, val_every=args.val_every, seed=args.seed,
        threads=args.threads, device=args.device, init=args.init, **_arch_options(args),
    )  # fmt: skip
    result = loop.train_classes(cfg, resume=args.resume)
    if result["val"]:
        print(f"validation PCK@0.1 {result['val']['pck']:.3f}, mean error {result['val']['px_error']:.2f} px")
    return 0


def evaluate_classes_cmd(args: argparse.Namespace) -> int:
    """The paper's Table II rows on renders of held-out CAD models."""
    from semkp_rs.class_benchmark import KeypointCorruption, evaluate_classes, format_table

    summary = evaluate_classes(
        args.renders, args.model, args.cad, args.out,
        KeypointCorruption(args.noise, args.drop, args.outliers),
        overlays_per_class=args.overlays, seed=args.seed, threads=args.threads,
    )  # fmt: skip
    print(format_table(summary), end="")
    print(f"wrote {args.out}/class_benchmark.json, table.md, rotation_cdf.png, overlays/")
    return 0


def predict_class(args: argparse.Namespace) -> int:
    """The viewpoint of an object of a known class in a box of one image."""
    from semkp_rs.class_pose import ClassPoseEstimator
    from semkp_rs.viz import save_png

    box = _floats(args.box, (4,), "--box x,y,w,h")
    image = _read_bgr(args.image)[..., ::-1]
    K = _intrinsics(args.K)
    est = ClassPoseEstimator(args.model, args.class_models, threads=args.threads)
    pose = est.estimate(image, box, args.cls, K, planar=args.planar, return_heatmaps=True)
    a, e, th = pose.viewpoint
    print(
        f"{pose.cls}: azimuth {a:.1f}°, elevation {e:.1f}°, in-plane {th:.1f}° "
        f"({pose.method}, {pose.status}, residual {pose.residual:.3g})"
    )
    if args.out:
        from semkp_rs.viz import overlay

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        png = overlay(image, box, pose.keypoints, pose.confidences, pose.heatmaps, title=pose.cls,
                      margin=est.detector.info.crop_margin)  # fmt: skip
        save_png(out / f"{Path(args.image).stem}_{pose.cls}.png", png)
        result = {"class": pose.cls, "viewpoint_deg": list(pose.viewpoint), "R": pose.R.tolist(),
                  "method": pose.method, "status": pose.status, "coeffs": pose.coeffs.tolist()}  # fmt: skip
        (out / f"{Path(args.image).stem}_{pose.cls}.json").write_text(json.dumps(result, indent=1))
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


def _model_args(p: argparse.ArgumentParser, keypoints: bool = True) -> None:
    p.add_argument("--model", default=None, help="keypoint network .onnx (default: the shipped LM-O model)")
    if keypoints:
        p.add_argument("--keypoints", default=None, help="kpts3d.json of the objects (default: LM-O's)")
    p.add_argument("--threads", type=int, default=None, help="ONNX Runtime threads (default: its choice)")


def _detector_args(p: argparse.ArgumentParser, threshold: bool = False) -> None:
    p.add_argument(
        "--detector",
        default=None,
        help="object detector .onnx (default with the shipped model: the shipped one)",
    )
    if threshold:
        p.add_argument(
            "--score-threshold", type=float, default=None, help="detection score (default: the detector's)"
        )


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors as one line (exit 2), as every other error of the CLI."""

    def error(self, message: str):  # noqa: D102 - argparse's hook
        self.exit(2, f"semkp: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="semkp", description="6-DoF object pose from semantic keypoints.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    d = sub.add_parser("demo", help="run the shipped model on bundled LM-O frames; overlays and errors vs GT")
    d.add_argument("--out", default="semkp-demo", help="output folder (default: semkp-demo)")
    d.add_argument("--overlays", type=int, default=22, help="overlay PNGs to write (default: all 22)")
    _model_args(d, keypoints=False)
    _detector_args(d)
    d.set_defaults(func=demo)

    p = sub.add_parser(
        "predict", help="pose of the objects in one image (detected, or in given boxes): JSON and PNGs"
    )
    p.add_argument("image", help="image file (any format OpenCV reads)")
    p.add_argument(
        "--box", action="append", help="x,y,w,h in pixels (repeat for more boxes; default: detect them)"
    )
    p.add_argument("--object", action="append", type=int, help="object id of each --box")
    _detector_args(p, threshold=True)
    p.add_argument("--K", default=None, help="intrinsics fx,fy,cx,cy (full perspective and metric t)")
    p.add_argument(
        "--dist",
        default=None,
        help="OpenCV distortion: 4, 5, 8, 12 or 14 values k1,k2,p1,p2[,k3,…] (needs --K)",
    )
    p.add_argument("--method", choices=["fp", "wp", "epnp"], default=None, help="default: fp with K, else wp")
    p.add_argument("--weighting", choices=["confidence", "uniform"], default="confidence")
    _robust_flag(p)
    p.add_argument("--mesh", default=None, help="PLY mesh of the object to draw with the pose")
    p.add_argument("--out", default="semkp-predict", help="output folder (default: semkp-predict)")
    _model_args(p)
    p.set_defaults(func=predict)

    e = sub.add_parser("evaluate", help="evaluate on a BOP-format dataset: results.csv, summary.md, plots")
    e.add_argument("--dataset", required=True, help="BOP dataset folder with kpts3d.json at its root")
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument(
        "--boxes",
        default="visib",
        help="visib (GT visible-part boxes, default), obj (GT full boxes), detect (the object "
        "detector's, scored by AP too) or a BOP detections JSON file",
    )
    _detector_args(e)
    e.add_argument("--jitter", type=float, default=0.0, help="box noise σ as a fraction of the box size")
    _robust_flag(e)
    e.add_argument("--split", default=None, help="split folder (default: the dataset's only one)")
    e.add_argument("--image-ids", default=None, help="only image ids lo:hi (inclusive)")
    e.add_argument("--overlays", type=int, default=8, help="overlay PNGs to write (default 8)")
    e.add_argument(
        "--method",
        action="append",
        choices=["fp", "wp", "epnp", "fp-uniform"],
        help="evaluate only this fit variant (repeatable; default: all four, one network pass)",
    )
    _model_args(e)
    e.set_defaults(func=evaluate_cmd)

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
    r.add_argument("--workers", type=int, default=2, help="render processes (default 2)")
    r.add_argument("--seed", type=int, default=0)
    r.set_defaults(func=render)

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
    t.add_argument("--steps", type=int, default=4000, help="optimiser steps (default 4000)")
    t.add_argument("--batch-size", type=int, default=16)
    t.add_argument("--lr", type=float, default=1e-3, help="peak Adam learning rate (cosine decay)")
    t.add_argument(
        "--foreground-weight",
        type=float,
        default=20.0,
        help="α of the per-pixel L2 weight 1 + α·target (0: plain mean squared error; default 20)",
    )
    t.add_argument("--val-every", type=int, default=500, help="validate and checkpoint every N steps")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    t.add_argument("--device", default=None, help="cpu, cuda, … (default: CUDA when present)")
    t.add_argument("--resume", default=None, help="checkpoint to resume from (its step and optimiser)")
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
    td.add_argument("--steps", type=int, default=4800, help="optimiser steps (default 4800)")
    td.add_argument("--batch-size", type=int, default=16)
    td.add_argument("--lr", type=float, default=1e-3, help="peak AdamW learning rate (cosine decay)")
    td.add_argument("--val-every", type=int, default=400, help="validate and checkpoint every N steps")
    td.add_argument("--seed", type=int, default=0)
    td.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    td.add_argument("--device", default=None, help="cpu, cuda, … (default: CUDA when present)")
    td.add_argument("--resume", default=None, help="checkpoint to resume from")
    td.set_defaults(func=train_detector)

    xd = sub.add_parser("export-detector", help="export a detector checkpoint to ONNX (needs semkp[train])")
    xd.add_argument("checkpoint", help="a last.pt written by semkp train-detector")
    xd.add_argument("out", help="the .onnx file to write")
    xd.add_argument(
        "--score-threshold", type=float, default=None, help="operating detection score stored in the file"
    )
    xd.set_defaults(func=export_detector)

    c = sub.add_parser(
        "class-models", help="list the class shape models (PCA over CAD keypoints), or build them"
    )
    c.add_argument("--file", default=None, help="class-models .json to list (default: the bundled one)")
    c.add_argument("--pascal3d", default=None, help="PASCAL3D+ CAD folder with pascal3d_cad_keypoints.json")
    c.add_argument("--keypointnet", default=None, help="KeypointNet annotation file (e.g. chair.json)")
    c.add_argument("--out", default=None, help="the .json file to write when building")
    c.set_defaults(func=class_models)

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
    rc.add_argument("--workers", type=int, default=2, help="render processes (default 2)")
    rc.add_argument("--seed", type=int, default=0)
    rc.set_defaults(func=render_classes)

    tc = sub.add_parser("train-classes", help="train the class-level keypoint network (needs semkp[train])")
    tc.add_argument("--renders", action="append", required=True, help="class-render folder (repeat to mix)")
    tc.add_argument("--out", required=True, help="folder for checkpoints (last.pt) and history.json")
    tc.add_argument(
        "--val-fraction", type=float, default=0.03, help="last share of each folder's images held out"
    )
    tc.add_argument("--init", default=None, help="checkpoint whose weights start the run (fine-tuning)")
    _arch_args(tc)
    tc.add_argument("--steps", type=int, default=12000, help="optimiser steps (default 12000)")
    tc.add_argument("--batch-size", type=int, default=16)
    tc.add_argument("--lr", type=float, default=1e-3, help="peak Adam learning rate (cosine decay)")
    tc.add_argument("--val-every", type=int, default=1000, help="validate and checkpoint every N steps")
    tc.add_argument("--seed", type=int, default=0)
    tc.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    tc.add_argument("--device", default=None, help="cpu, cuda, … (default: CUDA when present)")
    tc.add_argument("--resume", default=None, help="checkpoint to resume from")
    tc.set_defaults(func=train_classes)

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

    pc = sub.add_parser("predict-class", help="viewpoint of an object of a known class in a box")
    pc.add_argument("image", help="image file")
    pc.add_argument("--box", required=True, help="x,y,w,h of the object in pixels")
    pc.add_argument("--class", dest="cls", required=True, help="object class, e.g. car")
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
    pc.add_argument("--out", default=None, help="folder for the overlay PNG and the pose JSON")
    pc.set_defaults(func=predict_class)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (sk.SemkpError, OSError) as exc:
        print(f"semkp: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("semkp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
