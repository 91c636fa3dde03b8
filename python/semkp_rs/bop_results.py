"""BOP results files (``scene_id,im_id,obj_id,score,R,t,time``) and detection files: paired
write / read / check.

The rules are the ones the BOP toolkit's checker (``bop_toolkit_lib.inout.check_bop_results``)
applies, so a file that passes :func:`check_results` is accepted there: that exact header; integer
ids; a finite score; ``R`` as 9 and ``t`` as 3 space-separated finite numbers (row-major, mm);
and one ``time`` per image — the image's whole processing time in seconds, shared by every
estimate of that image (-1 where unknown).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semkp_rs.errors import DatasetError
from semkp_rs.files import write_atomically

HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


@dataclass(frozen=True)
class Estimate:
    """One pose estimate of one object in one image."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,), mm
    time: float  # s, the image's; -1 if unknown


def metric_pose(R, t) -> tuple[np.ndarray, np.ndarray] | None:
    """A rotation (3×3) and translation (3) as float arrays when both are there and finite, else
    None (a JSON record writes a non-finite number as null, which reads here as NaN)."""
    if R is None or t is None:
        return None
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    if R.shape != (3, 3) or t.shape != (3,) or not (np.isfinite(R).all() and np.isfinite(t).all()):
        return None
    return R, t


def estimate_of(
    scene_id: int, im_id: int, obj_id: int, *, R, t, pose_score: float | None, image_time: float,
    failed: bool = False,
) -> Estimate | None:  # fmt: skip
    """The BOP row of one object's pose, the one rule every writer (``semkp evaluate``, a batch
    job's ``results.csv``) follows: None when the fit ``failed`` or the pose has no finite metric
    rotation and translation (a JSON record writes a non-finite value as null); a pose without a
    score (no pose-score calibration) scores 0. ``image_time``: the seconds of the whole image
    (detection included), which BOP wants the same for all of an image's rows."""
    if failed:
        return None
    pose = metric_pose(R, t)
    if pose is None:
        return None
    R, t = pose
    score = 0.0 if pose_score is None else float(pose_score)
    return Estimate(int(scene_id), int(im_id), int(obj_id), score, R, t, float(image_time))


def check_estimates(estimates: Iterable[Estimate]) -> list[Estimate]:
    """The estimates as a list, or :class:`DatasetError` naming the first that breaks a rule."""
    out = list(estimates)
    times: dict[tuple[int, int], float] = {}
    for n, e in enumerate(out):
        where = f"estimate {n} (scene {e.scene_id}, image {e.im_id}, object {e.obj_id})"
        for name in ("scene_id", "im_id", "obj_id"):
            v = getattr(e, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
                raise DatasetError(f"{where}: {name} must be an integer >= 0, got {v!r}")
        if not math.isfinite(float(e.score)):
            raise DatasetError(f"{where}: score is not finite ({e.score})")
        R, t = np.asarray(e.R, dtype=np.float64), np.asarray(e.t, dtype=np.float64)
        if R.size != 9 or t.size != 3 or not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise DatasetError(f"{where}: R needs 9 and t 3 finite values, got {R.size} and {t.size}")
        if not (math.isfinite(float(e.time)) and (e.time >= 0 or e.time == -1)):
            raise DatasetError(f"{where}: time must be seconds >= 0 or -1, got {e.time}")
        key = (int(e.scene_id), int(e.im_id))
        if times.setdefault(key, float(e.time)) != float(e.time):
            raise DatasetError(
                f"the running time for scene {key[0]} and image {key[1]} is not the same for all "
                f"estimates ({times[key]} and {e.time}): BOP wants one time per image"
            )
    return out


def write_results(path: str | Path, estimates: Iterable[Estimate]) -> Path:
    """Check ``estimates`` and write them to ``path``, atomically (a temporary file renamed)."""
    rows = check_estimates(estimates)

    def write(f) -> None:
        w = csv.writer(f)
        w.writerow(HEADER)
        for e in rows:
            R = " ".join(f"{v:.8f}" for v in np.asarray(e.R, dtype=np.float64).ravel())
            t = " ".join(f"{v:.6f}" for v in np.asarray(e.t, dtype=np.float64).ravel())
            w.writerow([e.scene_id, e.im_id, e.obj_id, f"{e.score:.4f}", R, t, f"{e.time:.4f}"])

    return write_atomically(Path(path), write)


def read_results(path: str | Path) -> list[Estimate]:
    """The estimates of a results file; :class:`DatasetError` on a malformed one."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot read ({e})") from None
    reader = csv.reader(lines)
    header = tuple(next(reader, ()))
    if header != HEADER:
        raise DatasetError(f"{path}: header must be {','.join(HEADER)}, got {','.join(header)!r}")
    out = []
    for n, row in enumerate(reader, start=2):
        if len(row) != len(HEADER):
            raise DatasetError(f"{path}:{n}: expected {len(HEADER)} columns, got {len(row)}")
        try:
            sid, iid, oid = (int(v) for v in row[:3])
            R = np.array([float(v) for v in row[4].split()]).reshape(3, 3)
            t = np.array([float(v) for v in row[5].split()])
            out.append(Estimate(sid, iid, oid, float(row[3]), R, t, float(row[6])))
        except ValueError as e:
            raise DatasetError(f"{path}:{n}: malformed row ({e})") from None
    try:
        return check_estimates(out)
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


def check_results(path: str | Path) -> None:
    """Raise :class:`DatasetError` unless ``path`` is a results file BOP's checker accepts."""
    read_results(path)


@dataclass(frozen=True)
class Detection:
    """One 2D detection in BOP's format: an object's box ``[x, y, w, h]`` (px) with a score."""

    scene_id: int
    im_id: int
    obj_id: int
    bbox: np.ndarray  # (4,)
    score: float
    time: float = -1.0  # s, the detector's time for the whole image; -1 if unknown


def _detection(n: int, d) -> Detection:
    where = f"detection {n}"
    if not isinstance(d, dict):
        raise DatasetError(
            f"{where}: expected an object with scene_id, image_id, category_id, bbox, got {d!r}"
        )
    ids = []
    for names in (("scene_id",), ("image_id", "im_id"), ("category_id", "obj_id")):
        value = next((d[k] for k in names if k in d), None)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise DatasetError(f"{where}: {names[0]} must be an integer >= 0, got {value!r}")
        ids.append(value)
    bbox = d.get("bbox")
    ok = (
        isinstance(bbox, list)
        and len(bbox) == 4
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in bbox)
    )
    if not ok:
        raise DatasetError(f"{where}: bbox must be four finite numbers [x, y, w, h], got {bbox!r}")
    score = d.get("score", 1.0)
    if not isinstance(score, (int, float)) or isinstance(score, bool) or not math.isfinite(score):
        raise DatasetError(f"{where}: score must be a finite number, got {score!r}")
    time = d.get("time", -1.0)
    if not isinstance(time, (int, float)) or isinstance(time, bool) or not math.isfinite(time):
        raise DatasetError(f"{where}: time must be a finite number of seconds, got {time!r}")
    return Detection(ids[0], ids[1], ids[2], np.asarray(bbox, dtype=np.float64), float(score), float(time))


def read_detections(path: str | Path) -> list[Detection]:
    """BOP-style detections (a JSON list of ``{scene_id, image_id, category_id, bbox, score}``;
    ``im_id``/``obj_id`` accepted too); :class:`DatasetError` naming the first malformed entry."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"cannot read boxes file {path}: {e}") from None
    if not isinstance(raw, list):
        raise DatasetError(f"{path}: a boxes file is a JSON list of detections, got {type(raw).__name__}")
    try:
        return [_detection(n, d) for n, d in enumerate(raw)]
    except DatasetError as e:
        raise DatasetError(f"{path}: {e}") from None


def write_detections(path: str | Path, detections: Iterable[Detection]) -> Path:
    """Write detections in the format :func:`read_detections` reads, atomically."""
    rows = [
        {
            "scene_id": int(d.scene_id),
            "image_id": int(d.im_id),
            "category_id": int(d.obj_id),
            "bbox": [float(v) for v in d.bbox],
            "score": float(d.score),
            "time": float(d.time),
        }
        for d in detections
    ]
    for n, r in enumerate(rows):
        _detection(n, r)
    return write_atomically(Path(path), lambda f: json.dump(rows, f))
