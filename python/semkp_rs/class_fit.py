"""The class fit: a class's PCA shape model fitted to its keypoints, and the choice between a
planar shape's two poses by the viewpoint prior.

**Planar ambiguity.** Four coplanar keypoints (a TV monitor's corners) have two weak-perspective
poses, mirror images across the viewing direction, with the same residual; the fit returns both
(``alternatives``). With ``planar="prior"`` the pose whose viewpoint lies inside the class's
viewpoint prior (the elevations and in-plane angles of :class:`ViewpointPrior`, PASCAL-like:
camera at most 10° below the horizon, image up within 15° of the object's up) is chosen, else the
lower residual; ``planar="residual"`` keeps the fit's own pick.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semkp_rs._core import InvalidParameterError, ShapeModel, fit_full_perspective, fit_weak_perspective
from semkp_rs.poses import ray_rotation
from semkp_rs.viewpoints import viewpoint_of

#: How a planar shape's two poses are told apart.
PLANAR_CHOICES = ("prior", "residual")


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


#: PASCAL3D+'s viewpoints (the class renders' defaults).
DEFAULT_PRIOR = ViewpointPrior()


@dataclass(frozen=True)
class ClassFit:
    """One fit of a class model: the chosen solution, and the fit's own result."""

    R: np.ndarray  # model → camera (weak perspective: as seen along the object's ray)
    t: np.ndarray  # wp: image point of the model origin (px); fp: camera-frame translation
    scale: float | None  # wp: px per model unit
    coeffs: np.ndarray
    residual: float
    result: object  # the fit's FitResult (weak or full perspective)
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
    check_planar(planar)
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


#: Degrees a class pose's viewpoint may lie outside the prior for the cost of a factor e in every
#: heatmap value at its keypoints: a pose hypothesis's score is lowered by
#: ``violation / PRIOR_PENALTY_DEG`` (:func:`prior_penalty`). It keeps two channels that both
#: peak on one corner of a monitor (unsure of left and right) from making the monitor edge-on.
#: Chosen on 1060 renders of the *training* CAD models (seed 5; never the held-out ones): mean
#: median over the paper's ten classes 38.0° without it, 34.0° at 30, 32.6° at 10, 32.3° at 3,
#: 32.7° at 0.3 (a plateau; 10 has the best median and Acc@π/6 over all renders).
PRIOR_PENALTY_DEG = 10.0


def prior_penalty(prior: ViewpointPrior, K: np.ndarray | None):
    """The hypotheses' penalty (:func:`semkp_rs.hypotheses.hypothesis_fit`) of a class's
    viewpoint prior: each candidate's violation (degrees, of its viewpoint: weak perspective's
    rotation, or a metric pose turned onto its ray) over :data:`PRIOR_PENALTY_DEG`."""

    def penalty(R: np.ndarray, t: np.ndarray) -> np.ndarray:
        views = R if K is None else [_ray_frame(r, tt, K) for r, tt in zip(R, t)]
        return np.array([prior.violation(v) for v in views]) / PRIOR_PENALTY_DEG

    return penalty


def class_solution(planar: str, prior: ViewpointPrior):
    """The solution rule (:data:`semkp_rs.fitting.Solution`) of :func:`choose_solution`."""

    def pick(res, K):
        fit = choose_solution(res, K, planar, prior)
        return fit.R, fit.t, fit.scale, fit.coeffs, fit.residual, fit.chose_alternative

    return pick


def symmetric_swaps(mean: np.ndarray) -> tuple[np.ndarray, ...]:
    """The keypoint permutations a class network confuses a view with — left ↔ right (mirror
    pairs across the lateral plane x = 0), front ↔ back (across y = 0, PASCAL3D+'s front being
    −y) and both — found from the class's mean shape; only those that move a keypoint."""
    from semkp_rs.mirror import mirror_pairs

    lateral, longitudinal = mirror_pairs([mean], axis=0), mirror_pairs([mean], axis=1)
    out = []
    for perm in (lateral, longitudinal, lateral[longitudinal]):
        if (perm != np.arange(len(perm))).any() and not any(np.array_equal(perm, q) for q in out):
            out.append(perm)
    return tuple(out)


def azimuth_probability(probs: np.ndarray, azimuth_deg: float) -> float:
    """The viewpoint head's probability of ``azimuth_deg``, interpolated between the two nearest
    bin centres (bins of :func:`semkp_rs.viewpoints.azimuth_bins`, the first centred on 0°)."""
    bins = len(probs)
    x = (azimuth_deg % 360.0) / (360.0 / bins)
    lo = int(np.floor(x)) % bins
    frac = x - np.floor(x)
    return float((1.0 - frac) * probs[lo] + frac * probs[(lo + 1) % bins])


def check_planar(planar) -> str:
    """``planar`` when it is one of :data:`PLANAR_CHOICES`, else :class:`InvalidParameterError`."""
    if not isinstance(planar, str) or planar not in PLANAR_CHOICES:
        raise InvalidParameterError(f"planar must be one of {PLANAR_CHOICES}, got {planar!r}")
    return planar


def class_viewpoint(R: np.ndarray, t: np.ndarray, K: np.ndarray | None) -> tuple[float, float, float]:
    """The viewpoint of a class pose: of ``R`` (weak perspective, ``K`` None) or of the metric
    pose ``R, t`` turned onto the ray through the object (full perspective)."""
    return viewpoint_of(R if K is None else _ray_frame(R, t, K))


__all__ = [
    "DEFAULT_PRIOR", "PLANAR_CHOICES", "ClassFit", "ViewpointPrior", "azimuth_probability", "check_planar",
    "choose_solution", "class_solution", "class_viewpoint", "fit_class", "prior_penalty", "symmetric_swaps",
    "viewpoint_rotation_of",
]  # fmt: skip
