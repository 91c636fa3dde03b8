"""Rotationally symmetric classes (a bottle), found from their CAD models' geometry.

A body of revolution about its vertical axis looks the same from every azimuth, so an image
cannot carry its azimuth, and the keypoints that PASCAL3D+ fixes on the model (a bottle's
``body_left`` at −x) name different image points for identical-looking views. Three things
follow, each here:

- **finding** the symmetry: :func:`revolution_asymmetry` turns a mesh's surface samples about the
  vertical axis through its centre and measures how far the turned surface lies from the original
  (a share of the mesh's radius); a class is symmetric when most of its CAD models are
  (:func:`class_is_revolution`);
- **labels an image shows**: :func:`viewer_relative_keypoints` turns the keypoints about the axis
  so that the model's front (−y) faces the camera — "body" is the point nearest the viewer,
  ``body_left`` and ``body_right`` the silhouette's sides — which is a function of the image;
- **scoring**: :func:`revolution_rotation_error_deg`, the error of the axis's direction, which is
  the smallest geodesic error over the symmetric copies (what BOP does for a symmetric object).
"""

from __future__ import annotations

import math

import numpy as np

#: PASCAL3D+'s CAD models stand with +z up: the axis a body of revolution turns about.
VERTICAL_AXIS = 2
#: The front direction of PASCAL3D+'s models (azimuth 0 looks at it), in the horizontal plane.
FRONT = np.array([0.0, -1.0])
#: Turns (degrees) under which a body of revolution must map onto itself: generic angles, so a
#: shape with only a 2-, 3- or 4-fold symmetry (a box, a sofa) fails at least one.
TEST_TURNS_DEG = (37.0, 90.0, 143.0, 180.0, 251.0)
#: Largest :func:`revolution_asymmetry` of a body of revolution. Measured: PASCAL3D+'s bottles
#: −0.001…0.015 (one 0.050), a 48-sided cylinder 0.011, a square-footprint box (4-fold) 0.056,
#: every other PASCAL3D+ model 0.069 or more but one round table (0.002).
REVOLUTION_TOLERANCE = 0.03
#: Surface samples per mesh for the test (area-weighted, fixed seed: a deterministic answer).
SURFACE_SAMPLES = 1000


def surface_samples(
    vertices: np.ndarray, faces: np.ndarray, n: int = SURFACE_SAMPLES, seed: int = 0
) -> np.ndarray:
    """``n`` points spread over the mesh's surface by area (``seed`` fixed: deterministic)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if not area.sum() > 0:
        return v[: min(len(v), n)]
    rng = np.random.default_rng(seed)
    tri = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    return (1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri]


def turn_about_axis(points: np.ndarray, angle_rad: float, centre: np.ndarray) -> np.ndarray:
    """``points`` turned by ``angle_rad`` about the vertical axis through ``centre`` (x, y)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    out = np.array(points, dtype=np.float64, copy=True)
    x, y = out[:, 0] - centre[0], out[:, 1] - centre[1]
    out[:, 0] = centre[0] + c * x - s * y
    out[:, 1] = centre[1] + s * x + c * y
    return out


def _mean_nearest(a: np.ndarray, b: np.ndarray, chunk: int = 500) -> float:
    """Mean distance from each point of ``a`` to its nearest point of ``b``."""
    best = [
        np.sqrt(((a[i : i + chunk, None, :] - b[None]) ** 2).sum(-1)).min(1) for i in range(0, len(a), chunk)
    ]
    return float(np.concatenate(best).mean())


def _turn_gaps(vertices: np.ndarray, faces: np.ndarray):
    """The radius-relative gaps of :func:`revolution_asymmetry`, one per test turn, lazily."""
    pts = surface_samples(vertices, faces)
    centre = pts[:, :2].mean(0)
    radius = float(np.sqrt((((pts - pts.mean(0)) ** 2).sum(1)).mean()))
    if not radius > 0:
        yield math.inf
        return

    def apart(a, b):
        return 0.5 * (_mean_nearest(a, b) + _mean_nearest(b, a))

    floor = apart(pts, surface_samples(vertices, faces, seed=1))
    for deg in TEST_TURNS_DEG:
        yield (apart(pts, turn_about_axis(pts, math.radians(deg), centre)) - floor) / radius


def revolution_asymmetry(vertices: np.ndarray, faces: np.ndarray) -> float:
    """How far the mesh is from a body of revolution about its vertical axis, as a share of its
    radius: the largest, over :data:`TEST_TURNS_DEG`, of the mean distance between the surface's
    samples and the turned samples (both ways), less the same distance between two samplings of
    the unturned surface (what sampling alone gives). The axis runs through the samples' mean."""
    return max(_turn_gaps(vertices, faces))


def is_revolution(mesh, tolerance: float = REVOLUTION_TOLERANCE) -> bool:
    """Whether ``mesh`` (``vertices``, ``faces``) is a body of revolution about its vertical axis:
    :func:`revolution_asymmetry` ≤ ``tolerance``, stopping at the first turn that fails."""
    return all(gap <= tolerance for gap in _turn_gaps(mesh.vertices, mesh.faces))


def class_is_revolution(meshes, tolerance: float = REVOLUTION_TOLERANCE) -> bool:
    """Whether most of a class's CAD models (``meshes``: objects with ``vertices`` and ``faces``)
    are bodies of revolution about the vertical axis (:func:`is_revolution`; a tie is not)."""
    meshes = list(meshes)
    yes = 0
    for k, mesh in enumerate(meshes):
        yes += is_revolution(mesh, tolerance)
        left = len(meshes) - k - 1
        if yes > len(meshes) / 2 or yes + left <= len(meshes) / 2:  # decided either way
            break
    return yes > len(meshes) / 2


def axis_centre(vertices: np.ndarray) -> np.ndarray:
    """The (x, y) of a body of revolution's vertical axis: the middle of its vertices' extent
    (exact for a symmetric outline; the keypoints' mean would not be: PASCAL3D+ marks a bottle's
    front, left and right, not its back)."""
    v = np.asarray(vertices, dtype=np.float64)[:, :2]
    return 0.5 * (v.min(0) + v.max(0))


def viewer_relative_keypoints(
    keypoints_3d: np.ndarray, R: np.ndarray, t: np.ndarray, centre: np.ndarray
) -> np.ndarray:
    """The model-frame keypoints of a body of revolution turned about its axis (through ``centre``,
    :func:`axis_centre`) so that the model's front faces the camera (the camera's azimuth becomes
    0): projected with ``(R, t)``, they are the labels the image shows (the turned model looks
    the same)."""
    X = np.asarray(keypoints_3d, dtype=np.float64)
    centre = np.asarray(centre, dtype=np.float64)
    cam = -np.asarray(R, float).T @ np.asarray(t, float)  # the camera centre in the model frame
    to_cam = cam[:2] - centre
    if not np.linalg.norm(to_cam) > 1e-12 * (1.0 + np.linalg.norm(cam)):  # on the axis: all turns alike
        return X
    angle = math.atan2(to_cam[1], to_cam[0]) - math.atan2(FRONT[1], FRONT[0])
    return turn_about_axis(X, angle, centre)


def revolution_rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> float:
    """The rotation error of a body of revolution: the angle between the estimated and the true
    direction of its axis, which is the smallest geodesic error over the turns about the axis."""
    a = np.asarray(R_est, float)[:, VERTICAL_AXIS]
    b = np.asarray(R_gt, float)[:, VERTICAL_AXIS]
    cos = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


__all__ = [
    "REVOLUTION_TOLERANCE", "TEST_TURNS_DEG", "axis_centre", "class_is_revolution", "is_revolution",
    "revolution_asymmetry", "revolution_rotation_error_deg", "surface_samples", "turn_about_axis",
    "viewer_relative_keypoints",
]  # fmt: skip
