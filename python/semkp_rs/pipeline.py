"""PoseEstimator: image + boxes + object ids (+ K) → 6-DoF poses, through keypoints and the shape fit."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from semkp_rs import limits
from semkp_rs._core import FitOptions, InvalidInputError, InvalidParameterError, ShapeModel
from semkp_rs.class_fit import (
    DEFAULT_PRIOR,
    ViewpointPrior,
    azimuth_probability,
    check_planar,
    class_solution,
    class_viewpoint,
    prior_penalty,
)
from semkp_rs.datasets.bop import load_keypoints
from semkp_rs.detector import KeypointDetector
from semkp_rs.errors import InvalidBoxError, ModelFileError, UnknownObjectError
from semkp_rs.files import asset_path
from semkp_rs.fitting import (
    DIST_LENGTHS,
    WEIGHT_FLOOR,
    check_dist,
    check_K,
    check_method,
    fit_object,
    own_solution,
)
from semkp_rs.fitting import fit_options as build_fit_options
from semkp_rs.hypotheses import hypothesis_fit, reprojected_keypoints, score_pose
from semkp_rs.object_detector import ObjectDetector, default_detector_path
from semkp_rs.poses import Method, ObjectPose, Weighting, ray_rotation
from semkp_rs.registry import Catalogue, ObjectEntry, build_registry

__all__ = ["DIST_LENGTHS", "WEIGHT_FLOOR", "ObjectPose", "PoseEstimator", "ray_rotation"]


def default_keypoints_path() -> Path:
    """The LM-O objects' semantic 3D keypoints (mm) shipped beside the default network."""
    return asset_path("lmo_sample", "kpts3d.json")


def check_points(values, shape: tuple[int, ...], name: str) -> np.ndarray:
    """A finite float64 array of ``shape``, else :class:`InvalidInputError` naming it."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be numbers of shape {shape}, got {values!r}") from None
    if arr.shape != shape:
        raise InvalidInputError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{name} contains a non-finite value (NaN or inf)")
    return arr


#: The second look's box: the box of the first pose's projected keypoints grown by this factor
#: about its centre (keypoints lie on the surface, inside the silhouette) ...
SECOND_LOOK_GROWTH = 1.15
#: ... and at most this many times the first box's longer side (a wild first pose is not looked at
#: again through a crop of the whole image).
SECOND_LOOK_MAX_GROWTH = 3.0


def projected_box(pose: ObjectPose, model: ShapeModel, K, dist, image_shape) -> np.ndarray | None:
    """The second look's box ``[x, y, w, h]`` of a posed object (see :data:`SECOND_LOOK_GROWTH`),
    or None when its keypoints do not all project in front of the camera, the box is degenerate,
    misses the image or is far larger than the first."""
    uv = reprojected_keypoints(pose, model, K, dist)
    if not np.all(np.isfinite(uv)):
        return None
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    size = (hi - lo) * SECOND_LOOK_GROWTH
    centre = (lo + hi) / 2
    h, w = image_shape[:2]
    first = float(np.max(pose.box[2:]))
    if np.min(size) < 2.0 or np.max(size) > SECOND_LOOK_MAX_GROWTH * first:
        return None
    box = np.r_[centre - size / 2, size]
    if box[0] >= w or box[1] >= h or box[0] + box[2] <= 0 or box[1] + box[3] <= 0:
        return None
    return box


class PoseEstimator:
    """The paper's pipeline: stacked-hourglass keypoints weighted by their confidences, then the
    shape fit (``fp``: full perspective from weak-perspective starts; ``wp``; or the ``epnp``
    baseline: unweighted keypoints into OpenCV's EPnP).

    ``shape_models`` maps object ids to shape models of the network's objects; their keypoints
    are matched to the network's channels by name (``ShapeModel.keypoint_names``; a model without
    names is taken in channel order), see :mod:`semkp_rs.registry`. Or give a ``catalogue``
    (:func:`semkp_rs.registry.class_catalogue` for a class network): its class entries are posed
    with the class rules — ``planar`` and the viewpoint ``prior`` choose among a planar shape's
    solutions, and each pose carries its ``viewpoint`` (:class:`ClassPoseEstimator` is this
    estimator over the classes). Objects are asked for by id or by name.

    ``lam`` (None: estimated, see ``fit_full_perspective``), ``robust`` and ``robust_scale`` are
    the fits' options, checked once here into a :class:`FitOptions` (``fit_options``; or give
    one as ``fit_options``); the robust loss is on by default, decided on LM-O's held-out frames
    (docs/evaluation.md).

    ``object_detector`` finds the boxes when :meth:`estimate` is given none; each of its classes
    must be an object of the keypoint model, under the same name. ``viewpoint_cue``: for a class
    network with an azimuth head, resolve its left/right and front/back confusions by that head
    (see :meth:`_fit`). ``hypotheses``: that many sampled pose hypotheses beside the plain fit,
    scored against the heatmaps (:mod:`semkp_rs.hypotheses`; ``fp`` and ``wp``, not with
    distortion; a class's for each keypoint order the cue tries; deterministic given
    ``hypothesis_seed``; default :data:`semkp_rs.limits.DEFAULT_HYPOTHESES`); 0: the plain fit.
    ``second_look``: look at each object again in the box its first pose projects, and keep the
    pose with the higher ``pose_score`` (off by default: one more network pass per object for a
    small gain, docs/evaluation.md).

    Every pose has a ``heatmap_score`` and a ``pose_score`` (:mod:`semkp_rs.pose_score`).
    """

    def __init__(
        self,
        detector: KeypointDetector,
        shape_models: dict[int, ShapeModel] | None = None,
        lam: float | None = None,
        robust: bool | None = None,
        robust_scale: float | None = None,
        object_detector: ObjectDetector | None = None,
        fit_options: FitOptions | None = None,
        *,
        catalogue: Catalogue | None = None,
        prior: ViewpointPrior = DEFAULT_PRIOR,
        viewpoint_cue: bool = True,
        hypotheses: int = limits.DEFAULT_HYPOTHESES,
        hypothesis_seed: int = 0,
        second_look: bool = False,
    ):
        # Checked once here (by the core), so a bad value is an error, not every object's failure.
        self.fit_options = build_fit_options(fit_options, lam=lam, robust=robust, robust_scale=robust_scale)
        if (shape_models is None) == (catalogue is None):
            raise InvalidParameterError("give either shape_models or a catalogue")
        if not isinstance(prior, ViewpointPrior):
            raise InvalidParameterError(f"prior must be a ViewpointPrior, got {type(prior).__name__}")
        if not isinstance(viewpoint_cue, (bool, np.bool_)):
            raise InvalidParameterError(f"viewpoint_cue must be True or False, got {viewpoint_cue!r}")
        self.prior, self.viewpoint_cue = prior, bool(viewpoint_cue)
        limits.check_integer(hypotheses, InvalidParameterError, "hypotheses", 0, limits.MAX_HYPOTHESES)
        limits.check_integer(hypothesis_seed, InvalidParameterError, "hypothesis_seed", 0, 2**63 - 1)
        self.hypotheses, self.hypothesis_seed = int(hypotheses), int(hypothesis_seed)
        if not isinstance(second_look, (bool, np.bool_)):
            raise InvalidParameterError(f"second_look must be True or False, got {second_look!r}")
        self.second_look = bool(second_look)
        registry = catalogue if catalogue is not None else build_registry(detector.info, shape_models)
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
        ``fit_options``: ``lam``, ``robust``, ``robust_scale`` or ``fit_options``, and
        ``hypotheses`` (see the class).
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

    @classmethod
    def from_config(cls, config) -> PoseEstimator:
        """The estimator an :class:`~semkp_rs.estimator_config.EstimatorConfig` describes: its
        files (:meth:`from_files`), threads and fit settings."""
        return cls.from_files(
            config.model, config.keypoints, threads=config.threads, object_detector=config.detector,
            robust=config.robust, hypotheses=config.hypotheses, second_look=config.second_look,
        )  # fmt: skip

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
        planar: str = "prior",
    ) -> list[ObjectPose]:
        """Poses of the objects in ``boxes`` ([x, y, w, h] each, with their ``obj_ids``: ids or
        names) of one image; with neither, of every object the object detector finds (best score
        first).

        ``method`` defaults to ``fp`` when ``K`` is given, else ``wp``. ``dist``: OpenCV distortion
        coefficients; the keypoints are undistorted before the fit. ``weighting='uniform'`` gives
        every keypoint weight 1 (the paper's ablation). ``score_threshold``: the detector's
        operating score (default: the detector model's own). ``planar``: how a class's planar
        solutions are told apart (:mod:`semkp_rs.class_fit`).

        Timing: ``timing_ms`` holds each object's stages and their ``total``; with detection,
        also ``detect``, the whole image's detector time (the same on every pose of the image,
        not in ``total``).
        """
        return self.estimate_variants(
            image, boxes, obj_ids, color=color, K=K, dist=dist, variants=[(method, weighting)],
            return_heatmaps=return_heatmaps, score_threshold=score_threshold, planar=planar,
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
        planar: str = "prior",
    ) -> list[list[ObjectPose]]:
        """:meth:`estimate` for several fits of the same keypoints: one detection and network pass,
        then per ``(method, weighting)`` of ``variants`` the poses of every box (evaluation
        compares the paper's fits this way). Heatmaps, when asked for, ride on the first
        variant's poses."""
        if not variants:
            raise InvalidParameterError("variants must name at least one (method, weighting)")
        K = check_K(K)
        variants = [check_method(method, weighting, K) for method, weighting in variants]
        dist = check_dist(dist, K)
        planar = check_planar(planar)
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

        # Every pose is scored against its heatmaps, so they are always kept.
        dets = self.detector.detect_checked(image, boxes, ids, color, True)
        out: list[list[ObjectPose]] = []
        for v, (method, weighting) in enumerate(variants):
            poses = []
            for det, box, score in zip(dets, boxes, scores):
                f0 = time.perf_counter()
                pose = replace(self._pose_of(det, box, K, dist, method, weighting, planar), box_score=score)
                timing = {**det.timing_ms, "fit": (time.perf_counter() - f0) * 1e3}
                timing["total"] = sum(timing.values())
                if detect_ms is not None:
                    timing["detect"] = detect_ms
                heat = det.heatmaps if v == 0 and return_heatmaps else None
                poses.append(replace(pose, timing_ms=timing, heatmaps=heat))
            if self.second_look:
                keep = v == 0 and return_heatmaps
                poses = self._second_look(image, color, poses, K, dist, method, weighting, planar, keep)
            out.append(poses)
        return out

    def _pose_of(self, det, box, K, dist, method: Method, weighting: Weighting, planar: str) -> ObjectPose:
        """One detection's pose: the fit of its keypoints (with hypotheses when asked for),
        scored against its heatmaps."""
        entry = self.objects[det.obj_id]
        codec = self.detector.info.codec
        pose = self._fit(
            entry, det.keypoints, det.confidences, K, dist, method, weighting, planar, det.azimuth_probs,
            heat=(det.heatmaps, det.crop),
        )  # fmt: skip
        azimuth_probs = det.azimuth_probs if entry.is_class else None
        pose = replace(pose, box=box, crop=det.crop, azimuth_probs=azimuth_probs)
        calibration = self.detector.info.pose_score
        return score_pose(pose, entry.shape_model, det.heatmaps, det.crop, codec, K, dist, calibration)

    def _second_look(self, image, color, poses, K, dist, method, weighting, planar, keep_heatmaps):
        """Each posed object looked at again in the box its first pose projects (an occluded
        object's visible box cuts keypoints off), refitted; the pose with the higher pose score
        stands. The second look's time is its own stage, ``second_look``."""
        looks = []
        for k, pose in enumerate(poses):
            if pose.pose is None:
                continue
            box = projected_box(pose, self.objects[pose.obj_id].shape_model, K, dist, image.shape)
            if box is not None:
                looks.append((k, box))
        if not looks:
            return poses
        t0 = time.perf_counter()
        ids = [poses[k].obj_id for k, _ in looks]
        dets = self.detector.detect_checked(image, np.array([b for _, b in looks]), ids, color, True)
        per_look = (time.perf_counter() - t0) * 1e3 / len(looks)
        out = list(poses)
        for (k, box), det in zip(looks, dets):
            f0 = time.perf_counter()
            again = self._pose_of(det, box, K, dist, method, weighting, planar)
            first = poses[k]
            timing = dict(first.timing_ms)
            timing["second_look"] = per_look + (time.perf_counter() - f0) * 1e3
            timing["total"] = timing.get("total", 0.0) + timing["second_look"]
            if again.pose is not None and again.pose_score > first.pose_score:
                heat = det.heatmaps if keep_heatmaps else None
                out[k] = replace(again, box_score=first.box_score, timing_ms=timing, heatmaps=heat)
            else:
                out[k] = replace(first, timing_ms=timing)
        return out

    def fit(
        self,
        obj_id,
        keypoints: np.ndarray,
        confidences: np.ndarray,
        *,
        K=None,
        dist=None,
        method: str | None = None,
        weighting: str = "confidence",
        planar: str = "prior",
    ) -> ObjectPose:
        """The pose of object (or class) ``obj_id`` (an id or a name) from keypoints (image
        pixels, one per keypoint of the object) and their confidences, without timing; ``method``
        defaults as in :meth:`estimate`. A failed fit is reported in ``failure``, not raised."""
        entry = self.objects.resolve(obj_id)
        K = check_K(K)
        method, weighting = check_method(method, weighting, K)
        dist, planar = check_dist(dist, K), check_planar(planar)
        p = entry.num_keypoints
        keypoints = check_points(keypoints, (p, 2), "keypoints")
        confidences = check_points(confidences, (p,), "confidences")
        return self._fit(entry, keypoints, confidences, K, dist, method, weighting, planar)

    def _fit(
        self, entry: ObjectEntry, keypoints, confidences, K, dist, method: Method, weighting: Weighting,
        planar: str, azimuth_probs: np.ndarray | None = None, heat: tuple | None = None,
    ) -> ObjectPose:  # fmt: skip
        """:meth:`fit` on validated arguments (``K``, ``dist``: arrays or None). With ``heat``
        (the heatmaps and their crop) and :attr:`hypotheses`, the fit is the best of the pose
        hypotheses (:func:`~semkp_rs.hypotheses.hypothesis_fit`; sampled on undistorted
        keypoints, so not with ``dist``, nor for ``epnp``). A class whose network predicts the
        azimuth (``azimuth_probs``) is also fitted with its keypoints permuted by each symmetric
        swap (a left/right or front/back confusion of the network), and the pose whose viewpoint
        the azimuth head finds likeliest is kept."""
        sample = heat is not None and self.hypotheses and dist is None and method is not Method.EPNP

        # A class's hypotheses pay for a viewpoint outside its prior.
        penalty = prior_penalty(self.prior, K) if entry.is_class else None

        def fitted(kp, conf, maps, solution=own_solution) -> ObjectPose:
            pose = fit_object(
                entry.id, entry.shape_model, kp, conf, K=K, dist=dist, method=method, weighting=weighting,
                options=self.fit_options, name=entry.name, solution=solution,
            )  # fmt: skip
            if not sample:
                return pose
            return hypothesis_fit(
                pose, entry.shape_model, maps, heat[1], self.detector.info.codec, K=K, method=method,
                weighting=weighting, options=self.fit_options, samples=self.hypotheses,
                rng=np.random.default_rng(self.hypothesis_seed), solution=solution, penalty=penalty,
            )  # fmt: skip

        if not entry.is_class:
            return fitted(keypoints, confidences, heat[0] if sample else None)
        use_cue = self.viewpoint_cue and azimuth_probs is not None
        candidates = self._order_candidates(entry, keypoints, confidences, K, method, planar, fitted, sample,
                                            heat, use_cue)  # fmt: skip
        best, best_p = None, -1.0
        for pose in candidates:
            if pose.pose is None:
                best = pose if best is None else best
                continue
            p = azimuth_probability(azimuth_probs, pose.viewpoint[0]) if use_cue else 0.0
            if best is None or best.pose is None or p > best_p:  # ties keep the keypoints as found
                best, best_p = pose, p
        return best

    def _order_candidates(
        self, entry: ObjectEntry, keypoints, confidences, K, method: Method, planar: str, fitted,
        sample: bool, heat, all_orders: bool,
    ) -> list[ObjectPose]:  # fmt: skip
        """A class's poses, one per keypoint order: as detected, then (``all_orders``) permuted by
        each of the class's symmetric swaps; each with its ``viewpoint`` and, when permuted, its
        ``keypoint_order`` (the keypoints reported as detected)."""
        solution = class_solution(planar, self.prior)
        out = []
        for perm in ((None,) + entry.swaps) if all_orders else (None,):
            kp, conf = (keypoints, confidences) if perm is None else (keypoints[perm], confidences[perm])
            maps = None if not sample else heat[0] if perm is None else heat[0][perm]
            pose = fitted(kp, conf, maps, solution)
            if pose.pose is not None:
                metric = method is not Method.WP
                view = class_viewpoint(pose.pose.R, pose.pose.t if metric else None, K if metric else None)
                if perm is not None:  # report the keypoints as detected, and the order they were fitted in
                    inv = np.argsort(perm)
                    pose = replace(
                        pose, keypoints=keypoints, confidences=confidences, weights=pose.weights[inv],
                        inliers=pose.inliers[inv], keypoint_order=perm,
                    )  # fmt: skip
                pose = replace(pose, viewpoint=view)
            out.append(pose)
        return out
