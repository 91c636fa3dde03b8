"""Pose error metrics (geodesic rotation error, translation error, ADD(-S), 2D projection error) and
the detector's (average precision and recall at an IoU)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semkp_rs._core import rotation_error_deg
from semkp_rs.camera import project


def roc_auc(scores: np.ndarray, correct: np.ndarray) -> float:
    """The probability that a right pose scores above a wrong one (ties count half); NaN when
    either kind is missing."""
    scores, correct = np.asarray(scores, float), np.asarray(correct, bool)
    pos, neg = scores[correct], scores[~correct]
    if not len(pos) or not len(neg):
        return float("nan")
    order = np.argsort(np.r_[pos, neg], kind="mergesort")
    ranks = np.empty(len(order))
    values = np.r_[pos, neg][order]
    # Average ranks over ties (Mann–Whitney U).
    i = 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and values[j + 1] == values[i]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2 + 1
        i = j + 1
    u = ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2
    return float(u / (len(pos) * len(neg)))


__all__ = [
    "DetectionScore",
    "acc_pi_over_6",
    "roc_auc",
    "add_error",
    "detection_ap",
    "adds_error",
    "projection_error",
    "rotation_error_deg",
    "translation_error",
]


def translation_error(t_est: np.ndarray, t_gt: np.ndarray) -> float:
    """‖t_est − t_gt‖ in the translations' units (LM-O: mm)."""
    return float(np.linalg.norm(np.asarray(t_est, float) - np.asarray(t_gt, float)))


def _transform(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return points @ np.asarray(R, float).T + np.asarray(t, float)


def add_error(points: np.ndarray, R_est, t_est, R_gt, t_gt) -> float:
    """ADD (Hinterstoisser et al. 2012): mean distance between corresponding model points."""
    d = _transform(points, R_est, t_est) - _transform(points, R_gt, t_gt)
    return float(np.linalg.norm(d, axis=1).mean())


def adds_error(points: np.ndarray, R_est, t_est, R_gt, t_gt, chunk: int = 1024) -> float:
    """ADD-S for symmetric objects: mean distance from each GT point to the closest estimated point."""
    gt = _transform(points, R_gt, t_gt)
    origin = gt.mean(axis=0)  # centre both sets: float32 distances stay accurate at large depths
    est = (_transform(points, R_est, t_est) - origin).astype(np.float32)
    gt = (gt - origin).astype(np.float32)
    est_sq = (est**2).sum(axis=1)
    nearest = np.empty(len(gt), np.float64)
    for i in range(0, len(gt), chunk):
        g = gt[i : i + chunk]
        d2 = (g**2).sum(axis=1)[:, None] + est_sq[None, :] - 2.0 * g @ est.T
        nearest[i : i + chunk] = np.sqrt(np.maximum(d2.min(axis=1), 0.0))
    return float(nearest.mean())


def projection_error(points: np.ndarray, K: np.ndarray, R_est, t_est, R_gt, t_gt) -> float:
    """Mean 2D distance (px) between the model points projected with both poses."""
    d = project(points, R_est, t_est, K) - project(points, R_gt, t_gt, K)
    return float(np.linalg.norm(d, axis=1).mean())


#: ADD(-S) counts a pose right below this fraction of the object's diameter (BOP's, the paper's
#: follow-up's "ADD(-S)@0.1d").
ADD_FRACTION = 0.1
#: The 2D projection metric counts a pose right below this mean error, px.
PROJECTION_PX = 5.0


def acc_pi_over_6(rotation_errors_deg) -> float:
    """Fraction of rotation errors below π/6 (30°), the viewpoint accuracy of PASCAL3D+ papers."""
    e = np.asarray(rotation_errors_deg, float)
    return float(np.mean(e < 30.0)) if e.size else float("nan")


#: Lowest detector score kept when scoring AP: below it a detection changes AP by almost nothing
#: (the operating threshold, for the poses, is the detector model's own).
AP_SCORE_FLOOR = 0.05
#: Points of the interpolated precision–recall curve (COCO's 101: recall 0, 0.01, …, 1).
AP_RECALL_POINTS = np.linspace(0.0, 1.0, 101)


@dataclass(frozen=True)
class DetectionScore:
    """Average precision of one class at one IoU, and recall/precision at an operating score."""

    ap: float
    recall: float  # at the operating threshold
    precision: float  # at the operating threshold
    num_gt: int
    num_detections: int


def detection_ap(
    detections: list[tuple[object, float, np.ndarray]],
    ground_truth: dict[object, list[tuple[np.ndarray, bool]]],
    iou_threshold: float = 0.5,
    operating_score: float = 0.0,
) -> DetectionScore:
    """COCO-style (101-point interpolated) average precision of one class.

    ``detections`` are ``(image key, score, [x, y, w, h])``; ``ground_truth`` maps each image key to
    its ``(box, ignore)`` pairs. Detections are matched greedily, best score first, to the unmatched
    box of highest IoU ≥ ``iou_threshold``; one that matches an ``ignore`` box (e.g. an instance
    under 10 % visible) counts neither way, as in BOP and COCO's crowd regions.
    """
    from semkp_rs.object_detector import box_iou

    num_gt = sum(not ign for boxes in ground_truth.values() for _, ign in boxes)
    used = {k: np.zeros(len(v), bool) for k, v in ground_truth.items()}
    order = sorted(range(len(detections)), key=lambda i: -detections[i][1])
    tp, scores = [], []
    for i in order:
        key, score, box = detections[i]
        gts = ground_truth.get(key, [])
        if not gts:
            tp.append(False)
            scores.append(score)
            continue
        ious = box_iou(np.asarray(box, float), np.array([b for b, _ in gts]))
        ignore = np.array([ign for _, ign in gts])
        # A real box first (unmatched, best IoU); an ignore box only when no real one matches.
        cand = np.where(~used[key] & ~ignore & (ious >= iou_threshold), ious, -1.0)
        j = int(np.argmax(cand))
        if cand[j] >= 0:
            used[key][j] = True
            tp.append(True)
            scores.append(score)
        elif np.any(ignore & (ious >= iou_threshold)):
            continue
        else:
            tp.append(False)
            scores.append(score)
    tp_a = np.array(tp, bool)
    scores_a = np.array(scores, float)
    if num_gt == 0:
        return DetectionScore(float("nan"), float("nan"), float("nan"), 0, len(tp_a))
    ctp = np.cumsum(tp_a)
    recall = ctp / num_gt
    precision = ctp / np.arange(1, len(tp_a) + 1)
    # Precision envelope (monotone from the right), sampled at the recall points.
    envelope = np.maximum.accumulate(precision[::-1])[::-1] if len(precision) else precision
    idx = np.searchsorted(recall, AP_RECALL_POINTS, side="left")
    ap = float(np.mean([envelope[i] if i < len(envelope) else 0.0 for i in idx]))
    at = scores_a >= operating_score
    n_at = int(at.sum())
    rec = float(tp_a[at].sum() / num_gt)
    prec = float(tp_a[at].sum() / n_at) if n_at else float("nan")
    return DetectionScore(ap, rec, prec, num_gt, len(tp_a))
