"""Renders of a class's CAD models, one object per image, for the class-level network and benchmark.

PASCAL3D+'s CAD models carry no colour and stand with +z up, their front towards −y. Each image
shows one model from a PASCAL-like viewpoint (:func:`viewpoint_rotation`: azimuth all round,
elevation −10…40°, in-plane ±15°), at a random distance (2.5–10 model radii, so perspective
varies), with the focal length chosen so that the object's box fills a random share of the image.
Appearance is randomised — colour fields painted on the vertices, a tint, a random light, a real
photo or a procedural background, pasted occluders, sensor noise and JPEG — since nothing is known
of the real objects' materials. Every keypoint of the class is annotated, self-occluded or not
(the paper supervises them all); ``self_occluded`` says which the depth test hid.

The output is a self-contained folder (the rendered models' meshes are copied in) described by
``class_renders.json``; :func:`save_class_renders` / :func:`load_class_renders` /
:func:`check_class_renders` are its paired writer, reader and checker.

Which CAD models are held out of training (and of the PCA basis) is one rule,
:func:`split_models`. Image ``i`` draws its randomness from ``default_rng([seed, i])``: a set is
the same for any number of worker processes.
"""

from __future__ import annotations

import shutil
from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from semkp_rs import limits
from semkp_rs._core import SemkpError, ShapeModel
from semkp_rs.class_symmetry import axis_centre, class_is_revolution
from semkp_rs.datasets.class_renders import (
    FORMAT,
    HOLD_OUT_EVERY,
    INDEX_FILE,
    ClassRender,
    ClassRenderConfig,
    ClassRenderSet,
    check_class_renders,
    check_render_config,
    load_class_renders,
    save_class_renders,
    split_models,
)
from semkp_rs.datasets.pascal3d import KEYPOINT_FILE, common_keypoints, load_cad_keypoints
from semkp_rs.errors import DatasetError, RenderError
from semkp_rs.files import read_image
from semkp_rs.mesh import Mesh, load_mesh
from semkp_rs.render.renderer import Renderer
from semkp_rs.render.synthesis import (
    bbox_of_mask,
    check_engine,
    find_photos,
    paste_occluders,
    procedural_texture,
    random_light,
    random_photo_crop,
    render_in_workers,
    sensor_effects,
)
from semkp_rs.viewpoints import viewpoint_of, viewpoint_rotation

#: Colour variants painted on each model's vertices (one of them plain grey), picked per image.
COLOUR_VARIANTS = 6


def colour_variants(mesh: Mesh, rng: np.random.Generator, n: int = COLOUR_VARIANTS) -> list[np.ndarray]:
    """``n`` per-vertex colourings (n_vertices, 3) in [0, 1]: plain grey, then random two- or
    three-colour fields split by soft planes through the model, with fine noise in some."""
    v = mesh.vertices - mesh.vertices.mean(0)
    radius = float(np.linalg.norm(v, axis=1).max()) or 1.0
    v = v / radius
    out = [np.full((len(v), 3), 0.7, np.float32)]
    for _ in range(n - 1):
        colours = rng.uniform(0.05, 1.0, size=(rng.integers(2, 4), 3))
        col = np.repeat(colours[:1], len(v), 0)
        for c in colours[1:]:
            normal = rng.normal(size=3)
            normal /= np.linalg.norm(normal)
            side = 1.0 / (1.0 + np.exp(-(v @ normal - rng.uniform(-0.5, 0.5)) * rng.uniform(5, 40)))
            col = col * (1 - side[:, None]) + c * side[:, None]
        if rng.random() < 0.5:
            freq = rng.uniform(3, 12)
            phase = rng.uniform(0, 2 * np.pi, size=3)
            col = col * (0.85 + 0.15 * np.sin(freq * v + phase).mean(1, keepdims=True))
        out.append(np.clip(col, 0, 1).astype(np.float32))
    return out


class _ClassRenderer:
    """Renders images of a set of CAD models (one per process: it owns an OpenGL context)."""

    def __init__(
        self,
        meshes: dict[tuple[str, str], Path],
        keypoints,
        cfg: ClassRenderConfig,
        photos,
        seed,
        revolution=(),
        modes=None,
    ):
        self.cfg = cfg
        self.seed = seed
        self.keys = sorted(meshes)
        self.keypoints = keypoints  # (cls, model) → (p, 3)
        self.revolution = set(revolution)  # classes stretched alike in x and y, never bent
        self.modes = dict(modes or {})  # class → (k, p, 3) PCA modes in normalised units
        self.photos = [read_image(p, color="rgb") for p in photos]
        loaded = {k: load_mesh(p) for k, p in meshes.items()}
        self.radius = {
            k: float(np.linalg.norm(m.vertices - m.vertices.mean(0), axis=1).max()) for k, m in loaded.items()
        }
        self.vertices = {k: m.vertices for k, m in loaded.items()}
        r_max = max(self.radius.values())
        # The near plane is well inside the closest a bent model can come (its own radius may
        # shrink by the bend too).
        lo, hi = cfg.shape_scale
        near = max(1e-3, 0.25 * min(self.radius.values()) * lo)
        self.renderer = Renderer(cfg.size, cfg.size, near, (cfg.distance_radii[1] + 1.1) * r_max * hi * 2.0)
        self.faces = {k: m.faces for k, m in loaded.items()}
        self.colours: dict = {}
        try:
            for k, mesh in loaded.items():
                paint = np.random.default_rng([seed, 7919, self.keys.index(k)])
                for v, colours in enumerate(colour_variants(mesh, paint)):
                    self.colours[(k, v)] = colours
                    self.renderer.add_mesh((k, v), Mesh(mesh.vertices, mesh.faces, colours))
        except Exception:
            self.renderer.close()
            raise

    def close(self) -> None:
        self.renderer.close()

    def stretch(self, rng, key) -> np.ndarray:
        """The model's stretch per axis, log-uniform in ``shape_scale`` (x = y for a body of revolution)."""
        lo, hi = np.log(self.cfg.shape_scale)
        scale = np.exp(rng.uniform(lo, hi, size=3)) if hi > lo else np.ones(3)
        if key[0] in self.revolution:
            scale[1] = scale[0]
        return scale

    def bend(self, rng, key) -> tuple[np.ndarray, np.ndarray] | None:
        """The model's vertices and keypoints deformed along its class's PCA modes (coefficients
        normal with σ ``shape_modes``, clipped at ±2σ), or None when it is not bent."""
        basis = self.modes.get(key[0])
        if basis is None or not self.cfg.shape_modes > 0:
            return None
        coeffs = np.clip(rng.normal(0.0, self.cfg.shape_modes, size=len(basis)), -2.0, 2.0)
        kp = self.keypoints[key]
        # The modes are in the PCA's normalised units: a model's keypoints centred and divided by
        # their mean per-axis standard deviation (ShapeModel.from_instances).
        size = float(np.sqrt(np.var(kp, axis=0)).mean())
        moved = kp + size * np.tensordot(coeffs, basis, axes=1)
        return thin_plate_warp(kp, moved, self.vertices[key]), moved

    def camera(self, rng, vertices, A) -> tuple[np.ndarray, np.ndarray]:
        """K and t placing the model's box (``vertices``: model frame, as rendered) at a random
        fill and offset of the image; ``A`` is the model → camera map (the rotation times the
        model's stretch)."""
        cfg = self.cfg
        centre = vertices.mean(0)
        centred = (vertices - centre) @ A.T
        dist = rng.uniform(*cfg.distance_radii) * float(np.linalg.norm(centred, axis=1).max())
        t = np.array([0.0, 0.0, dist]) - A @ centre
        cam = vertices @ A.T + t
        xy = cam[:, :2] / cam[:, 2:3]  # normalised image coordinates (focal 1)
        lo, hi = xy.min(0), xy.max(0)
        f = rng.uniform(*cfg.fill) * cfg.size / float((hi - lo).max())
        # Put the box centre at the target pixel by moving the object across the optical axis.
        target = cfg.size / 2 + rng.normal(0, cfg.centre_jitter * cfg.size, size=2)
        c = cfg.size / 2
        shift = (target - c) / f - (lo + hi) / 2
        t = t + np.array([shift[0], shift[1], 0.0]) * dist
        K = np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])
        return K, t

    def image(self, index: int, seed: int) -> tuple[np.ndarray, dict, int]:
        cfg = self.cfg
        rng = np.random.default_rng([seed, index])
        key = self.keys[index % len(self.keys)]
        view = (
            rng.uniform(*cfg.azimuth_deg) % 360.0,
            rng.uniform(*cfg.elevation_deg),
            rng.uniform(*cfg.inplane_deg),
        )
        R = viewpoint_rotation(*view)
        scale = self.stretch(rng, key)
        bent = self.bend(rng, key)
        vertices, kp3 = (self.vertices[key], self.keypoints[key]) if bent is None else bent
        A = R * scale  # R · diag(scale): the stretched model, then the rotation
        K, t = self.camera(rng, vertices, A)
        tint = tuple(rng.uniform(*cfg.tint_range, size=3))
        variant = int(rng.integers(COLOUR_VARIANTS))
        mesh_key = (key, variant)
        if bent is not None:  # this image's own mesh, uploaded under one reused key
            mesh_key = ("bent",)
            self.renderer.add_mesh(mesh_key, Mesh(vertices, self.faces[key], self.colours[(key, variant)]))
        out = self.renderer.render(K, [(mesh_key, A, t)], random_light(rng), [tint])
        s = cfg.size
        if self.photos and rng.random() < cfg.background_photo_prob:
            img = random_photo_crop(rng, self.photos[rng.integers(len(self.photos))], s, s)
        else:
            img = procedural_texture(rng, s, s)
        full = out.mask > 0
        img[full] = out.rgb[full]
        visible = out.mask.copy()
        if rng.random() < cfg.occluder_prob:
            n = int(rng.integers(cfg.occluders[0], cfg.occluders[1] + 1))
            paste_occluders(rng, img, visible, n, cfg.occluder_radius, self.photos)
        img = sensor_effects(rng, img, cfg.blur_prob, cfg.noise_sigma)
        cam = kp3 @ A.T + t
        uv = cam @ K.T
        uv = uv[:, :2] / uv[:, 2:3]
        hidden = self_occluded(cam[:, 2], uv, out.depth, 0.03 * self.radius[key] * float(scale.min()))
        n_all, n_vis = int(full.sum()), int((visible > 0).sum())
        ann = {
            "cls": key[0],
            "model": key[1],
            "K": K.tolist(),
            "R": R.tolist(),
            "t": t.tolist(),
            "keypoints_2d": uv.tolist(),
            "self_occluded": hidden.tolist(),
            "box": bbox_of_mask(full),
            "box_visib": bbox_of_mask(visible > 0) if n_vis else [0, 0, 0, 0],
            "visib_fract": n_vis / n_all if n_all else 0.0,
            "viewpoint": list(view),
            "shape_scale": scale.tolist(),
            **({"keypoints_3d": kp3.tolist()} if bent is not None else {}),
        }
        return img, ann, int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))


def thin_plate_warp(source: np.ndarray, target: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``points`` moved by the 3-D thin-plate spline that takes the control points ``source``
    (p, 3) exactly to ``target`` (kernel |r|, an affine part; coplanar controls are solved in the
    least-squares sense)."""
    src, dst = np.asarray(source, float), np.asarray(target, float)
    p = len(src)
    kernel = np.linalg.norm(src[:, None] - src[None], axis=2)
    affine = np.hstack([np.ones((p, 1)), src])
    system = np.zeros((p + 4, p + 4))
    system[:p, :p], system[:p, p:], system[p:, :p] = kernel, affine, affine.T
    rhs = np.vstack([dst - src, np.zeros((4, 3))])
    coef = np.linalg.lstsq(system, rhs, rcond=None)[0]
    pts = np.asarray(points, float)
    out = pts.copy()
    for a in range(0, len(pts), 20000):  # bounded memory for large meshes
        chunk = pts[a : a + 20000]
        k = np.linalg.norm(chunk[:, None] - src[None], axis=2)
        out[a : a + 20000] += k @ coef[:p] + np.hstack([np.ones((len(chunk), 1)), chunk]) @ coef[p:]
    return out


def class_modes(keypoints: dict, revolution) -> dict[str, np.ndarray]:
    """Per class with two or more rendered models (not a body of revolution, which stays one),
    the PCA modes (k, p, 3) of their keypoints in ShapeModel's normalised units (the modes
    explaining 95 % of their variation)."""
    by_class: dict[str, list] = {}
    for (cls, _), kp in sorted(keypoints.items()):
        by_class.setdefault(cls, []).append(kp)
    out = {}
    for cls, kps in by_class.items():
        if cls in revolution or len(kps) < 2:
            continue
        try:
            model = ShapeModel.from_instances(np.stack(kps))
        except SemkpError:  # e.g. coincident keypoints: no modes, the models are rendered as they are
            continue
        if model.num_components:
            out[cls] = np.asarray(model.basis)
    return out


def self_occluded(z: np.ndarray, uv: np.ndarray, depth: np.ndarray, tol: float) -> np.ndarray:
    """Per point (camera depth ``z``, pixel ``uv``): hidden behind the rendered surface. A point
    counts as seen when any pixel of the 3×3 around it shows background or a surface no nearer
    than ``z - tol`` (keypoints are mesh vertices, on the surface when seen; the neighbourhood
    absorbs silhouettes and steep faces). Points outside the image are not judged (False)."""
    h, w = depth.shape
    hidden = np.zeros(len(z), bool)
    for j, (u, v) in enumerate(np.floor(uv).astype(int)):
        if not (0 <= u < w and 0 <= v < h):
            continue
        patch = depth[max(0, v - 1) : v + 2, max(0, u - 1) : u + 2]
        hidden[j] = not np.any((patch == 0) | (patch >= z[j] - tol))
    return hidden


_WORKER: dict = {}


def _init_worker(args) -> None:
    cv2.setNumThreads(1)
    _WORKER["r"] = _ClassRenderer(*args[:-1])
    _WORKER["out"] = args[-1]


def _close_worker() -> None:
    _WORKER.pop("r").close()


def _render_one(index: int):
    r: _ClassRenderer = _WORKER["r"]
    img, ann, quality = r.image(index, r.seed)
    name = f"images/{index:06d}.jpg"
    ok = cv2.imwrite(
        str(_WORKER["out"] / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise RenderError(f"cannot write {_WORKER['out'] / name}")
    return index, {"index": index, "image": name, **ann}


def select_models(
    cad: dict[str, dict[str, dict[str, np.ndarray]]], classes: list[str] | None, split: str
) -> tuple[dict[str, list[str]], dict[str, list[str]]]:
    """Per class its common keypoint names and the CAD models of ``split`` (train, test or all);
    classes with no model in the split are left out."""
    if split not in ("train", "test", "all"):
        raise RenderError(f"split must be 'train', 'test' or 'all', got {split!r}")
    names = sorted(cad) if classes is None else list(classes)
    unknown = [c for c in names if c not in cad]
    if unknown:
        raise DatasetError(f"no CAD models of class(es) {unknown}; there are {sorted(cad)}")
    keypoints, models = {}, {}
    for c in names:
        keypoints[c] = common_keypoints(cad[c])  # DatasetError when the class shares none
        train, test = split_models(list(cad[c]))
        chosen = {"train": train, "test": test, "all": sorted(cad[c])}[split]
        if chosen:  # a class of fewer than 4 models has none held out
            models[c] = chosen
    return {c: keypoints[c] for c in models}, models


def write_class_renders(
    out: str | Path,
    cad_root: str | Path,
    per_model: int,
    cfg: ClassRenderConfig | None = None,
    classes: list[str] | None = None,
    split: str = "train",
    backgrounds: str | Path | None = None,
    workers: int = 1,
    seed: int = 0,
    progress: bool = True,
    engine: str = "local",
    address: str | None = None,
) -> ClassRenderSet:
    """Render ``per_model`` images of every CAD model of ``split`` of ``classes`` (default: every
    class whose models share a keypoint) into a new folder ``out``; returns the loaded set.

    ``cad_root`` is a PASCAL3D+ CAD folder (``<class>/<NN>.off`` and ``pascal3d_cad_keypoints.json``).
    ``engine``/``address``: where the images render (:func:`~semkp_rs.render.synthesis.render_in_workers`).
    """
    cfg = cfg or ClassRenderConfig()
    out, cad_root = Path(out), Path(cad_root)
    check_render_config(cfg)
    if isinstance(per_model, bool) or not isinstance(per_model, int) or per_model < 1:
        raise RenderError(f"per_model must be an integer ≥ 1, got {per_model!r}")
    limits.check_workers(workers, RenderError)
    limits.check_seed(seed, RenderError)
    check_engine(engine)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RenderError(f"{out} exists and is not an empty folder: give a new --out")
    cad = load_cad_keypoints(cad_root / KEYPOINT_FILE)
    if classes is None:  # every class a shape model can be built for (not diningtable)
        classes = [c for c in sorted(cad) if _shares_keypoints(cad[c])]
    keypoint_names, models = select_models(cad, classes, split)
    meshes, points = {}, {}
    for c, ms in models.items():
        for m in ms:
            path = cad_root / c / f"{m}.off"
            if not path.is_file():
                raise DatasetError(f"no mesh {path} for CAD model {c}/{m}")
            meshes[(c, m)] = path
            points[(c, m)] = np.stack([cad[c][m][n] for n in keypoint_names[c]])
    if not meshes:
        raise RenderError(f"no CAD models in split {split!r} of {classes}")
    photos = find_photos(backgrounds) if backgrounds else []
    # A class's symmetry is the geometry of all its CAD models, whichever split is rendered.
    revolution = [c for c in models if class_is_revolution(_class_meshes(cad_root, c, cad[c]))]
    modes = class_modes(points, revolution)
    _ClassRenderer(
        meshes, points, cfg, photos, seed, revolution, modes
    ).close()  # fail here, not in each worker
    (out / "images").mkdir(parents=True, exist_ok=True)
    for (c, m), path in meshes.items():
        (out / "meshes" / c).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, out / "meshes" / c / f"{m}.off")
    args = (meshes, points, cfg, photos, seed, revolution, modes, out)
    total = per_model * len(meshes)
    results = render_in_workers(
        total, workers, _init_worker, args, _render_one, _close_worker, progress, "image", engine, address
    )
    raw = {
        "format": FORMAT,
        "seed": seed,
        "split": split,
        "config": asdict(cfg),
        "classes": {
            c: {
                "keypoint_names": keypoint_names[c],
                "models": {m: points[(c, m)].tolist() for m in models[c]},
                "revolution": c in revolution,
                **(
                    {"axes": {m: axis_centre(load_mesh(meshes[(c, m)]).vertices).tolist() for m in models[c]}}
                    if c in revolution
                    else {}
                ),
            }
            for c in models
        },
        "renders": [results[i] for i in range(total)],
    }
    save_class_renders(out, raw)
    return load_class_renders(out)


def _class_meshes(cad_root: Path, cls: str, models):
    """The meshes of a class's CAD models that are in the folder, read one by one."""
    for m in sorted(models):
        path = cad_root / cls / f"{m}.off"
        if path.is_file():
            yield load_mesh(path)


def _shares_keypoints(models) -> bool:
    try:
        common_keypoints(models)
        return True
    except DatasetError:
        return False


__all__ = [
    "FORMAT",
    "HOLD_OUT_EVERY",
    "INDEX_FILE",
    "ClassRender",
    "ClassRenderConfig",
    "ClassRenderSet",
    "check_class_renders",
    "load_class_renders",
    "save_class_renders",
    "split_models",
    "viewpoint_of",
    "viewpoint_rotation",
    "write_class_renders",
]
