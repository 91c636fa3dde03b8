"""Pose hypotheses scored against the heatmaps.

A fit takes microseconds, so instead of one fit of each heatmap's argmax the pipeline can afford
many: candidate poses from small subsets of keypoints, each keypoint at one of its heatmap's top
local maxima (a symmetric-looking part's second peak is often the right one), plus the plain
all-keypoint fit and its planar alternatives. Each candidate is scored by how well its
reprojected keypoints agree with *all* heatmaps — the mean over keypoints of the log heatmap
value at the reprojected point, truncated at :data:`SCORE_FLOOR` so an occluded keypoint costs a
bounded amount — and the best is refined on the peaks it explains.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from semkp_rs._core import (
    FitError,
    FitOptions,
    ShapeModel,
    fit_full_perspective,
    fit_full_perspective_batch,
    fit_weak_perspective,
    fit_weak_perspective_batch,
)
from semkp_rs.codec import HeatmapCodec
from semkp_rs.crop import CropTransform
from semkp_rs.fitting import fit_object
from semkp_rs.heatmaps import decode_heatmaps
from semkp_rs.poses import Method, MetricPose, ObjectPose, WeakPerspectivePose, Weighting

#: Heatmap values below this count as this (log-score truncation): a keypoint the object hides
#: lowers a pose's score by a bounded amount instead of vetoing it.
SCORE_FLOOR = 0.02
#: Local maxima kept per heatmap (the argmax and the runners-up).
PEAKS_PER_KEYPOINT = 3
#: Keypoints per sampled subset (≥ 4: the fits' minimum of positive weights; 6 over-determine a
#: rigid pose enough that one wrong peak shows in its residual).
SUBSET_SIZE = 6
#: A refined pose takes the peak nearest each reprojected keypoint within this distance (heatmap px).
INLIER_RADIUS = 2.0
#: The candidates' fits stop early: a candidate only has to be scored, and the best one is refit
#: with the estimator's own options.
MINIMAL_MAX_ITER = 30
MINIMAL_TOL = 1e-5
#: The refit on the best candidate's inliers is kept unless its score is lower by more than this.
REFINE_TOLERANCE = 0.05


@dataclass(frozen=True)
class Peaks:
    """Each heatmap's top local maxima: ``positions`` (p, k, 2) in image pixels, ``values``
    (p, k), best first; a heatmap with fewer maxima has value 0 in its remaining slots."""

    positions: np.ndarray
    values: np.ndarray


def local_peaks(maps: np.ndarray, k: int = PEAKS_PER_KEYPOINT) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest 3×3 local maxima of each heatmap (p, h, w): positions (p, k, 2) at pixel
    centres in heatmap coordinates, values (p, k), best first (value 0 past the last maximum)."""
    p, h, w = maps.shape
    pos = np.zeros((p, k, 2))
    val = np.zeros((p, k))
    kernel = np.ones((3, 3), np.uint8)
    for j in range(p):
        m = maps[j].astype(np.float32)
        is_max = (m >= cv2.dilate(m, kernel)) & (m > 0)
        ys, xs = np.nonzero(is_max)
        order = np.argsort(-m[ys, xs], kind="stable")[:k]
        n = len(order)
        pos[j, :n] = np.stack([xs[order] + 0.5, ys[order] + 0.5], axis=1)
        val[j, :n] = m[ys[order], xs[order]]
    return pos, val


def sample_heatmaps(maps: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Each heatmap's bilinear value at its point (heatmap coordinates, pixel j covering [j, j+1));
    0 off the heatmap. ``points`` (p, 2), or (n, p, 2) for n poses at once → (p,) or (n, p)."""
    p, h, w = maps.shape
    x, y = points[..., 0] - 0.5, points[..., 1] - 0.5
    inside = np.isfinite(x) & np.isfinite(y) & (x >= -0.5) & (x <= w - 0.5) & (y >= -0.5) & (y <= h - 0.5)
    xc, yc = np.clip(np.nan_to_num(x), 0, w - 1), np.clip(np.nan_to_num(y), 0, h - 1)
    x0, y0 = (
        np.minimum(np.floor(xc).astype(int), w - 2 if w > 1 else 0),
        np.minimum(np.floor(yc).astype(int), h - 2 if h > 1 else 0),
    )
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = xc - x0, yc - y0
    r = np.broadcast_to(np.arange(p), x0.shape)
    v = (maps[r, y0, x0] * (1 - fx) * (1 - fy) + maps[r, y0, x1] * fx * (1 - fy)
         + maps[r, y1, x0] * (1 - fx) * fy + maps[r, y1, x1] * fx * fy)  # fmt: skip
    return np.where(inside, v, 0.0)


def heatmap_score(maps: np.ndarray, points_heat: np.ndarray):
    """A pose's agreement with the heatmaps: the mean over keypoints of ``log(max(value,
    SCORE_FLOOR))`` at its reprojected keypoints (heatmap coordinates); 0 is perfect. For
    ``points_heat`` (n, p, 2), the n poses' scores at once."""
    v = sample_heatmaps(maps, points_heat)
    return np.mean(np.log(np.maximum(v, SCORE_FLOOR)), axis=-1)


def project_poses(poses: list, coeffs: list, model: ShapeModel, K: np.ndarray | None) -> np.ndarray:
    """The shape's keypoints (n, p, 2) in image pixels under n poses of one kind (metric with K,
    or weak perspective) with their coefficients; NaN behind the camera."""
    R = np.stack([q.R for q in poses])
    rigid = all(c is None or len(c) == 0 for c in coeffs)
    X = model.mean[None] if rigid else np.stack([model.shape(np.asarray(c)) for c in coeffs])
    rotated = np.einsum("nij,npj->npi", R, np.broadcast_to(X, (len(poses), *X.shape[1:])))
    if isinstance(poses[0], MetricPose):
        cam = rotated + np.stack([q.t for q in poses])[:, None, :]
        uvw = cam @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(cam[..., 2:] > 0, uvw[..., :2] / uvw[..., 2:], np.nan)
    scale = np.array([q.scale for q in poses])[:, None, None]
    return scale * rotated[..., :2] + np.stack([q.translation_2d for q in poses])[:, None, :]


def project_pose(pose, model: ShapeModel, coeffs, K: np.ndarray | None) -> np.ndarray:
    """The shape's keypoints (p, 2) in image pixels under a metric (with K) or weak-perspective
    pose (:func:`project_poses` of one)."""
    return project_poses([pose], [coeffs], model, K)[0]


def _refined_peak(heatmap: np.ndarray, peak: np.ndarray) -> np.ndarray:
    """A secondary peak's sub-pixel position (heatmap coordinates): the decoder's step on the map
    with everything beyond :data:`INLIER_RADIUS` of the peak cleared."""
    h, w = heatmap.shape
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    near = (xs - peak[0]) ** 2 + (ys - peak[1]) ** 2 <= INLIER_RADIUS**2
    pos, _ = decode_heatmaps(np.where(near, heatmap, 0.0)[None])
    return pos[0:1]


def _candidate(model, pts, weights, K, method: Method, options: FitOptions):
    """One fit of the given keypoints and weights → (pose, coeffs, fit result), or None if the
    data allow none."""
    try:
        if method is Method.FP:
            r = fit_full_perspective(pts, K, model, weights=weights, options=options)
            return MetricPose(r.R, r.t), r.coeffs, r
        r = fit_weak_perspective(pts, model, weights=weights, options=options)
        return WeakPerspectivePose(r.R, r.scale, r.t), r.coeffs, r
    except FitError:
        return None


def draw_subsets(values: np.ndarray, samples: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``samples`` random subsets of :data:`SUBSET_SIZE` keypoints (drawn in proportion to their
    best peak's value) and for each chosen keypoint one of its peaks (in proportion to the peaks'
    values): (weights (samples, p) of 1 for the chosen, 0 else; peak index (samples, p))."""
    p, k = values.shape
    m = min(SUBSET_SIZE, p)
    # Weighted sampling without replacement, vectorised: the m largest of u^(1/w) (Efraimidis–Spirakis).
    w = np.maximum(values[:, 0], 1e-6)
    keys = rng.random((samples, p)) ** (1.0 / w)
    chosen = np.argsort(-keys, axis=1)[:, :m]
    weights = np.zeros((samples, p))
    np.put_along_axis(weights, chosen, 1.0, axis=1)
    cum = np.cumsum(values, axis=1)
    total = cum[:, -1]
    u = rng.random((samples, p)) * total
    pick = (u[:, :, None] >= cum[None, :, :]).sum(axis=2)
    pick = np.minimum(pick, k - 1)
    weights[:, total <= 0] = 0.0  # a heatmap without a maximum gives no keypoint
    return weights, pick


def _sampled(base, model, peaks_img, values, K, method: Method, options: FitOptions, samples: int, rng):
    """The poses of ``samples`` random subsets at random peaks, fitted in one batch (each
    subset's keypoints at their drawn peaks, the rest weight 0); subsets with fewer than 4
    keypoints are left out, and a batch the data refuse is fitted one by one."""
    p = len(values)
    if samples == 0 or p < 4:
        return []
    weights, pick = draw_subsets(values, samples, rng)
    keep = (weights > 0).sum(axis=1) >= 4
    weights, pick = weights[keep], pick[keep]
    if not len(weights):
        return []
    pts = peaks_img[np.arange(p)[None, :], pick]  # (n, p, 2)
    try:
        if method is Method.FP:
            fits = fit_full_perspective_batch(pts, K, model, weights=weights, options=options)
        else:
            fits = fit_weak_perspective_batch(pts, model, weights=weights, options=options)
        results = [fits[i] for i in range(len(weights))]
    except FitError:  # one degenerate subset fails the batch: fit them singly, keep the others
        results = [_candidate(model, pts[i], weights[i], K, method, options) for i in range(len(weights))]
        return [r for r in results if r is not None]
    out = []
    for r in results:
        pose = MetricPose(r.R, r.t) if method is Method.FP else WeakPerspectivePose(r.R, r.scale, r.t)
        out.append((pose, r.coeffs, r))
    return out


def hypothesis_fit(
    base: ObjectPose,
    model: ShapeModel,
    maps: np.ndarray,
    crop: CropTransform,
    codec: HeatmapCodec,
    *,
    K: np.ndarray | None,
    method: Method,
    weighting: Weighting,
    options: FitOptions,
    samples: int,
    rng: np.random.Generator,
) -> ObjectPose:
    """The best-scoring pose among ``base`` (the plain fit of the argmax keypoints), its
    alternatives and ``samples`` fits of random keypoint subsets at random top peaks, refined on
    the peaks it explains; ``base`` itself when no candidate scores higher. ``maps`` are the
    object's heatmaps (p, h, w) of the crop ``crop``."""
    p = len(maps)
    peaks_heat, values = local_peaks(maps)
    peaks_img = np.stack([codec.to_image(crop, peaks_heat[:, i]) for i in range(peaks_heat.shape[1])], axis=1)
    # Subsets are small and chosen to be right: plain least squares, the estimator's prior, a
    # short iteration budget.
    minimal = FitOptions(lam=options.lam, max_iter=MINIMAL_MAX_ITER, tol=MINIMAL_TOL, robust=False)

    def score(pose, coeffs) -> float:
        return float(heatmap_score(maps, codec.to_heatmap(crop, project_pose(pose, model, coeffs, K))))

    cands = []  # (pose, coeffs, the fit's result or None for base's own)
    if base.pose is not None:
        cands.append((base.pose, base.coeffs, None))
        for alt in base.alternatives:
            R, t = np.asarray(alt["R"]), np.asarray(alt["t"])
            pose = MetricPose(R, t) if method is Method.FP else WeakPerspectivePose(R, float(alt["scale"]), t)
            cands.append((pose, np.asarray(alt["coeffs"]), None))
    cands += _sampled(base, model, peaks_img, values, K, method, minimal, samples, rng)
    if not cands:
        return base
    uv = project_poses([c[0] for c in cands], [c[1] for c in cands], model, K)
    scores = heatmap_score(maps, codec.to_heatmap(crop, uv))  # every candidate at once
    k = int(np.argmax(scores))  # the first of equals: the plain fit wins ties
    best_score = float(scores[k])
    best_pose, best_coeffs, best_fit = cands[k]
    if base.pose is not None and best_pose is base.pose:
        return replace(base, heatmap_score=best_score)
    # Refine on the peaks the best pose explains: each keypoint at its nearest peak within the
    # radius (its value the confidence), the rest at their argmax with the floor's weight.
    uv_heat = codec.to_heatmap(crop, project_pose(best_pose, model, best_coeffs, K))
    pts, conf_refined = base.keypoints.copy(), np.full(p, 0.0)
    for j in range(p):
        d = np.linalg.norm(peaks_heat[j] - uv_heat[j], axis=1)
        d[values[j] <= 0] = np.inf
        i = int(np.argmin(d))
        if d[i] <= INLIER_RADIUS:
            pts[j] = (
                base.keypoints[j]
                if i == 0
                else codec.to_image(crop, _refined_peak(maps[j], peaks_heat[j, i]))
            )
            conf_refined[j] = values[j, i]
    refined = fit_object(
        base.obj_id, model, pts, conf_refined, K=K, dist=None, method=method, weighting=weighting,
        options=options, name=base.name,
    )  # fmt: skip
    if refined.pose is not None:
        s = score(refined.pose, refined.coeffs)
        # Sub-pixel peaks and all inliers make the refit the better geometry; it stands unless it
        # explains the heatmaps clearly worse than the candidate it came from.
        if s >= best_score - REFINE_TOLERANCE:
            return replace(refined, keypoints=base.keypoints, confidences=base.confidences, heatmap_score=s)
    if best_fit is None:  # an alternative of the plain fit: its own fields
        return replace(base, pose=best_pose, coeffs=np.asarray(best_coeffs), heatmap_score=best_score)
    # A sampled candidate (the plain fit may have failed: it has a pose now, and no failure).
    return replace(
        base, pose=best_pose, coeffs=np.asarray(best_coeffs), residual=float(best_fit.residual),
        status=best_fit.status, heatmap_score=best_score, alternatives=(), failure=None,
        inliers=np.asarray(best_fit.inliers),
    )  # fmt: skip


__all__ = ["hypothesis_fit", "heatmap_score", "local_peaks", "project_pose", "sample_heatmaps"]
