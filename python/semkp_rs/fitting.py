"""One fit path for every estimator (instances and classes): the call's arguments checked once,
then each object's keypoints fitted into an :class:`~semkp_rs.poses.ObjectPose`.

Two kinds of error, kept apart (:mod:`semkp_rs.errors`): a bad K, distortion vector, method,
weighting or fit option is the caller's — an :class:`ArgumentError` raised by the ``check_*``
functions before any work; a fit that the data does not allow (too few confident keypoints,
collinear keypoints, an ill-conditioned system, EPnP finding nothing) is a
:class:`FitError` that :func:`fit_object` reports in the pose (``Status.FAILED`` and a
:class:`~semkp_rs.poses.Failure`), so one bad object never costs the others of a frame.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from semkp_rs._core import (
    FitError,
    FitOptions,
    InvalidIntrinsicsError,
    InvalidParameterError,
    ShapeModel,
    check_intrinsics,
    fit_full_perspective,
    fit_weak_perspective,
)
from semkp_rs.camera import project
from semkp_rs.poses import (
    Failure,
    Method,
    MetricPose,
    ObjectPose,
    Status,
    WeakPerspectivePose,
    Weighting,
    parse_method,
    parse_weighting,
)

#: OpenCV's distortion vector lengths (k1,k2,p1,p2[,k3[,k4,k5,k6[,s1..s4[,τx,τy]]]]).
DIST_LENGTHS = (4, 5, 8, 12, 14)

#: Smallest weight, relative to the largest confidence of the object: keeps every keypoint in the
#: fit (the fit needs ≥ 4 positive weights) while letting confident ones dominate.
WEIGHT_FLOOR = 1e-3


def check_K(K) -> np.ndarray | None:
    """K by the core's rules (``check_intrinsics``); None passes. Any malformed K — a wrong shape,
    NaN, a negative focal length — is an :class:`InvalidIntrinsicsError`."""
    return None if K is None else check_intrinsics(K)


def check_dist(dist, K: np.ndarray | None) -> np.ndarray | None:
    """OpenCV distortion coefficients (4, 5, 8, 12 or 14 finite values), which need K."""
    if dist is None:
        return None
    if K is None:
        raise InvalidIntrinsicsError("distortion coefficients need the intrinsics K")
    try:
        d = np.asarray(dist, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise InvalidIntrinsicsError(f"distortion must be numbers, got {dist!r}") from None
    if d.size not in DIST_LENGTHS or not np.all(np.isfinite(d)):
        raise InvalidIntrinsicsError(f"distortion must have 4, 5, 8, 12 or 14 finite values, got {d.size}")
    return d


def check_method(method, weighting, K: np.ndarray | None) -> tuple[Method, Weighting]:
    """The fit method (default: ``fp`` with K, else ``wp``) and weighting, as enums."""
    m = parse_method(method if method is not None else ("fp" if K is not None else "wp"))
    w = parse_weighting(weighting)
    if K is None and m.needs_intrinsics:
        raise InvalidIntrinsicsError(f"method '{m.value}' needs the intrinsics K")
    return m, w


def fit_options(options: FitOptions | None = None, **scalars) -> FitOptions:
    """The estimator's fit options: ``options`` as given, or built (and so checked, by the core)
    from ``lam``, ``robust``, ``robust_scale``; not both."""
    given = {k: v for k, v in scalars.items() if v is not None}
    if options is None:
        return FitOptions(**given)
    if not isinstance(options, FitOptions):
        kind = type(options).__name__
        raise InvalidParameterError(f"fit_options must be a semkp_rs.FitOptions, got {kind}")
    if given:
        raise InvalidParameterError(f"give either fit_options or {', '.join(sorted(given))}, not both")
    return options


def fit_weights(confidences: np.ndarray, weighting: Weighting, method: Method) -> np.ndarray:
    """Per keypoint its weight in the fit: the confidence, floored at :data:`WEIGHT_FLOOR` of the
    object's largest (so no keypoint drops out by a zero heatmap); 1 for ``uniform`` weighting
    and for the EPnP baseline (which takes no weights)."""
    if weighting is Weighting.UNIFORM or method is Method.EPNP:
        return np.ones(len(confidences))
    return np.maximum(confidences, WEIGHT_FLOOR * max(float(np.max(confidences, initial=0.0)), 1e-12))


#: A fit result → the solution to report: ``(R, t, scale or None, coeffs, residual, took an
#: alternative)``. The default is the fit's own; the class estimator picks among planar solutions
#: by its viewpoint prior.
Solution = Callable[[object, "np.ndarray | None"], tuple]


def own_solution(result, K: np.ndarray | None) -> tuple:
    """The fit's own solution (its lowest residual)."""
    scale = getattr(result, "scale", None) if K is None else None
    return result.R, result.t, scale, result.coeffs, result.residual, False


def fit_object(
    obj_id: int,
    model: ShapeModel,
    keypoints: np.ndarray,
    confidences: np.ndarray,
    *,
    K: np.ndarray | None,
    dist: np.ndarray | None,
    method: Method,
    weighting: Weighting,
    options: FitOptions,
    name: str | None = None,
    solution: Solution = own_solution,
) -> ObjectPose:
    """One object's pose from its keypoints (image pixels) on checked arguments (``check_*``);
    a fit the data does not allow is returned as a failed pose, not raised."""
    weights = fit_weights(confidences, weighting, method)
    pts = keypoints
    if dist is not None:
        pts = cv2.undistortPoints(keypoints.reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)
    common = dict(obj_id=obj_id, name=name, method=method, keypoints=keypoints, confidences=confidences,
                  weights=weights, K=K)  # fmt: skip
    try:
        if method is Method.EPNP:
            ok, rvec, tvec = cv2.solvePnP(model.mean, pts, K, None, flags=cv2.SOLVEPNP_EPNP)
            if not ok:
                raise FitError("OpenCV's EPnP found no pose")
            R = cv2.Rodrigues(rvec)[0]
            res = 0.5 * float(((project(model.mean, R, tvec.ravel(), K) - pts) ** 2).sum())
            return ObjectPose(
                pose=MetricPose(R, tvec.ravel()), residual=res, status=Status.BASELINE,
                inliers=np.ones(len(pts), dtype=bool), coeffs=np.zeros(0), **common,
            )  # fmt: skip
        if method is Method.FP:
            r = fit_full_perspective(pts, K, model, weights=weights, options=options)
        else:
            r = fit_weak_perspective(pts, model, weights=weights, options=options)
        R, t, scale, coeffs, residual, alt = solution(r, K if method is Method.FP else None)
        pose = MetricPose(np.asarray(R), np.asarray(t)) if method is Method.FP else (
            WeakPerspectivePose(np.asarray(R), float(scale), np.asarray(t)))  # fmt: skip
        return ObjectPose(
            pose=pose, residual=float(residual), status=Status(r.status), inliers=r.inliers,
            coeffs=np.asarray(coeffs), alternatives=tuple(r.alternatives), chose_alternative=alt,
            **common,
        )  # fmt: skip
    except (FitError, cv2.error) as e:
        return ObjectPose(
            pose=None, residual=float("inf"), status=Status.FAILED,
            failure=Failure(type(e).__name__, str(e)), **common,
        )  # fmt: skip


__all__ = [
    "DIST_LENGTHS", "WEIGHT_FLOOR", "check_K", "check_dist", "check_method", "fit_object", "fit_options",
    "fit_weights", "own_solution",
]  # fmt: skip
