"""Evaluation over a BOP-format dataset: the paper's tables (rotation, translation, ADD(-S), 2D projection,
Acc@π/6) for ``fp``, ``wp``, ``epnp`` and ``fp`` with uniform weights, BOP results CSV, CDF plots."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from semkp_rs import metrics
from semkp_rs._core import InvalidParameterError
from semkp_rs.bop_results import Estimate, read_detections, write_results
from semkp_rs.datasets.bop import BopDataset, BopInstance, find_split, load_keypoints
from semkp_rs.errors import DatasetError
from semkp_rs.mesh import read_ply
from semkp_rs.pipeline import ObjectPose, PoseEstimator
from semkp_rs.symmetry import symmetric_rotation_error_deg, symmetric_translation_error
from semkp_rs.viz import draw_mesh, line_plot, overlay, save_png

#: (label, method, weighting): the rows of the paper's Tables I and II.
VARIANTS = (
    ("fp", "fp", "confidence"),
    ("wp", "wp", "confidence"),
    ("epnp", "epnp", "confidence"),
    ("fp-uniform", "fp", "uniform"),
)
#: Objects scored with ADD-S (LM-O's symmetric eggbox and glue) unless models_info says otherwise.
LMO_SYMMETRIC = (10, 11)


@dataclass
class InstanceResult:
    inst: BopInstance
    variant: str
    pose: ObjectPose
    rot_err: float
    trans_err: float
    add: float  # ADD or ADD-S, model units
    proj_err: float
    diameter: float
    symmetric: bool
    time_s: float


def _boxes(ds: BopDataset, source: str, jitter: float, seed: int) -> dict[tuple[int, int, int], np.ndarray]:
    """Boxes per (scene, image, gt index): ``visib``, ``obj`` or a JSON file of BOP-style detections."""
    rng = np.random.default_rng(seed)
    out = {}
    if source in ("visib", "obj"):
        for i in ds.instances:
            out[(i.scene_id, i.im_id, i.gt_index)] = (
                i.bbox_visib if source == "visib" else i.bbox_obj
            ).copy()
    else:
        # The best-scoring box per object of each image.
        best: dict[tuple[int, int, int], tuple[float, np.ndarray]] = {}
        for d in read_detections(source):
            key = (d.scene_id, d.im_id, d.obj_id)
            if key not in best or d.score > best[key][0]:
                best[key] = (d.score, d.bbox)
        for i in ds.instances:
            if (i.scene_id, i.im_id, i.obj_id) in best:
                out[(i.scene_id, i.im_id, i.gt_index)] = best[(i.scene_id, i.im_id, i.obj_id)][1].copy()
    if jitter:
        for b in out.values():
            b[:2] += rng.normal(0, jitter, 2) * b[2:]
            b[2:] *= np.exp(rng.normal(0, jitter, 2))
    return out


#: The first line of an evaluation's summary.md: how a later run recognises the folder as ours.
SUMMARY_TITLE = "# semkp evaluation"
#: The files an evaluation writes into its output folder (overlays go to ``overlays/``).
OUTPUT_FILES = ("results*.csv", "summary.md", "summary.json", "rotation_cdf.png", "translation_cdf.png")


def _remove_stale_outputs(out: Path) -> None:
    """Remove an earlier evaluation's outputs from ``out``, so a folder never mixes two runs (e.g.
    an old results.csv beside a new wp-only summary). Only an earlier semkp evaluation's files are
    touched — recognised by its summary.md — so ``--out`` at a folder of other files (a dataset
    root) changes none of them."""
    summary = out / "summary.md"
    try:
        ours = summary.is_file() and summary.read_text(errors="replace").startswith(SUMMARY_TITLE)
    except OSError:
        ours = False
    if not ours:
        return
    for pattern in OUTPUT_FILES:
        for f in out.glob(pattern):
            if f.is_file():
                f.unlink()
    overlays = out / "overlays"
    if overlays.is_dir():
        for f in overlays.glob("*_*_*.png"):
            f.unlink()


def written_outputs(out: str | Path) -> list[str]:
    """The output files an evaluation left in ``out``, sorted (what the CLI reports)."""
    out = Path(out)
    return sorted({f.name for pattern in OUTPUT_FILES for f in out.glob(pattern) if f.is_file()})


def _model_info(root: Path) -> tuple[dict, Path | None]:
    """``models_info.json`` (diameters, symmetries) and its folder, checked; ({}, None) if absent."""
    for folder in ("models_eval", "models"):
        path = root / folder / "models_info.json"
        if path.exists():
            try:
                info = json.loads(path.read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
                raise DatasetError(f"{path}: not a readable JSON file ({e})") from None
            if not isinstance(info, dict) or not all(isinstance(v, dict) for v in info.values()):
                raise DatasetError(f"{path}: expected an object of objects' entries")
            for key, entry in info.items():
                d = entry.get("diameter")
                if not str(key).isdigit() or not (
                    isinstance(d, (int, float)) and not isinstance(d, bool) and np.isfinite(d) and d > 0
                ):
                    raise DatasetError(
                        f"{path}: object {key!r} needs a numeric id and a diameter > 0, got {d!r}"
                    )
            return info, root / folder
    return {}, None


def evaluate(
    dataset: str | Path,
    out: str | Path,
    estimator: PoseEstimator,
    boxes: str = "visib",
    jitter: float = 0.0,
    split: str | None = None,
    image_ids: tuple[int, int] | None = None,
    overlays: int = 8,
    seed: int = 0,
    progress: bool = True,
    methods: tuple[str, ...] | None = None,
) -> dict:
    """Run every BOP'19 target of ``dataset`` (optionally image ids in ``[lo, hi]``) through the
    network once and every fit variant (or the ``methods`` among ``VARIANTS``' labels); write
    ``results.csv`` (``fp``), ``results_<variant>.csv``, ``summary.md``, ``summary.json``,
    ``rotation_cdf.png``, ``translation_cdf.png`` and overlays."""
    labels = [v[0] for v in VARIANTS]
    if not (isinstance(jitter, (int, float)) and np.isfinite(jitter) and jitter >= 0):
        raise InvalidParameterError(f"invalid jitter: must be a finite fraction >= 0, got {jitter!r}")
    for m in methods or ():
        if m not in labels:
            raise InvalidParameterError(f"method must be among {labels}, got {m!r}")
    variants = [v for v in VARIANTS if methods is None or v[0] in methods]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _remove_stale_outputs(out)
    ds = BopDataset(dataset, split=split or find_split(dataset), targets_only=True)
    if image_ids is not None:
        ds.instances = [i for i in ds.instances if image_ids[0] <= i.im_id <= image_ids[1]]
    known = [i for i in ds.instances if i.obj_id in estimator.shape_models]
    if not known:
        raise DatasetError(f"no target instance of {dataset} is an object of this model")
    points_3d, _ = load_keypoints(ds.root / "kpts3d.json")
    info, mesh_dir = _model_info(ds.root)
    meshes = {}
    box_of = _boxes(ds, boxes, jitter, seed)
    results: list[InstanceResult] = []
    stage_ms: dict[str, list[float]] = {}
    by_image: dict[tuple[int, int], list[BopInstance]] = {}
    for i in known:
        if (i.scene_id, i.im_id, i.gt_index) in box_of:
            by_image.setdefault((i.scene_id, i.im_id), []).append(i)
    if not by_image:
        raise DatasetError(f"no target instance of {dataset} has a box in {boxes!r}")
    n_overlays = 0
    for (_, _), insts in tqdm(sorted(by_image.items()), desc="evaluate", unit="image", disable=not progress):
        image = ds.load_rgb(insts[0].image_path)
        K = insts[0].K
        bxs = [box_of[(i.scene_id, i.im_id, i.gt_index)] for i in insts]
        ids = [i.obj_id for i in insts]
        dets = estimator.detector.detect(image, bxs, ids, color="rgb", return_heatmaps=n_overlays < overlays)
        for key, ms in dets[0].timing_ms.items():
            stage_ms.setdefault(key, []).append(ms)
        for inst, det in zip(insts, dets):
            detect_s = sum(det.timing_ms.values()) / 1e3
            if inst.obj_id not in meshes and mesh_dir is not None:
                meshes[inst.obj_id] = read_ply(mesh_dir / f"obj_{inst.obj_id:06d}.ply")
            verts = meshes.get(inst.obj_id, (points_3d[inst.obj_id], None))[0]
            oinfo = info.get(str(inst.obj_id), {})
            diameter = float(oinfo.get("diameter", np.ptp(points_3d[inst.obj_id], axis=0).max()))
            symmetric = bool(oinfo.get("symmetries_discrete") or oinfo.get("symmetries_continuous")) or (
                inst.obj_id in LMO_SYMMETRIC and ds.root.name.lower().startswith("lm")
            )
            per_variant = {}
            for label, method, weighting in variants:
                f0 = time.perf_counter()
                pose = estimator.fit(
                    inst.obj_id, det.keypoints, det.confidences, K=K, method=method, weighting=weighting
                )
                fit_s = time.perf_counter() - f0
                if label == variants[0][0]:
                    stage_ms.setdefault("fit", []).append(fit_s * 1e3)
                per_variant[label] = pose
                syms = ds.symmetries.get(inst.obj_id, [])
                results.append(
                    _score(inst, label, pose, verts, K, diameter, symmetric, syms, fit_s + detect_s)
                )
            if n_overlays < overlays and mesh_dir is not None:
                box = box_of[(inst.scene_id, inst.im_id, inst.gt_index)]
                margin = estimator.detector.info.crop_margin
                name = estimator.detector.objects[inst.obj_id].name
                _write_overlay(
                    out, ds, inst, box, margin, det, name, per_variant, meshes[inst.obj_id], image, K
                )
                n_overlays += 1
    names = {o: c.name for o, c in estimator.detector.objects.items()}
    summary = _summarise(results, names, stage_ms, variants)
    _write_outputs(out, results, summary, boxes, jitter, estimator, variants)
    return summary


def _score(inst, label, pose: ObjectPose, verts, K, diameter, symmetric, syms, time_s) -> InstanceResult:
    """Errors of one fit; rotation and translation errors of a symmetric object are the smallest
    over its symmetric copies (``syms``, BOP's ``symmetries_discrete``), as BOP scores them."""
    nan = float("nan")
    if pose.R is None:
        return InstanceResult(inst, label, pose, 180.0, nan, nan, nan, diameter, symmetric, time_s)
    rot = symmetric_rotation_error_deg(pose.R, inst.R, syms)
    if pose.t is None:
        return InstanceResult(inst, label, pose, rot, nan, nan, nan, diameter, symmetric, time_s)
    add_fn = metrics.adds_error if symmetric else metrics.add_error
    return InstanceResult(
        inst, label, pose, rot,
        symmetric_translation_error(pose.t, inst.R, inst.t, syms),
        add_fn(verts, pose.R, pose.t, inst.R, inst.t),
        metrics.projection_error(verts, K, pose.R, pose.t, inst.R, inst.t),
        diameter, symmetric, time_s,
    )  # fmt: skip


def _row(rs: list[InstanceResult]) -> dict:
    """One table row. A failed fit counts as 180° and as a miss for ADD(-S), 2D projection and
    Acc@π/6; translation statistics are over the fits that gave one (``failed`` says how many did not)."""
    rot = np.array([r.rot_err for r in rs])
    tr = np.array([r.trans_err for r in rs])
    tr = tr[np.isfinite(tr)]
    metric = rs[0].variant != "wp"  # weak perspective has no metric translation
    # NaN (failed) compares False: a miss.
    add_ok = np.mean([r.add < 0.1 * r.diameter for r in rs])
    proj_ok = np.mean([r.proj_err < 5.0 for r in rs])
    return {
        "n": len(rs),
        "failed": int(sum(r.pose.R is None for r in rs)),
        "rot_mean": float(rot.mean()),
        "rot_median": float(np.median(rot)),
        "trans_mean": float(tr.mean()) if metric and tr.size else None,
        "trans_median": float(np.median(tr)) if metric and tr.size else None,
        "add_01d": float(add_ok) if metric else None,
        "proj_5px": float(proj_ok) if metric else None,
        "acc_pi_6": metrics.acc_pi_over_6(rot),
    }


def _summarise(results: list[InstanceResult], names: dict[int, str], stage_ms, variants) -> dict:
    summary = {"variants": {}, "stage_ms": {k: float(np.mean(v)) for k, v in stage_ms.items()}}
    for label, _, _ in variants:
        rs = [r for r in results if r.variant == label]
        table = {
            names[o]: _row([r for r in rs if r.inst.obj_id == o]) for o in sorted({r.inst.obj_id for r in rs})
        }
        table["all"] = _row(rs)
        summary["variants"][label] = table
    return summary


def _fmt(v, pct=False) -> str:
    if v is None:
        return "—"
    return f"{100 * v:.1f}" if pct else f"{v:.2f}"


def _write_outputs(out: Path, results, summary, boxes, jitter, estimator, variants) -> None:
    for label, _, _ in variants:
        if label == "wp":
            continue  # no metric translation: nothing to write in the BOP format
        name = "results.csv" if label == "fp" else f"results_{label}.csv"
        rows = [r for r in results if r.variant == label and r.pose.R is not None]
        # BOP scores one running time per image: the image's whole time, shared by its estimates.
        image_time: dict[tuple[int, int], float] = {}
        for r in results:
            if r.variant == label:
                key = (r.inst.scene_id, r.inst.im_id)
                image_time[key] = image_time.get(key, 0.0) + r.time_s
        write_results(
            out / name,
            (
                Estimate(
                    r.inst.scene_id, r.inst.im_id, r.inst.obj_id, float(np.mean(r.pose.confidences)),
                    r.pose.R, r.pose.t, image_time[(r.inst.scene_id, r.inst.im_id)],
                )
                for r in rows
            ),
        )  # fmt: skip
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    lines = [
        SUMMARY_TITLE,
        "",
        f"Boxes: `{boxes}`" + (f", jittered (σ = {jitter} of the box size)" if jitter else "") + ".",
        f"Keypoint model: `{estimator.detector.path.name}`. Rotation error: geodesic, degrees;",
        "translation: mm; ADD(-S)@0.1d and 2D projection < 5 px and Acc@π/6 in %. `wp` gives rotation only.",
        "",
    ]
    head = (
        "| object | n | rot. mean | rot. median | trans. mean | trans. median "
        "| ADD(-S)@0.1d | 2D proj. <5px | Acc@π/6 |"
    )
    for label, table in summary["variants"].items():
        lines += [f"## {label}", "", head, "|" + "---|" * 9]
        for obj, row in table.items():
            lines.append(
                f"| {obj} | {row['n']} | {_fmt(row['rot_mean'])} | {_fmt(row['rot_median'])} "
                f"| {_fmt(row['trans_mean'])} | {_fmt(row['trans_median'])} "
                f"| {_fmt(row['add_01d'], True)} | {_fmt(row['proj_5px'], True)} "
                f"| {_fmt(row['acc_pi_6'], True)} |"
            )
        lines.append("")
    lines += ["## time per object (ms, mean)", "", "| " + " | ".join(summary["stage_ms"]) + " |"]
    lines += [
        "|" + "---|" * len(summary["stage_ms"]),
        "| " + " | ".join(f"{v:.2f}" for v in summary["stage_ms"].values()) + " |",
    ]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    curves_r, curves_t = [], []
    for label, _, _ in variants:
        rs = [r for r in results if r.variant == label]
        rot = np.sort([r.rot_err for r in rs])
        curves_r.append((label, rot, np.arange(1, len(rot) + 1) / len(rot)))
        tr = np.sort([r.trans_err for r in rs if np.isfinite(r.trans_err)])
        if len(tr):
            curves_t.append((label, tr, np.arange(1, len(tr) + 1) / len(tr)))
    save_png(
        out / "rotation_cdf.png",
        line_plot(curves_r, "rotation error (deg)", "fraction of instances", x_max=60),
    )
    save_png(
        out / "translation_cdf.png",
        line_plot(curves_t, "translation error (mm)", "fraction of instances", x_max=200),
    )


def _write_overlay(out, ds, inst, box, margin, det, det_name, poses, mesh, image, K) -> None:
    verts, faces = mesh
    drawn = []
    for label in ("wp", "fp"):
        pose = poses.get(label)
        if pose is None or pose.R is None:
            continue
        t = pose.t
        if t is None:  # weak perspective: the model origin on the ray through t̄, at depth f / scale
            z = 0.5 * (K[0, 0] + K[1, 1]) / pose.scale
            t = z * np.linalg.solve(K, np.array([*pose.translation_2d, 1.0]))
        err = metrics.rotation_error_deg(pose.R, inst.R)
        drawn.append((f"{label}: rot. error {err:.1f} deg", draw_mesh(image, verts, faces, pose.R, t, K)))
    panel = overlay(
        image, box, det.keypoints, det.confidences, det.heatmaps, gt_keypoints=ds.keypoints_2d(inst),
        meshes=drawn, title=det_name, margin=margin,
    )  # fmt: skip
    save_png(out / "overlays" / f"{inst.scene_id:06d}_{inst.im_id:06d}_{inst.obj_id:02d}.png", panel)
