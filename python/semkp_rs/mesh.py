"""Triangle meshes from PLY (BOP's ``models/`` and ``models_eval/``), OFF and OBJ files.

One loader, :func:`load_mesh`, picks the reader by suffix and returns a :class:`Mesh`: vertices,
triangles, and the appearance the file carries (per-vertex colours, or texture coordinates and a
texture image). Polygons with more than three corners are fanned into triangles. Every malformed
file raises :class:`DatasetError` naming the file and the problem.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from semkp_rs.errors import DatasetError, InvalidImageError
from semkp_rs.files import read_image

_PLY_TYPES = {
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8", "uchar": "u1", "uint8": "u1",
    "char": "i1", "int8": "i1", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
}  # fmt: skip


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in its file's units (BOP models: mm).

    ``colors`` (n,3) float32 in [0, 1] per vertex, or ``None``; ``uvs`` (n,2) texture coordinates
    (OpenGL convention, v up) with ``texture`` an H×W×3 uint8 RGB image, or both ``None``.
    """

    vertices: np.ndarray  # (n,3) float64
    faces: np.ndarray  # (m,3) int64
    colors: np.ndarray | None = None
    uvs: np.ndarray | None = None
    texture: np.ndarray | None = None

    def vertex_normals(self) -> np.ndarray:
        """Area-weighted unit vertex normals (n,3), outward for counter-clockwise faces."""
        v = self.vertices
        f = self.faces
        face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        n = np.zeros_like(v)
        for k in range(3):
            np.add.at(n, f[:, k], face_n)
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def load_mesh(path: str | Path) -> Mesh:
    """The mesh of a ``.ply``, ``.off`` or ``.obj`` file (an OBJ's ``map_Kd`` texture included)."""
    path = Path(path)
    readers = {".ply": _read_ply_mesh, ".off": _read_off, ".obj": _read_obj}
    reader = readers.get(path.suffix.lower())
    if reader is None:
        raise DatasetError(f"{path}: unsupported mesh format (use .ply, .off or .obj)")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise DatasetError(f"cannot read mesh {path}: {e.strerror or e}") from None
    try:
        mesh = reader(path, data)
    except DatasetError:
        raise
    except (ValueError, KeyError, IndexError, TypeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: malformed {path.suffix[1:].upper()} ({e})") from None
    return _checked(path, mesh)


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n,3) and triangles (m,3) of a mesh file (kept for metrics and overlays)."""
    mesh = load_mesh(path)
    return mesh.vertices, mesh.faces


def _checked(path: Path, mesh: Mesh) -> Mesh:
    v, f = mesh.vertices, mesh.faces
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise DatasetError(f"{path}: a mesh needs at least 3 vertices, got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 1:
        raise DatasetError(f"{path}: a mesh needs at least one triangle")
    if not np.all(np.isfinite(v)):
        raise DatasetError(f"{path}: non-finite vertex coordinates")
    bad = f[(f < 0) | (f >= len(v))]
    if len(bad):
        raise DatasetError(f"{path}: a face refers to vertex {int(bad[0])}, but there are {len(v)} (0-based)")
    return mesh


def _fan(polygons: list[list[int]]) -> np.ndarray:
    """Triangles of convex polygons, fanned from their first corner."""
    tris = [(p[0], p[i], p[i + 1]) for p in polygons for i in range(1, len(p) - 1)]
    if not tris:
        raise DatasetError("no faces with three or more corners")
    return np.asarray(tris, dtype=np.int64)


def _colors(arr, names: list[str]) -> np.ndarray | None:
    keys = [next((k for k in (c, c[0]) if k in names), None) for c in ("red", "green", "blue")]
    if None in keys:
        return None
    rgb = np.stack([np.asarray(arr[k], dtype=np.float32) for k in keys], axis=1)
    return rgb / 255.0 if rgb.max() > 1.0 else rgb


def _read_ply_mesh(path: Path, data: bytes) -> Mesh:
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise DatasetError(f"{path} is not a PLY file")
    header = data[:end].decode("ascii", "replace").splitlines()
    body = data[data.index(b"\n", end) + 1 :]
    fmt = next((ln.split()[1] for ln in header if ln.startswith("format")), "")
    elements, current = [], None
    for ln in header:
        parts = ln.split()
        if parts[:1] == ["element"]:
            current = {"name": parts[1], "count": int(parts[2]), "props": []}
            elements.append(current)
        elif parts[:1] == ["property"] and current is not None:
            current["props"].append(parts[1:])
    verts = colors = uvs = None
    faces: list[list[int]] | np.ndarray | None = None
    if fmt == "ascii":
        rows = body.decode("ascii").split("\n")
        pos = 0
        for el in elements:
            lines = rows[pos : pos + el["count"]]
            pos += el["count"]
            if el["name"] == "vertex":
                names = [p[-1] for p in el["props"]]
                arr = np.array([ln.split()[: len(names)] for ln in lines], dtype=np.float64)
                cols = {n: arr[:, i] for i, n in enumerate(names)}
                verts = arr[:, [names.index(c) for c in "xyz"]]
                colors = _colors(cols, names)
                uvs = _uvs(cols, names)
            elif el["name"] == "face":
                faces = [[int(x) for x in ln.split()[1 : 1 + int(ln.split()[0])]] for ln in lines]
    elif fmt in ("binary_little_endian", "binary_big_endian"):
        order = "<" if fmt == "binary_little_endian" else ">"
        off = 0
        for el in elements:
            if el["name"] == "face" and el["props"] and el["props"][0][0] == "list":
                _, count_t, index_t = el["props"][0][:3]
                if len(el["props"]) != 1:
                    raise DatasetError(f"{path}: face elements with extra properties are not supported")
                dt = np.dtype([("n", order + _PLY_TYPES[count_t]), ("i", order + _PLY_TYPES[index_t], 3)])
                arr = np.frombuffer(body, dt, el["count"], off)
                if el["count"] and np.any(arr["n"] != 3):
                    raise DatasetError(f"{path}: binary PLY with non-triangle faces is not supported")
                off += dt.itemsize * el["count"]
                faces = arr["i"].astype(np.int64)
            else:
                if any(p[0] == "list" for p in el["props"]):
                    raise DatasetError(f"{path}: list property in element '{el['name']}' is not supported")
                dt = np.dtype([(p[-1], order + _PLY_TYPES[p[0]]) for p in el["props"]])
                arr = np.frombuffer(body, dt, el["count"], off)
                off += dt.itemsize * el["count"]
                if el["name"] == "vertex":
                    names = list(dt.names)
                    verts = np.stack([arr[c].astype(np.float64) for c in "xyz"], axis=1)
                    colors = _colors(arr, names)
                    uvs = _uvs(arr, names)
    else:
        raise DatasetError(f"{path}: unsupported PLY format '{fmt}'")
    if verts is None or faces is None:
        raise DatasetError(f"{path}: PLY without vertices or faces")
    tri = faces if isinstance(faces, np.ndarray) else _fan(faces)
    texture = None
    tex_names = [ln.split(None, 2)[2] for ln in header if ln.startswith("comment TextureFile")]
    if uvs is not None and tex_names:  # BOP's textured models name their image this way
        texture = _read_texture(path, path.parent / tex_names[0].strip())
    return Mesh(verts, tri, colors, uvs if texture is not None else None, texture)


def _read_texture(mesh_path: Path, tex_path: Path) -> np.ndarray:
    try:
        return read_image(tex_path, color="rgb")
    except InvalidImageError as e:  # a mesh's file: a dataset error, naming the mesh and the image
        raise DatasetError(f"{mesh_path}: cannot read texture: {e}") from None


def _uvs(cols, names: list[str]) -> np.ndarray | None:
    for u, v in (("texture_u", "texture_v"), ("u", "v"), ("s", "t")):
        if u in names and v in names:
            return np.stack([np.asarray(cols[u], np.float32), np.asarray(cols[v], np.float32)], axis=1)
    return None


def _read_off(path: Path, data: bytes) -> Mesh:
    tokens_lines = [ln.split("#")[0].split() for ln in data.decode("ascii").splitlines()]
    tokens_lines = [t for t in tokens_lines if t]
    if not tokens_lines or not tokens_lines[0][0].endswith("OFF"):
        raise DatasetError(f"{path} is not an OFF file")
    head = tokens_lines[0]
    # "OFF" alone, then "nv nf ne" on the next line; or "OFF nv nf ne" on one line
    counts, first_row = (head[1:], 1) if len(head) > 1 else (tokens_lines[1], 2)
    nv, nf = int(counts[0]), int(counts[1])
    rows = tokens_lines[first_row : first_row + nv + nf]
    if len(rows) < nv + nf:
        raise DatasetError(f"{path}: OFF file is truncated ({len(rows)} of {nv + nf} rows)")
    verts = np.array([r[:3] for r in rows[:nv]], dtype=np.float64)
    polys = [[int(x) for x in r[1 : 1 + int(r[0])]] for r in rows[nv:]]
    return Mesh(verts, _fan(polys))


def _read_obj(path: Path, data: bytes) -> Mesh:
    """OBJ with optional ``vt`` and one ``map_Kd`` texture; corners are split per (v, vt) pair."""
    positions, texcoords, corners, mtllibs = [], [], [], []
    for ln in data.decode("utf-8", "replace").splitlines():
        parts = ln.split()
        if not parts:
            continue
        if parts[0] == "v":
            positions.append([float(x) for x in parts[1:4]])
        elif parts[0] == "vt":
            texcoords.append([float(x) for x in parts[1:3]])
        elif parts[0] == "f":
            face = []
            for c in parts[1:]:
                idx = c.split("/")
                vi = int(idx[0])
                ti = int(idx[1]) if len(idx) > 1 and idx[1] else 0
                vi = vi - 1 if vi > 0 else len(positions) + vi
                ti = ti - 1 if ti > 0 else (len(texcoords) + ti if ti < 0 else -1)
                face.append((vi, ti))
            corners.append(face)
        elif parts[0] == "mtllib":
            mtllibs.append(" ".join(parts[1:]))
    verts = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    textured = bool(texcoords) and all(ti >= 0 for f in corners for _, ti in f)
    texture = _obj_texture(path, mtllibs) if textured else None
    if texture is None:
        return Mesh(verts, _fan([[vi for vi, _ in f] for f in corners]))
    keys: dict[tuple[int, int], int] = {}
    polys = [[keys.setdefault(c, len(keys)) for c in f] for f in corners]
    pairs = np.asarray(list(keys), dtype=np.int64)
    uv = np.asarray(texcoords, dtype=np.float32)[pairs[:, 1]]
    return Mesh(verts[pairs[:, 0]], _fan(polys), None, uv, texture)


def _obj_texture(path: Path, mtllibs: list[str]) -> np.ndarray | None:
    for lib in mtllibs:
        mtl = path.parent / lib
        if not mtl.exists():
            raise DatasetError(f"{path}: material library {mtl} is missing")
        for ln in mtl.read_text(errors="replace").splitlines():
            parts = ln.split()
            if parts[:1] == ["map_Kd"]:
                return _read_texture(path, mtl.parent / parts[-1])  # relative to the material file
    return None
