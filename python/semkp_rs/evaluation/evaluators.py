"""Evaluators: each turns :class:`~semkp_rs.evaluation.records.PoseRecord` s (or detections) into
the rows of a summary — pure functions of what they are given.

- :func:`metric_row`: the paper's Table I row (rotation, translation, ADD(-S), 2D projection,
  Acc@π/6) of a known object's poses;
- :func:`viewpoint_row`: its Table II row (median rotation error, Acc@π/6) of a class's poses;
- :func:`tables`: either row per fit variant and group, with the row over all;
- :func:`detection_scores`: the object detector's AP@0.5, recall and precision;
- :func:`error_curves`: the cumulative error curves the reports plot.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from semkp_rs import metrics
from semkp_rs.bop_results import Detection
from semkp_rs.datasets.bop import BOP_MIN_VISIB, BopDataset
from semkp_rs.evaluation.records import PoseRecord


def metric_row(records: Sequence[PoseRecord], metric: bool = True) -> dict:
    """One Table I row. A failed fit counts as 180° and as a miss for ADD(-S), 2D projection and
    Acc@π/6; translation statistics are over the fits that gave one (``failed`` says how many did
    not). ``metric=False`` (weak perspective: no metric translation) leaves those columns None."""
    rot = np.array([r.rot_err for r in records])
    tr = np.array([r.trans_err for r in records])
    tr = tr[np.isfinite(tr)]
    # NaN (failed) compares False: a miss.
    add_ok = np.mean([r.add < metrics.ADD_FRACTION * r.diameter for r in records])
    proj_ok = np.mean([r.proj_err < metrics.PROJECTION_PX for r in records])
    return {
        "n": len(records),
        "failed": int(sum(r.failed for r in records)),
        "rot_mean": float(rot.mean()),
        "rot_median": float(np.median(rot)),
        "trans_mean": float(tr.mean()) if metric and tr.size else None,
        "trans_median": float(np.median(tr)) if metric and tr.size else None,
        "add_01d": float(add_ok) if metric else None,
        "proj_5px": float(proj_ok) if metric else None,
        "acc_pi_6": metrics.acc_pi_over_6(rot),
        "pose_score_auc": pose_score_auc(records) if metric else None,
    }


def pose_score_auc(records: Sequence[PoseRecord]) -> float | None:
    """The ROC AUC of the poses' ``pose_score`` for ADD(-S) < 0.1 d (the chance that a right pose
    scores above a wrong one), over the poses that have a score; None when the records hold no
    score or only right (or only wrong) poses."""
    scored = [r for r in records if r.pose.pose_score is not None]
    right = np.array([r.add < metrics.ADD_FRACTION * r.diameter for r in scored], bool)
    auc = metrics.roc_auc(np.array([r.pose.pose_score for r in scored], float), right)
    return None if not np.isfinite(auc) else auc


#: The rotation-error bands a viewpoint row counts (degrees): right, off, a side for another,
#: front for back (a half-turn).
ERROR_BANDS = ((0.0, 30.0), (30.0, 90.0), (90.0, 150.0), (150.0, 180.0))


def error_bands(rot: np.ndarray) -> dict[str, float]:
    """The share of ``rot`` (degrees) in each of :data:`ERROR_BANDS` (the last one closed)."""
    out = {}
    for lo, hi in ERROR_BANDS:
        inside = (rot >= lo) & ((rot < hi) if hi < 180.0 else (rot <= hi))
        out[f"{lo:.0f}-{hi:.0f}"] = float(np.mean(inside)) if rot.size else 0.0
    return out


def viewpoint_row(records: Sequence[PoseRecord]) -> dict:
    """One Table II row: the median rotation error (failures at 180°), Acc@π/6, the share in each
    error band, how many poses and how many failed; for a symmetric class also the plain
    (symmetry-blind) median and Acc@π/6."""
    rot = np.asarray([r.rot_err for r in records], float)
    row = {
        "median_deg": float(np.median(rot)),
        "acc_pi_6": metrics.acc_pi_over_6(rot),
        "bands": error_bands(rot),
        "n": int(rot.size),
        "failed": int(sum(r.failed for r in records)),
    }
    if any(r.symmetric for r in records):
        plain = np.asarray([r.rot_err if np.isnan(r.rot_err_plain) else r.rot_err_plain for r in records])
        row["median_deg_plain"] = float(np.median(plain))
        row["acc_pi_6_plain"] = metrics.acc_pi_over_6(plain)
    return row


def tables(
    records: Sequence[PoseRecord],
    variants: Sequence[str],
    groups: Sequence[str],
    row: Callable[[str, list[PoseRecord]], dict],
) -> dict[str, dict[str, dict]]:
    """Per variant (in ``variants``' order): ``row(variant, records)`` for each of ``groups`` that
    has records (in ``groups``' order), then ``"all"`` over the variant's records."""
    out = {}
    for variant in variants:
        mine = [r for r in records if r.variant == variant]
        table = {}
        for g in groups:
            rs = [r for r in mine if r.group == g]
            if rs:
                table[g] = row(variant, rs)
        table["all"] = row(variant, mine)
        out[variant] = table
    return out


def error_curves(
    records: Sequence[PoseRecord], variants: Sequence[str], error: Callable[[PoseRecord], float]
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Per variant with a finite error: (variant, the sorted errors, the share at or below each)."""
    curves = []
    for variant in variants:
        e = np.array([error(r) for r in records if r.variant == variant], float)
        e = np.sort(e[np.isfinite(e)])
        if len(e):
            curves.append((variant, e, np.arange(1, len(e) + 1) / len(e)))
    return curves


def detection_scores(
    gt: BopDataset,
    detections: list[Detection],
    images: set[tuple[int, int]],
    threshold: float,
    object_ids: list[int],
) -> dict:
    """Per object of ``object_ids`` (the detector's), AP@0.5 against ``bbox_visib`` (instances
    under :data:`BOP_MIN_VISIB` visible are ignored), recall and precision at ``threshold``; and
    their means over the objects."""
    table = {}
    for o in sorted(object_ids):
        truth: dict = {k: [] for k in images}
        for i in gt.instances:
            if i.obj_id == o and (i.scene_id, i.im_id) in images:
                truth[(i.scene_id, i.im_id)].append((i.bbox_visib, i.visib_fract < BOP_MIN_VISIB))
        dets = [((d.scene_id, d.im_id), d.score, d.bbox) for d in detections if d.obj_id == o]
        s = metrics.detection_ap(dets, truth, 0.5, threshold)
        if s.num_gt:
            table[gt.object_name(o)] = {
                "ap50": s.ap, "recall": s.recall, "precision": s.precision, "n": s.num_gt,
            }  # fmt: skip
    rows = list(table.values())
    table["all"] = {
        "ap50": float(np.mean([r["ap50"] for r in rows])) if rows else float("nan"),
        "recall": float(np.mean([r["recall"] for r in rows])) if rows else float("nan"),
        "precision": float(np.nanmean([r["precision"] for r in rows])) if rows else float("nan"),
        "n": int(sum(r["n"] for r in rows)),
    }
    return {"threshold": threshold, "objects": table}
