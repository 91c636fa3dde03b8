"""PASCAL3D+ CAD models with named 3D keypoints (``pascal3d_cad_keypoints.json``).

The file maps ``{class: {model: {keypoint_name: [x, y, z]}}}``. Keypoint sets differ between
models of one class; a class shape model uses the names every model of the class has, as the
reference code does (:func:`common_keypoints`). PASCAL3D+'s mirrored left/right naming of the
car's rear keypoints is kept as it is: it is consistent across models.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from semkp_rs.errors import DatasetError
from semkp_rs.files import read_json

#: The file inside a PASCAL3D+ CAD folder.
KEYPOINT_FILE = "pascal3d_cad_keypoints.json"


def load_cad_keypoints(path: str | Path) -> dict[str, dict[str, dict[str, np.ndarray]]]:
    """Read the keypoint file (or the folder holding it): ``{class: {model: {name: xyz}}}``.

    Models are sorted by name within a class. Raises :class:`DatasetError` on a missing or
    malformed file (not JSON, wrong nesting, a point that is not three finite numbers).
    """
    path = Path(path)
    if path.is_dir():
        path = path / KEYPOINT_FILE
    raw = read_json(path, f"{path}: no such PASCAL3D+ keypoint file")
    if not isinstance(raw, dict) or not raw:
        raise DatasetError(f"{path}: expected a non-empty object of classes")
    out: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    for cls, models in raw.items():
        if not isinstance(models, dict) or not models:
            raise DatasetError(f"{path}: class {cls!r} must map model names to keypoints")
        out[cls] = {}
        for name in sorted(models):
            kps = models[name]
            if not isinstance(kps, dict):
                raise DatasetError(f"{path}: {cls}/{name} must map keypoint names to [x, y, z]")
            points = {}
            for kp, xyz in kps.items():
                ok = (
                    isinstance(xyz, list)
                    and len(xyz) == 3
                    and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in xyz)
                    and all(math.isfinite(v) for v in xyz)
                )
                if not ok:
                    raise DatasetError(f"{path}: {cls}/{name}/{kp} is not three finite numbers: {xyz!r}")
                points[kp] = np.asarray(xyz, dtype=np.float64)
            out[cls][name] = points
    return out


def common_keypoints(models: dict[str, dict[str, np.ndarray]], min_share: float = 1.0) -> list[str]:
    """The keypoint names at least ``min_share`` of the models have (1: every model, as the
    paper's code does for PASCAL3D+), sorted; :class:`DatasetError` when there is none."""
    if not models:
        raise DatasetError("no models given")
    if not 0.0 < min_share <= 1.0:
        raise DatasetError(f"min_share must lie in (0, 1], got {min_share}")
    counts: dict[str, int] = {}
    for kps in models.values():
        for name in kps:
            counts[name] = counts.get(name, 0) + 1
    need = math.ceil(min_share * len(models) - 1e-9)
    names = sorted(n for n, c in counts.items() if c >= need)
    if not names:
        raise DatasetError(
            f"the {len(models)} models share no keypoint name: a class shape model cannot be built"
        )
    return names


def instance_array(models: dict[str, dict[str, np.ndarray]], names: list[str]) -> np.ndarray:
    """``(n, p, 3)`` keypoints of every model in ``names`` order, NaN where a model lacks one."""
    out = np.full((len(models), len(names), 3), np.nan)
    for a, kps in enumerate(models.values()):
        for j, name in enumerate(names):
            if name in kps:
                out[a, j] = kps[name]
    return out
