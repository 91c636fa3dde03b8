"""The ``semkp`` command line: demo, predict, evaluate, train, export.

Errors a user can cause (missing files, bad boxes, unknown objects, malformed K) end the command
with a one-line message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

import numpy as np

import semkp_rs as sk
from semkp_rs import limits
from semkp_rs.files import asset_path, read_image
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

    estimator = sk.PoseEstimator.from_files(args.model, threads=args.threads, object_detector=args.detector)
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
    poses drawn, a table on stdout, the JSON in --out (and on stdout with --json -)."""
    path = Path(args.image)
    bgr = read_image(args.image)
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
    if args.json not in (None, "-"):
        raise UsageError(
            f"--json takes '-' (the JSON on stdout; the file is always in --out), not {args.json!r}"
        )
    estimator = sk.PoseEstimator.from_files(
        args.model, args.keypoints, threads=args.threads, object_detector=args.detector, robust=args.robust
    )
    if boxes is None and estimator.object_detector is None:
        raise UsageError("without --box, predict needs an object detector: give --detector")
    from semkp_rs import predict_outputs as po

    names = {o: e.name for o, e in estimator.objects.items()}
    objects = _object_ids(args.object, names)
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
    records = [po.record(p, names[p.obj_id]) for p in poses]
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
            rgb, pose.box, pose.keypoints, pose.confidences, pose.heatmaps, meshes=[(label, drawn)],
            title=names[pose.obj_id], margin=estimator.detector.info.crop_margin,
        )  # fmt: skip
    labels = [names[p.obj_id] + ("" if p.score is None else f" {p.score:.2f}") for p in poses]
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
        keypoints=args.keypoints,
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
    try:
        values = [float(v) for v in text.split(sep)]
    except ValueError:
        values = []
    if len(values) != 2 or not np.all(np.isfinite(values)):
        raise UsageError(f"{what} must be two numbers separated by '{sep}', got '{text}'")
    return values[0], values[1]


def _id_range(text: str | None, what: str) -> tuple[int, int] | None:
    """An inclusive range of image ids written ``lo:hi``."""
    if not text:
        return None
    parts = text.split(":")
    if len(parts) != 2 or not all(p.strip().isdecimal() for p in parts):
        raise UsageError(f"{what} takes an inclusive range of image ids lo:hi (e.g. 750:770), got '{text}'")
    lo, hi = (int(p) for p in parts)
    if lo > hi:
        raise UsageError(f"{what} must be integers lo:hi with 0 <= lo <= hi, got '{text}'")
    return lo, hi


def _object_ids(given: list[str] | None, names: dict[int, str]) -> list[int] | None:
    """``--object`` values as object ids: each an id (``8``) or a name (``driller``, any case)
    of an object the model knows; else an error that lists them."""
    if not given:
        return None
    by_name = {n.lower(): o for o, n in names.items()}
    ids = []
    for text in given:
        key = text.strip()
        if key.isdecimal() and int(key) in names:
            ids.append(int(key))
        elif key.lower() in by_name:
            ids.append(by_name[key.lower()])
        else:
            what = f"object id {int(key)}" if key.isdecimal() else f"object {key!r}"
            known = ", ".join(f"{o} {n}" for o, n in sorted(names.items()))
            raise sk.UnknownObjectError(
                f"--object {text}: {what} is not in this model; it knows {known} (give an id or a name)"
            )
    return ids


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
        object_ids=objects, workers=_workers(args.workers), seed=args.seed,
    )  # fmt: skip
    print(f"wrote {args.frames} frames to {args.out}/train (BOP format)")
    return 0


def _workers(given: int | None) -> int:
    """Render processes: as given (checked by the renderer against the machine), else 2 where
    there are 2 CPUs."""
    return given if given is not None else min(2, limits.cpu_count())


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
        backgrounds=args.backgrounds, workers=_workers(args.workers), seed=args.seed,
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
        threads=args.threads, device=args.device, init=args.init,
        viewpoint_bins=args.viewpoint_bins, viewpoint_weight=args.viewpoint_weight, **_arch_options(args),
    )  # fmt: skip
    result = loop.train_classes(cfg, resume=args.resume)
    if result["val"]:
        print(f"validation PCK@0.1 {result['val']['pck']:.3f}, mean error {result['val']['px_error']:.2f} px")
    return 0


def evaluate_classes_cmd(args: argparse.Namespace) -> int:
    """The paper's Table II rows on renders of held-out CAD models."""
    from semkp_rs.class_benchmark import KeypointCorruption, evaluate_classes, format_table, written_outputs

    summary = evaluate_classes(
        args.renders, args.model, args.cad, args.out,
        KeypointCorruption(args.noise, args.drop, args.outliers),
        overlays_per_class=args.overlays, seed=args.seed, threads=args.threads,
    )  # fmt: skip
    print(format_table(summary), end="")
    names = written_outputs(args.out)
    shown = [n for n in names if not n.startswith("overlays/")]
    overlays = len(names) - len(shown)
    also = f" and {overlays} overlays/*.png" if overlays else ""
    print(f"wrote {', '.join(shown)}{also} to {args.out}/")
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

    box = _floats(args.box, (4,), "--box x,y,w,h")
    image = read_image(args.image, color="rgb")
    K = _intrinsics(args.K)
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
        image, box, pose.keypoints, pose.confidences, pose.heatmaps, meshes=[(label, drawn)], title=pose.cls,
        margin=est.detector.info.crop_margin,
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
    p.add_argument(
        "--object",
        action="append",
        help="object of each --box: its id or name (the shipped model: 1 ape, 5 can, 6 cat, 8 driller, "
        "9 duck, 10 eggbox, 11 glue, 12 holepuncher)",
    )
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
    _model_args(p)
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
    r.add_argument("--workers", type=int, default=None, help="render processes (default: 2, or 1 on 1 CPU)")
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
    rc.add_argument("--workers", type=int, default=None, help="render processes (default: 2, or 1 on 1 CPU)")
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
    tc.add_argument(
        "--viewpoint-bins", type=int, default=0,
        help="lite0: an azimuth classifier with this many bins beside the heatmaps (0: none)",
    )  # fmt: skip
    tc.add_argument(
        "--viewpoint-weight", type=float, default=0.01,
        help="weight of the azimuth classifier's cross-entropy against the heatmap loss (0.01)",
    )  # fmt: skip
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
    return parser


class _LineTracking:
    """A text stream that remembers whether its output ends a line: a progress bar cut off by an
    error leaves its line open, and the error must start on a line of its own."""

    def __init__(self, stream):
        self._stream = stream
        self.at_line_start = True

    def write(self, text: str) -> int:
        if text:
            self.at_line_start = text.endswith(("\n", "\r"))
        return self._stream.write(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stderr = sys.stderr
    tracked = sys.stderr = _LineTracking(stderr)
    try:
        return args.func(args)
    except (sk.SemkpError, OSError) as exc:
        message = f"semkp: error: {exc}"
        return_code = 2
    except KeyboardInterrupt:
        message, return_code = "semkp: interrupted", 130
    finally:
        sys.stderr = stderr
    print(("" if tracked.at_line_start else "\n") + message, file=stderr)
    return return_code


if __name__ == "__main__":
    sys.exit(main())
