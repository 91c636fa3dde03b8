"""Triangle meshes from PLY files (BOP's ``models/`` and ``models_eval/``), for metrics and overlays."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from semkp_rs.errors import DatasetError

_PLY_TYPES = {
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8", "uchar": "u1", "uint8": "u1",
    "char": "i1", "int8": "i1", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
}  # fmt: skip


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (n,3) and triangles (m,3) of a PLY mesh (ASCII or binary little-endian)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise DatasetError(f"cannot read mesh {path}: {e}") from None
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
    types = _PLY_TYPES
    verts = faces = None
    try:
        if fmt == "ascii":
            rows = body.decode("ascii").split("\n")
            pos = 0
            for el in elements:
                lines = rows[pos : pos + el["count"]]
                pos += el["count"]
                if el["name"] == "vertex":
                    names = [p[-1] for p in el["props"]]
                    arr = np.array([ln.split() for ln in lines], dtype=np.float64)
                    verts = arr[:, [names.index(c) for c in "xyz"]]
                elif el["name"] == "face":
                    faces = np.array([ln.split()[1:4] for ln in lines], dtype=np.int64)
        elif fmt == "binary_little_endian":
            off = 0
            for el in elements:
                if el["name"] == "vertex":
                    dt = np.dtype([(p[-1], "<" + types[p[0]]) for p in el["props"]])
                    arr = np.frombuffer(body, dt, el["count"], off)
                    off += dt.itemsize * el["count"]
                    verts = np.stack([arr[c].astype(np.float64) for c in "xyz"], axis=1)
                elif el["name"] == "face":
                    _, count_t, index_t = el["props"][0][:3]
                    dt = np.dtype([("n", "<" + types[count_t]), ("i", "<" + types[index_t], 3)])
                    arr = np.frombuffer(body, dt, el["count"], off)
                    off += dt.itemsize * el["count"]
                    faces = arr["i"].astype(np.int64)
        else:
            raise DatasetError(f"{path}: unsupported PLY format '{fmt}'")
    except (ValueError, KeyError, IndexError) as e:
        raise DatasetError(f"{path}: malformed PLY ({e})") from None
    if verts is None or faces is None:
        raise DatasetError(f"{path}: PLY without vertices or faces")
    return verts, faces
