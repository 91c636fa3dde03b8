"""The class-render format (``semkp-class-renders/1``): one CAD model per image with everything
true of it — the index (``class_renders.json``), its paired save / load / check, and the rule that
holds CAD models out (:func:`split_models`). Written by :mod:`semkp_rs.render.class_renders`; read
here, so training and the benchmark need no renderer.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semkp_rs import limits
from semkp_rs.camera import project
from semkp_rs.class_symmetry import viewer_relative_keypoints
from semkp_rs.config_fields import option
from semkp_rs.errors import DatasetError, RenderError
from semkp_rs.files import read_image, read_json, write_atomically

FORMAT = "semkp-class-renders/1"
INDEX_FILE = "class_renders.json"
#: The largest PCA-mode deformation (standard deviations) a render may ask for.
MAX_SHAPE_MODES = 2.0
#: Every ``HOLD_OUT_EVERY``-th CAD model of a class (sorted by name, counting from 1) is held out.
HOLD_OUT_EVERY = 4


def split_models(models: list[str]) -> tuple[list[str], list[str]]:
    """(training, held-out) CAD models of one class: the 4th, 8th, … model in name order is held
    out — one of 4–7 models, two of 8–11 — so every class keeps ≥ 3 models for its PCA basis."""
    names = sorted(models)
    test = [m for i, m in enumerate(names) if (i + 1) % HOLD_OUT_EVERY == 0]
    return [m for m in names if m not in test], test


@dataclass
class ClassRenderConfig:
    """What the images look like; ranges are sampled uniformly per image. Each field's help text is
    ``semkp render-classes``' (:mod:`semkp_rs.cli.options`)."""

    size: int = option(224, "side of the square images in px")
    azimuth_deg: tuple[float, float] = option((0.0, 360.0), "camera azimuths lo, hi in degrees")
    elevation_deg: tuple[float, float] = option(
        (-10.0, 40.0), "camera elevations lo:hi degrees", flag="--elevation", parse="range",
        form="lo:hi degrees", default_help="-10:40",
    )  # fmt: skip
    inplane_deg: tuple[float, float] = option((-15.0, 15.0), "in-plane rotations lo, hi in degrees")
    distance_radii: tuple[float, float] = option((2.5, 10.0), "camera distance in model radii, lo, hi")
    fill: tuple[float, float] = option((0.45, 0.75), "the box's longer side over the image side, lo, hi")
    centre_jitter: float = option(0.06, "box centre offset from the image centre, share of the side (σ)")
    background_photo_prob: float = option(0.8, "share of images on a photo (the rest: procedural textures)")
    occluder_prob: float = option(0.5, "share of images with occluders")
    occluders: tuple[int, int] = option((1, 2), "occluders per occluded image, min and max")
    occluder_radius: tuple[float, float] = option((0.08, 0.25), "occluder radius, share of the image side")
    tint_range: tuple[float, float] = option((0.35, 1.35), "per-channel albedo factor, lo, hi")
    noise_sigma: tuple[float, float] = option((0.0, 6.0), "sensor noise σ range (grey levels)")
    blur_prob: float = option(0.3, "share of blurred images")
    jpeg_quality: tuple[int, int] = option((70, 98), "JPEG quality range")
    # Shape variety beyond the CAD models: each axis of the model stretched by its own factor
    # (x and y by one for a body of revolution, which stays one); the keypoints move with it.
    shape_scale: tuple[float, float] = option(
        (0.8, 1.25), "per-axis stretch of the model, log-uniform (1:1 for none)", parse="range",
        form="lo:hi", default_help="0.8:1.25",
    )  # fmt: skip
    # …and bent along the class's own PCA modes (of the rendered models' keypoints; the mesh
    # follows its keypoints by a thin-plate spline, so the labels stay exact).
    shape_modes: float = option(
        1.0, "standard deviation of the PCA-mode coefficients each model is deformed by (0 for none)"
    )

    def __post_init__(self):
        check_render_config(self)


def check_render_config(cfg: ClassRenderConfig) -> None:
    """Raise :class:`RenderError` for a configuration no image can be rendered with."""
    limits.check_side(cfg.size, RenderError, "size (image width and height)", limits.MAX_IMAGE_SIDE)
    limits.check_finite_fields(cfg, RenderError)

    def ordered(name, lo_hi, lo=-math.inf, hi=math.inf):
        a, b = lo_hi
        if not (lo <= a <= b <= hi):
            raise RenderError(f"{name} must satisfy {lo} ≤ low ≤ high ≤ {hi}, got {lo_hi}")

    ordered("elevation_deg", cfg.elevation_deg, -90.0, 90.0)
    ordered("azimuth_deg", cfg.azimuth_deg)
    ordered("inplane_deg", cfg.inplane_deg, -180.0, 180.0)
    ordered("distance_radii", cfg.distance_radii, 1.2)
    ordered("fill", cfg.fill, 0.05, 1.0)
    ordered("occluders", cfg.occluders, 0)
    ordered("occluder_radius", cfg.occluder_radius, 0.0, 1.0)
    ordered("jpeg_quality", cfg.jpeg_quality, 1, 100)
    ordered("shape_scale", cfg.shape_scale, 0.5, 2.0)
    if not 0.0 <= cfg.shape_modes <= MAX_SHAPE_MODES:
        raise RenderError(f"shape_modes must lie in [0, {MAX_SHAPE_MODES}], got {cfg.shape_modes}")
    for name in ("background_photo_prob", "occluder_prob", "blur_prob"):
        if not 0.0 <= getattr(cfg, name) <= 1.0:
            raise RenderError(f"{name} must lie in [0, 1], got {getattr(cfg, name)}")


@dataclass(frozen=True)
class ClassRender:
    """One rendered image and what is true of it."""

    index: int
    image: str  # path relative to the set's folder
    cls: str
    model: str
    K: np.ndarray  # (3, 3)
    R: np.ndarray  # model → camera
    t: np.ndarray  # model units
    keypoints_2d: np.ndarray  # (p, 2) pixels, the class's keypoints in its order
    self_occluded: np.ndarray  # (p,) bool: hidden by the model itself (still annotated)
    box: np.ndarray  # (4,) x, y, w, h of the whole object (BOP's convention)
    box_visib: np.ndarray  # (4,) of its part left visible by occluders
    visib_fract: float
    viewpoint: tuple[float, float, float]  # azimuth, elevation, in-plane (degrees)
    shape_scale: np.ndarray = field(default_factory=lambda: np.ones(3))  # (3,) the model's stretch per axis
    #: (p, 3) the model's keypoints as deformed along its class's modes (model frame, before the
    #: stretch); None: the CAD model's own.
    keypoints_3d: np.ndarray | None = None


@dataclass
class ClassRenderSet:
    """A folder of class renders: the images, the classes' keypoints and CAD models, the config."""

    root: Path
    # class → {"keypoint_names": [...], "models": {model: (p, 3)}, "revolution": bool,
    #          "axes": {model: (2,) its axis's x, y} (bodies of revolution only)}
    classes: dict[str, dict]
    renders: list[ClassRender]
    config: dict
    seed: int

    def keypoint_names(self, cls: str) -> list[str]:
        return list(self.classes[cls]["keypoint_names"])

    def keypoints_3d(self, cls: str, model: str) -> np.ndarray:
        return self.classes[cls]["models"][model]

    def render_keypoints_3d(self, render: ClassRender) -> np.ndarray:
        """The keypoints of the model as rendered (deformed, then stretched by its
        ``shape_scale``), model frame."""
        own = (
            self.keypoints_3d(render.cls, render.model)
            if render.keypoints_3d is None
            else render.keypoints_3d
        )
        return own * render.shape_scale

    def image_keypoints(self, render: ClassRender) -> np.ndarray:
        """The (p, 2) keypoint labels the image shows: the annotated ones, except for a body of
        revolution, whose keypoints are turned about its axis to face the camera
        (:func:`semkp_rs.class_symmetry.viewer_relative_keypoints`: its azimuth is not in the image)."""
        if not self.is_revolution(render.cls):
            return render.keypoints_2d
        axis = self.classes[render.cls]["axes"][render.model] * render.shape_scale[:2]
        X = viewer_relative_keypoints(self.render_keypoints_3d(render), render.R, render.t, axis)
        return project(X, render.R, render.t, render.K)

    def image_azimuth(self, render: ClassRender) -> float | None:
        """The azimuth the image shows, ``None`` for a body of revolution (an image has none)."""
        return None if self.is_revolution(render.cls) else render.viewpoint[0]

    def is_revolution(self, cls: str) -> bool:
        """Whether the class's CAD models are bodies of revolution (:mod:`semkp_rs.class_symmetry`)."""
        return self.classes[cls]["revolution"]

    def mesh_path(self, cls: str, model: str) -> Path:
        return self.root / "meshes" / cls / f"{model}.off"

    def load_rgb(self, render: ClassRender) -> np.ndarray:
        return read_image(self.root / render.image, color="rgb")

    def of_class(self, cls: str) -> list[ClassRender]:
        return [r for r in self.renders if r.cls == cls]


def save_class_renders(root: str | Path, raw: dict) -> Path:
    """Write a set's index (checked first), atomically."""
    root = Path(root)
    check_class_renders(json.loads(json.dumps(raw)), root, check_files=False)
    return write_atomically(root / INDEX_FILE, lambda f: json.dump(raw, f))


def load_class_renders(root: str | Path) -> ClassRenderSet:
    """A class-render folder, checked (:func:`check_class_renders`); :class:`DatasetError` otherwise."""
    root = Path(root)
    raw = read_json(root / INDEX_FILE, f"{root}: no {INDEX_FILE} (not a class-render folder)")
    return check_class_renders(raw, root)


def check_class_renders(raw, root: Path, check_files: bool = True) -> ClassRenderSet:
    """The set a parsed index describes; :class:`DatasetError` naming the first fault (format,
    classes, a render's fields and shapes, and with ``check_files`` its image and meshes)."""
    where = Path(root) / INDEX_FILE
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise DatasetError(f"{where}: not a {FORMAT} file")
    try:
        classes = {}
        for c, e in raw["classes"].items():
            names = [str(n) for n in e["keypoint_names"]]
            models = {}
            for m, pts in e["models"].items():
                arr = np.asarray(pts, dtype=np.float64)
                if arr.shape != (len(names), 3) or not np.all(np.isfinite(arr)):
                    raise ValueError(f"class {c} model {m}: keypoints are not ({len(names)}, 3) finite")
                models[str(m)] = arr
            revolution = e.get("revolution", False)  # absent in sets rendered before it was found
            if not isinstance(revolution, bool):
                raise ValueError(f"class {c}: revolution must be true or false")
            axes = {}
            if revolution:  # each model's axis (x, y), which its keypoints turn about
                for m in models:
                    axis = np.asarray(e["axes"][m], dtype=np.float64)
                    if axis.shape != (2,) or not np.all(np.isfinite(axis)):
                        raise ValueError(f"class {c} model {m}: its axis is not 2 finite numbers")
                    axes[m] = axis
            classes[str(c)] = {
                "keypoint_names": names,
                "models": models,
                "revolution": revolution,
                "axes": axes,
            }
        renders = []
        for k, r in enumerate(raw["renders"]):
            c, m = str(r["cls"]), str(r["model"])
            if c not in classes or m not in classes[c]["models"]:
                raise ValueError(f"render {k}: unknown class/model {c}/{m}")
            p = len(classes[c]["keypoint_names"])
            fields = {
                "K": ((3, 3), r["K"]),
                "R": ((3, 3), r["R"]),
                "t": ((3,), r["t"]),
                "keypoints_2d": ((p, 2), r["keypoints_2d"]),
                "box": ((4,), r["box"]),
                "box_visib": ((4,), r["box_visib"]),
            }
            arrays = {}
            for name, (shape, value) in fields.items():
                arr = np.asarray(value, dtype=np.float64)
                if arr.shape != shape or not np.all(np.isfinite(arr)):
                    raise ValueError(f"render {k}: {name} is not a finite array of shape {shape}")
                arrays[name] = arr
            hidden = np.asarray(r["self_occluded"], dtype=bool)
            if hidden.shape != (p,):
                raise ValueError(f"render {k}: self_occluded needs {p} flags")
            scale = np.asarray(r.get("shape_scale", [1.0, 1.0, 1.0]), dtype=np.float64)
            if scale.shape != (3,) or not np.all(np.isfinite(scale)) or not np.all(scale > 0):
                raise ValueError(f"render {k}: shape_scale needs 3 finite positive factors")
            deformed = r.get("keypoints_3d")
            if deformed is not None:
                deformed = np.asarray(deformed, dtype=np.float64)
                if deformed.shape != (p, 3) or not np.all(np.isfinite(deformed)):
                    raise ValueError(f"render {k}: keypoints_3d is not a finite array of shape ({p}, 3)")
            view = tuple(float(v) for v in r["viewpoint"])
            if len(view) != 3:
                raise ValueError(f"render {k}: viewpoint needs azimuth, elevation, in-plane")
            renders.append(
                ClassRender(
                    int(r["index"]), str(r["image"]), c, m, arrays["K"], arrays["R"], arrays["t"],
                    arrays["keypoints_2d"], hidden, arrays["box"], arrays["box_visib"],
                    float(r["visib_fract"]), view, scale, deformed,
                )
            )  # fmt: skip
        config = dict(raw["config"])
        ClassRenderConfig(**config)  # every field known, every value one images can be rendered with
        for r in renders:
            p = Path(r.image)
            if p.is_absolute() or ".." in p.parts:
                raise ValueError(f"render {r.index}: image {r.image!r} is not a path inside the folder")
        rs = ClassRenderSet(Path(root), classes, renders, config, int(raw["seed"]))
    except (KeyError, TypeError, ValueError, AttributeError, RenderError) as e:
        raise DatasetError(f"{where}: malformed ({type(e).__name__}: {e})") from None
    if check_files:
        for c, e in rs.classes.items():
            for m in e["models"]:
                if not rs.mesh_path(c, m).is_file():
                    raise DatasetError(f"{where}: mesh {rs.mesh_path(c, m)} is missing")
        for r in rs.renders:
            if not (rs.root / r.image).is_file():
                raise DatasetError(f"{where}: image {rs.root / r.image} is missing")
    return rs


__all__ = [
    "FORMAT", "HOLD_OUT_EVERY", "INDEX_FILE", "ClassRender", "ClassRenderConfig", "ClassRenderSet",
    "check_class_renders", "load_class_renders", "save_class_renders", "split_models",
]  # fmt: skip
