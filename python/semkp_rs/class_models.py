"""Class-level shape models: one PCA model per object class over its CAD models' keypoints (the
paper's second half), with paired save / load / check and the bundled set.

A class model is a :class:`semkp_rs.ShapeModel` (mean + modes one standard deviation long, in
normalised units) with its keypoint names, the variance each mode explains, the CAD models it
was built from, and its provenance. ``class_models.json`` in the package holds the models of the
PASCAL3D+ classes (all but diningtable, whose models share no keypoint) and of KeypointNet's
chairs, built by ``semkp class-models``; :func:`load_class_model` reads one by name.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from semkp_rs._core import InvalidParameterError, ShapeModel, ShapeModelError
from semkp_rs.class_symmetry import class_is_revolution
from semkp_rs.datasets.pascal3d import common_keypoints, instance_array
from semkp_rs.errors import DatasetError
from semkp_rs.files import asset_path, read_json, write_atomically
from semkp_rs.mesh import load_mesh

FORMAT = "semkp-class-models/1"
#: Share of the variation the kept modes explain when no mode count is asked for.
DEFAULT_VARIANCE = 0.95
#: The bundled file's name inside ``semkp_rs/assets``.
BUNDLED = "class_models.json"


def bundled_class_models_path() -> Path:
    return asset_path(BUNDLED)


@dataclass(frozen=True)
class ClassModel:
    """A class's PCA shape model and where it came from."""

    name: str
    model: ShapeModel
    explained_variance: np.ndarray  # (k,) share of the instances' variation each mode explains
    instances: tuple[str, ...]  # the CAD models it was built from
    source: str  # provenance: data set, file, selection rule
    scale: float = 1.0  # the CAD units per model unit (PCA models are normalised)
    #: A body of revolution about the vertical axis (a bottle; :mod:`semkp_rs.class_symmetry`):
    #: its azimuth is not in an image, and its rotation is scored up to the turn about the axis.
    revolution: bool = False

    @property
    def keypoint_names(self) -> list[str]:
        return list(self.model.keypoint_names or [])


def build_class_model(
    name: str,
    models: dict[str, dict[str, np.ndarray]],
    source: str,
    n_components: int | None = None,
    variance: float = DEFAULT_VARIANCE,
    min_share: float = 1.0,
) -> ClassModel:
    """PCA over the models that have every keypoint at least ``min_share`` of them have.

    Raises :class:`DatasetError` when the models share no keypoint (e.g. PASCAL3D+'s dining
    tables) or fewer than two models remain.
    """
    names = common_keypoints(models, min_share)
    kept = {m: kps for m, kps in models.items() if all(n in kps for n in names)}
    if len(kept) < 2:
        raise DatasetError(
            f"class {name!r}: {len(kept)} model(s) have all {len(names)} keypoints; PCA needs 2"
        )
    instances = instance_array(kept, names)
    model = ShapeModel.from_instances(
        instances, n_components=n_components, variance=variance, keypoint_names=names
    )
    return ClassModel(name, model, model.explained_variance.copy(), tuple(kept), source, float(model.scale))


def _entry(cm: ClassModel) -> dict:
    m = cm.model
    return {
        "keypoint_names": cm.keypoint_names,
        "mean": m.mean.tolist(),
        "basis": m.basis.tolist(),
        "coeff_std": m.coeff_std.tolist(),
        "explained_variance": np.asarray(cm.explained_variance).tolist(),
        "scale": cm.scale,
        "instances": list(cm.instances),
        "source": cm.source,
        "revolution": cm.revolution,
    }


def check_class_models(raw, where: str = "class models") -> dict[str, ClassModel]:
    """The class models a parsed file holds, each rebuilt and checked; else :class:`DatasetError`."""
    if not isinstance(raw, dict) or raw.get("format") != FORMAT or not isinstance(raw.get("classes"), dict):
        raise DatasetError(f"{where}: not a {FORMAT} file (an object with 'format' and 'classes')")
    out = {}
    for name, e in raw["classes"].items():
        try:
            names = [str(n) for n in e["keypoint_names"]]
            mean = np.asarray(e["mean"], dtype=np.float64)
            basis = np.asarray(e["basis"], dtype=np.float64).reshape(-1, len(names), 3)
            std = np.asarray(e["coeff_std"], dtype=np.float64)
            if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(basis)) and np.all(np.isfinite(std))):
                raise ValueError("non-finite values")
            model = ShapeModel(mean, basis if len(basis) else None, keypoint_names=names,
                               coeff_std=std if len(basis) else None)  # fmt: skip
            ev = np.asarray(e["explained_variance"], dtype=np.float64)
            if ev.shape != (model.num_components,) or np.any(ev < 0) or ev.sum() > 1 + 1e-9:
                raise ValueError(f"explained_variance {ev.tolist()} is not one share per mode")
            scale = float(e["scale"])
            if not (math.isfinite(scale) and scale > 0):
                raise ValueError(f"scale must be > 0, got {scale}")
            instances = tuple(str(i) for i in e["instances"])
            revolution = e.get("revolution", False)  # absent in files written before it was found
            if not isinstance(revolution, bool):
                raise ValueError(f"revolution must be true or false, got {revolution!r}")
            out[name] = ClassModel(name, model, ev, instances, str(e["source"]), scale, revolution)
        except (KeyError, TypeError, ValueError) as err:
            raise DatasetError(f"{where}: class {name!r} is malformed ({err})") from None
        except (InvalidParameterError, ShapeModelError) as err:
            raise DatasetError(f"{where}: class {name!r}: {err}") from None
    return out


def save_class_models(
    path: str | Path, models: dict[str, ClassModel], left_out: dict[str, str] | None = None
) -> Path:
    """Write class models (and the classes left out, with why) as JSON, atomically."""
    raw = {
        "format": FORMAT,
        "classes": {n: _entry(m) for n, m in sorted(models.items())},
        "left_out": dict(sorted((left_out or {}).items())),
    }
    check_class_models(json.loads(json.dumps(raw)), str(path))
    return write_atomically(Path(path), lambda f: json.dump(raw, f, indent=1))


def _read(path: str | Path | None) -> tuple[dict, dict[str, ClassModel]]:
    """A class-models file (default: the bundled one) as parsed JSON and its checked models."""
    path = Path(path) if path is not None else bundled_class_models_path()
    raw = read_json(path, f"cannot read class models {path}: no such file")
    return raw, check_class_models(raw, str(path))


def load_class_models(path: str | Path | None = None) -> dict[str, ClassModel]:
    """Every class model of a file (default: the bundled one)."""
    return _read(path)[1]


def load_class_model(name: str, path: str | Path | None = None) -> ClassModel:
    """One class model by name (default file: the bundled one); :class:`DatasetError` naming the
    classes there are when ``name`` is not one, and why a class was left out when it was."""
    raw, models = _read(path)
    if name in models:
        return models[name]
    why = raw.get("left_out", {}).get(name)
    if why:
        raise DatasetError(f"class {name!r} has no model: {why}")
    raise DatasetError(f"no class model {name!r}; there are {sorted(models)}")


def build_bundled(pascal3d: str | Path | None, keypointnet: str | Path | None) -> tuple[dict, dict]:
    """The bundled set: every PASCAL3D+ class with a common keypoint (intersection over its
    models, as the paper's code), and KeypointNet's chairs (the ids ≥ 90 % of models have)."""
    from semkp_rs.datasets.keypointnet import load_keypointnet
    from semkp_rs.datasets.pascal3d import load_cad_keypoints

    models: dict[str, ClassModel] = {}
    left_out: dict[str, str] = {}
    if pascal3d is not None:
        for cls, cads in load_cad_keypoints(pascal3d).items():
            try:
                cm = build_class_model(
                    cls, cads, f"PASCAL3D+ CAD models ({len(cads)} of class {cls}), keypoints every model has"
                )
            except DatasetError as e:
                left_out[cls] = str(e)
                continue
            meshes = [Path(pascal3d) / cls / f"{m}.off" for m in cm.instances]
            if all(p.is_file() for p in meshes):  # the geometry decides, when the meshes are there
                cm = replace(cm, revolution=class_is_revolution(load_mesh(p) for p in meshes))
            models[cls] = cm
    if keypointnet is not None:
        chairs = load_keypointnet(keypointnet)
        models["keypointnet_chair"] = build_class_model(
            "keypointnet_chair", chairs,
            f"KeypointNet chairs ({len(chairs)} ShapeNet models), semantic ids at least 90% of them have",
            min_share=0.9,
        )  # fmt: skip
    if not models:
        raise DatasetError("no class model could be built (give --pascal3d and/or --keypointnet)")
    return models, left_out


def describe(models: dict[str, ClassModel]) -> list[str]:
    """One line per class: models, keypoints, modes and the variance they explain."""
    lines = []
    for name, cm in sorted(models.items()):
        ev = cm.explained_variance
        share = ", ".join(f"{100 * v:.1f}" for v in ev)
        total = 100 * float(ev.sum()) if len(ev) else 0.0
        lines.append(
            f"{name}: {len(cm.instances)} models, {cm.model.num_keypoints} keypoints, "
            f"{cm.model.num_components} modes explaining {share} % (total {total:.1f} %)"
        )
    return lines


__all__ = [
    "ClassModel",
    "build_bundled",
    "build_class_model",
    "check_class_models",
    "describe",
    "load_class_model",
    "load_class_models",
    "save_class_models",
]
