"""BOP-format datasets with semantic 3D keypoints (``kpts3d.json`` at the dataset root).

Layout (the BOP toolkit's): ``camera.json``, ``models/``, ``<split>/<scene:06d>/{rgb/, scene_camera.json,
scene_gt.json, scene_gt_info.json}``, optionally ``test_targets_bop19.json``. ``kpts3d.json`` maps object
ids to 3D keypoints in the model frame (``{"<dataset>": {"<obj_id>": [[x, y, z], ...]}}`` or the inner
mapping directly); an object's keypoints may also be a mapping of names to points.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semkp_rs.camera import project
from semkp_rs.datasets.bop_scenes import image_path, read_json, read_models_info, read_scene, scene_folders
from semkp_rs.errors import DatasetError
from semkp_rs.files import asset_path, read_image
from semkp_rs.symmetry import canonical_keypoints

#: Names of the LINEMOD objects (BOP ids), used by LM and LM-O; other datasets get ``obj_NNNNNN``.
LINEMOD_NAMES = {
    1: "ape", 2: "benchvise", 3: "bowl", 4: "camera", 5: "can", 6: "cat", 7: "cup", 8: "driller",
    9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron", 14: "lamp", 15: "phone",
}  # fmt: skip

#: Folder names of LINEMOD datasets (BOP's ``lm``, ``lmo``): their objects' model frames are LM's.
LINEMOD_FOLDERS = ("lm", "lmo", "linemod", "lm-o")
#: LINEMOD's camera (``camera.json`` of BOP's ``lm`` and ``lmo``): fx, fy, cx, cy, width, height.
LINEMOD_CAMERA = (572.4114, 573.57043, 325.2611, 242.04899, 640, 480)

#: LM-O's symmetric objects (eggbox, glue): scored with ADD-S unless models_info says otherwise.
LMO_SYMMETRIC = (10, 11)
#: BOP'19 scores only instances at least this visible (``visib_fract``); less visible ones are
#: neither found nor missed (detection AP ignores them, detector training leaves them untaught).
BOP_MIN_VISIB = 0.1


@dataclass(frozen=True)
class BopInstance:
    """One annotated object instance in one frame."""

    scene_id: int
    im_id: int
    gt_index: int
    obj_id: int
    image_path: Path
    K: np.ndarray  # (3,3)
    R: np.ndarray  # (3,3) model → camera, exactly orthonormal
    t: np.ndarray  # (3,) mm
    bbox_obj: np.ndarray  # [x, y, w, h] of the whole projected object
    bbox_visib: np.ndarray  # [x, y, w, h] of its visible part
    visib_fract: float


def _dataset_key(raw) -> str | None:
    """The dataset key of a ``{"<dataset>": {...}}`` keypoint file (e.g. ``"lmo"``), else ``None``."""
    if isinstance(raw, dict) and len(raw) == 1:
        ((key, inner),) = raw.items()
        if isinstance(inner, dict) and not key.lstrip("-").isdecimal():
            return key
    return None


def find_split(root: str | Path) -> str:
    """The one split folder of a BOP dataset (a folder of scenes with ``scene_gt.json``)."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset folder {root} does not exist")
    splits = sorted(d.name for d in root.iterdir() if d.is_dir() and any(d.glob("*/scene_gt.json")))
    if len(splits) != 1:
        found = ", ".join(splits) if splits else "none"
        raise DatasetError(f"{root}: expected one split folder with scenes, found {found}; name the split")
    return splits[0]


def load_keypoints(path: Path) -> tuple[dict[int, np.ndarray], dict[int, list[str]]]:
    """3D keypoints (p,3) and their names per object id from a ``kpts3d.json`` file."""
    points, names, _ = read_keypoints_file(path)
    return points, names


def read_keypoints_file(path: Path) -> tuple[dict[int, np.ndarray], dict[int, list[str]], str | None]:
    """:func:`load_keypoints`, plus the file's dataset key (e.g. ``"lmo"``) when it has one."""
    raw = read_json(path)
    key = _dataset_key(raw)
    if key is not None:
        (raw,) = raw.values()
    points, names = {}, {}
    try:
        for obj_key, value in raw.items():
            obj_id = int(obj_key)
            if isinstance(value, dict):
                names[obj_id] = [str(n) for n in value]
                pts = np.array(list(value.values()), dtype=np.float64)
            else:
                pts = np.array(value, dtype=np.float64)
                names[obj_id] = [f"kp{i}" for i in range(len(pts))]
            if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4 or not np.all(np.isfinite(pts)):
                raise ValueError(f"object {obj_id}: expected ≥4 finite 3D points, got shape {pts.shape}")
            points[obj_id] = pts
    except (ValueError, TypeError, AttributeError) as e:
        raise DatasetError(f"{path}: malformed keypoints ({e})") from None
    return points, names, key


def shipped_lmo_keypoints() -> Path:
    """The 3D keypoints of the 8 LM-O objects shipped with the package (in LM's model frames)."""
    return asset_path("lmo_sample", "kpts3d.json")


def is_linemod(root: str | Path, keypoints_dataset: str | None = None) -> bool:
    """Whether ``root`` is a LINEMOD dataset (BOP's LM-O or LM, or renders of their objects): by
    its folder name (``lmo``, as BOP's zips unpack), its keypoint file's dataset key
    (``keypoints_dataset``, e.g. ``"lmo"``: ``semkp render`` copies it) or LINEMOD's
    ``camera.json``. The one rule: LINEMOD's object names and LM-O's symmetric objects follow it."""
    root = Path(root)
    if root.resolve().name.lower() in LINEMOD_FOLDERS:
        return True
    if keypoints_dataset is not None and keypoints_dataset.lower() in LINEMOD_FOLDERS:
        return True
    try:
        cam = json.loads((root / "camera.json").read_text())
        got = tuple(float(cam[k]) for k in ("fx", "fy", "cx", "cy", "width", "height"))
    except (OSError, ValueError, TypeError, KeyError, AttributeError):
        return False
    return bool(np.allclose(got, LINEMOD_CAMERA, rtol=0, atol=1e-3))


def keypoints_file_of(root: str | Path, keypoints_file: str | Path | None = None) -> Path:
    """The objects' 3D keypoints for a dataset: ``keypoints_file`` when given, else the dataset's
    own ``kpts3d.json``, else for LINEMOD data (a plain BOP download of LM-O or LM has none) the
    shipped LINEMOD keypoints;
    a :class:`DatasetError` that says to give a file otherwise."""
    if keypoints_file is not None:
        path = Path(keypoints_file)
        if not path.is_file():
            raise DatasetError(f"keypoints file {path} does not exist")
        return path
    root = Path(root)
    own = root / "kpts3d.json"
    if own.exists() or not root.is_dir():
        return own
    if is_linemod(root):  # the shipped file has all 15 LINEMOD objects' keypoints (LM and LM-O)
        return shipped_lmo_keypoints()
    raise DatasetError(
        f"missing dataset file {own}: the objects' 3D keypoints (only LM-O's are shipped); give a "
        "keypoints file (--keypoints FILE) or put one there (docs/keypoints.md)"
    )


def nearest_copy(predicted: np.ndarray, copies: list[np.ndarray]) -> np.ndarray:
    """The copy of the ground-truth keypoints with the smallest mean distance to ``predicted``."""
    return min(copies, key=lambda c: float(np.mean(np.linalg.norm(predicted - c, axis=1))))


class BopDataset:
    """The annotated instances of one split of a BOP dataset, with their projected keypoints.

    ``targets_only`` keeps the BOP'19 target instances (``test_targets_bop19.json``) when that file
    exists; ``min_visib`` drops instances less visible than that fraction.
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "test",
        keypoints_file: str | Path | None = None,
        targets_only: bool = False,
        min_visib: float = 0.0,
    ):
        self.root = Path(root)
        #: The split folder read (e.g. ``test``).
        self.split = split
        if not isinstance(split, str) or not split or split in (".", "..") or "/" in split or "\\" in split:
            raise DatasetError(f"a split is a folder name inside the dataset, got {split!r}")
        if not (self.root / split).is_dir():
            raise DatasetError(f"{self.root} has no split folder '{split}'")
        #: The 3D keypoints read: the file given, the dataset's kpts3d.json, or LM-O's shipped ones.
        self.keypoints_file = kp_path = keypoints_file_of(self.root, keypoints_file or None)
        self.keypoints_3d, self.keypoint_names, keypoints_dataset = read_keypoints_file(kp_path)
        #: A LINEMOD dataset (:func:`is_linemod`): LINEMOD's object names, LM-O's symmetries.
        self.linemod = is_linemod(self.root, keypoints_dataset)
        #: Diameters and symmetries (``models_info.json``), read once.
        self.models_info = read_models_info(self.root)
        self.symmetries = self.models_info.symmetries
        targets = None
        if targets_only and (self.root / "test_targets_bop19.json").exists():
            targets = {
                (t["scene_id"], t["im_id"], t["obj_id"])
                for t in read_json(self.root / "test_targets_bop19.json")
            }
        self.instances: list[BopInstance] = []
        for scene_dir in scene_folders(self.root / split):
            self.instances += self._read_scene(scene_dir, targets, min_visib)
        if not self.instances:
            raise DatasetError(f"no annotated instances with keypoints in {self.root / split}")
        self.object_ids = sorted({i.obj_id for i in self.instances})

    def _read_scene(self, scene_dir: Path, targets, min_visib: float) -> list[BopInstance]:
        """The join: the scene's annotated instances (:func:`read_scene`) of objects with 3D
        keypoints, kept when BOP would score them (targets, visibility)."""
        out = []
        for frame in read_scene(scene_dir):
            for gt in frame.gts:
                if gt.obj_id not in self.keypoints_3d:
                    continue
                if targets is not None and (frame.scene_id, frame.im_id, gt.obj_id) not in targets:
                    continue
                if gt.visib_fract < min_visib or min(gt.bbox_visib[2:]) <= 0:
                    continue
                out.append(
                    BopInstance(
                        scene_id=frame.scene_id, im_id=frame.im_id, gt_index=gt.index, obj_id=gt.obj_id,
                        image_path=frame.image_path, K=frame.K, R=gt.R, t=gt.t, bbox_obj=gt.bbox_obj,
                        bbox_visib=gt.bbox_visib, visib_fract=gt.visib_fract,
                    )
                )  # fmt: skip
        return out

    @staticmethod
    def _image_path(scene_dir: Path, im_id: int) -> Path:
        return image_path(scene_dir, im_id)

    def object_name(self, obj_id: int) -> str:
        """LINEMOD's names on a LINEMOD dataset, else ``obj_NNNNNN``."""
        if self.linemod and obj_id in LINEMOD_NAMES:
            return LINEMOD_NAMES[obj_id]
        return f"obj_{obj_id:06d}"

    def is_symmetric(self, obj_id: int) -> bool:
        """Scored with ADD-S: symmetric by ``models_info.json``, or one of LM-O's symmetric
        objects on a LINEMOD dataset whose ``models_info.json`` does not say."""
        return obj_id in self.models_info.symmetric or (self.linemod and obj_id in LMO_SYMMETRIC)

    def keypoints_2d(self, inst: BopInstance) -> np.ndarray:
        """The object's 3D keypoints projected with the ground-truth pose and K (p,2), pixels.

        For an object with discrete symmetries, the canonical symmetric copy of the keypoints
        (:func:`semkp_rs.symmetry.canonical_keypoints`), so that identical views get one label.
        """
        points = canonical_keypoints(
            self.keypoints_3d[inst.obj_id], inst.R, inst.t, self.symmetries.get(inst.obj_id, [])
        )
        return project(points, inst.R, inst.t, inst.K)

    def keypoints_2d_copies(self, inst: BopInstance) -> list[np.ndarray]:
        """The projected keypoints of the annotated pose and of each symmetric copy (p,2 each).

        A prediction for a symmetric object is right if it matches any of them: score keypoints
        against the nearest copy (:func:`nearest_copy`).
        """
        pts = self.keypoints_3d[inst.obj_id]
        copies = [pts] + [pts @ Rk.T + tk for Rk, tk in self.symmetries.get(inst.obj_id, [])]
        return [project(c, inst.R, inst.t, inst.K) for c in copies]

    @staticmethod
    def load_rgb(path: Path) -> np.ndarray:
        """An image file as H×W×3 uint8 RGB (:class:`InvalidImageError` naming a missing or bad one)."""
        return read_image(path, color="rgb")

    def split_by_image_id(self, val_fraction: float) -> tuple[list[BopInstance], list[BopInstance]]:
        """Train/validation split holding out the last ``val_fraction`` of each scene's image ids.

        A contiguous range, since neighbouring frames of a video are near duplicates.
        """
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must lie in [0, 1), got {val_fraction}")
        train, val = [], []
        for scene_id in sorted({i.scene_id for i in self.instances}):
            ids = sorted({i.im_id for i in self.instances if i.scene_id == scene_id})
            n_val = int(round(val_fraction * len(ids)))
            first_val = ids[len(ids) - n_val] if n_val else None
            for inst in (i for i in self.instances if i.scene_id == scene_id):
                (val if first_val is not None and inst.im_id >= first_val else train).append(inst)
        return train, val
