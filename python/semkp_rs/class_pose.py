"""Class-level pose: the class network's keypoints fitted with a class's PCA shape model.

The paper's second half: the intrinsics of a photo are unknown, so the deformable model is fitted
with weak perspective; with K, full perspective refines it. The result is the viewpoint (the
rotation) and the shape coefficients; a class model is normalised, so the size (and the
distance) of the object are not known — only the rotation is metric. The fit and the planar
choice are :mod:`semkp_rs.class_fit`'s (re-exported here).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from semkp_rs._core import FitOptions, ShapeModel
from semkp_rs.class_fit import (
    DEFAULT_PRIOR,
    PLANAR_CHOICES,
    ClassFit,
    ViewpointPrior,
    choose_solution,
    class_solution,
    fit_class,
    viewpoint_rotation_of,
)
from semkp_rs.class_models import ClassModel, load_class_models
from semkp_rs.detector import KeypointDetector
from semkp_rs.errors import UnknownObjectError
from semkp_rs.files import asset_path
from semkp_rs.pipeline import PoseEstimator
from semkp_rs.poses import ObjectPose, Weighting
from semkp_rs.registry import class_catalogue

#: The shipped class network (PASCAL3D+'s classes, trained on renders of the training CAD models).
DEFAULT_CLASS_MODEL = "pascal3d_classes_keypoints.onnx"


def default_class_model_path() -> Path:
    return asset_path(DEFAULT_CLASS_MODEL)


#: Pose hypotheses per box of a class by default (each keypoint order the azimuth cue tries gets
#: its own): measured on the held-out class renders (docs/class-models.md).
CLASS_HYPOTHESES = 64


#: A class pose is an :class:`ObjectPose` (with ``cls``, ``viewpoint`` and ``coeffs``); the
#: name stays for the calls written before there was one pose type.
ClassPose = ObjectPose


class ClassPoseEstimator:
    """Viewpoints of objects of known class in given boxes, from one class network (default: the
    shipped one; or an ``.onnx`` from ``semkp export`` of a ``semkp train-classes`` run) and class
    shape models (default: the bundled ``class_models.json``), matched by class name and keypoint
    name.

    A thin adapter: the poses come from :class:`~semkp_rs.PoseEstimator` over the classes'
    catalogue (``self.estimator``), with its contract — a bad argument raises an
    :class:`~semkp_rs.ArgumentError`, a fit the keypoints do not allow is a pose with ``status``
    ``failed`` and its ``failure``."""

    def __init__(
        self,
        model: str | Path | KeypointDetector | None = None,
        class_models: str | Path | Mapping[str, ClassModel] | None = None,
        threads: int | None = None,
        robust: bool | None = None,
        prior: ViewpointPrior = DEFAULT_PRIOR,
        fit_options: FitOptions | None = None,
        viewpoint_cue: bool = True,
        hypotheses: int = CLASS_HYPOTHESES,
        hypothesis_seed: int = 0,
        second_look: bool = False,
        revolution: Iterable[str] | None = None,
    ):
        """``revolution``: the classes that are bodies of revolution (default: those the class
        models say are, :attr:`ClassModel.revolution`); their azimuth is not read from the image."""
        if model is None:
            model = default_class_model_path()
        detector = model if isinstance(model, KeypointDetector) else KeypointDetector(model, threads=threads)
        models = class_models if isinstance(class_models, Mapping) else load_class_models(class_models)
        shapes = {name: m.model if isinstance(m, ClassModel) else m for name, m in models.items()}
        if revolution is None:
            revolution = [n for n, m in models.items() if isinstance(m, ClassModel) and m.revolution]
        #: The one estimator that poses instances and classes, here over the classes.
        self.estimator = PoseEstimator(
            detector, catalogue=class_catalogue(detector.info, shapes, revolution), robust=robust,
            prior=prior, fit_options=fit_options, viewpoint_cue=viewpoint_cue, hypotheses=hypotheses,
            hypothesis_seed=hypothesis_seed, second_look=second_look,
        )  # fmt: skip
        self.detector, self.prior = detector, prior
        self.fit_options = self.estimator.fit_options

    @property
    def classes(self) -> dict[str, tuple[int, ShapeModel]]:
        """Class name → (network object id, class model with keypoints in channel order)."""
        return {e.name: (e.id, e.shape_model) for e in self.estimator.objects.values()}

    @property
    def shape_only(self) -> list[str]:
        """Classes with a shape model but no network channels (e.g. ``keypointnet_chair``)."""
        return list(self.estimator.objects.shape_only)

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
    ) -> ObjectPose:
        """The viewpoint of the ``cls`` object in ``box`` ``[x, y, w, h]``: weak perspective, or
        full perspective when ``K`` is given (``PoseEstimator.estimate`` for one box)."""
        self._check_class(cls)
        return self.estimator.estimate(
            image, [box], [cls], color=color, K=K, weighting=weighting, planar=planar,
            return_heatmaps=return_heatmaps,
        )[0]  # fmt: skip

    def fit(
        self,
        cls: str,
        keypoints: np.ndarray,
        confidences: np.ndarray,
        K: np.ndarray | None = None,
        *,
        weighting: Weighting | str = Weighting.CONFIDENCE,
        planar: str = "prior",
    ) -> ObjectPose:
        """The pose of a ``cls`` object from its keypoints (image pixels, in the class model's
        keypoint order) and confidences, without the network (``PoseEstimator.fit``)."""
        self._check_class(cls)
        return self.estimator.fit(cls, keypoints, confidences, K=K, weighting=weighting, planar=planar)

    def _check_class(self, cls) -> None:
        if not isinstance(cls, str):
            raise UnknownObjectError(f"no class {cls!r}: a class is named by a string, e.g. 'car'")
        self.estimator.objects.resolve(cls)


__all__ = [
    "DEFAULT_PRIOR",
    "ClassFit",
    "ClassPose",
    "ClassPoseEstimator",
    "PLANAR_CHOICES",
    "ViewpointPrior",
    "choose_solution",
    "class_solution",
    "default_class_model_path",
    "fit_class",
    "viewpoint_rotation_of",
]
