"""``semkp evaluate``: a BOP-format dataset through the estimator — the paper's Table I (rotation,
translation, ADD(-S), 2D projection, Acc@π/6) for ``fp``, ``wp``, ``epnp`` and ``fp`` with uniform
weights, the detector's AP, BOP results CSVs, CDF plots and overlays.

Each frame is posed once per fit variant and yields :class:`~semkp_rs.evaluation.records.PoseRecord` s;
the evaluators summarise them and the :class:`~semkp_rs.evaluation.report.Report` writes the files."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from semkp_rs import limits, metrics
from semkp_rs._core import InvalidParameterError
from semkp_rs.bop_results import Detection as BopDetection
from semkp_rs.bop_results import (
    estimate_of,
    read_detections,
    write_atomically,
    write_detections,
    write_results,
)
from semkp_rs.camera import project
from semkp_rs.datasets.bop import BOP_MIN_VISIB, BopDataset, BopInstance, find_split
from semkp_rs.datasets.bop_scenes import ModelsInfo
from semkp_rs.errors import DatasetError
from semkp_rs.evaluation.diagnostics import DIAGNOSIS_ROW_KEYS, diagnosis_row
from semkp_rs.evaluation.evaluators import detection_scores, error_curves, metric_row, tables
from semkp_rs.evaluation.frames import answer_frame
from semkp_rs.evaluation.records import PoseRecord, metric_record, object_facts
from semkp_rs.evaluation.report import Report, ReportLayout
from semkp_rs.mesh import read_ply
from semkp_rs.pipeline import PoseEstimator
from semkp_rs.poses import Failure, ObjectPose, Status, parse_method
from semkp_rs.symmetry import canonical_keypoints
from semkp_rs.viz import GT_COLOUR, draw_boxes, draw_mesh, method_colour, overlay

#: (label, method, weighting): the rows of the paper's Tables I and II.
VARIANTS = (
    ("fp", "fp", "confidence"),
    ("wp", "wp", "confidence"),
    ("epnp", "epnp", "confidence"),
    ("fp-uniform", "fp", "uniform"),
)


def _boxes(
    instances: list[BopInstance],
    source: str,
    jitter: float,
    seed: int,
    detections: list[BopDetection] | None = None,
) -> dict[tuple[int, int, int], tuple[np.ndarray, float | None]]:
    """Box and detection score per (scene, image, gt index): ``visib``, ``obj`` (score None), or
    the best-scoring detection of the instance's object in its image — from ``detections``
    (``detect``) or a JSON file of BOP-style detections. LM-O has each object at most once per image."""
    rng = np.random.default_rng(seed)
    out = {}
    if source in ("visib", "obj"):
        for i in instances:
            out[(i.scene_id, i.im_id, i.gt_index)] = (
                (i.bbox_visib if source == "visib" else i.bbox_obj).copy(),
                None,
            )
    else:
        best: dict[tuple[int, int, int], tuple[float, np.ndarray]] = {}
        for d in detections if detections is not None else read_detections(source):
            key = (d.scene_id, d.im_id, d.obj_id)
            if key not in best or d.score > best[key][0]:
                best[key] = (d.score, d.bbox)
        for i in instances:
            if (i.scene_id, i.im_id, i.obj_id) in best:
                score, bbox = best[(i.scene_id, i.im_id, i.obj_id)]
                out[(i.scene_id, i.im_id, i.gt_index)] = (bbox.copy(), score)
    if jitter:
        for b, _ in out.values():
            b[:2] += rng.normal(0, jitter, 2) * b[2:]
            b[2:] *= np.exp(rng.normal(0, jitter, 2))
    return out


def _detect(
    instances: list[BopInstance], estimator: PoseEstimator, images: list[tuple[int, int]], progress: bool,
    engine: str = "local", address: str | None = None, spec=None,
) -> tuple[list[BopDetection], list[BopDetection], dict[tuple[int, int], float]]:  # fmt: skip
    """Run the object detector on each image (here, or on Ray's actors with ``engine="ray"``):
    every detection above the AP floor (:data:`semkp_rs.metrics.AP_SCORE_FLOOR`), those above the
    detector's operating threshold (for the poses), and each image's detection time (s), found
    something or not."""
    detector = estimator.object_detector
    path_of = {(i.scene_id, i.im_id): i.image_path for i in instances}
    floor = min(metrics.AP_SCORE_FLOOR, detector.info.score_threshold)
    asked = {key: {"kind": "detect", "image": str(path_of[key]), "score_threshold": floor} for key in images}
    if engine == "ray":
        from semkp_rs.engines.ray_engine import map_frames

        answered = map_frames(list(asked.values()), spec, answer_frame, address, progress, "detect")
        answers = dict(zip(images, answered))
    every, kept, seconds = [], [], {}
    for key in tqdm(images, desc="detect", unit="image", disable=not progress or engine != "local"):
        found, dt = answers[key] if engine == "ray" else answer_frame(estimator, asked[key])
        seconds[key] = dt
        for d in found:
            det = BopDetection(key[0], key[1], d.obj_id, d.box, d.score, dt)
            every.append(det)
            if d.score >= detector.info.score_threshold:
                kept.append(det)
    return every, kept, seconds


#: The first line of an evaluation's summary.md: how a later run recognises the folder as ours.
SUMMARY_TITLE = "# semkp evaluation"
#: The files an evaluation writes into its output folder (overlays go to ``overlays/``).
OUTPUT_FILES = (
    "results*.csv",
    "summary.md",
    "summary.json",
    "rotation_cdf.png",
    "translation_cdf.png",
    "detections.json",
)


def _finished(out: Path) -> bool:
    """Whether ``out`` holds a finished evaluation: its summary.md starts with :data:`SUMMARY_TITLE`."""
    try:
        summary = out / "summary.md"
        return summary.is_file() and summary.read_text(errors="replace").startswith(SUMMARY_TITLE)
    except OSError:
        return False


#: An evaluation's folder: its files, its overlays (``<scene>_<image>_<object>.png`` per instance,
#: ``scene_<scene>_<image>.png`` per detected frame).
LAYOUT = ReportLayout("evaluate", OUTPUT_FILES, r"(scene_\d+_\d+|\d+_\d+_\d+)\.png", _finished)


@dataclass
class _Run:
    """One evaluation's frames: each is posed once per fit variant and scored into ``records``
    (one :class:`PoseRecord` per target and variant), its stage times into ``stage_ms``, and its
    overlays drawn into ``report``."""

    ds: BopDataset
    estimator: PoseEstimator
    variants: list
    box_of: dict
    detections: list | None
    detect_s: dict
    report: Report
    info: ModelsInfo
    drawn_keys: set
    drawn_images: set
    records: list = field(default_factory=list)
    stage_ms: dict = field(default_factory=dict)
    meshes: dict = field(default_factory=dict)
    #: Each object's (diameter, symmetric, symmetries), found once (:meth:`record`).
    facts: dict = field(default_factory=dict)
    #: Each frame's poses per variant when another engine computed them (see :meth:`request`).
    posed: dict | None = None

    def request(self, key: tuple[int, int], insts: list[BopInstance]) -> dict | None:
        """What posing this frame asks of the estimator (a ``pose`` request of
        :func:`~semkp_rs.evaluation.frames.answer_frame`), or None when no instance has a box."""
        boxed = [i for i in insts if _key(i) in self.box_of]
        if not boxed:
            return None
        return {
            "kind": "pose", "image": str(insts[0].image_path), "K": insts[0].K,
            "boxes": [self.box_of[_key(i)][0] for i in boxed], "ids": [i.obj_id for i in boxed],
            "variants": [(m, w) for _, m, w in self.variants],
            "return_heatmaps": any(_key(i) in self.drawn_keys for i in boxed),
        }  # fmt: skip

    def mesh(self, obj_id: int):
        """The object's mesh (vertices, faces) from the models folder, read once; None without one."""
        if obj_id not in self.meshes and self.info.folder is not None:
            self.meshes[obj_id] = read_ply(self.info.folder / f"obj_{obj_id:06d}.ply")
        return self.meshes.get(obj_id)

    def record(self, inst: BopInstance, label: str, pose: ObjectPose, verts, K, time_s: float) -> None:
        """Score one pose of ``inst`` against its ground truth into :attr:`records`."""
        if inst.obj_id not in self.facts:
            points = self.estimator.objects[inst.obj_id].keypoints_3d
            self.facts[inst.obj_id] = object_facts(self.ds, inst.obj_id, points)
        name = self.estimator.detector.objects[inst.obj_id].name
        truth = (inst.R, inst.t)
        self.records.append(
            metric_record(
                _key(inst),
                name,
                label,
                pose,
                truth,
                verts,
                K,
                self.facts[inst.obj_id],
                time_s,
                keypoints_3d=self.estimator.objects[inst.obj_id].keypoints_3d,
            )  # fmt: skip
        )

    def frame(self, key: tuple[int, int], insts: list[BopInstance]) -> None:
        ds, estimator, variants, box_of = self.ds, self.estimator, self.variants, self.box_of
        # Decoded only when this process needs the pixels (posing here, or an overlay): on another
        # engine the actors decode their frames and most frames draw nothing.
        image = functools.cache(lambda: ds.load_rgb(insts[0].image_path))
        K = insts[0].K
        boxed = [i for i in insts if _key(i) in box_of]
        # An instance without a box (not detected) is a failure of every variant, not left out.
        for inst in (i for i in insts if _key(i) not in box_of):
            for label, method, _ in variants:
                pose = _missed(inst.obj_id, method, estimator.objects[inst.obj_id].num_keypoints)
                self.record(inst, label, pose, None, K, 0.0)
        found = None
        if key in self.drawn_images:
            found = [d for d in self.detections if (d.scene_id, d.im_id) == key]
        if key in self.detect_s:
            self.stage_ms.setdefault("detect (per image)", []).append(self.detect_s[key] * 1e3)
        if not boxed and found is None:
            return
        asked = self.request(key, insts)
        if asked is None:
            poses_by_variant = [[] for _ in variants]
        elif self.posed is not None:
            poses_by_variant = self.posed[key]
        else:
            poses_by_variant = answer_frame(estimator, asked, image())
        scene_poses = []
        for k, inst in enumerate(boxed):
            score = box_of[_key(inst)][1]
            mesh = self.mesh(inst.obj_id)
            verts = mesh[0] if mesh is not None else estimator.objects[inst.obj_id].keypoints_3d
            per_variant = {}
            for (label, _, _), poses in zip(variants, poses_by_variant):
                pose = replace(poses[k], box_score=score)
                per_variant[label] = pose
                self.record(inst, label, pose, verts, K, pose.timing_ms["total"] / 1e3)
            first = per_variant[variants[0][0]]
            for stage, ms in first.timing_ms.items():
                if stage != "total":
                    self.stage_ms.setdefault(stage, []).append(ms)
            if mesh is not None:
                scene_poses.append((first, mesh))
                if _key(inst) in self.drawn_keys:  # heatmaps ride on the first variant's poses
                    syms = ds.symmetries.get(inst.obj_id, [])
                    _write_overlay(self.report, inst, estimator, per_variant, first, mesh, image(), K, syms)
        if found is not None:
            truth = [(i, m) for i in insts if (m := self.mesh(i.obj_id)) is not None]
            _write_scene_overlay(self.report, key, image(), K, found, insts, scene_poses, estimator, truth)


def evaluate(
    dataset: str | Path,
    out: str | Path,
    estimator: PoseEstimator,
    boxes: str = "visib",
    jitter: float = 0.0,
    split: str | None = None,
    image_ids: tuple[int, int] | None = None,
    overlays: int = 8,
    seed: int = 0,
    progress: bool = True,
    methods: tuple[str, ...] | None = None,
    keypoints: str | Path | None = None,
    engine: str = "local",
    address: str | None = None,
    spec=None,
) -> dict:
    """Run every BOP'19 target of ``dataset`` (optionally image ids in ``[lo, hi]``) through the
    network once and every fit variant (or the ``methods`` among ``VARIANTS``' labels); write
    ``results.csv`` (``fp``), ``results_<variant>.csv``, ``summary.md``, ``summary.json``,
    ``rotation_cdf.png``, ``translation_cdf.png`` and overlays.

    ``boxes``: ``visib`` / ``obj`` (ground truth), ``detect`` (the estimator's object detector,
    whose AP is scored too and whose boxes go to ``detections.json``) or a BOP detections file. A
    target that no box was found for counts as a failure of every variant.

    ``keypoints``: the objects' 3D keypoints file (``kpts3d.json``) that says which objects are
    scored; default: the dataset's own, or for LM-O without one (a plain BOP download) the
    shipped LM-O keypoints.

    ``engine="ray"``: the network passes (detection, keypoints and fits) run on a Ray cluster's
    actors (``address``; :func:`semkp_rs.engines.ray_engine.map_frames`), each building its
    estimator from ``spec`` (an :class:`~semkp_rs.engines.EstimatorConfig` that describes
    ``estimator``); scoring, files and overlays stay here. The figures are the local engine's."""
    labels = [v[0] for v in VARIANTS]
    if not (isinstance(jitter, (int, float)) and np.isfinite(jitter) and jitter >= 0):
        raise InvalidParameterError(f"invalid jitter: must be a finite fraction >= 0, got {jitter!r}")
    for m in methods or ():
        if m not in labels:
            raise InvalidParameterError(f"method must be among {labels}, got {m!r}")
    variants = [v for v in VARIANTS if methods is None or v[0] in methods]
    limits.check_seed(seed, InvalidParameterError)
    _check_engine(engine, spec)
    if boxes == "detect" and estimator.object_detector is None:
        raise InvalidParameterError(
            "--boxes detect needs an object detector: give --detector D.onnx (the shipped LM-O detector "
            "comes only with the shipped keypoint network)"
        )
    ds = BopDataset(dataset, split=split or find_split(dataset), keypoints_file=keypoints, targets_only=True)
    known = _targets(ds, image_ids, estimator, detected=boxes == "detect")
    detections, detection_summary, detect_s = None, None, {}
    if boxes not in ("visib", "obj", "detect"):
        # A detections file's per-image times (>= 0) are the image's detection time.
        detect_s = {(d.scene_id, d.im_id): d.time for d in read_detections(boxes) if d.time >= 0}
    if boxes != "detect":
        box_of = _boxes(known, boxes, jitter, seed)
        if not any(_key(i) in box_of for i in known):
            raise DatasetError(f"no target instance of {ds.root} has a box in {boxes!r}")
    report = Report(out, LAYOUT).begin()  # only once every input is known to be good
    if boxes == "detect":
        images = sorted({(i.scene_id, i.im_id) for i in known})
        every, detections, detect_s = _detect(known, estimator, images, progress, engine, address, spec)
        # Detection AP against every annotated instance of these images, not only the targets.
        everything = BopDataset(ds.root, split=ds.split, keypoints_file=ds.keypoints_file, min_visib=0.0)
        detection_summary = detection_scores(
            everything, every, set(images), estimator.object_detector.info.score_threshold,
            estimator.object_detector.object_ids,
        )  # fmt: skip
        write_detections(report.path("detections.json"), every)
        box_of = _boxes(known, boxes, jitter, seed, detections)
    by_image: dict[tuple[int, int], list[BopInstance]] = {}
    for i in known:
        by_image.setdefault((i.scene_id, i.im_id), []).append(i)
    # Overlays spread over the frames (every instance with a box, in image order), not the first.
    boxed_keys = [_key(i) for _, im in sorted(by_image.items()) for i in im if _key(i) in box_of]
    run = _Run(
        ds=ds, estimator=estimator, variants=variants, box_of=box_of, detections=detections,
        detect_s=detect_s, report=report, info=ds.models_info, drawn_keys=set(spread(boxed_keys, overlays)),
        drawn_images=set(spread(sorted(by_image), overlays)) if boxes == "detect" else set(),
    )  # fmt: skip
    frames = sorted(by_image.items())
    if engine == "ray":
        run.posed = _posed_on_ray(run, frames, spec, address, progress)
    for key, insts in tqdm(frames, desc="score", unit="image", disable=not progress or engine != "local"):
        run.frame(key, insts)
    summary = _summarise(run, variants)
    scale = estimator.detector.info.keypoint_scale
    # The calibration the poses were made with (1: none), so a reader knows what was measured.
    summary["keypoint_scale"] = {"factor": scale.factor if scale else 1.0,
                                 "calibrated_on": scale.calibrated_on if scale else None}  # fmt: skip
    if detection_summary is not None:
        summary["detection"] = detection_summary
    _write_outputs(report, run.records, summary, variants, detect_s)
    report.text("summary.md", _summary_markdown(summary, boxes, jitter, estimator.detector.path.name))
    return summary


def _targets(ds: BopDataset, image_ids, estimator: PoseEstimator, detected: bool) -> list[BopInstance]:
    """The dataset's targets in the id range that the estimator can pose (and, for ``detected``
    boxes, that its object detector finds); :class:`DatasetError` saying why when none is left."""
    targets = [
        i for i in ds.instances if image_ids is None or image_ids[0] <= i.im_id <= image_ids[1]
    ]  # fmt: skip
    if not targets:  # only an id range can leave none: the dataset has targets
        frames = sorted({i.im_id for i in ds.instances})
        raise DatasetError(
            f"image ids {image_ids[0]}:{image_ids[1]} hold no frame of {ds.root} with targets: its "
            f"{len(frames)} frames have ids {frames[0]} to {frames[-1]}"
        )
    known = [i for i in targets if i.obj_id in estimator.objects]
    if not known:
        raise DatasetError(f"no target instance of {ds.root} is an object of this model")
    if detected:
        # Only the objects the detector finds can be posed from detections.
        known = [i for i in known if i.obj_id in estimator.object_detector.object_ids]
        if not known:
            raise DatasetError(f"no target instance of {ds.root} is an object of the detector")
    return known


def _check_engine(engine: str, spec) -> None:
    """``engine`` is one :func:`evaluate` runs on, with what it needs."""
    from semkp_rs.engines import check_engine

    check_engine(engine, InvalidParameterError)
    if engine == "ray":
        from semkp_rs.engines.ray_engine import import_ray

        import_ray()
        if spec is None:
            raise InvalidParameterError("engine 'ray' needs the estimator's spec (EstimatorConfig)")


def _posed_on_ray(run: _Run, frames, spec, address, progress: bool) -> dict:
    """Every frame's poses per variant (what :meth:`_Run.frame` would compute) from Ray's actors."""
    from semkp_rs.engines.ray_engine import map_frames

    asked = {key: r for key, insts in frames if (r := run.request(key, insts)) is not None}
    answers = map_frames(list(asked.values()), spec, answer_frame, address, progress, "evaluate")
    return dict(zip(asked, answers))


#: The keys of one row of ``summary.json`` (one object, or "all", of one fit variant).
SUMMARY_ROW_KEYS = (
    "n", "failed", "rot_mean", "rot_median", "trans_mean", "trans_median", "add_01d", "proj_5px", "acc_pi_6",
    "pose_score_auc",
)  # fmt: skip
#: Row keys that summaries written before them lack.
LATER_ROW_KEYS = ("pose_score_auc",)


def check_summary(summary, where: str = "summary") -> dict:
    """``summary`` if it is an evaluation summary (variants → objects → rows of
    :data:`SUMMARY_ROW_KEYS`, stage times, optional detection table), else :class:`DatasetError`."""

    def number(v, what, optional=False):
        if v is None and optional:
            return
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise DatasetError(f"{where}: {what} must be a number, got {v!r}")

    if not isinstance(summary, dict) or not isinstance(summary.get("variants"), dict):
        raise DatasetError(f"{where}: an evaluation summary is an object with 'variants'")
    required = set(SUMMARY_ROW_KEYS) - set(LATER_ROW_KEYS)  # a summary written before them lacks these
    for label, table in summary["variants"].items():
        if not isinstance(table, dict) or "all" not in table:
            raise DatasetError(f"{where}: variant {label!r} needs a table of objects with 'all'")
        for obj, row in table.items():
            if not isinstance(row, dict) or not required <= set(row) <= set(SUMMARY_ROW_KEYS):
                raise DatasetError(f"{where}: {label}/{obj} must have exactly the keys {SUMMARY_ROW_KEYS}")
            for k in (k for k in SUMMARY_ROW_KEYS if k in row):
                number(
                    row[k], f"{label}/{obj}/{k}", optional=k not in ("n", "failed", "rot_mean", "rot_median")
                )
    diagnostics = summary.get("diagnostics", {})  # summaries written before it have none
    if not isinstance(diagnostics, dict):
        raise DatasetError(f"{where}: diagnostics must map variants to tables of objects")
    for label, table in diagnostics.items():
        if not isinstance(table, dict):
            raise DatasetError(f"{where}: diagnostics {label} must be a table of objects")
        for obj, row in table.items():
            if not isinstance(row, dict) or set(row) != set(DIAGNOSIS_ROW_KEYS):
                raise DatasetError(
                    f"{where}: diagnostics {label}/{obj} must have exactly the keys {DIAGNOSIS_ROW_KEYS}"
                )
            for k in DIAGNOSIS_ROW_KEYS:
                number(row[k], f"diagnostics/{label}/{obj}/{k}", optional=k not in ("n", "n_keypoints"))
    stages = summary.get("stage_ms", {})
    if not isinstance(stages, dict):
        raise DatasetError(f"{where}: stage_ms must map stages to milliseconds")
    for k, v in stages.items():
        number(v, f"stage_ms/{k}")
    det = summary.get("detection")
    if det is not None:
        if not isinstance(det, dict) or not isinstance(det.get("objects"), dict):
            raise DatasetError(f"{where}: detection must hold a table of objects")
        number(det.get("threshold"), "detection/threshold")
        for obj, row in det["objects"].items():
            for k in ("ap50", "recall", "precision", "n"):
                number(row.get(k) if isinstance(row, dict) else None, f"detection/{obj}/{k}")
    return summary


def write_summary(path: str | Path, summary: dict) -> Path:
    """Write a checked summary as JSON, atomically (NaN, e.g. a precision without detections, is
    written as JSON's ``NaN``, which :func:`read_summary` reads back)."""
    check_summary(summary, str(path))
    return write_atomically(Path(path), lambda f: json.dump(summary, f, indent=2))


def read_summary(path: str | Path) -> dict:
    """The summary an evaluation wrote; :class:`DatasetError` on a missing or malformed file."""
    path = Path(path)
    try:
        summary = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"cannot read summary {path}: {e}") from None
    return check_summary(summary, str(path))


def _missed(obj_id: int, method: str, num_keypoints: int) -> ObjectPose:
    """The result of an instance that no box was found for."""
    empty = np.zeros((num_keypoints, 2))
    return ObjectPose(
        obj_id=obj_id, method=parse_method(method), pose=None, keypoints=empty,
        confidences=np.zeros(num_keypoints), weights=np.zeros(num_keypoints), residual=float("inf"),
        status=Status.FAILED, failure=Failure("NotDetected", "no box was found for it"),
    )  # fmt: skip


def _summarise(run: _Run, variants) -> dict:
    """The summary: per variant, a :func:`metric_row` per object (in id order) and over all; the
    mean time of each stage."""
    groups = [run.estimator.detector.objects[o].name for o in sorted(run.estimator.detector.objects)]
    metric = {label: parse_method(method).needs_intrinsics for label, method, _ in variants}
    labels = [v[0] for v in variants]
    return {
        "variants": tables(run.records, labels, groups, lambda v, rs: metric_row(rs, metric[v])),
        "diagnostics": tables(
            run.records,
            labels,
            groups,
            lambda v, rs: diagnosis_row([r.diagnosis for r in rs], [r.diameter for r in rs]),
        ),
        "stage_ms": {k: float(np.mean(v)) for k, v in run.stage_ms.items()},
    }


def _write_outputs(report: Report, records: list[PoseRecord], summary, variants, detect_s) -> None:
    """BOP's CSV per metric variant, summary.json and the CDF plots."""
    for label, method, _ in variants:
        if not parse_method(method).needs_intrinsics:
            continue  # no metric translation: nothing to write in the BOP format
        name = "results.csv" if label == "fp" else f"results_{label}.csv"
        mine = [r for r in records if r.variant == label]
        # BOP scores one running time per image: the image's whole time (detection included),
        # shared by its estimates. The score is the pose's own (ObjectPose.pose_score), so a
        # reader can rank and reject poses; the detector's box score stays in the JSON records.
        image_time: dict[tuple[int, int], float] = dict(detect_s)
        for r in mine:
            image_time[r.target[:2]] = image_time.get(r.target[:2], 0.0) + r.time_s
        estimates = [estimate_of(*r.target[:2], r.pose.obj_id, R=r.pose.R, t=r.pose.t,
                                 pose_score=r.pose.pose_score, image_time=image_time[r.target[:2]],
                                 failed=r.pose.failure is not None) for r in mine]  # fmt: skip
        write_results(report.path(name), [e for e in estimates if e is not None])
    write_summary(report.path("summary.json"), summary)
    labels = [v[0] for v in variants]
    rotation = error_curves(records, labels, lambda r: r.rot_err)
    report.curves("rotation_cdf.png", rotation, "rotation error (deg)", 60, "fraction of instances")
    translation = error_curves(records, labels, lambda r: r.trans_err)
    report.curves("translation_cdf.png", translation, "translation error (mm)", 200, "fraction of instances")


def _fmt(v, pct=False) -> str:
    if v is None:
        return "—"
    return f"{100 * v:.1f}" if pct else f"{v:.2f}"


def _summary_markdown(summary: dict, boxes: str, jitter: float, model_name: str) -> str:
    """summary.md: the variants' tables, the detector's, the stage times."""
    lines = [
        SUMMARY_TITLE,
        "",
        f"Boxes: `{boxes}`" + (f", jittered (σ = {jitter} of the box size)" if jitter else "") + ".",
        f"Keypoint model: `{model_name}`{_scale_text(summary.get('keypoint_scale'))}. "
        "Rotation error: geodesic, degrees;",
        "translation: mm; ADD(-S)@0.1d and 2D projection < 5 px and Acc@π/6 in %. `wp` gives rotation only.",
        "",
    ]
    head = (
        "| object | n | rot. mean | rot. median | trans. mean | trans. median "
        "| ADD(-S)@0.1d | 2D proj. <5px | Acc@π/6 | pose-score AUC |"
    )
    for label, table in summary["variants"].items():
        lines += [f"## {label}", "", head, "|" + "---|" * 10]
        for obj, row in table.items():
            auc = row.get("pose_score_auc")
            lines.append(
                f"| {obj} | {row['n']} | {_fmt(row['rot_mean'])} | {_fmt(row['rot_median'])} "
                f"| {_fmt(row['trans_mean'])} | {_fmt(row['trans_median'])} "
                f"| {_fmt(row['add_01d'], True)} | {_fmt(row['proj_5px'], True)} "
                f"| {_fmt(row['acc_pi_6'], True)} | {'–' if auc is None else f'{auc:.3f}'} |"
            )
        lines.append("")
    lines.append(
        "Pose-score AUC: the chance that a pose with ADD(-S) < 0.1 d scores above one without "
        "(ROC AUC of `pose_score`; – where the poses are all right, all wrong or unscored)."
    )
    lines.append("")
    lines += _diagnostics_markdown(summary.get("diagnostics", {}))
    if "detection" in summary:
        det = summary["detection"]
        lines += [
            "## detection",
            "",
            f"Against `bbox_visib`; instances under {BOP_MIN_VISIB:.0%} visible are ignored. "
            f"Recall and precision at the operating score {det['threshold']:.2f}.",
            "",
            "| object | n | AP@0.5 | recall | precision |",
            "|---|---|---|---|---|",
        ]
        for obj, row in det["objects"].items():
            lines.append(
                f"| {obj} | {row['n']} | {_fmt(row['ap50'], True)} | {_fmt(row['recall'], True)} "
                f"| {_fmt(row['precision'], True)} |"
            )
        lines.append("")
    lines += ["## time per object (ms, mean)", "", "| " + " | ".join(summary["stage_ms"]) + " |"]
    lines += [
        "|" + "---|" * len(summary["stage_ms"]),
        "| " + " | ".join(f"{v:.2f}" for v in summary["stage_ms"].values()) + " |",
    ]
    return "\n".join(lines) + "\n"


def _scale_text(scale: dict | None) -> str:
    if not scale or scale["factor"] == 1.0:
        return ", no keypoint-scale calibration"
    return f", keypoint scale {scale['factor']:.4f} (fitted on {scale['calibrated_on']})"


def _diagnostics_markdown(diagnostics: dict) -> list[str]:
    """summary.md's "why poses fail" tables, one per variant."""
    lines = []
    for label, table in diagnostics.items():
        lines += [
            f"## why poses fail: {label}",
            "",
            "Keypoints against their true projections (the symmetric copy nearest the pose): median "
            "error (px), shares within 3 px and beyond 15 px, the median ratio of their spread to the "
            "true spread (< 1: shrunk); the median signed depth error (+: too far), and ADD(-S)@0.1d "
            "with the true rotation or the true translation put into each pose.",
            "",
            "| object | n | kp. median px | kp. ≤3px | kp. >15px | spread ratio | depth err. mm "
            "| depth err. % | ADD(-S) true R | ADD(-S) true t |",
            "|" + "---|" * 10,
        ]
        for obj, row in table.items():
            ratio = "—" if row["spread_ratio"] is None else f"{row['spread_ratio']:.3f}"
            lines.append(
                f"| {obj} | {row['n']} | {_fmt(row['kp_median_px'])} | {_fmt(row['kp_within_3px'], True)} "
                f"| {_fmt(row['kp_beyond_15px'], True)} | {ratio} | {_fmt(row['depth_err_mm'])} "
                f"| {_fmt(row['depth_err_pct'])} | {_fmt(row['add_true_R'], True)} "
                f"| {_fmt(row['add_true_t'], True)} |"
            )
        lines.append("")
    return lines


def _key(inst: BopInstance) -> tuple[int, int, int]:
    return (inst.scene_id, inst.im_id, inst.gt_index)


def spread(items: list, n: int) -> list:
    """``n`` of ``items`` evenly spread over them (all when ``n`` >= their number), in order."""
    if n <= 0 or not items:
        return []
    if n >= len(items):
        return list(items)
    return [items[int((k + 0.5) * len(items) / n)] for k in range(n)]


def _write_scene_overlay(report: Report, key, image, K, found, insts, scene_poses, estimator, truth) -> None:
    """The whole image: every detection kept for the poses (with its score), the ground-truth
    visible boxes and pose outlines of the targets (the ground truth's colour), and each object's
    mesh under the first variant's pose (that method's colour)."""
    drawn = image
    for pose, (verts, faces) in scene_poses:
        if pose.R is not None and pose.t is not None:
            drawn = draw_mesh(drawn, verts, faces, pose.R, pose.t, K, colour=method_colour(pose.method))
    for inst, (verts, faces) in truth:
        drawn = draw_mesh(drawn, verts, faces, inst.R, inst.t, K, colour=GT_COLOUR, fill=False, thickness=2)
    names = estimator.detector.objects
    labels = [f"{names[d.obj_id].name if d.obj_id in names else d.obj_id} {d.score:.2f}" for d in found]
    panel = draw_boxes(drawn, [d.bbox for d in found], labels, gt_boxes=[i.bbox_visib for i in insts])
    report.overlay(f"scene_{key[0]:06d}_{key[1]:06d}.png", panel)


def _write_overlay(report: Report, inst, estimator, poses, first: ObjectPose, mesh, image, K, syms) -> None:
    """One instance: its crop with heatmaps and keypoints (the ground truth's too: the estimator's
    own 3D keypoints under the annotated pose), and the mesh under the ``wp`` and ``fp`` poses
    (or the variants evaluated, without them; each in its method's colour) beside the ground
    truth's outline."""
    verts, faces = mesh
    entry = estimator.objects[inst.obj_id]
    truth = draw_mesh(image, verts, faces, inst.R, inst.t, K, colour=GT_COLOUR, fill=False)
    drawn = []
    for label in [v for v in ("wp", "fp") if v in poses] or list(poses):  # e.g. epnp alone
        pose = poses.get(label)
        if pose is None or pose.R is None:
            continue
        cam = pose.camera_pose(K)
        err = metrics.rotation_error_deg(pose.R, inst.R)
        estimate = draw_mesh(truth, verts, faces, cam.R, cam.t, K, colour=method_colour(label))
        outline = draw_mesh(estimate, verts, faces, inst.R, inst.t, K, colour=GT_COLOUR, fill=False)
        drawn.append((f"{label}: {err:.1f} deg off GT (yellow)", outline))
    gt = project(canonical_keypoints(entry.keypoints_3d, inst.R, inst.t, syms), inst.R, inst.t, K)
    panel = overlay(
        image, first.crop, first.keypoints, first.confidences, first.heatmaps, gt_keypoints=gt,
        meshes=drawn, title=entry.name,
    )  # fmt: skip
    report.overlay(f"{inst.scene_id:06d}_{inst.im_id:06d}_{inst.obj_id:02d}.png", panel)
