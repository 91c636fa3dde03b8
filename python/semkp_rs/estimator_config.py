"""The settings of a :class:`~semkp_rs.PoseEstimator`, declared once.

:class:`EstimatorConfig` holds what an estimator is built from (the networks, the keypoints, the
threads) and how it fits (the robust loss, the pose hypotheses, the second look, the method, the
keypoint weights, the detection threshold). Its fields carry their command-line facts
(:func:`~semkp_rs.config_fields.option`), so ``predict``, ``evaluate`` and ``calibrate-score``
get their options from it (:func:`semkp_rs.cli.options.add_config_args`), a batch job pickles it
to its workers and fingerprints it, and :meth:`semkp_rs.PoseEstimator.from_config` builds from it.
A new setting is one field here and its use where the estimator reads it.

No torch: a plain dataclass over paths and numbers (the shipped files' paths come from the
modules that own them).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from semkp_rs import limits
from semkp_rs.config_fields import option
from semkp_rs.detector import default_model_path
from semkp_rs.object_detector import default_detector_path
from semkp_rs.pipeline import default_keypoints_path

#: Fields that say where and how fast, not what: left out of a job's identity.
NOT_IDENTITY = ("threads",)


@dataclass(frozen=True)
class EstimatorConfig:
    """What a :class:`~semkp_rs.PoseEstimator` is built from and how it fits; pickles to other
    processes and machines. The estimator checks the values when it is built."""

    model: str | None = option(None, "keypoint network .onnx", default_help="the shipped LM-O model")
    keypoints: str | None = option(None, "kpts3d.json of the objects", default_help="LM-O's")
    detector: str | None = option(
        None, "object detector .onnx", default_help="with the shipped model, the shipped one"
    )
    threads: int | None = option(None, "ONNX Runtime threads", default_help="its choice")
    robust: bool = option(
        True, "robust loss that drops wrong keypoints", action="boolean",
        default_help="on; --no-robust for least squares",
    )  # fmt: skip
    hypotheses: int = option(
        limits.DEFAULT_HYPOTHESES,
        "pose hypotheses per object from keypoint subsets at the heatmaps' top peaks, scored against "
        "all heatmaps",
        metavar="N",
        alias=("--no-hypotheses", 0, "one fit of the argmax keypoints per object (the paper's pipeline)"),
    )
    second_look: bool = option(
        False, "look at each object again in the box its first pose projects and keep the better-"
        "scoring pose (one more network pass per object)", action="boolean", default_help="off",
    )  # fmt: skip
    method: str | None = option(
        None, "the fit", choices=("fp", "wp", "epnp"), default_help="fp with K, else wp"
    )
    weighting: str = option("confidence", "keypoint weights of the fit", choices=("confidence", "uniform"))
    score_threshold: float | None = option(None, "detection score", default_help="the detector's")

    def resolved(self) -> EstimatorConfig:
        """The config with its files as absolute paths (workers elsewhere read them by these)."""

        def absolute(p):
            return None if p is None else str(Path(p).resolve())

        return replace(self, model=absolute(self.model), keypoints=absolute(self.keypoints),
                       detector=absolute(self.detector))  # fmt: skip

    def identity(self) -> dict:
        """The settings that decide a job's results (all but :data:`NOT_IDENTITY`), as plain data."""
        return {k: v for k, v in asdict(self).items() if k not in NOT_IDENTITY}

    def fingerprint(self) -> dict:
        """A digest of each file the estimator is built from (the shipped ones where none is
        named), so a job folder notices a model replaced in place."""
        files = {
            "model": self.model or default_model_path(),
            "keypoints": self.keypoints or default_keypoints_path(),
            "detector": self.detector or (default_detector_path() if self.model is None else None),
        }
        out = {}
        for name, path in files.items():
            if path is not None and Path(path).is_file():
                out[name] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
        return out


__all__ = ["NOT_IDENTITY", "EstimatorConfig"]
