"""The frames of a batch job: :class:`ImageTask`, one per image of a folder, a glob, a file list
(:func:`image_tasks`) or a BOP dataset's split (:func:`dataset_tasks`), and the digest that
knows an image by its content (:func:`image_digest`)."""

from __future__ import annotations

import glob as globbing
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semkp_rs._core import InvalidParameterError
from semkp_rs.datasets.bop import find_split
from semkp_rs.datasets.bop_scenes import read_scene, scene_folders
from semkp_rs.errors import DatasetError, InvalidImageError
from semkp_rs.files import read_image_bytes

#: Image files a folder contributes (lower-case suffixes). A BOP scene's own, fewer and in the
#: order they are tried, are :data:`~semkp_rs.datasets.bop_scenes.BOP_IMAGE_SUFFIXES`.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


@dataclass(frozen=True)
class ImageTask:
    """One image of a job: ``key`` orders and identifies it (unique in the job); ``K`` (3×3, as a
    nested list so the task pickles and prints plainly) when known; BOP ids when it is a
    dataset's frame, else ``scene_id`` 0 and ``im_id`` its place in the job."""

    key: str
    path: str
    scene_id: int
    im_id: int
    K: list | None = None


def image_tasks(sources: list[str], K: np.ndarray | None = None) -> list[ImageTask]:
    """The images of folders (their image files, not recursive), globs and files, sorted by path,
    each once; a source that names nothing is an :class:`InvalidParameterError`. Their ``im_id``
    is the file name's number when every name is a distinct number (``000750.png``: BOP's
    naming), else the image's place in the job."""
    paths: set[Path] = set()
    for s in sources:
        p = Path(s)
        if p.is_dir():
            found = [q for q in p.iterdir() if _listed(q) and q.suffix.lower() in IMAGE_SUFFIXES]
        elif any(c in s for c in "*?["):
            found = [Path(q) for q in globbing.glob(s) if _listed(Path(q))]
        else:
            found = [p]  # a file (a missing one is that image's error, reported in its record)
        if not found:
            raise InvalidParameterError(f"{s}: no images there")
        # Absolute but as named: a symbolic link is its own image (its name gives the id; two
        # links to one file are two images; a broken one is an image whose record says so).
        paths.update(Path(os.path.abspath(q)) for q in found)
    k = None if K is None else np.asarray(K, float).tolist()
    ordered = sorted(paths)
    stems = [p.stem for p in ordered]
    numbered = all(s.isdecimal() for s in stems) and len({int(s) for s in stems}) == len(stems)
    ids = [int(s) for s in stems] if numbered else list(range(len(ordered)))
    return [ImageTask(f"{i:08d}", str(p), 0, im_id, k) for i, (p, im_id) in enumerate(zip(ordered, ids))]


def _listed(q: Path) -> bool:
    """Whether a folder's or a glob's entry is an image of the job: a file, or a symbolic link
    (a broken one too: its record reports it), never a folder."""
    return q.is_symlink() and not q.is_dir() or q.is_file()


def image_digest(path: str | Path) -> str | None:
    """The SHA-256 of an image file's bytes (a job knows its images by content), None when it
    cannot be read as a regular file (its record then holds the error)."""
    try:
        return hashlib.sha256(read_image_bytes(path)).hexdigest()
    except InvalidImageError:
        return None


def dataset_tasks(root: str | Path, split: str | None, image_ids: tuple[int, int] | None) -> list[ImageTask]:
    """A BOP dataset's frames (every scene of the split, ids in ``image_ids`` when given) with
    their cameras."""
    root = Path(root).resolve()  # workers elsewhere (Ray actors) read the frames by this path
    split_dir = root / (split or find_split(root))
    tasks = []
    for scene in scene_folders(split_dir):
        # A frame without its image is that frame's error record, not the job's end.
        for f in read_scene(scene, with_info=False, image_ids=image_ids, missing_images_ok=True):
            key = f"{f.scene_id:06d}_{f.im_id:06d}"
            tasks.append(ImageTask(key, str(f.image_path), f.scene_id, f.im_id, np.asarray(f.K).tolist()))
    if not tasks:
        raise DatasetError(f"{split_dir}: no frames" + (f" with ids in {image_ids}" if image_ids else ""))
    return tasks


__all__ = ["IMAGE_SUFFIXES", "ImageTask", "dataset_tasks", "image_digest", "image_tasks"]
