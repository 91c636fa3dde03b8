"""Calibrating a keypoint network's pose score on a BOP dataset (``semkp calibrate-score``).

The estimator poses every annotated instance of the chosen frames (given and/or detected boxes);
each pose's :data:`~semkp_rs.pose_score.FEATURES` and whether its ADD(-S) error is below a tenth
of the object's diameter (:data:`~semkp_rs.metrics.ADD_FRACTION`) feed
:func:`~semkp_rs.pose_score.fit_calibration`; the calibration is written into a copy of the
network file's metadata, so the file scores its own poses.

It also fits the network's keypoint-scale calibration (:func:`measure_spread`): the median ratio of
the decoded keypoints' spread to the true keypoints' on the given boxes, whose inverse spreads
every decoded keypoint about its crop's centre (:class:`~semkp_rs.codec.HeatmapCodec`), so that a
network that shrinks its keypoints toward the object no longer puts it too far away; the pose
score is then fitted on the poses of the scaled keypoints.

Calibrate on frames the network did not train on (it places the keypoints of frames it
memorised better than those of new ones, and scores their poses too well) and never on the frames
you evaluate on: a contiguous range held back from training, or renders it never saw.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from semkp_rs._core import InvalidParameterError
from semkp_rs.datasets.bop import BopDataset, find_split, nearest_copy
from semkp_rs.errors import DatasetError, ModelFileError
from semkp_rs.evaluation.diagnostics import spread_ratio
from semkp_rs.files import write_atomically
from semkp_rs.hypotheses import pose_agreement
from semkp_rs.mesh import read_ply
from semkp_rs.metrics import (
    ADD_FRACTION,
    add_error,
    adds_error,
    roc_auc,  # noqa: F401 - its home is metrics; named here as before
)
from semkp_rs.model_info import KEYPOINT_SCALE_RANGE, METADATA_KEY, KeypointScale
from semkp_rs.pose_score import PoseScoreCalibration, fit_calibration

#: Box sources a calibration may use: the annotated visible boxes, or the estimator's detector.
BOX_SOURCES = ("visib", "detect")


@dataclass(frozen=True)
class ScoredPoses:
    """The calibration data: per pose its features (n, 5), whether it is right (n,), its object
    and frame ids (n,) and its box source (n,)."""

    features: np.ndarray
    correct: np.ndarray
    obj_ids: np.ndarray
    im_ids: np.ndarray
    sources: np.ndarray


def _detected_pairs(estimator, image, K, insts):
    """The instances' poses from detected boxes: each instance gets the best-scoring detection of
    its object (an object at most once per image, as in LM-O); an undetected one none."""
    poses = estimator.estimate(image, color="rgb", K=K, return_heatmaps=True)
    best = {}
    for p in poses:  # best score first
        best.setdefault(p.obj_id, p)
    return [(i, best[i.obj_id]) for i in insts if i.obj_id in best]


def collect(
    dataset: str | Path,
    estimator,
    *,
    boxes=BOX_SOURCES,
    image_ids: tuple[int, int] | None = None,
    progress: bool = True,
) -> ScoredPoses:
    """Pose every target instance of ``dataset`` (frames with ids in ``image_ids``, inclusive)
    from each box source of ``boxes`` and record the poses' features and correctness; failed fits
    are left out (they have no pose to score)."""
    boxes = tuple(boxes)
    if not boxes or any(b not in BOX_SOURCES for b in boxes):
        raise InvalidParameterError(f"boxes must be some of {', '.join(BOX_SOURCES)}, got {boxes}")
    if "detect" in boxes and estimator.object_detector is None:
        raise InvalidParameterError("boxes 'detect' needs an estimator with an object detector")
    ds = BopDataset(dataset, split=find_split(dataset), targets_only=True)
    info, codec = ds.models_info, estimator.detector.info.codec
    frames = _frames(ds, estimator, image_ids)
    missing = {i.obj_id for v in frames.values() for i in v if i.obj_id not in info.diameters}
    if missing or info.folder is None:
        raise DatasetError(f"{ds.root}: models_info.json lacks the diameters of objects {sorted(missing)}")
    meshes: dict[int, np.ndarray] = {}
    rows = []
    for (_, im_id), insts in tqdm(sorted(frames.items()), desc="calibration frames", disable=not progress):
        image, K = ds.load_rgb(insts[0].image_path), insts[0].K
        for source in boxes:
            if source == "detect":
                pairs = _detected_pairs(estimator, image, K, insts)
            else:
                got = estimator.estimate(
                    image, [i.bbox_visib for i in insts], [i.obj_id for i in insts], color="rgb", K=K,
                    return_heatmaps=True,
                )  # fmt: skip
                pairs = list(zip(insts, got))
            for inst, pose in pairs:
                if pose.pose is None or pose.t is None:
                    continue
                if inst.obj_id not in meshes:
                    meshes[inst.obj_id] = read_ply(info.folder / f"obj_{inst.obj_id:06d}.ply")[0]
                error = (adds_error if ds.is_symmetric(inst.obj_id) else add_error)(
                    meshes[inst.obj_id], pose.R, pose.t, inst.R, inst.t
                )
                model = estimator.shape_models[pose.obj_id]
                _, features = pose_agreement(pose, model, pose.heatmaps, pose.crop, codec, K, None)
                correct = error < ADD_FRACTION * info.diameters[inst.obj_id]
                rows.append((features, correct, inst.obj_id, im_id, source))
    if not rows:
        raise DatasetError(f"{ds.root}: no pose to calibrate on (every fit failed or nothing was detected)")
    return ScoredPoses(
        np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), np.array([r[2] for r in rows]),
        np.array([r[3] for r in rows]), np.array([r[4] for r in rows]),
    )  # fmt: skip


def _frames(ds: BopDataset, estimator, image_ids) -> dict[tuple[int, int], list]:
    """The chosen frames' target instances of the network's objects, by (scene, image)."""
    frames: dict[tuple[int, int], list] = {}
    for inst in ds.instances:
        if inst.obj_id in estimator.objects and (
            image_ids is None or image_ids[0] <= inst.im_id <= image_ids[1]
        ):
            frames.setdefault((inst.scene_id, inst.im_id), []).append(inst)
    if not frames:
        raise DatasetError(f"{ds.root}: no target instances of the network's objects in the chosen frames")
    return frames


#: The fewest keypoint sets a keypoint-scale calibration is measured on.
MIN_SPREAD_SAMPLES = 20


def measure_spread(
    dataset: str | Path, detector, *, image_ids: tuple[int, int] | None = None, progress: bool = True
) -> np.ndarray:
    """Per target instance (its visible box), the ratio of the spread of ``detector``'s keypoints
    (as its codec decodes them, its current keypoint scale included) to the spread of the true
    projections of the nearest symmetric copy (:func:`~semkp_rs.evaluation.diagnostics.spread_ratio`)."""
    ds = BopDataset(dataset, split=find_split(dataset), targets_only=True)
    frames = _frames(ds, detector, image_ids)
    ratios = []
    for insts in tqdm([v for _, v in sorted(frames.items())], desc="keypoint spread", disable=not progress):
        image = ds.load_rgb(insts[0].image_path)
        found = detector.detect(image, [i.bbox_visib for i in insts], [i.obj_id for i in insts], color="rgb")
        for inst, det in zip(insts, found):
            truth = nearest_copy(det.keypoints, ds.keypoints_2d_copies(inst))
            ratios.append(spread_ratio(det.keypoints, truth))
    ratios = np.asarray(ratios, float)
    return ratios[np.isfinite(ratios)]


def keypoint_scale(ratios: np.ndarray, current: KeypointScale | None, calibrated_on: str) -> KeypointScale:
    """The keypoint scale that brings the median spread ratio of ``ratios`` (measured under the
    ``current`` scale) to 1; :class:`DatasetError` on too few samples or a factor outside
    :data:`~semkp_rs.model_info.KEYPOINT_SCALE_RANGE`."""
    if len(ratios) < MIN_SPREAD_SAMPLES:
        raise DatasetError(
            f"a keypoint scale needs {MIN_SPREAD_SAMPLES} or more keypoint sets, got {len(ratios)} "
            "(more frames, or --keypoint-scale keep|none)"
        )
    # A scale about any point scales the spread by that factor: the ratios measured under the
    # current scale are the raw ones times it.
    median = float(np.median(ratios))
    factor = (current.factor if current is not None else 1.0) / median if median > 0 else float("inf")
    lo, hi = KEYPOINT_SCALE_RANGE
    if not lo <= factor <= hi:
        raise DatasetError(
            f"the measured keypoint scale {factor:.3f} lies outside [{lo}, {hi}]: retrain instead"
        )
    return KeypointScale(factor, calibrated_on)


def calibrate(data: ScoredPoses, calibrated_on: str) -> PoseScoreCalibration:
    """The pose-score calibration of collected poses; DatasetError when they are all right or all
    wrong (no calibration can be learnt from one kind)."""
    try:
        return fit_calibration(data.features, data.correct, data.obj_ids, calibrated_on)
    except ValueError as e:
        raise DatasetError(f"cannot calibrate the pose score: {e} ({len(data.correct)} poses)") from None


def write_calibrated_model(
    model: str | Path,
    out: str | Path,
    calibration: PoseScoreCalibration,
    scale: KeypointScale | None | str = "kept",
) -> Path:
    """A copy of the keypoint network ``model`` at ``out`` (atomically; it may be ``model``
    itself) whose metadata carries ``calibration`` and the keypoint ``scale`` (``"kept"``: the
    file's own); the graph and weights are untouched."""
    try:
        import onnx
    except ImportError:
        raise ModelFileError(
            "writing a model file needs the onnx package: pip install 'semkp[train]'"
        ) from None
    from semkp_rs.detector import KeypointDetector

    info = KeypointDetector(model, threads=1).info  # validates the file first
    proto = onnx.load(str(model))
    kept = [p for p in proto.metadata_props if p.key != METADATA_KEY]
    del proto.metadata_props[:]
    proto.metadata_props.extend(kept)
    entry = proto.metadata_props.add()
    scale = info.keypoint_scale if isinstance(scale, str) else scale
    entry.key, entry.value = (
        METADATA_KEY,
        replace(info, pose_score=calibration, keypoint_scale=scale).to_json(),
    )
    return write_atomically(Path(out), lambda f: f.write(proto.SerializeToString()), binary=True)


__all__ = [
    "BOX_SOURCES",
    "ScoredPoses",
    "calibrate",
    "collect",
    "keypoint_scale",
    "measure_spread",
    "roc_auc",
    "write_calibrated_model",
]
