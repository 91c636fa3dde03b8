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
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from semkp_rs import limits
from semkp_rs._core import InvalidParameterError, ShapeModel
from semkp_rs.camera import project
from semkp_rs.class_models import ClassModel, build_class_model
from semkp_rs.class_pose import ClassPoseEstimator, ViewpointPrior, default_class_model_path
from semkp_rs.datasets.class_renders import ClassRenderSet, load_class_renders, split_models
from semkp_rs.datasets.pascal3d import common_keypoints, load_cad_keypoints
from semkp_rs.detector import KeypointDetector
from semkp_rs.errors import DatasetError, ModelFileError
from semkp_rs.evaluation.evaluators import error_curves, tables, viewpoint_row
from semkp_rs.evaluation.records import viewpoint_record
from semkp_rs.evaluation.report import Report, ReportLayout
from semkp_rs.mesh import load_mesh
from semkp_rs.poses import ObjectPose, ray_rotation
from semkp_rs.registry import align_shape_model
from semkp_rs.viewpoints import azimuth_bin_centres, azimuth_bins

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


@dataclass
class _Bench:
    """What every render's rows are fitted with: the renders, the network, the viewpoint prior,
    the PCA bases of the training CAD models, each rendered CAD model's own shape model, and the
    estimators users call (one over the PCA bases; one per CAD model, made on first use)."""

    rs: ClassRenderSet
    detector: KeypointDetector
    classes: list[str]
    pca: dict[str, ClassModel]
    cad: dict[tuple[str, str], ShapeModel]
    prior: ViewpointPrior
    pca_est: ClassPoseEstimator
    cad_est: dict[tuple, ClassPoseEstimator] = field(default_factory=dict)

    def estimator(self, basis: str, r) -> ClassPoseEstimator:
        """The estimator of a row's basis for render ``r``: the PCA one, or the rendered CAD
        model's own keypoints, bent and stretched as rendered (the exact model of the image)."""
        if basis == "pca":
            return self.pca_est
        rendered = self.rs.render_keypoints_3d(r)  # bent and stretched as it was rendered
        key = (r.cls, r.model, rendered.tobytes())
        if key not in self.cad_est:
            own = self.cad[(r.cls, r.model)]
            shape = ShapeModel(rendered, keypoint_names=own.keypoint_names)
            self.cad_est[key] = ClassPoseEstimator(
                self.detector, {r.cls: shape}, prior=self.prior, revolution=_revolution(self.rs)
            )
        return self.cad_est[key]


def _bench(renders: str | Path, model: str | Path | None, cad_root: str | Path, threads) -> _Bench:
    """Load and cross-check the benchmark's inputs: the network has every rendered class with the
    renders' keypoints, and the renders show none of the CAD models the PCA bases are built from."""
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
    # Every CAD model's shape model now, so a model that cannot be one stops the run before it starts.
    cad = {
        (c, m): ShapeModel(rs.keypoints_3d(c, m), keypoint_names=rs.keypoint_names(c))
        for c in classes
        for m in rs.classes[c]["models"]
    }
    prior = ViewpointPrior(tuple(rs.config["elevation_deg"]), float(max(map(abs, rs.config["inplane_deg"]))))
    # The entry points users call: ClassPoseEstimator.estimate for the network's keypoints on the
    # PCA basis, its fit() for the other rows (given keypoints, the CAD basis).
    pca_est = ClassPoseEstimator(detector, pca_models, prior=prior, revolution=_revolution(rs))
    return _Bench(rs, detector, classes, pca, cad, prior, pca_est)


def _revolution(rs: ClassRenderSet) -> list[str]:
    """The render set's classes that are bodies of revolution (found from their meshes when rendered)."""
    return [c for c in rs.classes if rs.is_revolution(c)]


def _label(source: str, name: str) -> str:
    """A record's variant: the keypoint source and the row, ``network/pca_wp``."""
    return f"{source}/{name}"


def _fit_render(bench: _Bench, r, image, corruption, rng) -> tuple[ObjectPose, list, float]:
    """The user's pose of one render (the estimator on the image, PCA basis), one record per
    keypoint source and row, and the user's time (ms)."""
    t0 = time.perf_counter()
    user = bench.pca_est.estimate(image, r.box, r.cls, return_heatmaps=True)
    user_ms = 1000 * (time.perf_counter() - t0)
    centre = bench.rs.render_keypoints_3d(r).mean(0)
    R_view = viewpoint_truth(r.R, r.t, r.K, centre)
    revolution = bench.rs.is_revolution(r.cls)
    # The keypoints as the image shows them (a body of revolution's turned to face the camera).
    noisy, w_noisy = corruption.apply(rng, bench.rs.image_keypoints(r), r.box)
    inputs = {"network": (user.keypoints, user.confidences), "gt_corrupted": (noisy, w_noisy)}
    records = []
    for source, (uv, conf) in inputs.items():
        for name, basis, weighting, method, planar in VARIANTS:
            if (source, name) == ("network", "pca_wp"):
                pose = user  # exactly what a user of the estimator gets
            else:
                est = bench.estimator(basis, r)
                K = r.K if method == "fp" else None
                pose = est.fit(r.cls, uv, conf, K, weighting=weighting, planar=planar)
            truth = R_view if method == "wp" else r.R
            records.append(viewpoint_record((r.index,), r.cls, _label(source, name), pose, truth, revolution))
    return user, records, user_ms


def _render_row(r, records: list) -> dict:
    """per_render.json's row of one render: each record's error, or why its fit failed (e.g.
    fewer than 4 keypoints with weight), which counts as
    :data:`~semkp_rs.evaluation.records.FAILED_DEG`."""
    row = {"index": r.index, "cls": r.cls, "model": r.model}
    for rec in records:
        row[rec.variant] = f"failed: {rec.pose.failure}" if rec.failed else rec.rot_err
    return row


def _draw(report: Report, bench: _Bench, r, image, user: ObjectPose, records: list, n: int) -> None:
    """The n-th overlay of the render's class: the crop with heatmaps and keypoints, and the mesh
    under the network's CAD-basis WP and FP poses beside the ground truth's outline."""
    from semkp_rs.viz import GT_COLOUR, draw_mesh, method_colour, overlay

    mesh = load_mesh(bench.rs.mesh_path(r.cls, r.model))
    truth = draw_mesh(image, mesh.vertices, mesh.faces, r.R, r.t, r.K, colour=GT_COLOUR, fill=False)
    by_variant = {rec.variant: rec for rec in records}
    panels = []
    for label, name in (("WP, CAD basis", "cad_wp"), ("FP, CAD basis", "cad_fp")):
        rec = by_variant[_label("network", name)]
        if rec.failed:
            continue
        placed = rec.pose.camera_pose(r.K)
        posed = draw_mesh(truth, mesh.vertices, mesh.faces, placed.R, placed.t, r.K, method_colour(name))
        posed = draw_mesh(posed, mesh.vertices, mesh.faces, r.R, r.t, r.K, GT_COLOUR, fill=False)
        panels.append((f"{label}: {rec.rot_err:.1f} deg off GT (yellow)", posed))
    png = overlay(
        image, user.crop, user.keypoints, user.confidences, user.heatmaps, bench.rs.image_keypoints(r),
        panels, title=r.cls,
    )  # fmt: skip
    report.overlay(f"{r.cls}_{n}.png", png)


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
    ``per_render.json``, ``table.md``, ``rotation_cdf.png`` and ``overlays/`` under ``out`` and
    returns the summary."""
    limits.check_seed(seed, InvalidParameterError)
    bench = _bench(renders, model, cad_root, threads)
    rng = np.random.default_rng(seed)
    report = Report(out, LAYOUT).begin()  # only once every input is known to be good
    records, per_render, net_ms, head = [], [], [], []
    drawn = {c: 0 for c in bench.classes}
    for r in tqdm(bench.rs.renders, disable=not progress, desc="classes", unit="image"):
        image = bench.rs.load_rgb(r)
        user, mine, ms = _fit_render(bench, r, image, corruption, rng)
        net_ms.append(ms)
        azimuth = bench.rs.image_azimuth(r)
        if user.azimuth_probs is not None and azimuth is not None:
            head.append((r.cls, azimuth, user.azimuth_probs))
        records += mine
        per_render.append(_render_row(r, mine))
        if drawn[r.cls] < overlays_per_class:
            drawn[r.cls] += 1
            _draw(report, bench, r, image, user, mine, drawn[r.cls])
    summary = _summarise(records, bench, corruption, net_ms)
    summary["azimuth_head"] = azimuth_head_scores(head, bench.classes)
    plotted = [_label("network", n) for n in ("cad_wp", "pca_wp", "pca_uniform_wp", "pca_fp")]
    curves = [(v.partition("/")[2], e, f) for v, e, f in error_curves(records, plotted, lambda r: r.rot_err)]
    report.curves("rotation_cdf.png", curves, "rotation error (deg)", 90.0, title="network")
    report.json("class_benchmark.json", summary, indent=1)
    report.json("per_render.json", per_render)
    report.text("table.md", format_table(summary))
    return summary


#: The files a class benchmark writes into its output folder (overlays go to ``overlays/``).
OUTPUT_FILES = ("class_benchmark.json", "per_render.json", "table.md", "rotation_cdf.png")


def _finished(out: Path) -> bool:
    """Whether ``out`` holds a finished class benchmark (its ``class_benchmark.json``)."""
    try:
        data = json.loads((out / "class_benchmark.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(data, dict) and {"table", "held_out_models"} <= set(data)


#: A class benchmark's folder: its files and its overlays, ``<class>_<n>.png`` (n from 1; never an
#: evaluation's ``<scene>_<image>_<object>.png`` or ``scene_<scene>_<image>.png``).
LAYOUT = ReportLayout(
    "evaluate-classes", OUTPUT_FILES, r"(?!scene_\d+_\d+\.png)(?!\d+_\d+_\d+\.png).+_[1-9]\d*\.png", _finished
)


def _summarise(records: list, bench: _Bench, corruption: KeypointCorruption, net_ms: list) -> dict:
    """class_benchmark.json: per keypoint source and row, a :func:`viewpoint_row` per class, the
    mean median over the paper's classes and the row over all; what was evaluated on what."""
    labels = [_label(s, v[0]) for s in SOURCES for v in VARIANTS]
    by_label = tables(records, labels, bench.classes, lambda _, rs: viewpoint_row(rs))
    table: dict = {s: {} for s in SOURCES}
    for label, rows in by_label.items():
        source, _, name = label.partition("/")
        entry = {c: row for c, row in rows.items() if c != "all"}
        in_paper = [entry[c]["median_deg"] for c in PAPER_CLASSES if c in entry]
        entry["mean_paper_classes"] = float(np.mean(in_paper)) if in_paper else None
        plain = [
            entry[c].get("median_deg_plain", entry[c]["median_deg"]) for c in PAPER_CLASSES if c in entry
        ]
        entry["mean_paper_classes_plain"] = float(np.mean(plain)) if plain else None
        entry["all"] = rows["all"]
        table[source][name] = entry
    rs, classes = bench.rs, bench.classes
    return {
        "renders": str(rs.root),
        "images": len(rs.renders),
        "held_out_models": {c: sorted(rs.classes[c]["models"]) for c in classes},
        "pca_models": {c: list(bench.pca[c].instances) for c in classes},
        "corruption": corruption.__dict__,
        "network_ms_median": float(np.median(net_ms)) if net_ms else None,
        "table": table,
        # Scored by their axis's direction (the smallest error over the turns about it): the
        # means use that; the plain error is each row's median_deg_plain.
        "revolution_classes": _revolution(rs),
        "paper_table2": PAPER_TABLE2,
        "note": "renders of held-out CAD models, not PASCAL3D+ photos; ground-truth whole-object boxes",
    }


def azimuth_head_scores(head: list[tuple[str, float, np.ndarray]], classes: list[str]) -> dict:
    """The azimuth head against the truth, per class and over all: the share of renders whose
    likeliest bin is the true one, whose bin centre is ≥ 90° and > 150° off, and the histogram of
    the bin offsets (likeliest − true, in bins: the confusion matrix seen along its diagonals; a
    half-turn is the middle offset). ``head``: (class, true azimuth, bin probabilities) per render."""
    out = {}
    for group in list(classes) + ["all"]:
        mine = [(a, p) for c, a, p in head if group in ("all", c)]
        if not mine:
            continue
        bins = len(mine[0][1])
        truth = azimuth_bins(np.array([a for a, _ in mine]), bins)
        pred = np.array([int(np.argmax(p)) for _, p in mine])
        gap = np.abs(azimuth_bin_centres(bins)[pred] - np.array([a for a, _ in mine])) % 360.0
        gap = np.minimum(gap, 360.0 - gap)
        offsets = np.bincount((pred - truth) % bins, minlength=bins)
        out[group] = {
            "n": len(mine), "bin_accuracy": float(np.mean(pred == truth)),
            "off_90": float(np.mean(gap >= 90.0)), "off_150": float(np.mean(gap > 150.0)),
            "bin_offsets": offsets.tolist(),
        }  # fmt: skip
    return out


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
            cells = [_cell(entry[c]) if c in entry else "–" for c in classes]
            mean, plain = entry["mean_paper_classes"], entry.get("mean_paper_classes_plain")
            cells.append(f"{entry['all']['median_deg']:.1f} ({100 * entry['all']['acc_pi_6']:.0f}%)")
            cells.append(
                "–"
                if mean is None
                else f"{mean:.1f}"
                if plain in (None, mean)
                else f"{mean:.1f} [{plain:.1f}]"
            )
            lines.append(f"| {source} | {name} | " + " | ".join(cells) + " |")
    if summary.get("revolution_classes"):
        lines.insert(1, (
            f"Bodies of revolution ({', '.join(summary['revolution_classes'])}) are scored by their axis's "
            "direction (the smallest error over the turns about it); [in square brackets] the plain error, "
            "and the mean with it. The means use the symmetry-aware error."
        ))  # fmt: skip
    for name, per_cls in PAPER_TABLE2.items():
        cells = [f"{per_cls[c]:.1f}" if c in per_cls else "–" for c in classes]
        mean = float(np.mean(list(per_cls.values())))
        lines.append(f"| paper (PASCAL3D+) | {name}_wp | " + " | ".join(cells) + f" | – | {mean:.1f} |")
    user = summary["table"].get("network", {}).get("pca_wp")
    if user:
        lines += ["", "The user's row (network, PCA basis, WP) by error band, share of renders:", "",
                  "| class | < 30° | 30–90° | 90–150° | > 150° |", "|---|---|---|---|---|"]  # fmt: skip
        for c in [*classes, "all"]:
            if c in user:
                b = user[c]["bands"]
                lines.append(f"| {c} | " + " | ".join(f"{100 * b[k]:.0f} %" for k in b) + " |")
    head = summary.get("azimuth_head") or {}
    if head:
        lines += [
            "", "The azimuth head (its likeliest bin against the truth; bodies of revolution have none):", "",
            "| class | renders | bin right | ≥ 90° off | > 150° off | half-turn bin |",
            "|---|---|---|---|---|---|",
        ]  # fmt: skip
        for c, h in head.items():
            half = h["bin_offsets"][len(h["bin_offsets"]) // 2] / max(1, h["n"])
            lines.append(
                f"| {c} | {h['n']} | {100 * h['bin_accuracy']:.0f} % | {100 * h['off_90']:.0f} % "
                f"| {100 * h['off_150']:.0f} % | {100 * half:.0f} % |"
            )
    return "\n".join(lines) + "\n"


def _cell(row: dict) -> str:
    """A table cell: median (Acc@π/6), and a symmetric class's plain median in brackets."""
    text = f"{row['median_deg']:.1f} ({100 * row['acc_pi_6']:.0f}%)"
    return text + (f" [{row['median_deg_plain']:.1f}]" if "median_deg_plain" in row else "")


__all__ = [
    "KeypointCorruption",
    "azimuth_head_scores",
    "PAPER_TABLE2",
    "evaluate_classes",
    "format_table",
    "held_out_class_models",
    "viewpoint_truth",
]
