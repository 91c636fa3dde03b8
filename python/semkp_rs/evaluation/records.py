"""Evaluation records: one pose of one target under one fit variant, with its errors against the
ground truth. Inference yields them (a BOP frame's instances, a class render); every evaluator
(:mod:`semkp_rs.evaluation.evaluators`) and every output reads them, and nothing else."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semkp_rs import metrics
from semkp_rs._core import rotation_error_deg
from semkp_rs.class_symmetry import revolution_rotation_error_deg
from semkp_rs.datasets.bop import BopDataset
from semkp_rs.evaluation.diagnostics import PoseDiagnosis, diagnose, truth_copies
from semkp_rs.poses import ObjectPose
from semkp_rs.symmetry import symmetric_rotation_error_deg, symmetric_translation_error

#: The rotation error a failed fit counts as (the largest there is): failures are never left out.
FAILED_DEG = 180.0
NAN = float("nan")


@dataclass(frozen=True)
class PoseRecord:
    """One target's pose under one fit variant and its errors.

    ``target`` names the target in its dataset — ``(scene_id, im_id, gt_index)`` for a BOP
    instance, ``(render_index,)`` for a class render; ``group`` is the table row it counts in (the
    object's or the class's name). ``rot_err`` is in degrees (:data:`FAILED_DEG` for a failed
    fit); ``trans_err``, ``add`` (ADD or ADD-S) and ``proj_err`` (mean 2D projection error, px)
    are NaN where the pose has no metric translation or the fit failed; ``diameter`` is the
    object's, in its units; ``time_s`` the pose's own time; ``diagnosis`` says why a metric pose
    fails (:mod:`semkp_rs.evaluation.diagnostics`; None where the pose has no keypoints)."""

    target: tuple[int, ...]
    group: str
    variant: str
    pose: ObjectPose
    rot_err: float
    trans_err: float = NAN
    add: float = NAN
    proj_err: float = NAN
    diameter: float = NAN
    symmetric: bool = False
    time_s: float = 0.0
    diagnosis: PoseDiagnosis | None = None
    #: A symmetric class's rotation error without the symmetry (the plain geodesic; ``rot_err``
    #: is the symmetry-aware one); NaN where the two are the same.
    rot_err_plain: float = NAN

    @property
    def failed(self) -> bool:
        """The fit gave no rotation (it failed, or no box was found)."""
        return self.pose.R is None


def object_facts(ds: BopDataset, obj_id: int, points: np.ndarray) -> tuple[float, bool, list]:
    """What scoring an object's poses needs, found once per object: its diameter (models_info,
    else its keypoints' extent), whether it is symmetric (:meth:`BopDataset.is_symmetric`) and its
    symmetries (BOP's ``symmetries_discrete``)."""
    info = ds.models_info
    diameter = info.diameters.get(obj_id, float(np.ptp(points, axis=0).max()))
    return diameter, ds.is_symmetric(obj_id), ds.symmetries.get(obj_id, [])


def metric_record(
    target: tuple[int, ...],
    group: str,
    variant: str,
    pose: ObjectPose,
    truth: tuple[np.ndarray, np.ndarray],
    verts: np.ndarray | None,
    K: np.ndarray,
    object_facts: tuple[float, bool, list],
    time_s: float,
    keypoints_3d: np.ndarray | None = None,
) -> PoseRecord:
    """A pose scored against its metric ground truth ``truth`` = (R, t): the rotation and
    translation errors of a symmetric object are the smallest over its symmetric copies (the
    ``syms`` of ``object_facts`` = (diameter, symmetric, syms), BOP's ``symmetries_discrete``),
    ADD-S replaces ADD for a symmetric object, both over ``verts`` (the mesh's vertices). With the
    object's ``keypoints_3d`` and a pose that has keypoints (a box was found), the record carries
    its :class:`PoseDiagnosis`."""
    R_gt, t_gt = truth
    diameter, symmetric, syms = object_facts
    diagnosis = None
    if keypoints_3d is not None and verts is not None and pose.box is not None:
        copies = truth_copies(R_gt, t_gt, syms)
        diagnosis = diagnose(pose.keypoints, pose.R, pose.t, copies, keypoints_3d, verts, K, symmetric)
    facts = dict(diameter=diameter, symmetric=symmetric, time_s=time_s, diagnosis=diagnosis)
    if pose.R is None:
        return PoseRecord(target, group, variant, pose, FAILED_DEG, **facts)
    rot = symmetric_rotation_error_deg(pose.R, R_gt, syms)
    if pose.t is None:
        return PoseRecord(target, group, variant, pose, rot, **facts)
    add_fn = metrics.adds_error if symmetric else metrics.add_error
    return PoseRecord(
        target, group, variant, pose, rot,
        trans_err=symmetric_translation_error(pose.t, R_gt, t_gt, syms),
        add=add_fn(verts, pose.R, pose.t, R_gt, t_gt),
        proj_err=metrics.projection_error(verts, K, pose.R, pose.t, R_gt, t_gt),
        **facts,
    )  # fmt: skip


def viewpoint_record(
    target: tuple[int, ...], group: str, variant: str, pose: ObjectPose, R_truth: np.ndarray,
    revolution: bool = False,
) -> PoseRecord:  # fmt: skip
    """A pose scored by its rotation alone against ``R_truth`` (a class's viewpoint). A body of
    revolution (``revolution``) is scored by its axis's direction
    (:func:`~semkp_rs.class_symmetry.revolution_rotation_error_deg`), the plain error kept beside."""
    if pose.R is None:
        return PoseRecord(target, group, variant, pose, FAILED_DEG, symmetric=revolution,
                          rot_err_plain=FAILED_DEG if revolution else NAN)  # fmt: skip
    plain = rotation_error_deg(pose.R, R_truth)
    if not revolution:
        return PoseRecord(target, group, variant, pose, plain)
    axis = revolution_rotation_error_deg(pose.R, R_truth)
    return PoseRecord(target, group, variant, pose, axis, symmetric=True, rot_err_plain=plain)
