"""A generated PASCAL3D+-style CAD folder: two classes of convex solids with their corners named.

``box``: 4 cuboids of different proportions, keypoints at the 8 corners; ``wedge``: 4 triangular
prisms, keypoints at the 6 corners. +z up, front towards −y (PASCAL3D+'s convention). Written
as ``<class>/<NN>.off`` and ``pascal3d_cad_keypoints.json`` exactly as the real folder is.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np

BOX_SIZES = [(0.8, 0.5, 0.4), (1.0, 0.45, 0.5), (0.7, 0.6, 0.35), (0.9, 0.4, 0.6)]
WEDGE_SIZES = [(0.6, 0.8, 0.5), (0.7, 0.9, 0.4), (0.5, 1.0, 0.6), (0.65, 0.7, 0.45)]


def cuboid(size) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Vertices, outward-wound triangles and named corners of an axis-aligned box at the origin."""
    hx, hy, hz = np.asarray(size) / 2
    verts = np.array([[sx * hx, sy * hy, sz * hz] for sx, sy, sz in itertools.product((-1, 1), repeat=3)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    names = {}
    for k, (sx, sy, sz) in enumerate(itertools.product((-1, 1), repeat=3)):
        side = "left" if sx < 0 else "right"
        end = "front" if sy < 0 else "back"
        level = "bottom" if sz < 0 else "top"
        names[f"{end}_{level}_{side}"] = verts[k]
    return verts, faces, names


def wedge(size) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """A triangular prism along y: a ridge on top, two bottom edges."""
    hx, hy, hz = np.asarray(size) / 2
    verts = np.array(
        [[-hx, -hy, -hz], [hx, -hy, -hz], [0.0, -hy, hz], [-hx, hy, -hz], [hx, hy, -hz], [0.0, hy, hz]]
    )
    faces = np.array([(0, 2, 1), (3, 4, 5), (0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (0, 3, 5), (0, 5, 2)])
    keys = ["front_left", "front_right", "front_ridge", "back_left", "back_right", "back_ridge"]
    return verts, faces, dict(zip(keys, verts))


CAN_SIZES = [(0.3, 1.0), (0.25, 0.9), (0.35, 1.1), (0.28, 0.8)]  # radius, height
CAN_SEGMENTS = 48


def can(size) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """A closed cylinder about z (a body of revolution, as a bottle is), keypoints on its rims at
    the front (−y), left (−x) and right (+x) — where PASCAL3D+ puts a bottle's."""
    r, h = size
    a = np.arange(CAN_SEGMENTS) * 2 * np.pi / CAN_SEGMENTS - np.pi / 2  # vertex 0 at the front
    ring = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    verts = np.concatenate([np.c_[ring, np.full(len(a), -h / 2)], np.c_[ring, np.full(len(a), h / 2)],
                            [[0, 0, -h / 2], [0, 0, h / 2]]])  # fmt: skip
    n, faces = CAN_SEGMENTS, []
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, n + j), (i, n + j, n + i), (2 * n, j, i), (2 * n + 1, n + i, n + j)]
    quarter = n // 4  # vertex 0: −y (front); a quarter turn on: +x (right); three quarters: −x
    names = {}
    for level, base in (("bottom", 0), ("top", n)):
        names[f"{level}_front"] = verts[base]
        names[f"{level}_right"] = verts[base + quarter]
        names[f"{level}_left"] = verts[base + 3 * quarter]
    return verts, np.array(faces), names


def write_off(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    lines = ["OFF", f"{len(verts)} {len(faces)} 0"]
    lines += [" ".join(f"{v:.6f}" for v in p) for p in verts]
    lines += ["3 " + " ".join(str(int(i)) for i in f) for f in faces]
    path.write_text("\n".join(lines) + "\n")


def write_cad_fixture(root: Path, with_can: bool = False) -> Path:
    """Write the two classes (and with ``with_can`` a third, ``can``: bodies of revolution) under
    ``root``; returns ``root``."""
    keypoints: dict = {}
    classes = [("box", cuboid, BOX_SIZES), ("wedge", wedge, WEDGE_SIZES)]
    for cls, maker, sizes in classes + ([("can", can, CAN_SIZES)] if with_can else []):
        (root / cls).mkdir(parents=True, exist_ok=True)
        keypoints[cls] = {}
        for k, size in enumerate(sizes):
            verts, faces, names = maker(size)
            write_off(root / cls / f"{k + 1:02d}.off", verts, faces)
            keypoints[cls][f"{k + 1:02d}"] = {n: p.tolist() for n, p in names.items()}
    (root / "pascal3d_cad_keypoints.json").write_text(json.dumps(keypoints))
    return root
