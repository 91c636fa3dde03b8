"""Surface keypoints: points spread over an object's mesh by farthest-point sampling, added to a
keypoint file as named keypoints of the object beside its semantic ones (``semkp
surface-keypoints``).

More keypoints average the per-keypoint error of the network down in the fit: the true keypoints
of LM-O's poses under 3 px of noise give ADD(-S)@0.1d 0.51 with the 8–12 semantic keypoints and
0.58 / 0.67 with 16 / 32 surface ones (issue 29's measurement). The points are chosen among a
dense area-weighted sample of the surface, each the farthest from those chosen so far, starting
from the object's semantic keypoints, so they cover what the semantic ones do not.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from semkp_rs import limits
from semkp_rs._core import InvalidParameterError
from semkp_rs.datasets.bop import read_keypoints_file
from semkp_rs.errors import DatasetError
from semkp_rs.files import write_atomically
from semkp_rs.mesh import read_ply

#: Surface points drawn (area-weighted) before the farthest-point choice.
SURFACE_SAMPLES = 20000
#: The most surface keypoints per object (a network channel each).
MAX_SURFACE_KEYPOINTS = 256
#: The names the surface keypoints get: ``surface_00``, ``surface_01``, …
SURFACE_PREFIX = "surface_"


def sample_surface(verts: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` points uniform over the mesh's surface (triangles drawn by area, then a uniform
    point of each)."""
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not np.isfinite(area).all() or area.sum() <= 0:
        raise DatasetError("the mesh has no surface (every triangle is degenerate)")
    pick = rng.choice(len(tri), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1  # fold the unit square onto the triangle
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    a, b, c = tri[pick, 0], tri[pick, 1], tri[pick, 2]
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)


def farthest_points(candidates: np.ndarray, count: int, chosen: np.ndarray) -> np.ndarray:
    """``count`` of ``candidates``, each the farthest from every point chosen before it (``chosen``
    first: the points to spread away from; none: start at the candidate farthest from their
    centroid)."""
    if chosen is None or len(chosen) == 0:
        chosen = candidates[[int(np.argmax(np.linalg.norm(candidates - candidates.mean(axis=0), axis=1)))]]
        picked = [chosen[0]]
        count -= 1
    else:
        picked = []
    nearest = np.min(np.linalg.norm(candidates[:, None, :] - chosen[None, :, :], axis=2), axis=1)
    for _ in range(count):
        k = int(np.argmax(nearest))
        picked.append(candidates[k])
        nearest = np.minimum(nearest, np.linalg.norm(candidates - candidates[k], axis=1))
    return np.array(picked).reshape(-1, 3)


def surface_keypoints(mesh: str | Path, count: int, semantic: np.ndarray, seed: int = 0) -> np.ndarray:
    """``count`` surface keypoints (count, 3) of the mesh file, spread away from ``semantic``."""
    verts, faces = read_ply(mesh)
    samples = sample_surface(verts, faces, SURFACE_SAMPLES, np.random.default_rng(seed))
    return farthest_points(samples, count, semantic)


def check_count(count) -> int:
    """The surface keypoints per object: an integer in [1, :data:`MAX_SURFACE_KEYPOINTS`]."""
    if (
        isinstance(count, bool)
        or not isinstance(count, (int, np.integer))
        or not 1 <= count <= MAX_SURFACE_KEYPOINTS
    ):
        raise InvalidParameterError(
            f"count must be an integer in [1, {MAX_SURFACE_KEYPOINTS}], got {count!r}"
        )
    return int(count)


def add_surface_keypoints(
    keypoints_file: str | Path,
    models: str | Path,
    count: int,
    out: str | Path,
    objects: list[int] | None = None,
    seed: int = 0,
) -> dict[int, int]:
    """Write to ``out`` the keypoint file ``keypoints_file`` with ``count`` surface keypoints
    (``surface_00``, …) added to each object (of ``objects``; default all), from the meshes
    ``obj_<id>.ply`` of the ``models`` folder (default: every object that has one there); returns
    each object's keypoint count. An object that already has surface keypoints is refused (run it
    on the file without them)."""
    count = check_count(count)
    limits.check_seed(seed, InvalidParameterError)
    keypoints_file, models, out = Path(keypoints_file), Path(models), Path(out)
    if out.is_dir():
        raise InvalidParameterError(f"out names the keypoint file to write, and {out} is a folder")
    points, names, key = read_keypoints_file(keypoints_file)

    def mesh_of(obj_id: int) -> Path:
        return models / f"obj_{obj_id:06d}.ply"

    if objects is None:
        wanted = [o for o in sorted(points) if mesh_of(o).is_file()]
        if not wanted:
            raise DatasetError(f"{models} holds no mesh (obj_<id>.ply) of the objects of {keypoints_file}")
    else:
        wanted = sorted(set(objects))
    unknown = [o for o in wanted if o not in points]
    if unknown:
        raise DatasetError(f"{keypoints_file} has no keypoints for objects {unknown}")
    if out.resolve() == keypoints_file.resolve():
        raise InvalidParameterError("out must be a new file, not the keypoint file itself")
    table = {}
    for obj_id in sorted(points):
        entry = dict(zip(names[obj_id], points[obj_id].tolist()))
        if obj_id in wanted:
            if any(n.startswith(SURFACE_PREFIX) for n in entry):
                raise DatasetError(f"object {obj_id} already has surface keypoints in {keypoints_file}")
            mesh = mesh_of(obj_id)
            if not mesh.is_file():
                raise DatasetError(f"no mesh for object {obj_id}: {mesh}")
            extra = surface_keypoints(mesh, count, points[obj_id], seed)
            entry.update({f"{SURFACE_PREFIX}{k:02d}": p.tolist() for k, p in enumerate(extra)})
        table[str(obj_id)] = entry
    data = {key: table} if key is not None else table
    write_atomically(out, lambda f: json.dump(data, f, indent=1))
    return {int(o): len(table[str(o)]) for o in wanted}


__all__ = ["add_surface_keypoints", "farthest_points", "sample_surface", "surface_keypoints"]
