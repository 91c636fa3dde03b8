"""Known objects: ``semkp demo``, ``semkp predict``, ``semkp evaluate``."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

import semkp_rs as sk
from semkp_rs.cli.batch import add_batch_args
from semkp_rs.cli.common import (
    UsageError,
    add_engine_args,
    check_address,
    parse_floats,
    parse_id_range,
    parse_intrinsics,
    parse_object_ids,
    sample_dataset,
)
from semkp_rs.cli.options import add_config_args, config_from_args
from semkp_rs.estimator_config import EstimatorConfig
from semkp_rs.files import read_image
from semkp_rs.pipeline import DIST_LENGTHS

#: The estimator settings a command fixes per call rather than per estimator: ``evaluate`` runs
#: every fit variant (its own ``--method`` picks some), ``calibrate-score`` the full-perspective
#: fit with confidence weights.
PER_CALL = ("method", "weighting", "score_threshold")
#: ``demo`` runs the shipped keypoints with the default fits: only the files and threads vary.
DEMO_FIXED = ("keypoints", "robust", "hypotheses", "second_look", *PER_CALL)


def _print_table(summary: dict, variants=("fp", "epnp", "wp")) -> None:
    print(f"{'method':<12}{'object':<13}{'n':>3}{'rot. med °':>11}{'trans. med mm':>15}{'ADD(-S)@0.1d':>14}")
    for label in (v for v in variants if v in summary["variants"]):
        for obj, row in summary["variants"][label].items():
            tm = "—" if row["trans_median"] is None else f"{row['trans_median']:.1f}"
            add = "—" if row["add_01d"] is None else f"{100 * row['add_01d']:.0f} %"
            print(f"{label:<12}{obj:<13}{row['n']:>3}{row['rot_median']:>11.1f}{tm:>15}{add:>14}")
    print("time per object (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in summary["stage_ms"].items()))


#: What each fit variant in a table is (the legend prints those shown).
VARIANT_LEGEND = {
    "fp": "fp = full perspective fit with K",
    "wp": "wp = weak perspective without K (rotation only, no metric translation)",
    "epnp": "epnp = argmax keypoints + OpenCV EPnP baseline",
    "fp-uniform": "fp-uniform = fp with uniform keypoint weights",
}


def _legend(variants, symmetric: list[str]) -> str:
    """One line saying what the table's methods and its ADD(-S)@0.1d column are."""
    closest = f" (closest-point for the symmetric {' and '.join(symmetric)})" if symmetric else ""
    add = (
        f"ADD(-S)@0.1d = share of poses whose mean model-point distance{closest} is under 10 % of the "
        "object's diameter"
    )
    return "legend: " + "; ".join([*(VARIANT_LEGEND[v] for v in variants if v in VARIANT_LEGEND), add])


def _baseline_comment(summary: dict, fit: str = "fp", baseline: str = "epnp") -> list[str]:
    """Where the baseline beats the fit in ``summary``, per object and over all, on each column of
    the table, as printed (rounded as the table rounds): lines computed from the numbers measured."""
    table_fit, table_base = summary["variants"].get(fit), summary["variants"].get(baseline)
    if table_fit is None or table_base is None:
        return []
    columns = (  # name, value as printed, higher is better, unit
        ("ADD(-S)@0.1d", lambda r: None if r["add_01d"] is None else round(100 * r["add_01d"]), True, " %"),
        ("median rotation error", lambda r: round(r["rot_median"], 1), False, "°"),
        ("median translation error", lambda r: _rounded(r["trans_median"]), False, " mm"),
    )
    objects = [o for o in table_fit if o in table_base]
    lines = []
    for name, value, higher, unit in columns:
        wins = []
        for obj in objects:
            f, b = value(table_fit[obj]), value(table_base[obj])
            if f is not None and b is not None and (b > f if higher else b < f):
                wins.append(f"{'all objects' if obj == 'all' else obj} ({b}{unit} vs {f}{unit})")
        if wins:
            lines.append(f"{baseline} beats {fit} on {name} for: {', '.join(wins)}")
        else:
            lines.append(f"{fit} is at least as good as {baseline} on {name} for every object and over all")
    counts = [table_fit[o]["n"] for o in objects if o != "all" and table_fit[o]["n"] > 0]
    if counts:
        few = f"{min(counts)}" if min(counts) == max(counts) else f"{min(counts)}–{max(counts)}"
        points = {round(100 / n) for n in (min(counts), max(counts))}
        lines.append(
            f"(n = {few} poses per object: one pose moves an object's ADD(-S) by "
            f"{'–'.join(map(str, sorted(points)))} percentage points)"
        )
    return lines


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 1)


def _demo_frames(estimator: sk.PoseEstimator) -> tuple[str, list[str]]:
    """The bundled frames the demo scores (those with a target of the estimator's objects), in
    words, and the names of its symmetric objects."""
    from semkp_rs.datasets.bop import BopDataset

    ds = BopDataset(sample_dataset(), targets_only=True)
    targets = [i for i in ds.instances if i.obj_id in estimator.objects]
    frames: dict[int, set[int]] = {}
    for inst in targets:
        frames.setdefault(inst.scene_id, set()).add(inst.im_id)
    scenes = "; ".join(
        f"scene {scene}, images {', '.join(map(str, sorted(ims)))}" for scene, ims in sorted(frames.items())
    )
    names = {o: m.name for o, m in estimator.detector.objects.items()}
    symmetric = [names.get(o, str(o)) for o in sorted({i.obj_id for i in targets}) if ds.symmetries.get(o)]
    then = ", then with the object detector's boxes" if estimator.object_detector is not None else ""
    text = (
        f"frames: LM-O test {scenes} ({len(targets)} object instances), held out from the shipped networks' "
        f"training (ids < 750); first with the ground-truth boxes{then}"
    )
    return text, symmetric


def demo(args: argparse.Namespace) -> int:
    """The shipped network and fits on the bundled LM-O frames: overlays, poses, errors against GT."""
    from semkp_rs.evaluation import evaluate

    estimator = sk.PoseEstimator.from_config(config_from_args(EstimatorConfig, args))
    frames, symmetric = _demo_frames(estimator)
    summary = evaluate(sample_dataset(), args.out, estimator, overlays=args.overlays)
    print(frames)
    print(_legend(("fp", "epnp", "wp"), symmetric))
    print("\nWith the ground-truth visible boxes:")
    _print_table(summary)
    print("\n".join(_baseline_comment(summary)))
    print(f"overlays, results.csv, summary.md and error CDFs written to {args.out}/")
    if estimator.object_detector is None:
        return 0
    # The image-only path: the object detector finds the boxes.
    detected = Path(args.out) / "detected"
    summary = evaluate(sample_dataset(), detected, estimator, boxes="detect", overlays=args.overlays)
    print("\nImage only (boxes from the object detector):")
    _print_table(summary)
    print("\n".join(_baseline_comment(summary)))
    row = summary["detection"]["objects"]["all"]
    print(f"detection: mean AP@0.5 {100 * row['ap50']:.1f} %, recall {100 * row['recall']:.1f} %")
    print(f"the same files, detections.json and whole-image overlays written to {detected}/")
    return 0


def predict(args: argparse.Namespace) -> int:
    """Pose of the objects in the given boxes of one image (or of every object detected): the
    poses drawn, a table on stdout, the JSON in --out (and on stdout with --json -). Several
    images, a folder, a glob or --dataset: a batch job (:mod:`semkp_rs.cli.batch`)."""
    from semkp_rs.cli.batch import is_batch, predict_batch

    if is_batch(args):
        return predict_batch(args)
    if args.overlays:
        raise UsageError("--overlays applies to batch jobs (one image is always drawn)")
    path = Path(args.images[0])
    bgr = read_image(path)
    n_box, n_obj = len(args.box or []), len(args.object or [])
    if n_box != n_obj:
        raise UsageError(f"give one --object per --box (got {n_box} boxes, {n_obj} objects)")
    boxes = [parse_floats(b, (4,), "--box (x,y,w,h)") for b in args.box] if n_box else None
    K = parse_intrinsics(args.K)
    dist = parse_floats(args.dist, DIST_LENGTHS, "--dist") if args.dist else None
    if dist is not None and K is None:
        raise UsageError("--dist needs --K")
    if args.score_threshold is not None and boxes is not None:
        raise UsageError("--score-threshold applies to detection, i.e. without --box")
    if args.json not in (None, "-"):
        raise UsageError(
            f"--json takes '-' (the JSON on stdout; the file is always in --out), not {args.json!r}"
        )
    estimator = sk.PoseEstimator.from_config(config_from_args(EstimatorConfig, args))
    if boxes is None and estimator.object_detector is None:
        raise UsageError("without --box, predict needs an object detector: give --detector")
    from semkp_rs import predict_outputs as po

    names = {o: e.name for o, e in estimator.objects.items()}
    objects = parse_object_ids(args.object, names)
    mesh_files = po.resolve_meshes(args.mesh, names, objects, shipped=args.keypoints is None)
    run = po.RunFiles(Path(args.out), f"{path.stem}.json", po.PREDICT_COMMAND, image=str(path))
    run.previous()  # a foreign file of the JSON's name is refused before any work
    poses = estimator.estimate(
        bgr, boxes, objects if boxes is not None else None, color="bgr", K=K, dist=dist,
        method=args.method, weighting=args.weighting, return_heatmaps=True,
        score_threshold=args.score_threshold,
    )  # fmt: skip
    _write_predictions(args, path, bgr, K, estimator, poses, run, mesh_files, boxes is None)
    return 0


def _write_predictions(args, path: Path, bgr, K, estimator, poses, run, mesh_files, detected: bool) -> None:
    """predict's outputs: every pose drawn on the image and per object, the JSON, the table."""
    import cv2

    from semkp_rs import predict_outputs as po
    from semkp_rs.viz import draw_boxes, method_colour, overlay

    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    names = {o: e.name for o, e in estimator.objects.items()}
    meshes = po.load_meshes({o: f for o, f in mesh_files.items() if o in {p.obj_id for p in poses}})
    records = [p.record(names[p.obj_id]) for p in poses]
    images, scene = {}, rgb
    for k, pose in enumerate(poses):
        colour = method_colour(pose.method)
        points = estimator.objects[pose.obj_id].keypoints_3d
        scene = po.draw_pose(scene, pose, meshes.get(pose.obj_id), points, K, colour)
        drawn = po.draw_pose(rgb, pose, meshes.get(pose.obj_id), points, K, colour, thickness=1)
        what = "mesh" if pose.obj_id in meshes else "3D box"
        label = f"{pose.method.value} pose, {what}" + ("" if K is not None else " (no K: orthographic)")
        if pose.pose is None:
            label = "fit failed: no pose"
        images[f"{path.stem}_{k}_{pose.obj_id}.png"] = overlay(
            rgb, pose.crop, pose.keypoints, pose.confidences, pose.heatmaps, meshes=[(label, drawn)],
            title=names[pose.obj_id],
        )  # fmt: skip
    labels = [names[p.obj_id] + ("" if p.pose_score is None else f" {p.pose_score:.2f}") for p in poses]
    images = {f"{path.stem}_poses.png": draw_boxes(scene, [p.box for p in poses], labels), **images}
    data = {"image": str(path), "K": K, "objects": records}
    written = run.write(data, images)
    # With --json -, stdout is the JSON alone (for a pipe); the table goes to stderr.
    table_to = sys.stderr if args.json == "-" else sys.stdout
    if args.json == "-":
        print(po.dumps({"command": po.PREDICT_COMMAND, **data, "files": written[1:]}))
    units = "mm" if args.keypoints is None else "model units"
    if poses:
        print("\n".join(po.pose_table(records, K is not None, units)), file=table_to)
    if K is None and poses:
        print(
            "no --K: weak perspective, R as seen along each object's viewing ray, drawn orthographically;\n"
            "translation needs K: give --K fx,fy,cx,cy",
            file=table_to,
        )
    if detected and not poses:
        print(f"semkp: no object found in {path}", file=sys.stderr)
    panels = f" and {len(poses)} object panels {path.stem}_<k>_<object>.png" if poses else ""
    print(f"wrote {written[0]}, {written[1]}{panels} to {run.out}/", file=table_to)


def evaluate_cmd(args: argparse.Namespace) -> int:
    """Every BOP'19 target of a dataset: results.csv, summary.md, CDF plots, overlays."""
    from semkp_rs.evaluation.instances import LAYOUT, evaluate
    from semkp_rs.evaluation.report import Report

    ids = parse_id_range(args.image_ids, "--image-ids")
    if args.detector and args.boxes != "detect":
        raise UsageError("--detector applies to --boxes detect")
    check_address(args)
    if args.engine == "ray" and args.threads is not None:
        raise UsageError(
            "--threads sets this machine's ONNX Runtime threads; on Ray each actor has one CPU and one thread"
        )
    detector = args.detector if args.boxes == "detect" else None
    config = config_from_args(EstimatorConfig, args, detector=detector)
    estimator = sk.PoseEstimator.from_config(config)
    spec = config.resolved()  # Ray's actors set their own threads
    summary = evaluate(
        args.dataset, args.out, estimator, boxes=args.boxes, jitter=args.jitter, split=args.split,
        image_ids=ids, overlays=args.overlays, methods=tuple(args.method) if args.method else None,
        keypoints=args.keypoints, engine=args.engine, address=args.address, spec=spec,
    )  # fmt: skip
    _print_table(summary, ("fp", "epnp", "fp-uniform", "wp"))
    if "detection" in summary:
        row = summary["detection"]["objects"]["all"]
        print(f"detection: mean AP@0.5 {100 * row['ap50']:.1f} %, recall {100 * row['recall']:.1f} %")
    print(Report(args.out, LAYOUT).describe())
    return 0


def calibrate_score(args: argparse.Namespace) -> int:
    """Fit the pose score's calibration on a BOP dataset's frames and write a copy of the network
    that carries it."""
    from semkp_rs import score_calibration as sc
    from semkp_rs.detector import default_model_path

    ids = parse_id_range(args.image_ids, "--image-ids")
    sources = tuple(s.strip() for s in args.boxes.split(","))
    if not sources or any(s not in sc.BOX_SOURCES for s in sources) or len(set(sources)) != len(sources):
        raise UsageError(
            f"--boxes takes some of {','.join(sc.BOX_SOURCES)} separated by commas, got '{args.boxes}'"
        )
    out = Path(args.out)
    if out.suffix != ".onnx" or out.is_dir():
        raise UsageError(f"--out names the calibrated network file (.onnx), got '{args.out}'")
    if args.detector and "detect" not in sources:
        raise UsageError("--detector applies to --boxes with detect")
    try:  # writing the calibrated file needs onnx: say so before posing every frame
        import onnx  # noqa: F401
    except ImportError:
        raise sk.SemkpError(
            "calibrate-score writes a network file, which needs onnx: pip install 'semkp[train]'"
        ) from None
    model = Path(args.model) if args.model else default_model_path()
    boxes_from = args.detector if "detect" in sources else None
    estimator = sk.PoseEstimator.from_config(config_from_args(EstimatorConfig, args, detector=boxes_from))
    frames = "all frames" if ids is None else f"frames {ids[0]}-{ids[1]}"
    detector = estimator.detector  # the keypoint network, whose metadata the calibration goes into
    was = detector.info.keypoint_scale
    if args.keypoint_scale != "keep":
        scale = None
        if args.keypoint_scale == "fit":
            ratios = sc.measure_spread(args.dataset, detector, image_ids=ids)
            on = f"{Path(args.dataset).name} {frames}, visible boxes, {len(ratios)} keypoint sets"
            scale = sc.keypoint_scale(ratios, was, on)
            print(
                f"keypoint scale {scale.factor:.4f} (was {was.factor if was else 1.0:.4f}; median spread "
                f"ratio {np.median(ratios):.4f} on {on})"
            )
        # The poses the pose score is fitted on are those of the scaled keypoints.
        detector.info = replace(detector.info, keypoint_scale=scale)
    data = sc.collect(args.dataset, estimator, boxes=sources, image_ids=ids)
    what = (
        f"{Path(args.dataset).name} {frames}, boxes {','.join(sources)}, fp with {args.hypotheses} pose "
        f"hypotheses{', second look' if args.second_look else ''}, {len(data.correct)} poses, "
        f"{100 * data.correct.mean():.0f} % right"
    )
    calibration = sc.calibrate(data, what)
    scores = [calibration.probability(f, o) for f, o in zip(data.features, data.obj_ids)]
    written = sc.write_calibrated_model(model, out, calibration, detector.info.keypoint_scale)
    print(f"calibrated on {what}")
    print(f"ROC AUC on those poses (in-sample): {sc.roc_auc(scores, data.correct):.3f}; "
          f"of the heatmap score alone: {sc.roc_auc(data.features[:, 0], data.correct):.3f}")  # fmt: skip
    print(f"wrote {written}")
    return 0


def add_commands(sub) -> None:
    """Register this family's commands on the subparsers ``sub``."""
    d = sub.add_parser("demo", help="run the shipped model on bundled LM-O frames; overlays and errors vs GT")
    d.add_argument("--out", default="semkp-demo", help="output folder (default: semkp-demo)")
    d.add_argument("--overlays", type=int, default=22, help="overlay PNGs to write (default: all 22)")
    add_config_args(d, EstimatorConfig, exclude=DEMO_FIXED)
    d.set_defaults(func=demo)

    p = sub.add_parser(
        "predict", help="pose of the objects in one image (detected, or in given boxes): JSON and PNGs"
    )
    p.add_argument(
        "images", nargs="*",
        help="image file (any format OpenCV reads); several, a folder or a glob: a batch job",
    )  # fmt: skip
    p.add_argument(
        "--box", action="append", help="x,y,w,h in pixels (repeat for more boxes; default: detect them)"
    )
    p.add_argument(
        "--object",
        action="append",
        help="object of each --box: its id or name (the shipped model: 1 ape, 5 can, 6 cat, 8 driller, "
        "9 duck, 10 eggbox, 11 glue, 12 holepuncher)",
    )
    p.add_argument("--K", default=None, help="intrinsics fx,fy,cx,cy (full perspective and metric t)")
    p.add_argument(
        "--dist",
        default=None,
        help="OpenCV distortion: 4, 5, 8, 12 or 14 values k1,k2,p1,p2[,k3,…] (needs --K)",
    )
    p.add_argument(
        "--mesh", action="append", default=None,
        help="mesh to draw the pose with: a folder of obj_NNNNNN.ply, ID=M.ply or NAME=M.ply, or M.ply "
        "for the --object (repeatable; default: the shipped LM-O meshes; else the model's 3D box)",
    )  # fmt: skip
    p.add_argument(
        "--out", default="semkp-predict",
        help="output folder (default: semkp-predict); a rerun on the same image replaces its files",
    )  # fmt: skip
    p.add_argument("--json", default=None, help="'-': also print the JSON on stdout (the table to stderr)")
    add_batch_args(p)
    add_config_args(p, EstimatorConfig)
    p.set_defaults(func=predict)

    e = sub.add_parser("evaluate", help="evaluate on a BOP-format dataset: results.csv, summary.md, plots")
    e.add_argument(
        "--dataset",
        required=True,
        help="BOP dataset folder: LM-O as BOP ships it (docs/evaluation.md), or any with kpts3d.json "
        "at its root or --keypoints",
    )
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument(
        "--boxes",
        default="visib",
        help="visib (GT visible-part boxes, default), obj (GT full boxes), detect (the object "
        "detector's, scored by AP too) or a BOP detections JSON file",
    )
    e.add_argument("--jitter", type=float, default=0.0, help="box noise σ as a fraction of the box size")
    e.add_argument("--split", default=None, help="split folder (default: the dataset's only one)")
    e.add_argument("--image-ids", default=None, help="only image ids lo:hi (inclusive)")
    e.add_argument("--overlays", type=int, default=8, help="overlay PNGs to write (default 8)")
    e.add_argument(
        "--method",
        action="append",
        choices=["fp", "wp", "epnp", "fp-uniform"],
        help="evaluate only this fit variant (repeatable; default: all four, one network pass)",
    )
    add_engine_args(e, "the network passes on a Ray cluster's actors; the same figures")
    add_config_args(e, EstimatorConfig, exclude=PER_CALL)
    e.set_defaults(func=evaluate_cmd)

    c = sub.add_parser(
        "calibrate-score",
        help="calibrate the pose score on a BOP dataset: a copy of the network that carries it",
    )
    c.add_argument("--dataset", required=True, help="BOP dataset folder (as for evaluate)")
    c.add_argument("--out", required=True, help="the calibrated network file to write (.onnx)")
    c.add_argument(
        "--boxes", default="visib,detect",
        help="box sources, comma-separated: visib (GT visible-part boxes), detect (the object detector's); "
        "default both",
    )  # fmt: skip
    c.add_argument(
        "--image-ids", default=None,
        help="only image ids lo:hi (inclusive): frames the network did not train on, never those you "
        "evaluate on",
    )  # fmt: skip
    c.add_argument(
        "--keypoint-scale", default="fit", choices=("fit", "keep", "none"),
        help="the keypoint-scale calibration: fit it on these frames' visible boxes (default), keep the "
        "file's, or none",
    )  # fmt: skip
    add_config_args(c, EstimatorConfig, exclude=PER_CALL)
    c.set_defaults(func=calibrate_score)
