"""KeypointNet annotations (You et al. 2020): ShapeNet models with semantic 3D keypoints.

An annotation file (e.g. ``annotations/chair.json``) is a list of models, each
``{"class_id", "model_id", "keypoints": [{"xyz": [x, y, z], "semantic_id": k, ...}, ...]}``, in
ShapeNet's normalised units. Keypoints are named ``semantic_<k>``; models of one class carry
different subsets, so a class shape model takes the ids most models share
(:func:`semkp_rs.datasets.pascal3d.common_keypoints` with a ``min_share``) and the models that
have all of them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from semkp_rs.errors import DatasetError
from semkp_rs.files import read_json


def keypoint_name(semantic_id: int) -> str:
    return f"semantic_{semantic_id}"


def load_keypointnet(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """``{model_id: {"semantic_<k>": xyz}}`` from an annotation file, models in file order.

    A model that names one semantic id twice keeps its first point. Raises :class:`DatasetError`
    on a missing or malformed file.
    """
    path = Path(path)
    raw = read_json(path, f"{path}: no such KeypointNet annotation file")
    if not isinstance(raw, list) or not raw:
        raise DatasetError(f"{path}: expected a non-empty list of annotated models")
    out: dict[str, dict[str, np.ndarray]] = {}
    for n, entry in enumerate(raw):
        if not isinstance(entry, dict) or not isinstance(entry.get("keypoints"), list):
            raise DatasetError(f"{path}: model {n} needs a 'keypoints' list")
        model_id = str(entry.get("model_id", n))
        points: dict[str, np.ndarray] = {}
        for k in entry["keypoints"]:
            xyz = k.get("xyz") if isinstance(k, dict) else None
            sid = k.get("semantic_id") if isinstance(k, dict) else None
            ok = (
                isinstance(sid, int)
                and not isinstance(sid, bool)
                and isinstance(xyz, list)
                and len(xyz) == 3
                and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in xyz
                )
            )
            if not ok:
                raise DatasetError(
                    f"{path}: model {model_id}: a keypoint needs an integer semantic_id and xyz"
                )
            points.setdefault(keypoint_name(sid), np.asarray(xyz, dtype=np.float64))
        out[model_id] = points
    return out
