"""Plain BOP readers, the BOP toolkit's ``inout`` as the model: a scene's cameras, ground-truth
poses and their visibility, and a dataset's ``models_info.json`` (diameters, symmetries).

Each file is checked once, here, and a malformed one is a :class:`DatasetError` that names it;
nothing here knows about keypoints (joining the annotations with 3D keypoints is
:class:`semkp_rs.datasets.bop.BopDataset`'s step), so the renderer and the evaluation read real
frames through the same code.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from semkp_rs._core import SemkpError, project_to_so3
from semkp_rs.errors import DatasetError

#: Where ``models_info.json`` is looked for, in order: the evaluation models (BOP scores with
#: them), then the full models.
MODELS_FOLDERS = ("models_eval", "models")
#: Image folders and file types of a BOP scene, in the order they are tried.
IMAGE_FOLDERS = ("rgb", "gray")
#: (A job's folder listing takes more types: :data:`semkp_rs.datasets.frames.IMAGE_SUFFIXES`.)
BOP_IMAGE_SUFFIXES = (".png", ".jpg", ".tif")

#: A discrete symmetry: (R_k (3,3), t_k (3,)) in the model frame, identity excluded.
Symmetry = tuple[np.ndarray, np.ndarray]


def read_json(path: Path):
    """A JSON file; :class:`DatasetError` when it is missing or not JSON."""
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        raise DatasetError(f"missing dataset file {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path} is not valid JSON: {e}") from None


@dataclass(frozen=True)
class GroundTruth:
    """One annotated instance of a frame (``scene_gt.json``), with its visibility
    (``scene_gt_info.json``) when that file was read."""

    index: int  # its place in the frame's list (BOP's gt_id)
    obj_id: int
    R: np.ndarray  # (3,3) model → camera, re-orthonormalised (stored to 8 digits)
    t: np.ndarray  # (3,) model units (mm)
    bbox_obj: np.ndarray | None = None  # [x, y, w, h] of the whole projected object
    bbox_visib: np.ndarray | None = None  # [x, y, w, h] of its visible part
    visib_fract: float | None = None


@dataclass(frozen=True)
class Frame:
    """One image of a BOP scene: its file, camera and annotated instances."""

    scene_id: int
    im_id: int
    image_path: Path
    K: np.ndarray  # (3,3)
    gts: tuple[GroundTruth, ...] = field(default_factory=tuple)


def image_path(scene_dir: Path, im_id: int, missing_ok: bool = False) -> Path:
    """The image file of ``im_id`` in a scene folder (``rgb/`` or ``gray/``, png/jpg/tif); with
    none there, a :class:`DatasetError`, or with ``missing_ok`` the path BOP names first (a batch
    job's record of that frame then says it is missing)."""
    for folder in IMAGE_FOLDERS:
        for ext in BOP_IMAGE_SUFFIXES:
            p = scene_dir / folder / f"{im_id:06d}{ext}"
            if p.exists() or p.is_symlink():
                return p
    if missing_ok:
        return scene_dir / IMAGE_FOLDERS[0] / f"{im_id:06d}{BOP_IMAGE_SUFFIXES[0]}"
    raise DatasetError(f"no image for id {im_id} in {scene_dir}/rgb")


def scene_folders(split_dir: Path) -> list[Path]:
    """The scene folders of a split (every sub-folder; each must be named by its number)."""
    if not split_dir.is_dir():
        raise DatasetError(f"{split_dir} is not a folder")
    scenes = sorted(p for p in split_dir.iterdir() if p.is_dir())
    for p in scenes:
        if not p.name.isdecimal():
            raise DatasetError(f"{p}: a BOP scene folder is named by its number")
    return scenes


def _finite(values: np.ndarray, name: str) -> np.ndarray:
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} has a non-finite value: {values.tolist()}")
    return values


def read_scene(
    scene_dir: Path, with_info: bool = True, image_ids: tuple[int, int] | None = None,
    missing_images_ok: bool = False,
) -> list[Frame]:  # fmt: skip
    """The frames of one scene folder in image-id order (those with ids in ``image_ids``, both
    ends included, when given): cameras, poses and — with ``with_info`` — each instance's boxes
    and visible fraction. Any malformed file or entry is a :class:`DatasetError` naming it, and so
    is a frame without its image unless ``missing_images_ok`` (:func:`image_path`)."""
    scene_dir = Path(scene_dir)
    if not scene_dir.name.isdecimal():
        raise DatasetError(f"{scene_dir}: a BOP scene folder is named by its number")
    cams = read_json(scene_dir / "scene_camera.json")
    gts = read_json(scene_dir / "scene_gt.json")
    infos = read_json(scene_dir / "scene_gt_info.json") if with_info else {}
    if not all(isinstance(d, dict) for d in (cams, gts, infos)):
        raise DatasetError(f"{scene_dir}: scene_camera, scene_gt and scene_gt_info must be JSON objects")
    if bad := [k for k in gts if not str(k).isdecimal()]:
        raise DatasetError(f"{scene_dir}/scene_gt.json: image keys must be numbers, got {bad[0]!r}")
    frames = []
    for im_key in sorted(gts, key=int):
        im_id = int(im_key)
        if image_ids is not None and not image_ids[0] <= im_id <= image_ids[1]:
            continue
        entries = gts[im_key]
        try:
            if not isinstance(entries, list):
                raise TypeError("its scene_gt entry is not a list")
            if with_info:
                n_info = len(infos.get(im_key, []))
                if len(entries) != n_info:
                    # zip() would silently keep only the first instances.
                    raise DatasetError(
                        f"{scene_dir}: image {im_id} has {len(entries)} instances in scene_gt.json but "
                        f"{n_info} in scene_gt_info.json"
                    )
            K = np.array(cams[im_key]["cam_K"], dtype=np.float64).reshape(3, 3)
            _finite(K, "cam_K")
            out = []
            for k, gt in enumerate(entries):
                R = project_to_so3(np.array(gt["cam_R_m2c"], dtype=np.float64).reshape(3, 3))
                t = _finite(np.array(gt["cam_t_m2c"], dtype=np.float64).reshape(3), "cam_t_m2c")
                extra = {}
                if with_info:
                    info = infos[im_key][k]
                    extra = dict(
                        bbox_obj=np.array(info["bbox_obj"], dtype=np.float64).reshape(4),
                        bbox_visib=np.array(info["bbox_visib"], dtype=np.float64).reshape(4),
                        visib_fract=float(info["visib_fract"]),
                    )
                out.append(GroundTruth(k, int(gt["obj_id"]), R, t, **extra))
        except DatasetError:
            raise
        except (KeyError, IndexError, ValueError, TypeError, AttributeError) as e:
            raise DatasetError(f"{scene_dir}: malformed annotation of image {im_id} ({e})") from None
        except SemkpError as e:  # the core's InvalidInputError for a cam_R_m2c that is no rotation
            raise DatasetError(f"{scene_dir}: malformed annotation of image {im_id} ({e})") from None
        path = image_path(scene_dir, im_id, missing_images_ok)
        frames.append(Frame(int(scene_dir.name), im_id, path, K, tuple(out)))
    return frames


@dataclass(frozen=True)
class ModelsInfo:
    """A dataset's ``models_info.json``: per object its diameter and symmetries. ``folder`` is the
    models folder it was found in (its meshes are the ones BOP scores with); None without one."""

    folder: Path | None = None
    diameters: dict[int, float] = field(default_factory=dict)
    #: Objects with any symmetry (discrete or continuous): scored with ADD-S.
    symmetric: frozenset[int] = frozenset()
    #: Discrete symmetries per object (for the canonical keypoint labelling).
    symmetries: dict[int, list[Symmetry]] = field(default_factory=dict)


def read_models_info(root: Path) -> ModelsInfo:
    """The first ``models_info.json`` of :data:`MODELS_FOLDERS` under ``root``, checked (numeric
    ids, diameters > 0, 4×4 symmetry matrices); an empty :class:`ModelsInfo` when there is none."""
    root = Path(root)
    for folder in MODELS_FOLDERS:
        path = root / folder / "models_info.json"
        if path.exists():
            break
    else:
        return ModelsInfo()
    raw = read_json(path)
    if not isinstance(raw, dict) or not all(isinstance(v, dict) for v in raw.values()):
        raise DatasetError(f"{path}: expected an object of objects' entries")
    diameters, symmetric, symmetries = {}, set(), {}
    for key, entry in raw.items():
        d = entry.get("diameter")
        if not str(key).isdecimal() or not (
            isinstance(d, (int, float)) and not isinstance(d, bool) and np.isfinite(d) and d > 0
        ):
            raise DatasetError(f"{path}: object {key!r} needs a numeric id and a diameter > 0, got {d!r}")
        obj_id = int(key)
        diameters[obj_id] = float(d)
        try:
            syms = []
            for m in entry.get("symmetries_discrete", []):
                T = np.asarray(m, dtype=np.float64).reshape(4, 4)
                syms.append((project_to_so3(T[:3, :3]), T[:3, 3].copy()))
        except (ValueError, TypeError, AttributeError, SemkpError) as e:  # shape, dtype, not a rotation
            raise DatasetError(f"{path}: malformed symmetries of object {key} ({e})") from None
        if syms:
            symmetries[obj_id] = syms
        if syms or entry.get("symmetries_continuous"):
            symmetric.add(obj_id)
    return ModelsInfo(path.parent, diameters, frozenset(symmetric), symmetries)


__all__ = [
    "MODELS_FOLDERS", "Frame", "GroundTruth", "ModelsInfo", "image_path", "read_json", "read_models_info",
    "read_scene", "scene_folders",
]  # fmt: skip
