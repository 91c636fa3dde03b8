"""PoseEstimator: image + boxes + object ids (+ K) → 6-DoF poses, through keypoints and the shape fit."""

from __future__ import annotations

import numbers
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from semkp_rs._core import (
    FitError,
    InvalidInputError,
    InvalidIntrinsicsError,
    InvalidParameterError,
    ShapeModel,
    check_intrinsics,
    fit_full_perspective,
    fit_weak_perspective,
)
from semkp_rs.camera import project
from semkp_rs.datasets.bop import load_keypoints
from semkp_rs.detector import KeypointDetector
from semkp_rs.errors import InvalidBoxError, ModelFileError, UnknownObjectError
from semkp_rs.files import asset_path
from semkp_rs.object_detector import ObjectDetector, default_detector_path
from semkp_rs.poses import (
    Method,
    MetricPose,
    ObjectPose,
    WeakPerspectivePose,
    Weighting,
    parse_method,
    parse_weighting,
    ray_rotation,
)
from semkp_rs.registry import build_registry

__all__ = ["DIST_LENGTHS", "WEIGHT_FLOOR", "ObjectPose", "PoseEstimator", "ray_rotation"]

#: OpenCV's distortion vector lengths (k1,k2,p1,p2[,k3[,k4,k5,k6[,s1..s4[,τx,τy]]]]).
DIST_LENGTHS = (4, 5, 8, 12, 14)

#: Smallest weight, relative to the largest confidence of the object: keeps every keypoint in the
#: fit (the fit needs ≥ 4 positive weights) while letting confident ones dominate.
WEIGHT_FLOOR = 1e-3


def default_keypoints_path() -> Path:
    """The LM-O objects' semantic 3D keypoints (mm) shipped beside the default network."""
    return asset_path("lmo_sample", "kpts3d.json")


def _is_real(x) -> bool:
    """A real number (numpy scalars included), not a bool."""
    return isinstance(x, numbers.Real) and not isinstance(x, (bool, np.bool_))


def _check_K(K) -> np.ndarray:
    """K by the core's rules (``check_intrinsics``), so a bad K fails the call, not each object."""
    try:
        return check_intrinsics(K)
    except InvalidInputError as e:
        raise InvalidIntrinsicsError(str(e)) from None


def _check_dist(dist, K) -> np.ndarray | None:
    if dist is None:
        return None
    if K is None:
        raise InvalidIntrinsicsError("distortion coefficients need the intrinsics K")
    d = np.asarray(dist, dtype=np.float64).ravel()
    if d.size not in DIST_LENGTHS or not np.all(np.isfinite(d)):
        raise InvalidIntrinsicsError(f"distortion must have 4, 5, 8, 12 or 14 finite values, got {d.size}")
    return d


def _check_options(method, weighting, K) -> tuple[Method, Weighting]:
    m, w = parse_method(method), parse_weighting(weighting)
    if K is None and m.needs_intrinsics:
        raise InvalidIntrinsicsError(f"method '{m.value}' needs the intrinsics K")
    return m, w


class PoseEstimator:
    """The paper's pipeline: stacked-hourglass keypoints weighted by their confidences, then the
    shape fit (``fp``: full perspective from weak-perspective starts; ``wp``; or the ``epnp``
    baseline: unweighted keypoints into OpenCV's EPnP).

    ``shape_models`` maps object ids to shape models of the network's objects; their keypoints
    are matched to the network's channels by name (``ShapeModel.keypoint_names``; a model without
    names is taken in channel order), see :mod:`semkp_rs.registry`.

    ``lam`` (None: estimated, see ``fit_full_perspective``), ``robust`` and ``robust_scale`` are
    passed to the fits; the robust loss is on by default, decided on LM-O's held-out frames
    (docs/evaluation.md).

    ``object_detector`` finds the boxes when :meth:`estimate` is given none; each of its classes
    must be an object of the keypoint model, under the same name.
    """

    def __init__(
        self,
        detector: KeypointDetector,
        shape_models: dict[int, ShapeModel],
        lam: float | None = None,
        robust: bool = True,
        robust_scale: float | None = None,
        object_detector: ObjectDetector | None = None,
    ):
        registry = build_registry(detector.info, shape_models)
        if object_detector is not None:
            for c in object_detector.info.classes:
                known = detector.objects.get(c.id)
                if known is None or known.name != c.name:
                    have = ", ".join(f"{o} {k.name}" for o, k in sorted(detector.objects.items()))
                    raise ModelFileError(
                        f"the object detector's class {c.id} ({c.name}) is not an object of the "
                        f"keypoint model (which has {have})"
                    )
        self.detector = detector
        self.object_detector = object_detector
        #: The objects this estimator can pose: network channels and shape model, matched by name.
        self.objects = registry
        #: Each object's shape model, its keypoints in the network's channel order.
        self.shape_models = {o: e.shape_model for o, e in registry.items()}
        # Checked once here, so a bad value is an error, not a failure of every object.
        if lam is not None and not (_is_real(lam) and np.isfinite(lam) and lam >= 0):
            raise InvalidParameterError(f"invalid lam: must be None or a finite number >= 0, got {lam!r}")
        if robust_scale is not None and not (
            _is_real(robust_scale) and np.isfinite(robust_scale) and robust_scale > 0
        ):
            raise InvalidParameterError(f"invalid robust_scale: must be None or > 0 px, got {robust_scale!r}")
        if robust_scale is not None and not robust:
            raise InvalidParameterError(
                "invalid robust_scale: given with robust=False, where it has no effect"
            )
        if not isinstance(robust, (bool, np.bool_)):
            raise InvalidParameterError(f"invalid robust: must be True or False, got {robust!r}")
        self.fit_options = dict(lam=lam, robust=bool(robust), robust_scale=robust_scale)

    @classmethod
    def from_files(
        cls,
        model: str | Path | None = None,
        keypoints: str | Path | None = None,
        threads: int | None = None,
        object_detector: str | Path | None = None,
        **fit_options,
    ) -> PoseEstimator:
        """A keypoint network (``.onnx``), rigid shape models from a ``kpts3d.json`` file and
        optionally an object detector (``.onnx``).

        Defaults: the shipped LM-O network and LM-O's keypoints; with the shipped network, also the
        shipped LM-O detector (another network gets a detector only when one is named).
        ``fit_options``: ``lam``, ``robust``, ``robust_scale`` (see the class).
        """
        detector = KeypointDetector(model, threads=threads)
        points, names = load_keypoints(Path(keypoints) if keypoints else default_keypoints_path())
        models = {
            o: ShapeModel(p, keypoint_names=names[o]) for o, p in points.items() if o in detector.objects
        }
        if object_detector is None and model is None and default_detector_path().is_file():
            object_detector = default_detector_path()
        boxes = ObjectDetector(object_detector, threads=threads) if object_detector is not None else None
        return cls(detector, models, object_detector=boxes, **fit_options)

    def estimate(
        self,
        image: np.ndarray,
        boxes=None,
        obj_ids=None,
        *,
        color: str,
        K=None,
        dist=None,
        method: str | None = None,
        weighting: str = "confidence",
        return_heatmaps: bool = False,
        score_threshold: float | None = None,
    ) -> list[ObjectPose]:
        """Poses of the objects in ``boxes`` ([x, y, w, h] each, with their ``obj_ids``) of one
        image; with neither, of every object the object detector finds (best score first).

        ``method`` defaults to ``fp`` when ``K`` is given, else ``wp``. ``dist``: OpenCV distortion
        coefficients; the keypoints are undistorted before the fit. ``weighting='uniform'`` gives
        every keypoint weight 1 (the paper's ablation). ``score_threshold``: the detector's
        operating score (default: the detector model's own).

        Timing: ``timing_ms`` holds each object's stages and their ``total``; with detection,
        also ``detect``, the whole image's detector time (the same on every pose of the image,
        not in ``total``).
        """
        method = method or ("fp" if K is not None else "wp")
        return self.estimate_variants(
            image, boxes, obj_ids, color=color, K=K, dist=dist, variants=[(method, weighting)],
            return_heatmaps=return_heatmaps, score_threshold=score_threshold,
        )[0]  # fmt: skip

    def estimate_variants(
        self,
        image: np.ndarray,
        boxes=None,
        obj_ids=None,
        *,
        color: str,
        variants: Sequence[tuple[str, str]],
        K=None,
        dist=None,
        return_heatmaps: bool = False,
        score_threshold: float | None = None,
    ) -> list[list[ObjectPose]]:
        """:meth:`estimate` for several fits of the same keypoints: one detection and network pass,
        then per ``(method, weighting)`` of ``variants`` the poses of every box (evaluation
        compares the paper's fits this way). Heatmaps, when asked for, ride on the first
        variant's poses."""
        if not variants:
            raise InvalidParameterError("variants must name at least one (method, weighting)")
        variants = [_check_options(method, weighting, K) for method, weighting in variants]
        K = _check_K(K) if K is not None else None
        dist = _check_dist(dist, K)
        scores: list[float | None] | None = None
        detect_ms = None
        if boxes is None and obj_ids is None:
            if self.object_detector is None:
                raise InvalidParameterError(
                    "no boxes given and this estimator has no object detector: pass boxes and "
                    "obj_ids, or build it with an object detector"
                )
            d0 = time.perf_counter()
            found = self.object_detector.detect(image, color=color, score_threshold=score_threshold)
            detect_ms = (time.perf_counter() - d0) * 1e3
            found = [d for d in found if d.obj_id in self.objects]  # objects it can pose
            if not found:
                return [[] for _ in variants]
            boxes = [d.box for d in found]
            obj_ids = [d.obj_id for d in found]
            scores = [d.score for d in found]
        elif score_threshold is not None:
            raise InvalidParameterError("score_threshold applies to detection, i.e. without boxes")
        elif boxes is None:
            raise InvalidBoxError(
                "boxes must have shape (N, 4), got None beside obj_ids: give both, or neither to detect"
            )
        elif obj_ids is None:
            raise UnknownObjectError("obj_ids is None beside boxes: give both, or neither to detect")
        image, boxes, ids = self.detector.check_inputs(image, boxes, obj_ids, color=color)
        if scores is None:
            scores = [None] * len(ids)
        for i in ids:
            if i not in self.objects:
                raise ModelFileError(f"no shape model for object {i}")

        dets = self.detector.detect_checked(image, boxes, ids, color, return_heatmaps)
        out: list[list[ObjectPose]] = []
        for v, (method, weighting) in enumerate(variants):
            poses = []
            for det, box, score in zip(dets, boxes, scores):
                f0 = time.perf_counter()
                pose = self._fit(det.obj_id, det.keypoints, det.confidences, K, dist, method, weighting)
                timing = {**det.timing_ms, "fit": (time.perf_counter() - f0) * 1e3}
                timing["total"] = sum(timing.values())
                if detect_ms is not None:
                    timing["detect"] = detect_ms
                heat = det.heatmaps if v == 0 else None
                poses.append(replace(pose, timing_ms=timing, heatmaps=heat, box=box, score=score))
            out.append(poses)
        return out

    def fit(
        self,
        obj_id: int,
        keypoints: np.ndarray,
        confidences: np.ndarray,
        *,
        K=None,
        dist=None,
        method: str = "fp",
        weighting: str = "confidence",
    ) -> ObjectPose:
        """The pose from detected keypoints (image pixels) and their confidences, without timing.

        A failed fit is reported in ``failure``, not raised.
        """
        method, weighting = _check_options(method, weighting, K)
        K = _check_K(K) if K is not None else None
        return self._fit(obj_id, keypoints, confidences, K, _check_dist(dist, K), method, weighting)

    def _fit(
        self, obj_id, keypoints, confidences, K, dist, method: Method, weighting: Weighting
    ) -> ObjectPose:
        """:meth:`fit` on validated options (``K``, ``dist``: arrays or None)."""
        model = self.shape_models[obj_id]
        if weighting is Weighting.UNIFORM or method is Method.EPNP:
            weights = np.ones(len(confidences))
        else:
            weights = np.maximum(confidences, WEIGHT_FLOOR * max(float(confidences.max()), 1e-12))
        pts = keypoints
        if dist is not None:
            pts = cv2.undistortPoints(keypoints.reshape(-1, 1, 2), K, dist, P=K).reshape(-1, 2)
        common = dict(
            obj_id=obj_id, method=method, keypoints=keypoints, confidences=confidences, weights=weights, K=K
        )
        try:
            if method is Method.FP:
                r = fit_full_perspective(pts, K, model, weights=weights, **self.fit_options)
                return ObjectPose(
                    pose=MetricPose(r.R, r.t),
                    residual=r.residual,
                    status=r.status,
                    inliers=r.inliers,
                    **common,
                )
            if method is Method.WP:
                r = fit_weak_perspective(pts, model, weights=weights, **self.fit_options)
                return ObjectPose(
                    pose=WeakPerspectivePose(r.R, r.scale, r.t), residual=r.residual, status=r.status,
                    inliers=r.inliers, **common,
                )  # fmt: skip
            ok, rvec, tvec = cv2.solvePnP(model.mean, pts, K, None, flags=cv2.SOLVEPNP_EPNP)
            if not ok:
                raise FitError("OpenCV's EPnP found no pose")
            R = cv2.Rodrigues(rvec)[0]
            res = 0.5 * float(((project(model.mean, R, tvec.ravel(), K) - pts) ** 2).sum())
            return ObjectPose(
                pose=MetricPose(R, tvec.ravel()), residual=res, status="epnp",
                inliers=np.ones(len(pts), dtype=bool), **common,
            )  # fmt: skip
        except (FitError, cv2.error) as e:
            return ObjectPose(
                pose=None,
                residual=float("inf"),
                status="failed",
                failure=f"{type(e).__name__}: {e}",
                **common,
            )
