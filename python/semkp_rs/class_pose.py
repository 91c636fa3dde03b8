"""Class-level pose: the class network's keypoints fitted with a class's PCA shape model.

The paper's second half: the intrinsics of a photo are unknown, so the deformable model is fitted
with weak perspective; with K, full perspective refines it. The result is the viewpoint (the
rotation) and the shape coefficients; a class model is normalised, so the size (and the
distance) of the object are not known — only the rotation is metric.

**Planar ambiguity.** Four coplanar keypoints (a TV monitor's corners) have two weak-perspective
poses, mirror images across the viewing direction, with the same residual; the fit returns both
(``alternatives``). With ``planar="prior"`` the pose whose viewpoint lies inside the class's
viewpoint prior (the elevations and in-plane angles of :class:`ViewpointPrior`, PASCAL-like:
camera at most 10° below the horizon, image up within 15° of the object's up) is chosen, else the
lower residual; ``planar="residual"`` keeps the fit's own pick.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semkp_rs._core import (
    InvalidParameterError,
    ShapeModel,
    check_intrinsics,
    fit_full_perspective,
    fit_weak_perspective,
)
from semkp_rs.class_models import ClassModel, load_class_models
from semkp_rs.detector import KeypointDetector
from semkp_rs.errors import ModelFileError, UnknownObjectError
from semkp_rs.files import asset_path
from semkp_rs.poses import Weighting, parse_weighting, ray_rotation
from semkp_rs.registry import align_shape_model
from semkp_rs.viewpoints import viewpoint_of

#: How a planar shape's two poses are told apart.
PLANAR_CHOICES = ("prior", "residual")
#: The shipped class network (PASCAL3D+'s classes, trained on renders of the training CAD models).
DEFAULT_CLASS_MODEL = "pascal3d_classes_keypoints.onnx"


def default_class_model_path() -> Path:
    return asset_path(DEFAULT_CLASS_MODEL)


@dataclass(frozen=True)
class ViewpointPrior:
    """Where the camera is expected to be (degrees): elevation above the object's horizontal
    plane and in-plane rotation of the image — the range the class network was trained on."""

    elevation_deg: tuple[float, float] = (-10.0, 40.0)
    inplane_deg: float = 15.0

    def violation(self, R_view: np.ndarray) -> float:
        """How far (degrees) viewpoint rotation ``R_view`` lies outside the prior; 0 inside it."""
        _, e, th = viewpoint_of(R_view)
        lo, hi = self.elevation_deg
        return max(0.0, lo - e, e - hi) + max(0.0, abs(th) - self.inplane_deg)

    def off_centre(self, R_view: np.ndarray) -> float:
        """Distance (degrees) of the elevation from the middle of the prior's range."""
        return abs(viewpoint_of(R_view)[1] - 0.5 * sum(self.elevation_deg))


@dataclass(frozen=True)
class ClassFit:
    """One fit of a class model: the chosen solution, and the fit's own result."""

    R: np.ndarray  # model → camera (weak perspective: as seen along the object's ray)
    t: np.ndarray  # wp: image point of the model origin (px); fp: camera-frame translation
    scale: float | None  # wp: px per model unit
    coeffs: np.ndarray
    residual: float
    result: object  # WeakPerspectiveResult or FullPerspectiveResult
    chose_alternative: bool  # the planar choice took the fit's second solution

    @property
    def status(self) -> str:
        """Why the fit stopped (its first solution's; the second is refined the same way)."""
        return self.result.status


def fit_class(
    keypoints: np.ndarray,
    model: ShapeModel,
    weights: np.ndarray | None = None,
    K: np.ndarray | None = None,
    planar: str = "prior",
    prior: ViewpointPrior = ViewpointPrior(),
    robust: bool = True,
) -> ClassFit:
    """Weak perspective (``K`` None) or full perspective (from the WP start) fit of ``model``, with
    the planar ambiguity resolved by ``planar`` ("prior" or "residual")."""
    if planar not in PLANAR_CHOICES:
        raise InvalidParameterError(f"planar must be one of {PLANAR_CHOICES}, got {planar!r}")
    if K is None:
        res = fit_weak_perspective(keypoints, model, weights, robust=robust)
    else:
        res = fit_full_perspective(keypoints, K, model, weights, robust=robust)
    return choose_solution(res, K, planar, prior)


def choose_solution(
    res, K: np.ndarray | None, planar: str = "prior", prior: ViewpointPrior = ViewpointPrior()
) -> ClassFit:
    """The solution of a fit result (``K``: None for weak perspective) that ``planar`` picks among
    the result and its ``alternatives``; one fit serves both choices."""
    chosen, alt = None, False
    if planar == "prior" and res.alternatives:
        solutions = [(res.R, res.t)] + [(a["R"], a["t"]) for a in res.alternatives]
        views = [R if K is None else _ray_frame(R, t, K) for R, t in solutions]
        if K is None:
            # Weak perspective's mirror poses fit equally well (the residual says nothing): inside
            # the prior first, then the elevation nearer the prior's middle (the mirror of a view
            # from e° above is one from about e° below).
            key = [(round(prior.violation(v), 6), prior.off_centre(v), k) for k, v in enumerate(views)]
        else:
            # Perspective tells the two apart by residual, in the fit's order: the prior only
            # overrides a solution outside it.
            key = [(round(prior.violation(v), 6), k) for k, v in enumerate(views)]
        k = min(key)[-1]
        if k > 0:
            chosen, alt = res.alternatives[k - 1], True
    if chosen is None:
        chosen = {"R": res.R, "t": res.t, "coeffs": res.coeffs, "residual": res.residual}
        if K is None:
            chosen["scale"] = res.scale
    return ClassFit(
        R=np.asarray(chosen["R"]),
        t=np.asarray(chosen["t"]),
        scale=float(chosen["scale"]) if K is None else None,
        coeffs=np.asarray(chosen["coeffs"]),
        residual=float(chosen["residual"]),
        result=res,
        chose_alternative=alt,
    )


def _ray_frame(R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """A camera-frame rotation as seen along the ray through the model origin (``t``)."""
    u, v, w = K @ np.asarray(t, float)
    return ray_rotation(u / w, v / w, K).T @ R


def viewpoint_rotation_of(fit: ClassFit, K: np.ndarray | None) -> np.ndarray:
    """The fit's rotation in the viewpoint frame (along the object's ray), whatever the method."""
    return fit.R if K is None else _ray_frame(fit.R, fit.t, K)


@dataclass(frozen=True)
class ClassPose:
    """The viewpoint of one object of a class in one box."""

    cls: str
    R: np.ndarray  # model → camera; weak perspective: seen along the ray through the object
    # Azimuth, elevation, in-plane (degrees), PASCAL3D+'s: of the rotation seen along the ray
    # through the object (for full perspective, R turned onto that ray), so with or without K.
    viewpoint: tuple[float, float, float]
    coeffs: np.ndarray  # shape coefficients of the class model
    keypoints: np.ndarray  # (p, 2) image pixels
    confidences: np.ndarray  # (p,)
    status: str
    residual: float
    method: str  # "wp" or "fp"
    scale: float | None = None  # wp: px per model unit
    translation_2d: np.ndarray | None = None  # wp: where the model origin projects
    t: np.ndarray | None = None  # fp: in the class model's normalised units (size unknown)
    chose_alternative: bool = False
    heatmaps: np.ndarray | None = None
    timing_ms: dict[str, float] = field(default_factory=dict)


class ClassPoseEstimator:
    """Viewpoints of objects of known class in given boxes, from one class network (default: the
    shipped one; or an ``.onnx`` from ``semkp export`` of a ``semkp train-classes`` run) and class
    shape models (default: the bundled ``class_models.json``), matched by class name and keypoint
    name."""

    def __init__(
        self,
        model: str | Path | KeypointDetector | None = None,
        class_models: str | Path | Mapping[str, ClassModel] | None = None,
        threads: int | None = None,
        robust: bool = True,
        prior: ViewpointPrior = ViewpointPrior(),
    ):
        if not isinstance(robust, (bool, np.bool_)):
            raise InvalidParameterError(f"robust must be True or False, got {robust!r}")
        if model is None:
            model = default_class_model_path()
        self.detector = (
            model if isinstance(model, KeypointDetector) else KeypointDetector(model, threads=threads)
        )
        models = class_models if isinstance(class_models, Mapping) else load_class_models(class_models)
        self.robust, self.prior = bool(robust), prior
        #: class name → (network object id, class model with keypoints in channel order)
        self.classes: dict[str, tuple[int, ShapeModel]] = {}
        for o in self.detector.info.objects:
            if o.name in models:
                aligned = align_shape_model(models[o.name].model, o.keypoint_names, f"class {o.name}")
                self.classes[o.name] = (o.id, aligned)
        #: Classes with a shape model but no network channels (e.g. ``keypointnet_chair``).
        self.shape_only = sorted(set(models) - set(self.classes))
        if not self.classes:
            raise ModelFileError(
                f"the network's classes {[o.name for o in self.detector.info.objects]} have no class "
                f"model among {sorted(models)}"
            )

    def estimate(
        self,
        image: np.ndarray,
        box,
        cls: str,
        K: np.ndarray | None = None,
        *,
        color: str = "rgb",
        weighting: Weighting | str = Weighting.CONFIDENCE,
        planar: str = "prior",
        return_heatmaps: bool = False,
    ) -> ClassPose:
        """The viewpoint of the ``cls`` object in ``box`` ``[x, y, w, h]``: weak perspective, or
        full perspective when ``K`` is given. Unknown classes raise ``UnknownObjectError``."""
        if not isinstance(cls, str) or cls not in self.classes:
            why = (
                " in the class network (it has a shape model, but the network has no keypoints for it)"
                if cls in self.shape_only
                else ""
            )
            raise UnknownObjectError(
                f"no class {cls!r}{why}; the classes this estimator knows: {', '.join(sorted(self.classes))}"
            )
        weighting = parse_weighting(weighting)
        if planar not in PLANAR_CHOICES:  # before the network runs
            raise InvalidParameterError(f"planar must be one of {PLANAR_CHOICES}, got {planar!r}")
        if K is not None:
            K = check_intrinsics(K)
        obj_id, model = self.classes[cls]
        det = self.detector.detect(image, [box], [obj_id], color=color, return_heatmaps=return_heatmaps)[0]
        w = det.confidences if weighting is Weighting.CONFIDENCE else np.ones(len(det.confidences))
        fit = fit_class(det.keypoints, model, w, K, planar, self.prior, self.robust)
        return ClassPose(
            cls=cls,
            R=fit.R,
            viewpoint=viewpoint_of(viewpoint_rotation_of(fit, K)),
            coeffs=fit.coeffs,
            keypoints=det.keypoints,
            confidences=det.confidences,
            status=fit.status,
            residual=fit.residual,
            method="wp" if K is None else "fp",
            scale=fit.scale,
            translation_2d=fit.t if K is None else None,
            t=fit.t if K is not None else None,
            chose_alternative=fit.chose_alternative,
            heatmaps=det.heatmaps,
            timing_ms=dict(det.timing_ms),
        )


__all__ = [
    "ClassFit",
    "ClassPose",
    "ClassPoseEstimator",
    "PLANAR_CHOICES",
    "ViewpointPrior",
    "default_class_model_path",
    "fit_class",
]
