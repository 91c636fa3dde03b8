"""The rows of the paper's Table II on renders of held-out CAD models.

For every render of a held-out CAD model (:func:`semkp_rs.render.class_renders.split_models`)
and two keypoint sources — the class network, and the ground-truth keypoints with noise, dropped
points and outliers (which isolates the fit) — the viewpoint is fitted with:

- ``cad``: the exact CAD model's keypoints (the paper's "CAD basis"; a rigid model);
- ``pca``: the class's PCA basis built from the *training* CAD models only;
- ``pca_uniform``: the same with every keypoint weighted 1 (the paper's ablation);

by weak perspective (no K, as in the paper) and full perspective (K known, the extra row), with the
planar ambiguity resolved by the viewpoint prior and, for comparison, by the fit's residual
alone. Scores are the geodesic rotation error against the ground truth and Acc@π/6.

The weak-perspective rotation is the viewpoint seen along the ray through the object; it is
scored against the ground-truth rotation turned onto that ray (:func:`viewpoint_truth`), as
PASCAL3D+'s annotations, whose camera looks at the object, are. Full perspective is scored in the
camera frame.

Numbers on renders are not numbers on PASCAL3D+ photos: the renders' objects, backgrounds and
viewpoints are synthetic, and the network was trained on renders of the other CAD models.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from semkp_rs._core import InvalidParameterError, ShapeModel, rotation_error_deg
from semkp_rs.camera import project
from semkp_rs.class_models import ClassModel, build_class_model
from semkp_rs.class_pose import ClassPoseEstimator, ViewpointPrior, default_class_model_path
from semkp_rs.datasets.class_renders import ClassRenderSet, load_class_renders, split_models
from semkp_rs.datasets.pascal3d import common_keypoints, load_cad_keypoints
from semkp_rs.detector import KeypointDetector
from semkp_rs.errors import DatasetError, ModelFileError
from semkp_rs.files import write_atomically
from semkp_rs.mesh import load_mesh
from semkp_rs.metrics import acc_pi_over_6
from semkp_rs.poses import ray_rotation
from semkp_rs.registry import align_shape_model

#: The paper's Table II (ICRA 2017), median rotation error in degrees on PASCAL3D+ photos with
#: ground-truth boxes; its ten classes (no motorbike, no diningtable).
PAPER_TABLE2 = {
    "cad": {"aeroplane": 8.0, "bicycle": 13.4, "boat": 40.7, "bottle": 11.7, "bus": 2.0, "car": 5.5,
            "chair": 10.4, "sofa": 9.6, "train": 8.3, "tvmonitor": 32.9},
    "pca": {"aeroplane": 11.2, "bicycle": 15.2, "boat": 37.9, "bottle": 13.1, "bus": 4.7, "car": 6.9,
            "chair": 12.7, "sofa": 21.7, "train": 9.1, "tvmonitor": 38.5},
    "pca_uniform": {"aeroplane": 16.3, "bicycle": 17.8, "boat": 72.0, "bottle": 14.1, "bus": 11.7,
                    "car": 30.7, "chair": 17.6, "sofa": 32.4, "train": 20.8, "tvmonitor": 25.0},
}  # fmt: skip
PAPER_CLASSES = tuple(PAPER_TABLE2["cad"])
#: The rotation error a failed fit counts as (the largest there is): failures are never left out.
FAILED_DEG = 180.0


@dataclass(frozen=True)
class KeypointCorruption:
    """Ground-truth keypoints made like a detector's: Gaussian noise (σ a share of the box's
    longer side), a share dropped (weight 0, and put anywhere in the box, as a detector's argmax
    of an empty heatmap; never below the 4 points a fit needs) and a share moved anywhere in the
    box with full weight (confident outliers)."""

    noise: float = 0.02
    drop: float = 0.1
    outliers: float = 0.1

    def __post_init__(self):
        for name in ("noise", "drop", "outliers"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise InvalidParameterError(f"keypoint corruption {name} must lie in [0, 1], got {v!r}")
        if self.drop + self.outliers > 1.0:
            raise InvalidParameterError(
                f"keypoint corruption drop + outliers must be at most 1, got {self.drop} + {self.outliers}"
            )

    def apply(
        self, rng: np.random.Generator, uv: np.ndarray, box: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        side = float(max(box[2], box[3]))
        out = uv + rng.normal(0.0, self.noise * side, size=uv.shape)
        weights = np.ones(len(uv))
        u = rng.random(len(uv))
        dropped = np.flatnonzero(u < self.drop)[: max(0, len(uv) - 4)]
        weights[dropped] = 0.0
        moved = (u >= self.drop) & (u < self.drop + self.outliers)
        moved[dropped] = True
        out[moved] = box[:2] + rng.random((int(moved.sum()), 2)) * box[2:]
        return out, weights


def viewpoint_truth(R: np.ndarray, t: np.ndarray, K: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The ground-truth rotation as weak perspective sees it: turned from the optical axis onto the
    ray through the projection of ``centre`` (model coordinates)."""
    u, v = project(centre[None], R, t, K)[0]
    return ray_rotation(u, v, K).T @ R


def held_out_class_models(cad_root: str | Path, classes: list[str]) -> dict[str, ClassModel]:
    """Each class's PCA basis built from its *training* CAD models only (:func:`split_models`),
    over the class's common keypoints (every model's, held-out ones included, as the renders')."""
    cad = load_cad_keypoints(cad_root)
    out = {}
    for c in classes:
        if c not in cad:
            raise DatasetError(f"the CAD keypoint file has no class {c!r}")
        train, _ = split_models(list(cad[c]))
        names = common_keypoints(cad[c])
        models = {m: {n: cad[c][m][n] for n in names} for m in train}
        out[c] = build_class_model(c, models, f"PASCAL3D+ training CAD models of {c}: {', '.join(train)}")
    return out


#: The fit variants: (row name, basis, weighting, method, planar handling).
VARIANTS = (
    ("cad_wp", "cad", "confidence", "wp", "prior"),
    ("pca_wp", "pca", "confidence", "wp", "prior"),
    # The keypoints as detected: no azimuth cue (pca_wp uses it when the network has the head).
    ("pca_wp_no_cue", "pca", "confidence", "wp", "prior"),
    ("pca_uniform_wp", "pca", "uniform", "wp", "prior"),
    ("cad_wp_no_planar", "cad", "confidence", "wp", "residual"),
    ("pca_wp_no_planar", "pca", "confidence", "wp", "residual"),
    ("cad_fp", "cad", "confidence", "fp", "prior"),
    ("pca_fp", "pca", "confidence", "fp", "prior"),
)
SOURCES = ("network", "gt_corrupted")


def evaluate_classes(
    renders: str | Path,
    model: str | Path | None,
    cad_root: str | Path,
    out: str | Path,
    corruption: KeypointCorruption = KeypointCorruption(),
    overlays_per_class: int = 2,
    seed: int = 0,
    threads: int | None = None,
    progress: bool = True,
) -> dict:
    """Run the benchmark on a class-render folder of held-out models; writes ``class_benchmark.json``,
    ``table.md``, ``rotation_cdf.png`` and ``overlays/`` under ``out`` and returns the summary."""
    from semkp_rs.viz import GT_COLOUR, draw_mesh, line_plot, method_colour, overlay, save_png

    rs: ClassRenderSet = load_class_renders(renders)
    detector = KeypointDetector(model if model is not None else default_class_model_path(), threads=threads)
    by_name = {o.name: o for o in detector.info.objects}
    classes = sorted(rs.classes)
    missing = [c for c in classes if c not in by_name]
    if missing:
        raise ModelFileError(
            f"the network has no channels for class(es) {missing} (it has {sorted(by_name)})"
        )
    for c in classes:
        if list(by_name[c].keypoint_names) != rs.keypoint_names(c):
            raise ModelFileError(f"class {c}: the network's keypoints differ from the renders'")
    pca = held_out_class_models(cad_root, classes)
    leaked = {c: sorted(set(pca[c].instances) & set(rs.classes[c]["models"])) for c in classes}
    if any(leaked.values()):
        raise InvalidParameterError(
            f"the renders show CAD models the PCA basis is built from ({leaked}): render the held-out split"
        )
    pca_models = {c: align_shape_model(pca[c].model, tuple(rs.keypoint_names(c)), c) for c in classes}
    cad_models = {
        (c, m): ShapeModel(rs.keypoints_3d(c, m), keypoint_names=rs.keypoint_names(c))
        for c in classes
        for m in rs.classes[c]["models"]
    }
    prior = ViewpointPrior(tuple(rs.config["elevation_deg"]), float(max(map(abs, rs.config["inplane_deg"]))))
    rng = np.random.default_rng(seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_outputs(out)  # only once every input is known to be good
    errors = {s: {v[0]: {c: [] for c in classes} for v in VARIANTS} for s in SOURCES}
    failures = {s: {v[0]: {c: 0 for c in classes} for v in VARIANTS} for s in SOURCES}
    per_render = []
    drawn = {c: 0 for c in classes}
    net_ms = []
    # The entry points users call: ClassPoseEstimator.estimate for the network's keypoints on
    # the PCA basis, its fit() for the other rows (given keypoints, the CAD basis).
    pca_est = ClassPoseEstimator(detector, {c: pca_models[c] for c in classes}, prior=prior)
    cad_est: dict[tuple[str, str], ClassPoseEstimator] = {}
    for r in tqdm(rs.renders, disable=not progress, desc="classes", unit="image"):
        image = rs.load_rgb(r)
        t0 = time.perf_counter()
        user = pca_est.estimate(image, r.box, r.cls, return_heatmaps=True)
        net_ms.append(1000 * (time.perf_counter() - t0))
        centre = rs.keypoints_3d(r.cls, r.model).mean(0)
        R_view = viewpoint_truth(r.R, r.t, r.K, centre)
        noisy, w_noisy = corruption.apply(rng, r.keypoints_2d, r.box)
        inputs = {"network": (user.keypoints, user.confidences), "gt_corrupted": (noisy, w_noisy)}
        key = (r.cls, r.model)
        if key not in cad_est:
            cad_est[key] = ClassPoseEstimator(detector, {r.cls: cad_models[key]}, prior=prior)
        row = {"index": r.index, "cls": r.cls, "model": r.model}
        fits = {}
        for source, (uv, conf) in inputs.items():
            for name, basis, weighting, method, planar in VARIANTS:
                est = cad_est[key] if basis == "cad" else pca_est
                K = r.K if method == "fp" else None
                if (source, name) == ("network", "pca_wp"):
                    pose = user  # exactly what a user of the estimator gets
                else:
                    pose = est.fit(r.cls, uv, conf, K, weighting=weighting, planar=planar)
                if pose.pose is None:  # e.g. fewer than 4 keypoints with weight: a failure
                    failures[source][name][r.cls] += 1
                    row[f"{source}/{name}"] = f"failed: {pose.failure}"
                    errors[source][name][r.cls].append(FAILED_DEG)
                    continue
                err = rotation_error_deg(pose.R, R_view if method == "wp" else r.R)
                errors[source][name][r.cls].append(err)
                row[f"{source}/{name}"] = err
                fits[(source, name)] = pose
        per_render.append(row)
        if drawn[r.cls] < overlays_per_class:
            drawn[r.cls] += 1
            mesh = load_mesh(rs.mesh_path(r.cls, r.model))
            truth = draw_mesh(image, mesh.vertices, mesh.faces, r.R, r.t, r.K, colour=GT_COLOUR, fill=False)
            panels = []
            for label, name in (("WP, CAD basis", "cad_wp"), ("FP, CAD basis", "cad_fp")):
                f = fits.get(("network", name))
                if f is None:
                    continue
                placed = f.camera_pose(r.K)
                R_draw, t_draw = placed.R, placed.t
                e = row[f"network/{name}"]
                posed = draw_mesh(truth, mesh.vertices, mesh.faces, R_draw, t_draw, r.K, method_colour(name))
                posed = draw_mesh(posed, mesh.vertices, mesh.faces, r.R, r.t, r.K, GT_COLOUR, fill=False)
                panels.append((f"{label}: {e:.1f} deg off GT (yellow)", posed))
            png = overlay(
                image, r.box, user.keypoints, user.confidences, user.heatmaps, r.keypoints_2d, panels,
                title=r.cls, margin=detector.info.crop_margin,
            )  # fmt: skip
            save_png(out / "overlays" / f"{r.cls}_{drawn[r.cls]}.png", png)
    summary = _summarise(errors, failures, classes, rs, corruption, net_ms, pca)
    curves = []
    for name in ("cad_wp", "pca_wp", "pca_uniform_wp", "pca_fp"):
        e = np.sort(np.concatenate([errors["network"][name][c] for c in classes]))
        curves.append((name, e, np.arange(1, len(e) + 1) / len(e)))
    save_png(
        out / "rotation_cdf.png", line_plot(curves, "rotation error (deg)", "share", 90.0, title="network")
    )
    write_atomically(out / "class_benchmark.json", lambda f: json.dump(summary, f, indent=1))
    write_atomically(out / "per_render.json", lambda f: json.dump(per_render, f))
    table = format_table(summary)
    write_atomically(out / "table.md", lambda f: f.write(table))
    return summary


#: The files a class benchmark writes into its output folder (overlays go to ``overlays/``).
OUTPUT_FILES = ("class_benchmark.json", "per_render.json", "table.md", "rotation_cdf.png")


def _is_ours(out: Path) -> bool:
    """Whether ``out`` holds an earlier class benchmark (its ``class_benchmark.json``)."""
    try:
        data = json.loads((out / "class_benchmark.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(data, dict) and {"table", "held_out_models"} <= set(data)


def remove_stale_outputs(out: Path) -> None:
    """Remove an earlier class benchmark's outputs from ``out`` (its files and overlays), so a
    folder never mixes two runs; only a folder recognised as one (by its class_benchmark.json)
    is touched, as :func:`semkp_rs.evaluation.evaluate` does."""
    if not _is_ours(out):
        return
    for name in OUTPUT_FILES:
        (out / name).unlink(missing_ok=True)
    for f in _overlay_files(out):
        f.unlink()


def _overlay_files(out: Path) -> list[Path]:
    """A class benchmark's overlays in ``out``: ``overlays/<class>_<n>.png``."""
    folder = out / "overlays"
    files = folder.glob("*_*.png") if folder.is_dir() else []
    return sorted(f for f in files if f.stem.rpartition("_")[2].isdecimal())


def written_outputs(out: str | Path) -> list[str]:
    """The files a class benchmark left in ``out`` (what the CLI reports), overlays last."""
    out = Path(out)
    names = [n for n in OUTPUT_FILES if (out / n).is_file()]
    return names + [f"overlays/{f.name}" for f in _overlay_files(out)]


def _stats(e) -> dict:
    e = np.asarray(e, float)
    return {"median_deg": float(np.median(e)), "acc_pi_6": acc_pi_over_6(e), "n": int(e.size)}


def _summarise(errors, failures, classes, rs, corruption, net_ms, pca) -> dict:
    table = {}
    for source, rows in errors.items():
        table[source] = {}
        for name, per_cls in rows.items():
            entry = {
                c: {**_stats(per_cls[c]), "failed": failures[source][name][c]} for c in classes if per_cls[c]
            }
            in_paper = [entry[c]["median_deg"] for c in PAPER_CLASSES if c in entry]
            entry["mean_paper_classes"] = float(np.mean(in_paper)) if in_paper else None
            entry["all"] = {
                **_stats(np.concatenate([per_cls[c] for c in classes])),
                "failed": sum(failures[source][name].values()),
            }
            table[source][name] = entry
    return {
        "renders": str(rs.root),
        "images": len(rs.renders),
        "held_out_models": {c: sorted(rs.classes[c]["models"]) for c in classes},
        "pca_models": {c: list(pca[c].instances) for c in classes},
        "corruption": corruption.__dict__,
        "network_ms_median": float(np.median(net_ms)) if net_ms else None,
        "table": table,
        "paper_table2": PAPER_TABLE2,
        "note": "renders of held-out CAD models, not PASCAL3D+ photos; ground-truth whole-object boxes",
    }


def format_table(summary: dict) -> str:
    """Markdown: per class, median rotation error (Acc@π/6) of each row, the paper's beside."""
    classes = [c for c in summary["held_out_models"]]
    lines = [
        "Median rotation error in degrees (Acc@π/6 in brackets) on renders of held-out CAD models, "
        "ground-truth whole-object boxes. The paper's rows are on PASCAL3D+ photos: not the same data.",
        "",
        "| source | row | " + " | ".join(classes) + " | all | mean (paper's 10) |",
        "|---|---|" + "---|" * (len(classes) + 2),
    ]
    for source, rows in summary["table"].items():
        for name, entry in rows.items():
            cells = [
                f"{entry[c]['median_deg']:.1f} ({100 * entry[c]['acc_pi_6']:.0f}%)" if c in entry else "–"
                for c in classes
            ]
            mean = entry["mean_paper_classes"]
            cells.append(f"{entry['all']['median_deg']:.1f} ({100 * entry['all']['acc_pi_6']:.0f}%)")
            cells.append(f"{mean:.1f}" if mean is not None else "–")
            lines.append(f"| {source} | {name} | " + " | ".join(cells) + " |")
    for name, per_cls in PAPER_TABLE2.items():
        cells = [f"{per_cls[c]:.1f}" if c in per_cls else "–" for c in classes]
        mean = float(np.mean(list(per_cls.values())))
        lines.append(f"| paper (PASCAL3D+) | {name}_wp | " + " | ".join(cells) + f" | – | {mean:.1f} |")
    return "\n".join(lines) + "\n"


__all__ = [
    "KeypointCorruption",
    "PAPER_TABLE2",
    "evaluate_classes",
    "format_table",
    "held_out_class_models",
    "viewpoint_truth",
]
