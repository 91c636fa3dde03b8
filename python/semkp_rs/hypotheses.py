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
from semkp_rs.fitting import fit_object, own_solution
from semkp_rs.heatmaps import decode_heatmaps
from semkp_rs.pose_score import pose_features, uncalibrated_score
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
    m = maps.astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    around = np.stack([cv2.dilate(m[j], kernel) for j in range(p)])  # OpenCV: ≤ 128 channels at once
    js, ys, xs = np.nonzero((m >= around) & (m > 0))
    v = m[js, ys, xs]
    # By map, then value (best first); equal values keep raster order. Each map's first k.
    order = np.lexsort((-v, js))
    js, ys, xs, v = js[order], ys[order], xs[order], v[order]
    rank = np.arange(len(js)) - np.searchsorted(js, js)
    top = rank < k
    pos, val = np.zeros((p, k, 2)), np.zeros((p, k))
    pos[js[top], rank[top]] = np.stack([xs[top] + 0.5, ys[top] + 0.5], axis=1)
    val[js[top], rank[top]] = v[top]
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
    return log_agreement(sample_heatmaps(maps, points_heat))


def log_agreement(values: np.ndarray):
    """The heatmap score of heatmap values at reprojected keypoints (..., p): the mean of
    ``log(max(value, SCORE_FLOOR))`` over the last axis."""
    return np.mean(np.log(np.maximum(values, SCORE_FLOOR)), axis=-1)


@dataclass(frozen=True)
class PoseArrays:
    """n poses of one kind as arrays: rotations ``R`` (n, 3, 3), translations ``t`` ((n, 3) in
    the camera for metric poses, (n, 2) in pixels for weak perspective), ``scale`` (n,) for weak
    perspective (None for metric poses) and shape coefficients ``coeffs`` (n, k)."""

    R: np.ndarray
    t: np.ndarray
    scale: np.ndarray | None
    coeffs: np.ndarray

    @classmethod
    def of(cls, poses: list, coeffs: list) -> PoseArrays:
        metric = isinstance(poses[0], MetricPose)
        k = max((len(c) for c in coeffs if c is not None), default=0)
        c = np.array([np.zeros(k) if c is None or len(c) == 0 else np.asarray(c, float) for c in coeffs])
        return cls(
            np.stack([q.R for q in poses]),
            np.stack([q.t if metric else q.translation_2d for q in poses]),
            None if metric else np.array([q.scale for q in poses]),
            c.reshape(len(poses), k),
        )  # fmt: skip

    @classmethod
    def concat(cls, parts: list[PoseArrays]) -> PoseArrays:
        scale = None if parts[0].scale is None else np.concatenate([a.scale for a in parts])
        return cls(*(np.concatenate([getattr(a, f) for a in parts]) for f in ("R", "t")), scale,
                   np.concatenate([a.coeffs for a in parts]))  # fmt: skip

    def project(self, model: ShapeModel, K: np.ndarray | None) -> np.ndarray:
        """The shape's keypoints (n, p, 2) in image pixels under each pose; NaN behind the camera."""
        n = len(self.R)
        if self.coeffs.shape[1] == 0 or not np.any(self.coeffs):
            X = np.broadcast_to(model.mean, (n, *model.mean.shape))
        else:
            X = model.mean[None] + np.einsum("nk,kpj->npj", self.coeffs, model.basis)
        rotated = np.einsum("nij,npj->npi", self.R, X)
        if self.scale is None:
            cam = rotated + self.t[:, None, :]
            uvw = cam @ K.T
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.where(cam[..., 2:] > 0, uvw[..., :2] / uvw[..., 2:], np.nan)
        return self.scale[:, None, None] * rotated[..., :2] + self.t[:, None, :]


def project_poses(poses: list, coeffs: list, model: ShapeModel, K: np.ndarray | None) -> np.ndarray:
    """The shape's keypoints (n, p, 2) in image pixels under n poses of one kind (metric with K,
    or weak perspective) with their coefficients; NaN behind the camera."""
    return PoseArrays.of(poses, coeffs).project(model, K)


def project_pose(pose, model: ShapeModel, coeffs, K: np.ndarray | None) -> np.ndarray:
    """The shape's keypoints (p, 2) in image pixels under a metric (with K) or weak-perspective
    pose (:func:`project_poses` of one)."""
    return project_poses([pose], [coeffs], model, K)[0]


def reprojected_keypoints(pose, model, K, dist) -> np.ndarray:
    """A pose's model keypoints (p, 2) in the image as the camera saw them: projected with ``K``
    (or placed by a weak-perspective pose), then distorted by ``dist`` when given; NaN behind the
    camera."""
    uv = project_pose(pose.pose, model, pose.coeffs, K)
    if dist is None or K is None:
        return uv
    # Distort through the normalised image plane: OpenCV projects (x, y, 1) with K and dist.
    ok = np.all(np.isfinite(uv), axis=1)
    if ok.any():
        norm = np.linalg.solve(K, np.c_[uv[ok], np.ones(int(ok.sum()))].T).T
        zero = np.zeros(3)
        uv = uv.copy()
        uv[ok] = cv2.projectPoints(norm, zero, zero, K, np.asarray(dist, float))[0].reshape(-1, 2)
    return uv


def pose_agreement(pose, model, maps: np.ndarray, crop, codec, K, dist) -> tuple[float, np.ndarray]:
    """A fitted pose's heatmap score and its :data:`~semkp_rs.pose_score.FEATURES` against the
    object's heatmaps ``maps`` (p, h, w) of ``crop`` (``pose.box`` is the crop's box). A class
    pose fitted with its keypoints reordered is compared with the heatmaps in that order."""
    if pose.keypoint_order is not None:
        maps = maps[pose.keypoint_order]
    uv = reprojected_keypoints(pose, model, K, dist)
    values = sample_heatmaps(maps, codec.to_heatmap(crop, uv))
    agreement = float(log_agreement(values))
    peaks = maps.reshape(len(maps), -1).max(axis=1)
    inliers = pose.inliers
    if pose.keypoint_order is not None and inliers is not None:
        inliers = inliers[pose.keypoint_order]
    return agreement, pose_features(values, peaks, agreement, uv, pose.box, inliers)


def score_pose(pose, model, maps: np.ndarray, crop, codec, K, dist, calibration):
    """``pose`` with its ``heatmap_score`` and ``pose_score`` (:func:`pose_agreement`; the
    calibration's probability, or without one the uncalibrated score); unchanged when the fit
    failed."""
    if pose.pose is None:
        return pose
    log_agreement, features = pose_agreement(pose, model, maps, crop, codec, K, dist)
    if calibration is None:
        score = uncalibrated_score(log_agreement)
    else:
        score = calibration.probability(features, pose.obj_id)
    return replace(pose, heatmap_score=log_agreement, pose_score=score)


def _refined_peaks(maps: np.ndarray, peaks: np.ndarray) -> np.ndarray:
    """Secondary peaks' sub-pixel positions (heatmap coordinates): for each map ``maps[i]`` (n, h,
    w), the decoder's step on it with everything beyond :data:`INLIER_RADIUS` of ``peaks[i]``
    (n, 2) cleared — all in one decode."""
    h, w = maps.shape[1:]
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    near = (xs[None] - peaks[:, :1, None]) ** 2 + (ys[None] - peaks[:, 1:, None]) ** 2 <= INLIER_RADIUS**2
    pos, _ = decode_heatmaps(np.where(near, maps, 0.0))
    return pos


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


def _sampled(model, peaks_img, values, K, method: Method, options: FitOptions, samples: int, rng):
    """The fits of ``samples`` random subsets at random peaks, in one batch (each subset's
    keypoints at their drawn peaks, the rest weight 0) → (their :class:`PoseArrays`, a function
    from an index to that fit's result), or None when there are none. Subsets with fewer than 4
    keypoints are left out; a batch the data refuse is fitted one by one."""
    p = len(values)
    if samples == 0 or p < 4:
        return None
    weights, pick = draw_subsets(values, samples, rng)
    keep = (weights > 0).sum(axis=1) >= 4
    weights, pick = weights[keep], pick[keep]
    if not len(weights):
        return None
    pts = peaks_img[np.arange(p)[None, :], pick]  # (n, p, 2)
    try:
        if method is Method.FP:
            fits = fit_full_perspective_batch(pts, K, model, weights=weights, options=options)
        else:
            fits = fit_weak_perspective_batch(pts, model, weights=weights, options=options)
    except FitError:  # one degenerate subset fails the batch: fit them singly, keep the others
        single = [_candidate(model, pts[i], weights[i], K, method, options) for i in range(len(weights))]
        single = [r for r in single if r is not None]
        if not single:
            return None
        arrays = PoseArrays.of([r[0] for r in single], [r[1] for r in single])
        return arrays, lambda i: single[i][2]
    coeffs = np.asarray(fits.coeffs).reshape(len(weights), -1)
    if method is Method.FP:
        arrays = PoseArrays(np.asarray(fits.R), np.asarray(fits.t), None, coeffs)
    else:
        arrays = PoseArrays(np.asarray(fits.R), np.asarray(fits.t), np.asarray(fits.scale), coeffs)
    return arrays, fits.__getitem__


def _refit_on_inliers(
    base, model, maps, crop, codec, peaks_heat, values, uv_heat, K, method, weighting, options, solution
) -> ObjectPose:
    """The fit of each keypoint at the peak nearest the pose's reprojection ``uv_heat`` (heatmap
    coordinates) within :data:`INLIER_RADIUS` (its value the confidence; the argmax keeps the
    decoder's sub-pixel position), the keypoints with none at weight 0."""
    p = len(maps)
    pts, conf = base.keypoints.copy(), np.zeros(p)
    d = np.linalg.norm(peaks_heat - uv_heat[:, None, :], axis=2)
    d[values <= 0] = np.inf
    nearest = np.argmin(d, axis=1)
    inlier = d[np.arange(p), nearest] <= INLIER_RADIUS
    conf[inlier] = values[inlier, nearest[inlier]]
    second = np.nonzero(inlier & (nearest > 0))[0]  # the argmax keeps the decoder's position
    if len(second):
        pts[second] = codec.to_image(crop, _refined_peaks(maps[second], peaks_heat[second, nearest[second]]))
    return fit_object(
        base.obj_id, model, pts, conf, K=K, dist=None, method=method, weighting=weighting,
        options=options, name=base.name, solution=solution,
    )  # fmt: skip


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
    solution=own_solution,
    penalty=None,
) -> ObjectPose:
    """The best-scoring pose among ``base`` (the plain fit of the argmax keypoints), its
    alternatives and ``samples`` fits of random keypoint subsets at random top peaks, refined on
    the peaks it explains; ``base`` itself when no candidate scores higher. ``maps`` are the
    object's heatmaps (p, h, w) of the crop ``crop``; ``solution`` chooses among a planar shape's
    solutions in the refit, as in the plain fit (:func:`~semkp_rs.fitting.fit_object`).
    ``penalty`` (rotations (n, 3, 3), translations → (n,) ≥ 0) is taken off each candidate's
    score: a class's viewpoint prior (:func:`prior_penalty`). The poses keep their plain
    ``heatmap_score``."""
    peaks_heat, values = local_peaks(maps)
    peaks_img = codec.to_image(crop, peaks_heat.reshape(-1, 2)).reshape(peaks_heat.shape)
    # Subsets are small and chosen to be right: plain least squares, the estimator's prior, a
    # short iteration budget.
    minimal = options.replace(max_iter=MINIMAL_MAX_ITER, tol=MINIMAL_TOL, robust=False)
    own = []  # (pose, coeffs): the plain fit and its alternatives
    if base.pose is not None:
        own.append((base.pose, base.coeffs))
        for alt in base.alternatives:
            R, t = np.asarray(alt["R"]), np.asarray(alt["t"])
            pose = MetricPose(R, t) if method is Method.FP else WeakPerspectivePose(R, float(alt["scale"]), t)
            own.append((pose, np.asarray(alt["coeffs"])))
    sampled = _sampled(model, peaks_img, values, K, method, minimal, samples, rng)
    parts = ([PoseArrays.of([c[0] for c in own], [c[1] for c in own])] if own else []) + (
        [sampled[0]] if sampled else []
    )
    if not parts:
        return base
    cands = PoseArrays.concat(parts)
    uv = cands.project(model, K)
    plain = heatmap_score(maps, codec.to_heatmap(crop, uv))  # every candidate at once
    cost = np.zeros(len(plain)) if penalty is None else np.asarray(penalty(cands.R, cands.t), float)
    scores = plain - cost
    k = int(np.argmax(scores))  # the first of equals: the plain fit wins ties
    best_score = float(scores[k])
    if own and k == 0:
        return replace(base, heatmap_score=float(plain[k]))
    refined = _refit_on_inliers(
        base, model, maps, crop, codec, peaks_heat, values, codec.to_heatmap(crop, uv[k]), K, method,
        weighting, options, solution,
    )  # fmt: skip
    if refined.pose is not None:
        uv_refined = project_pose(refined.pose, model, refined.coeffs, K)
        s = float(heatmap_score(maps, codec.to_heatmap(crop, uv_refined)))
        ref = PoseArrays.of([refined.pose], [refined.coeffs])
        s_cost = 0.0 if penalty is None else float(np.asarray(penalty(ref.R, ref.t))[0])
        # Sub-pixel peaks and all inliers make the refit the better geometry; it stands unless it
        # explains the heatmaps clearly worse than the candidate it came from.
        if s - s_cost >= best_score - REFINE_TOLERANCE:
            return replace(refined, keypoints=base.keypoints, confidences=base.confidences, heatmap_score=s)
    if k < len(own):  # an alternative of the plain fit: its own fields
        return replace(base, pose=own[k][0], coeffs=np.asarray(own[k][1]), heatmap_score=float(plain[k]))
    # A sampled candidate (the plain fit may have failed: it has a pose now, and no failure).
    fit = sampled[1](k - len(own))
    pose = MetricPose(fit.R, fit.t) if method is Method.FP else WeakPerspectivePose(fit.R, fit.scale, fit.t)
    return replace(
        base, pose=pose, coeffs=np.asarray(fit.coeffs), residual=float(fit.residual),
        status=fit.status, heatmap_score=float(plain[k]), alternatives=(), failure=None,
        inliers=np.asarray(fit.inliers),
    )  # fmt: skip


__all__ = [
    "heatmap_score",
    "hypothesis_fit",
    "local_peaks",
    "pose_agreement",
    "project_pose",
    "project_poses",
    "reprojected_keypoints",
    "sample_heatmaps",
    "score_pose",
]
