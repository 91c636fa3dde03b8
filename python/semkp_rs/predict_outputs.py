"""What ``semkp predict`` and ``semkp predict-class`` leave behind: the poses drawn (every object's
mesh, or its model's 3D box and axes, under its pose), a short table on the terminal and a JSON
file, in an output folder that never mixes two runs of the same image.

**The output folder rule** (as ``semkp evaluate``'s): a run's files are named after the image
(``<stem>.json``, ``<stem>_poses.png``, ``<stem>_<k>_<object>.png``; ``predict-class``:
``<stem>_<class>.json`` / ``.png``); the JSON lists them (``files``). A rerun for the same image
first removes the files the earlier run's JSON lists, then writes its own, each atomically; a JSON
of that name that semkp did not write is refused, never overwritten. Other images' files stay.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from semkp_rs._core import SemkpError
from semkp_rs.errors import DatasetError, UnknownObjectError
from semkp_rs.files import asset_path, write_atomically

#: The ``command`` field of the JSON files, how a rerun recognises a folder's files as ours.
PREDICT_COMMAND = "semkp predict"
CLASS_COMMAND = "semkp predict-class"


class OutputFolderError(SemkpError):
    """An output folder holds a file of the name a run would write that semkp did not write."""


def shipped_mesh_dir() -> Path:
    """The LM-O meshes shipped with the package (``models_eval``, BOP's ``obj_NNNNNN.ply``)."""
    return asset_path("lmo_sample", "models_eval")


# --- meshes -----------------------------------------------------------------------------------


def _object_id(text: str, names: dict[int, str]) -> int | None:
    """The object id that ``text`` (a number or a name) names, or None if it names none."""
    if text.strip().isdecimal():
        return int(text)
    by_name = {n: o for o, n in names.items()}
    return by_name.get(text.strip())


def resolve_meshes(
    specs: list[str] | None, names: dict[int, str], given_ids: list[int] | None, shipped: bool
) -> dict[int, Path]:
    """The mesh file of each object that ``--mesh`` names (``names``: object id → name).

    Each spec is a folder of BOP meshes (``obj_NNNNNN.ply``, any object found there), ``ID=FILE``
    or ``NAME=FILE`` (one object's), or a plain ``FILE`` when the ``--object``s name one object
    (``given_ids``). Without specs, ``shipped`` (the LM-O objects): the package's LM-O meshes."""
    files: dict[int, Path] = {}
    if not specs:
        if shipped:
            for o in names:
                f = shipped_mesh_dir() / f"obj_{o:06d}.ply"
                if f.is_file():
                    files[o] = f
        return files
    for spec in specs:
        obj, path = None, spec
        head, sep, tail = spec.partition("=")
        if sep and _object_id(head, names) is not None:
            obj, path = _object_id(head, names), tail
        elif sep and not Path(spec).exists():
            known = ", ".join(f"{o} ({n})" for o, n in sorted(names.items()))
            raise UnknownObjectError(f"--mesh {spec}: no object {head!r} (known: {known})")
        path = Path(path)
        if obj is None and path.is_dir():
            found = {o: path / f"obj_{o:06d}.ply" for o in names if (path / f"obj_{o:06d}.ply").is_file()}
            if not found:
                raise DatasetError(f"--mesh {path}: a folder with no obj_NNNNNN.ply of these objects")
            files.update(found)
            continue
        if not path.is_file():
            raise DatasetError(f"--mesh: no such mesh file or folder: {path}")
        if obj is None:
            ids = sorted(set(given_ids or []))
            if len(ids) != 1:
                raise UnknownObjectError(
                    f"--mesh {path}: say which object it is, e.g. --mesh 8={path} (or give a folder "
                    "of obj_NNNNNN.ply)"
                )
            obj = ids[0]
        if obj not in names:
            known = ", ".join(f"{o} ({n})" for o, n in sorted(names.items()))
            raise UnknownObjectError(f"--mesh {spec}: no object {obj} (known: {known})")
        files[obj] = path
    return files


def load_meshes(files: dict[int, Path]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Vertices and faces of each object's mesh file (a malformed file: :class:`DatasetError`)."""
    from semkp_rs.mesh import read_ply

    return {o: read_ply(f) for o, f in files.items()}


# --- the drawn poses --------------------------------------------------------------------------


def drawing_camera(pose, K) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(R, t, K)`` that draw an :class:`~semkp_rs.poses.ObjectPose`: its camera pose with
    ``K``; without K, its weak-perspective pose drawn orthographically. None for a failed fit."""
    from semkp_rs.viz import orthographic_camera

    if pose.pose is None:
        return None
    if K is not None:
        cam = pose.camera_pose(K)
        return cam.R, cam.t, np.asarray(K, float)
    return orthographic_camera(pose.pose.R, pose.scale, pose.translation_2d)


def draw_pose(image, pose, mesh, keypoints_3d, K, colour, thickness: int = 2) -> np.ndarray:
    """``image`` with one object's pose drawn: its mesh (silhouette and outline) or, without one,
    the box of its 3D keypoints and its axes. A failed fit draws nothing."""
    from semkp_rs.viz import draw_box3d, draw_mesh

    cam = drawing_camera(pose, K)
    if cam is None:
        return image
    if mesh is not None:
        return draw_mesh(image, *mesh, *cam, colour=colour, thickness=thickness)
    return draw_box3d(image, keypoints_3d, *cam, colour=colour)


# --- the table --------------------------------------------------------------------------------


def axis_angle(R) -> tuple[float, np.ndarray]:
    """The rotation's angle (degrees) and unit axis."""
    rvec = cv2.Rodrigues(np.asarray(R, float))[0].ravel()
    angle = float(np.linalg.norm(rvec))
    axis = rvec / angle if angle > 1e-12 else np.array([0.0, 0.0, 1.0])
    return math.degrees(angle), axis


def _box_text(box) -> str:
    return ",".join(f"{v:.0f}" for v in np.asarray(box, float))


def pose_table(rows: list[dict], metric: bool, units: str) -> list[str]:
    """The lines of the terminal table of :func:`record` rows: object, box, the detector's box
    score and the pose score, status, the rotation as an angle about an axis, and ``t``
    (``metric``: K was given, else "needs --K")."""

    def number(v) -> str:
        return "—" if v is None else f"{v:.2f}"

    head = f"{'object':<16}{'box x,y,w,h':<18}{'box':>5}{'pose':>6}  {'status':<15}"
    head += f"{'R (angle about axis)':<35}t ({units})"
    lines = [head]
    for r in rows:
        if r["R"] is None:
            rot, t = "—", "—"
        else:
            deg, axis = axis_angle(r["R"])
            rot = f"{deg:5.1f}° about ({axis[0]:+.2f},{axis[1]:+.2f},{axis[2]:+.2f})"
            t = "needs --K" if not metric else "(" + ", ".join(f"{v:.1f}" for v in r["t"]) + ")"
        name = f"{r['object']} {r['name']}"
        scores = f"{number(r['box_score']):>5}{number(r['pose_score']):>6}"
        lines.append(f"{name:<16}{_box_text(r['box']):<18}{scores}  {r['status']:<15}{rot:<35}{t}")
    for r in rows:
        if r["failure"]:
            lines.append(f"{r['object']} {r['name']}: fit failed ({r['failure']})")
    return lines


# --- JSON -------------------------------------------------------------------------------------


def finite_or_null(value):
    """``value`` with every non-finite float (inf, NaN) replaced by None: strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_null(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_null(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite_or_null(value.tolist())
    if isinstance(value, np.generic):
        return finite_or_null(value.item())
    return value


def dumps(data) -> str:
    """Strict JSON (never ``Infinity`` or ``NaN``: those become null)."""
    return json.dumps(finite_or_null(data), indent=2, allow_nan=False)


# --- the output folder ------------------------------------------------------------------------


@dataclass
class RunFiles:
    """The files one run writes into ``out`` for one image, the JSON (the run's list) first."""

    out: Path
    json_name: str
    command: str
    image: str | None = None  # the image this run is for: another image of the same stem is refused

    def previous(self) -> list[str] | None:
        """The files the earlier run for this image wrote (its JSON's list, the JSON included);
        None when there was none; :class:`OutputFolderError` when the JSON is not ours."""
        path = self.out / self.json_name
        if not path.exists():
            return None
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            data = None
        ours = isinstance(data, dict) and (
            data.get("command") == self.command
            # Written before files were listed: predict's own keys.
            or (self.command == PREDICT_COMMAND and {"image", "K", "objects"} <= set(data))
        )
        if not ours:
            raise OutputFolderError(
                f"{path} exists and was not written by {self.command}: give another --out"
            )
        theirs = data.get("image")
        if self.image is not None and isinstance(theirs, str) and Path(theirs).name != Path(self.image).name:
            raise OutputFolderError(
                f"{path} holds the outputs of {Path(theirs).name}, whose name has this image's stem: "
                "give another --out"
            )
        listed = data.get("files")
        stem = Path(self.json_name).stem
        if not isinstance(listed, list):  # an older run: its files by their patterns
            pattern = re.compile(rf"{re.escape(stem)}_(boxes|poses|\d+_\d+)\.png")
            listed = [f.name for f in self.out.iterdir() if pattern.fullmatch(f.name)]
        # Only plain names of this image's files, never a path elsewhere.
        safe = [n for n in listed if isinstance(n, str) and Path(n).name == n and n.startswith(stem)]
        return [*safe, self.json_name]

    def remove_previous(self) -> list[str]:
        """Remove the earlier run's files for this image; the names removed."""
        removed = []
        for name in self.previous() or []:
            f = self.out / name
            if f.is_file():
                f.unlink()
                removed.append(name)
        return removed

    def write(self, data: dict, images: dict[str, np.ndarray]) -> list[str]:
        """Remove the earlier run's files, write the JSON (listing ``images``) and the PNGs, each
        atomically; the names written, the JSON first."""
        from semkp_rs.viz import save_png

        self.out.mkdir(parents=True, exist_ok=True)
        self.previous()  # refuse a foreign JSON before removing anything
        self.remove_previous()
        names = list(images)
        text = dumps({"command": self.command, **data, "files": names})
        write_atomically(self.out / self.json_name, lambda f: f.write(text + "\n"))
        for name, rgb in images.items():
            save_png(self.out / name, rgb)
        return [self.json_name, *names]


# --- class shapes -----------------------------------------------------------------------------


def class_shape_points(model, pose) -> np.ndarray:
    """The fitted class shape ``S(c) = B0 + Σ cᵢ Bᵢ`` (p, 3) of a :class:`ClassPose`."""
    return np.asarray(model.shape(pose.coeffs), float)


def draw_class_shape(image, model, pose, K, colour) -> np.ndarray:
    """``image`` with the fitted class shape drawn under the pose: its keypoints joined into a
    skeleton (each to its two nearest in 3D) and the box around them (grey). Weak perspective
    (no K) is drawn orthographically."""
    from semkp_rs.viz import draw_box3d, draw_wireframe, knn_edges, orthographic_camera

    shape = class_shape_points(model, pose)
    if pose.method == "fp" and K is not None:
        cam = (pose.R, pose.t, np.asarray(K, float))
    else:
        cam = orthographic_camera(pose.R, pose.scale, pose.translation_2d)
    out = draw_box3d(image, shape, *cam, colour=(200, 200, 200), axes=False)
    return draw_wireframe(out, shape, knn_edges(shape), *cam, colour=colour)


__all__ = [
    "CLASS_COMMAND",
    "OutputFolderError",
    "PREDICT_COMMAND",
    "RunFiles",
    "axis_angle",
    "draw_class_shape",
    "draw_pose",
    "dumps",
    "finite_or_null",
    "load_meshes",
    "pose_table",
    "resolve_meshes",
    "shipped_mesh_dir",
]
