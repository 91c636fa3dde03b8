"""Domain-randomised synthetic scenes of a dataset's objects, written as a BOP dataset.

Each frame places several objects (uniformly random rotations: every side and in-plane angle;
depths in the target camera's range; half the frames clustered so they occlude each other) on a
background (a real photo crop, a procedural texture, or — optionally — a real frame of the training
range with its annotated objects painted over), under a random light, then pastes cut-out
occluders and applies colour jitter, blur, sensor noise and JPEG compression. Visibility
(``bbox_visib``, ``visib_fract``, ``mask_visib/``) is computed after the occluders, from the
rendered instance masks; ``bbox_obj`` and the full pixel count from a render of the object alone.

Frame ``i`` draws its randomness from ``numpy.random.default_rng([seed, i])``: a dataset is the
same whatever the number of worker processes.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import shutil
import signal
import threading
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from semkp_rs import limits
from semkp_rs.config_fields import option
from semkp_rs.datasets.bop import BopDataset, find_split, load_keypoints
from semkp_rs.datasets.bop_scenes import read_scene, scene_folders
from semkp_rs.errors import DatasetError, RenderError
from semkp_rs.mesh import load_mesh
from semkp_rs.render.renderer import Light, Renderer, check_intrinsics, check_size
from semkp_rs.synthetic import random_rotation

#: Frames per BOP scene folder (BOP's own synthetic sets use 1000).
FRAMES_PER_SCENE = 1000
#: Image file suffixes read as background photos.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class SynthesisConfig:
    """What a synthetic dataset looks like; every range is sampled uniformly per frame or object.
    Each field's help text is ``semkp render``'s (:mod:`semkp_rs.cli.options`)."""

    width: int = option(640, "image width in px")
    height: int = option(480, "image height in px")
    K: list = option(
        help="intrinsics fx,fy,cx,cy", flag="--K", parse="intrinsics", default_help="--like's, else LM-O's",
        factory=lambda: [[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0, 0, 1]],
    )  # fmt: skip
    depth_range: tuple[float, float] = option(
        (600.0, 1200.0), "object depth range near:far in model units",
        flag="--depth", parse="range", form="near:far", default_help="--like's, else 600:1200",
    )  # fmt: skip
    # "sphere": rotations uniform on SO(3); "upper": the camera above the model's xy-plane (z up, as
    # for objects standing on a table): every azimuth, elevations in ``elevation_deg`` (uniform in
    # area), the model's up axis within ±``roll_deg`` of the image's up.
    views: str = option(
        "sphere", "sphere: rotations uniform on SO(3); upper: camera above the model's xy-plane (z up), "
        "every azimuth", choices=("sphere", "upper"),
    )  # fmt: skip
    elevation_deg: tuple[float, float] = option(
        (-10.0, 85.0), "camera elevation lo:hi in degrees (--views upper)", flag="--elevation",
        parse="range", form="lo:hi degrees", default_help="-10:85",
    )  # fmt: skip
    roll_deg: float = option(15.0, "the model's up axis within ± this of the image's up (views upper)")
    objects_per_frame: tuple[int, int] = option((3, 8), "objects per frame, min and max")
    cluster_prob: float = option(
        0.5, "share of frames with the objects around one point, occluding each other"
    )
    # Shares of the frames' backgrounds: real frames (only when given), photos, and the rest
    # procedural textures.
    real_background_prob: float = option(0.25, "share of frames on a real background")
    background_photo_prob: float = option(
        0.7, "share of frames on a photo (rest procedural)", flag="--photo-prob"
    )
    occluders: tuple[int, int] = option((0, 3), "cut-out occluders per frame, min and max")
    colour_randomisation_prob: float = option(
        0.15, "chance that an object's colours become a random tint of grey"
    )
    tint_sigma: float = option(0.08, "per-channel multiplicative jitter of an object's colours")
    noise_sigma: tuple[float, float] = option((0.0, 6.0), "sensor noise σ range (grey levels)")
    blur_prob: float = option(0.3, "share of blurred frames")
    jpeg_quality: tuple[int, int] = option((70, 98), "JPEG quality range")

    def __post_init__(self):
        # Every field in its domain when made; the background shares' sum, which depends on
        # whether real frames are given, is checked when writing starts.
        check_config(self)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` to unit vector ``b`` (Rodrigues)."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-12:  # opposite: half a turn about any axis orthogonal to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def upper_view_rotation(
    rng: np.random.Generator, ray: np.ndarray, elevation_deg: tuple[float, float], roll_deg: float
) -> np.ndarray:
    """A model → camera rotation seeing the model from above its xy-plane along ``ray``.

    Azimuth uniform, elevation uniform in area (in its sine) within ``elevation_deg``, and the
    model's +z within ``roll_deg`` of the image's up direction (y points down in the image).
    """
    az = rng.uniform(0.0, 2.0 * np.pi)
    lo, hi = np.sin(np.deg2rad(elevation_deg[0])), np.sin(np.deg2rad(elevation_deg[1]))
    el = np.arcsin(rng.uniform(lo, hi))
    to_camera = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    forward = -to_camera  # camera → object, model frame
    right = np.cross(forward, [0.0, 0.0, 1.0])
    norm = np.linalg.norm(right)
    # Looking straight down, the image's up is free: take it along the azimuth.
    right = right / norm if norm > 1e-9 else np.array([np.sin(az), -np.cos(az), 0.0])
    down = np.cross(forward, right)
    look = np.stack([right, down, forward])  # rows: camera axes in model coordinates
    roll = np.deg2rad(rng.uniform(-roll_deg, roll_deg))
    c, s = np.cos(roll), np.sin(roll)
    spin = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return _rotation_between(np.array([0.0, 0.0, 1.0]), ray / np.linalg.norm(ray)) @ spin @ look


def procedural_texture(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A random texture: multi-scale value noise, stripes, or a checkerboard, in random colours."""
    kind = rng.integers(3)
    if kind == 0:
        img = np.zeros((height, width, 3), np.float32)
        for octave in range(rng.integers(2, 5)):
            cells = 2 ** (octave + 2)
            small = rng.random((cells, max(2, cells * width // height), 3)).astype(np.float32)
            img += cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC) / 2**octave
        img = (img - img.min()) / max(1e-6, float(np.ptp(img)))
    else:
        yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
        a = rng.uniform(0, np.pi)
        period = rng.uniform(8, 80)
        u = np.cos(a) * xx + np.sin(a) * yy
        if kind == 1:
            base = 0.5 + 0.5 * np.sin(2 * np.pi * u / period)
        else:
            v = -np.sin(a) * xx + np.cos(a) * yy
            base = ((np.floor(u / period) + np.floor(v / period)) % 2).astype(np.float32)
        c0, c1 = rng.random(3), rng.random(3)
        img = base[..., None] * c0 + (1 - base[..., None]) * c1
    return np.clip(img * 255, 0, 255).astype(np.uint8)


def random_photo_crop(rng: np.random.Generator, photo: np.ndarray, height: int, width: int) -> np.ndarray:
    """A random crop of ``photo`` resized to height×width, randomly flipped and colour-shifted."""
    ph, pw = photo.shape[:2]
    scale = rng.uniform(0.4, 1.0)
    ch = max(8, int(min(ph, pw * height / width) * scale))
    cw = max(8, int(ch * width / height))
    cw, ch = min(cw, pw), min(ch, ph)
    y0, x0 = rng.integers(0, ph - ch + 1), rng.integers(0, pw - cw + 1)
    img = cv2.resize(photo[y0 : y0 + ch, x0 : x0 + cw], (width, height), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        img = img[:, ::-1]
    if rng.random() < 0.5:
        img = img[::-1]
    shift = rng.normal(0, 12, size=3)
    return np.clip(img.astype(np.float32) * rng.uniform(0.7, 1.3) + shift, 0, 255).astype(np.uint8)


def random_light(rng: np.random.Generator) -> Light:
    """A light from the camera's hemisphere, of random colour, strength and shininess."""
    d = rng.normal(size=3)
    d[2] = -abs(d[2]) - 0.3  # towards the camera side of the objects
    return Light(
        direction=tuple(d / np.linalg.norm(d)),
        color=tuple(np.clip(rng.normal(1.0, 0.08, size=3), 0.7, 1.2) * rng.uniform(0.8, 1.25)),
        ambient=float(rng.uniform(0.2, 0.6)),
        diffuse=float(rng.uniform(0.4, 0.9)),
        specular=float(rng.uniform(0.0, 0.5)),
        shininess=float(rng.uniform(5.0, 60.0)),
    )


@dataclass(frozen=True)
class RealFrame:
    """A real frame used as a background: its image, camera and the annotated objects to paint over."""

    path: Path
    K: np.ndarray
    objects: tuple  # (obj_id, R, t) of every annotated object


def clip_range(z_min: float, z_max: float, radius: float) -> tuple[float, float]:
    """OpenGL near/far planes for objects of ``radius`` at centre depths in [z_min, z_max]."""
    return max(0.5 * (z_min - radius), 1e-3 * z_min), 2.0 * (z_max + radius)


def _radius(meshes) -> float:
    return max((float(np.linalg.norm(m.vertices, axis=1).max()) for m in meshes), default=0.0)


class SceneSynthesizer:
    """Renders frames of a synthetic dataset (one per process: it owns OpenGL contexts).

    ``meshes`` maps object ids to mesh files; ``real_frames`` (optional) are backgrounds whose
    annotated objects, with meshes in ``real_meshes``, are painted over.
    """

    def __init__(
        self,
        meshes: dict[int, Path],
        cfg: SynthesisConfig,
        photos: list[Path],
        real_frames: list[RealFrame] | None = None,
        real_meshes: dict[int, Path] | None = None,
    ):
        self.cfg = cfg
        self.obj_ids = sorted(meshes)
        self.K = np.asarray(cfg.K, dtype=np.float64)
        loaded = {o: load_mesh(p) for o, p in meshes.items()}
        self.photos = [BopDataset.load_rgb(p) for p in photos]
        self.real_frames = real_frames or []
        self._real_meshes = {o: load_mesh(p) for o, p in (real_meshes or {}).items()}
        self._real_renderers: dict[tuple[int, int], Renderer] = {}
        self._holes: dict[Path, np.ndarray] = {}  # a real frame's painted-over region, per frame
        self.renderer = Renderer(
            cfg.width, cfg.height, *clip_range(*cfg.depth_range, _radius(loaded.values()))
        )
        try:
            for obj_id, mesh in loaded.items():
                self.renderer.add_mesh(obj_id, mesh)
        except Exception:
            self.renderer.close()
            raise

    def close(self) -> None:
        self.renderer.close()
        for r in self._real_renderers.values():
            r.close()
        self._real_renderers.clear()

    def _poses(self, rng: np.random.Generator, obj_ids: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
        cfg = self.cfg
        Kinv = np.linalg.inv(self.K)
        clustered = rng.random() < cfg.cluster_prob
        centre = rng.uniform([0.25 * cfg.width, 0.25 * cfg.height], [0.75 * cfg.width, 0.75 * cfg.height])
        poses = []
        for _ in obj_ids:
            if clustered:
                uv = centre + rng.normal(0, 0.12, size=2) * [cfg.width, cfg.height]
            else:
                uv = rng.uniform([0.08 * cfg.width, 0.08 * cfg.height], [0.92 * cfg.width, 0.92 * cfg.height])
            uv = np.clip(uv, [0, 0], [cfg.width, cfg.height])
            z = rng.uniform(*cfg.depth_range)
            t = z * (Kinv @ np.array([uv[0], uv[1], 1.0]))
            if cfg.views == "upper":
                R = upper_view_rotation(rng, t, cfg.elevation_deg, cfg.roll_deg)
            else:
                R = random_rotation(rng)
            poses.append((R, t))
        return poses

    def _background(self, rng: np.random.Generator) -> np.ndarray:
        cfg = self.cfg
        r = rng.random()
        real_share = cfg.real_background_prob if self.real_frames else 0.0
        if r < real_share:
            return self._real_background(rng)
        if self.photos and r < real_share + cfg.background_photo_prob:
            return self._photo(rng)
        return procedural_texture(rng, cfg.height, cfg.width)

    def _real_background(self, rng: np.random.Generator) -> np.ndarray:
        """A real frame whose annotated objects are painted over with a photo or texture, so that
        no unlabelled instance of a known object sits in the background."""
        cfg = self.cfg
        frame = self.real_frames[rng.integers(len(self.real_frames))]
        real = BopDataset.load_rgb(frame.path)
        h, w = real.shape[:2]
        hole = self._holes.get(frame.path)
        if hole is None:
            # The objects' masks in the frame's own camera, dilated, then resized with the image.
            mask = (self._real_renderer(w, h).render(frame.K, list(frame.objects)).mask > 0).astype(np.uint8)
            mask = cv2.dilate(mask, np.ones((9, 9), np.uint8))
            hole = cv2.resize(mask, (cfg.width, cfg.height), interpolation=cv2.INTER_NEAREST) > 0
            self._holes[frame.path] = hole
        img = cv2.resize(real, (cfg.width, cfg.height))
        fill = self._photo(rng) if self.photos else procedural_texture(rng, cfg.height, cfg.width)
        img[hole] = fill[hole]
        return img

    def _real_renderer(self, width: int, height: int) -> Renderer:
        """A renderer of the real frames' size, with every real-frame object's mesh (made once)."""
        renderer = self._real_renderers.get((width, height))
        if renderer is None:
            z = [float(t[2]) for f in self.real_frames for _, _, t in f.objects] or [1.0]
            renderer = Renderer(
                width, height, *clip_range(min(z), max(z), _radius(self._real_meshes.values()))
            )
            for obj_id, mesh in self._real_meshes.items():
                renderer.add_mesh(obj_id, mesh)
            self._real_renderers[(width, height)] = renderer
        return renderer

    def _photo(self, rng: np.random.Generator) -> np.ndarray:
        """A random crop of a random background photo, of the frame's size."""
        return random_photo_crop(
            rng, self.photos[rng.integers(len(self.photos))], self.cfg.height, self.cfg.width
        )

    def _occluders(self, rng: np.random.Generator, img: np.ndarray, visible: np.ndarray) -> None:
        """Paste random polygons of photo/texture; hide the masks they cover (in place)."""
        n = int(rng.integers(self.cfg.occluders[0], self.cfg.occluders[1] + 1))
        paste_occluders(rng, img, visible, n, (0.03, 0.12), self.photos)

    def frame(self, index: int, seed: int) -> tuple[np.ndarray, list[dict], list[np.ndarray], int]:
        """Frame ``index``: RGB image, per-object annotations, visible masks, JPEG quality."""
        cfg = self.cfg
        rng = np.random.default_rng([seed, index])
        lo, hi = (min(n, len(self.obj_ids)) for n in cfg.objects_per_frame)
        n = int(rng.integers(lo, hi + 1))
        obj_ids = [int(o) for o in rng.choice(self.obj_ids, size=n, replace=False)]
        poses = self._poses(rng, obj_ids)
        tints = []
        for _ in obj_ids:
            if rng.random() < cfg.colour_randomisation_prob:
                tints.append(tuple(rng.uniform(0.3, 1.4, size=3)))
            else:
                tints.append(tuple(np.clip(rng.normal(1.0, cfg.tint_sigma, size=3), 0.5, 1.5)))
        objects = [(o, R, t) for o, (R, t) in zip(obj_ids, poses)]
        out = self.renderer.render(self.K, objects, random_light(rng), tints)
        img = self._background(rng)
        fg = out.mask > 0
        img[fg] = out.rgb[fg]
        visible = out.mask.copy()
        self._occluders(rng, img, visible)
        img = self._photometric(rng, img)
        annotations, masks = [], []
        for i, (o, R, t) in enumerate(objects):
            full = self.renderer.render(self.K, [(o, R, t)]).mask > 0
            vis = visible == i + 1
            n_all, n_vis = int(full.sum()), int(vis.sum())
            annotations.append(
                {
                    "obj_id": o,
                    "cam_R_m2c": R.reshape(-1).tolist(),
                    "cam_t_m2c": t.tolist(),
                    "bbox_obj": bbox_of_mask(full),
                    "bbox_visib": bbox_of_mask(vis),
                    "px_count_all": n_all,
                    "px_count_valid": n_all,
                    "px_count_visib": n_vis,
                    "visib_fract": n_vis / n_all if n_all else 0.0,
                }
            )
            masks.append(vis)
        return img, annotations, masks, int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))

    def _photometric(self, rng: np.random.Generator, img: np.ndarray) -> np.ndarray:
        return sensor_effects(rng, img, self.cfg.blur_prob, self.cfg.noise_sigma)


def paste_occluders(
    rng: np.random.Generator,
    img: np.ndarray,
    visible: np.ndarray,
    count: int,
    radius: tuple[float, float],
    photos: list[np.ndarray],
) -> None:
    """Paste ``count`` random polygons (3–8 corners, radius a ``radius`` share of the width)
    filled with a photo crop or a procedural texture; zero the ``visible`` mask under them (in place)."""
    h, w = visible.shape
    for _ in range(count):
        c = rng.uniform([0, 0], [w, h])
        r = rng.uniform(*radius) * w
        angles = np.sort(rng.uniform(0, 2 * np.pi, size=rng.integers(3, 9)))
        pts = c + r * rng.uniform(0.5, 1.0, size=(len(angles), 1)) * np.stack(
            [np.cos(angles), np.sin(angles)], 1
        )
        poly = np.zeros(visible.shape, np.uint8)
        cv2.fillPoly(poly, [np.round(pts).astype(np.int32)], 1)
        cover = poly > 0
        if photos and rng.random() < 0.7:
            tex = random_photo_crop(rng, photos[rng.integers(len(photos))], h, w)
        else:
            tex = procedural_texture(rng, h, w)
        img[cover] = tex[cover]
        visible[cover] = 0


def sensor_effects(
    rng: np.random.Generator, img: np.ndarray, blur_prob: float, noise_sigma: tuple[float, float]
) -> np.ndarray:
    """Contrast and gain (±20 %), white balance (σ 5 %), blur (σ 0.4–1.4 px, with probability
    ``blur_prob``) and Gaussian noise (σ uniform in ``noise_sigma``) of a uint8 RGB image."""
    f = img.astype(np.float32)
    f = (f - f.mean()) * rng.uniform(0.8, 1.2) + f.mean() * rng.uniform(0.8, 1.2)
    f *= np.clip(rng.normal(1.0, 0.05, size=3), 0.8, 1.2)
    if rng.random() < blur_prob:
        f = cv2.GaussianBlur(f, (0, 0), rng.uniform(0.4, 1.4))
    sigma = rng.uniform(*noise_sigma)
    if sigma > 0:
        f += rng.normal(0, sigma, size=f.shape).astype(np.float32)
    return np.clip(f, 0, 255).astype(np.uint8)


def bbox_of_mask(mask: np.ndarray) -> list[int]:
    """A mask's box as the BOP toolkit writes it (``calc_2d_bbox``): ``[x_min, y_min, x_max - x_min,
    y_max - y_min]`` over pixel indices — one pixel narrower than the pixels' extent, kept so that
    rendered and real BOP annotations agree; ``[-1, -1, -1, -1]`` when empty, as the toolkit writes."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return [-1, -1, -1, -1]
    return [int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min())]


# --- dataset writing, parallel over processes ---------------------------------------------------

_WORKER: dict = {}


def _init_worker(args) -> None:
    cv2.setNumThreads(1)
    _WORKER["synth"] = SceneSynthesizer(*args[:-2])
    _WORKER["out"], _WORKER["seed"] = args[-2], args[-1]


def _render_one(index: int):
    synth: SceneSynthesizer = _WORKER["synth"]
    out: Path = _WORKER["out"]
    img, annotations, masks, quality = synth.frame(index, _WORKER["seed"])
    scene_dir = out / f"{index // FRAMES_PER_SCENE:06d}"
    im_id = index % FRAMES_PER_SCENE
    ok = cv2.imwrite(
        str(scene_dir / "rgb" / f"{im_id:06d}.jpg"),
        cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
        [cv2.IMWRITE_JPEG_QUALITY, quality],
    )
    for k, m in enumerate(masks):
        ok &= cv2.imwrite(
            str(scene_dir / "mask_visib" / f"{im_id:06d}_{k:06d}.png"), m.astype(np.uint8) * 255
        )
    if not ok:
        raise RenderError(f"cannot write images under {scene_dir}")
    return index, annotations


def _close_worker() -> None:
    _WORKER.pop("synth").close()


@contextmanager
def _sigint_ignored():
    """SIGINT ignored in this block (main thread only). Worker processes started here inherit
    the disposition and ignore Ctrl-C for their life, so a Ctrl-C in the terminal (sent to the
    whole process group) interrupts only this process, which stops the pool, instead of every
    worker printing its own traceback."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def check_engine(engine: str) -> None:
    """``engine`` is one the renderers run on; else RenderError."""
    from semkp_rs.engines import check_engine as check_name

    check_name(engine, RenderError)


def render_in_workers(
    count: int, workers: int, init, args, job, close, progress: bool, unit: str, engine: str = "local",
    address: str | None = None,
) -> dict:  # fmt: skip
    """``job(i)`` → ``(i, result)`` for ``i < count``, in this process (``workers == 1``; ``init(args)``
    first and ``close()`` after) or in ``workers`` spawned processes, each with a fresh OpenGL
    context (``init`` as their initializer); with a progress bar. Returns ``{i: result}``. With
    ``engine="ray"``, on a Ray cluster's actors instead (``address``; :func:`map_indices`), the
    output folder on a filesystem every node sees: each frame depends only on the seed and its
    index, so the files are the same byte for byte."""
    check_engine(engine)
    if engine == "ray":
        from semkp_rs.engines.ray_engine import map_indices

        return map_indices(count, init, args, job, progress, unit, address=address)
    results: dict = {}
    # Closed before an error propagates, so the error's line comes after the bar.
    with tqdm(total=count, disable=not progress, desc="render", unit=unit) as bar:
        if workers == 1:
            init(args)
            try:
                for index in range(count):
                    i, result = job(index)
                    results[i] = result
                    bar.update(1)
            finally:
                close()
        else:
            pool = ProcessPoolExecutor(
                workers, mp_context=mp.get_context("spawn"), initializer=init, initargs=(args,)
            )
            try:
                with _sigint_ignored():  # the workers start now and inherit it
                    chunks = pool.map(job, range(count), chunksize=4)
                for i, result in chunks:
                    results[i] = result
                    bar.update(1)
            except BrokenProcessPool as e:
                raise RenderError(f"a render worker process died ({e})") from None
            finally:
                # On Ctrl-C: the queued chunks are cancelled and the running ones (a few frames) end.
                pool.shutdown(wait=True, cancel_futures=True)
    return results


def dataset_like(root: str | Path) -> dict:
    """Camera K, image size and object depth range (5th–95th percentile) of a BOP dataset."""
    ds = BopDataset(root, split=find_split(root))
    z = np.array([i.t[2] for i in ds.instances])
    img = BopDataset.load_rgb(ds.instances[0].image_path)
    return {
        "K": ds.instances[0].K.tolist(),
        "width": int(img.shape[1]),
        "height": int(img.shape[0]),
        "depth_range": (float(np.percentile(z, 5)), float(np.percentile(z, 95))),
    }


def check_config(cfg: SynthesisConfig, real_frames: bool = False) -> None:
    """Raise :class:`RenderError` for a configuration no frame can be rendered with.

    Each background share lies in [0, 1]; the real-background share counts towards their sum only
    when real frames are given (``real_frames``).
    """
    check_size(cfg.width, cfg.height)
    limits.check_finite_fields(cfg, RenderError)
    check_intrinsics(cfg.K)
    if cfg.views not in ("sphere", "upper"):
        raise RenderError(f"views must be 'sphere' or 'upper', got {cfg.views!r}")
    if not -90.0 <= cfg.elevation_deg[0] <= cfg.elevation_deg[1] <= 90.0:
        raise RenderError(f"elevation_deg must satisfy -90 ≤ low ≤ high ≤ 90, got {cfg.elevation_deg}")
    lo, hi = cfg.objects_per_frame
    if not 1 <= lo <= hi:
        raise RenderError(f"objects_per_frame must be 1 ≤ min ≤ max, got {cfg.objects_per_frame}")
    if not 0 < cfg.depth_range[0] <= cfg.depth_range[1]:
        raise RenderError(f"depth_range must be 0 < near ≤ far, got {cfg.depth_range}")
    for name in ("real_background_prob", "background_photo_prob"):
        if not 0 <= getattr(cfg, name) <= 1:
            raise RenderError(f"{name} must lie in [0, 1], got {getattr(cfg, name)}")
    if real_frames and cfg.real_background_prob + cfg.background_photo_prob > 1:
        raise RenderError(
            "background shares must sum to at most 1, got real_background_prob "
            f"{cfg.real_background_prob} + background_photo_prob {cfg.background_photo_prob}"
        )


def write_dataset(
    out: str | Path,
    models_dir: str | Path,
    keypoints_file: str | Path,
    frames: int,
    cfg: SynthesisConfig,
    backgrounds: str | Path | None = None,
    real_dataset: str | Path | None = None,
    real_image_ids: tuple[int, int] | None = None,
    object_ids: list[int] | None = None,
    split: str = "train",
    workers: int = 1,
    seed: int = 0,
    progress: bool = True,
    engine: str = "local",
    address: str | None = None,
) -> Path:
    """Render ``frames`` frames into a new BOP dataset at ``out`` (``<split>/<scene>/…``); returns ``out``.
    ``engine``/``address``: where the frames render (:func:`render_in_workers`).

    ``models_dir`` holds ``obj_NNNNNN.{ply,obj,off}`` (BOP's naming) and is copied with
    ``kpts3d.json`` into ``out``, so the result is a self-contained dataset. ``out`` must not exist
    or be empty. Everything is checked before the first frame: meshes, photos, the OpenGL context.
    """
    out, models_dir = Path(out), Path(models_dir)
    if frames < 1:
        raise RenderError(f"frames must be ≥ 1, got {frames}")
    limits.check_workers(workers, RenderError)
    limits.check_seed(seed, RenderError)
    check_engine(engine)
    check_config(cfg, real_frames=real_dataset is not None)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise RenderError(f"{out} exists and is not an empty folder: give a new --out")
    points, _ = load_keypoints(Path(keypoints_file))
    meshes = _find_meshes(models_dir, points, object_ids)
    photos = find_photos(backgrounds) if backgrounds else []
    real, real_meshes = _real_frames(real_dataset, real_image_ids) if real_dataset else (None, None)
    # Fail here, with the reason, rather than in every worker process.
    SceneSynthesizer(meshes, cfg, photos, real, real_meshes).close()
    split_dir = out / split
    for s in range((frames - 1) // FRAMES_PER_SCENE + 1):
        for sub in ("rgb", "mask_visib"):
            (split_dir / f"{s:06d}" / sub).mkdir(parents=True, exist_ok=True)
    _copy_assets(out, models_dir, keypoints_file, meshes)
    args = (meshes, cfg, photos, real, real_meshes, split_dir, seed)
    results = render_in_workers(
        frames, workers, _init_worker, args, _render_one, _close_worker, progress, "frame", engine, address
    )
    _write_annotations(split_dir, results, np.asarray(cfg.K, float))
    with open(out / "synthesis.json", "w") as f:
        json.dump({"frames": frames, "seed": seed, "config": asdict(cfg)}, f, indent=2)
    return out


def _find_meshes(models_dir: Path, points: dict, object_ids: list[int] | None) -> dict[int, Path]:
    """Mesh files of the wanted objects; by default every object with both keypoints and a mesh."""
    if not models_dir.is_dir():
        raise DatasetError(f"models folder {models_dir} does not exist")

    def mesh_of(o: int) -> Path | None:
        found = [models_dir / f"obj_{o:06d}{ext}" for ext in (".ply", ".obj", ".off")]
        return next((p for p in found if p.exists()), None)

    if object_ids:
        unknown = [o for o in object_ids if o not in points]
        if unknown:
            raise DatasetError(f"objects {unknown} have no keypoints in the keypoint file")
        missing = [o for o in object_ids if mesh_of(o) is None]
        if missing:
            raise DatasetError(f"no mesh obj_NNNNNN.ply/.obj/.off in {models_dir} for objects {missing}")
        return {o: mesh_of(o) for o in object_ids}
    meshes = {o: mesh_of(o) for o in sorted(points) if mesh_of(o) is not None}
    if not meshes:
        raise DatasetError(
            f"no object of the keypoint file has a mesh obj_NNNNNN.ply/.obj/.off in {models_dir}"
        )
    return meshes


def find_photos(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"background folder {folder} does not exist")
    photos = sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    if not photos:
        raise DatasetError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
    return photos


def _real_frames(root, ids: tuple[int, int] | None) -> tuple[list[RealFrame], dict[int, Path]]:
    """The real frames with image ids in ``ids`` and the meshes of every object annotated in them."""
    root = Path(root)
    split = find_split(root)
    frames = []
    for scene_dir in scene_folders(root / split):
        for frame in read_scene(scene_dir, with_info=False, image_ids=ids):
            objects = tuple((gt.obj_id, gt.R, gt.t) for gt in frame.gts)
            frames.append(RealFrame(frame.image_path, frame.K, objects))
    if not frames:
        raise DatasetError(f"no real frames in {root / split} with image ids {ids}")
    wanted = sorted({o for f in frames for o, _, _ in f.objects})
    return frames, _find_meshes(root / "models", dict.fromkeys(wanted), wanted)


def _copy_assets(out: Path, models_dir: Path, keypoints_file, meshes: dict[int, Path]) -> None:
    (out / "models").mkdir(parents=True, exist_ok=True)
    for path in meshes.values():
        shutil.copy2(path, out / "models" / path.name)
    for extra in ("models_info.json",):
        if (models_dir / extra).exists():
            shutil.copy2(models_dir / extra, out / "models" / extra)
    eval_dir = models_dir.parent / "models_eval"
    if eval_dir.is_dir():
        shutil.copytree(eval_dir, out / "models_eval", dirs_exist_ok=True)
    shutil.copy2(keypoints_file, out / "kpts3d.json")


def _write_annotations(split_dir: Path, results: dict[int, list[dict]], K: np.ndarray) -> None:
    gt_keys = ("obj_id", "cam_R_m2c", "cam_t_m2c")
    scenes: dict[int, dict] = {}
    for index in sorted(results):
        s = scenes.setdefault(index // FRAMES_PER_SCENE, {"gt": {}, "info": {}, "cam": {}})
        key = str(index % FRAMES_PER_SCENE)
        s["gt"][key] = [{k: a[k] for k in gt_keys} for a in results[index]]
        s["info"][key] = [{k: v for k, v in a.items() if k not in gt_keys} for a in results[index]]
        s["cam"][key] = {"cam_K": K.reshape(-1).tolist(), "depth_scale": 1.0}
    for s, d in scenes.items():
        scene_dir = split_dir / f"{s:06d}"
        for name, data in (("scene_gt", d["gt"]), ("scene_gt_info", d["info"]), ("scene_camera", d["cam"])):
            with open(scene_dir / f"{name}.json", "w") as f:
                json.dump(data, f)
