"""Fit suites with constructed ground truth, shared by the fit benchmarks.

* :func:`class_suite` — class-level data from the PASCAL3D+ CAD keypoints: each CAD model in turn
  is the test instance, the PCA basis (k ≤ 2) is learned from the class's other models, and the
  test model's keypoints are seen from PASCAL-like viewpoints (azimuth all round, elevation
  −10…40°, in-plane ±15°) by a perspective camera. Three settings: ``clean`` (exact projections,
  unit confidence), ``noisy`` (confidence c ~ U(0.4, 1), Gaussian noise of 3% of the keypoints'
  image span divided by c) and ``outliers`` (noisy plus 1–2 keypoints moved anywhere in the
  object's box, at confidence 0.3).
* :func:`deformable_suite` — random deformable models in the reference code's own format (a mean
  shape of unit mean per-axis spread and unit-norm modes), σ = 3 px, 1–2 outliers moved by ~40 px
  at weight 0.05, LINEMOD camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semkp_rs.camera import project
from semkp_rs.datasets.pascal3d import common_keypoints, instance_array, load_cad_keypoints
from semkp_rs.synthetic import random_rotation
from semkp_rs.viewpoints import viewpoint_rotation

#: Camera of the class-level suite (a 640×480 photo, ~60° field of view).
CLASS_K = np.array([[560.0, 0.0, 320.0], [0.0, 560.0, 240.0], [0.0, 0.0, 1.0]])
#: Camera of the deformable suite (LINEMOD's).
LINEMOD_K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
#: Largest PCA basis the class suite learns, as in the paper's Table II.
MAX_MODES = 2
SETTINGS = ("clean", "noisy", "outliers")


@dataclass
class Case:
    """One fit problem: keypoints ``uv`` (p, 2) with confidences ``w`` of a model seen by ``K``."""

    group: str  # class name, or "synthetic"
    instance: str
    uv: np.ndarray
    w: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    shape: np.ndarray  # the instance's exact keypoints (p, 3), in the model's units
    mean: np.ndarray  # the deformable model the fit is given
    basis: np.ndarray  # (k, p, 3)
    outliers: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))


def pascal_view(rng: np.random.Generator) -> np.ndarray:
    """World-to-camera rotation of a PASCAL-like viewpoint around a z-up object facing −y."""
    az = rng.uniform(0.0, 360.0)
    el = rng.uniform(-10.0, 40.0)
    return viewpoint_rotation(az, el, rng.uniform(-15.0, 15.0))


def corrupt(rng, uv, setting, span_frac=0.03, conf_range=(0.4, 1.0), outlier_conf=0.3):
    """Confidences and corrupted keypoints for one of :data:`SETTINGS`; returns (uv, w, outliers)."""
    p = len(uv)
    if setting == "clean":
        return uv.copy(), np.ones(p), np.zeros(0, dtype=int)
    lo, hi = uv.min(0), uv.max(0)
    span = float((hi - lo).max())
    w = rng.uniform(*conf_range, size=p)
    noisy = uv + rng.normal(size=(p, 2)) * (span_frac * span / w)[:, None]
    bad = np.zeros(0, dtype=int)
    if setting == "outliers":
        bad = rng.choice(p, size=int(rng.integers(1, 3)), replace=False)
        margin = 0.1 * (hi - lo)
        noisy[bad] = rng.uniform(lo - margin, hi + margin, size=(len(bad), 2))
        w[bad] = outlier_conf
    return noisy, w, bad


def class_models(root):
    """``{class: (keypoint names, {model: (p, 3) keypoints})}`` for every class with ≥ 4 common keypoints."""
    data = load_cad_keypoints(root)
    out = {}
    for cls, models in data.items():
        try:
            names = common_keypoints(models)
        except Exception:  # noqa: BLE001 - diningtable: no keypoint common to its models
            continue
        if len(names) < 4 or len(models) < 3:
            continue
        arr = instance_array(models, names)
        out[cls] = (names, dict(zip(models, arr)))
    return out


def leave_one_out_basis(shapes: dict[str, np.ndarray], test: str, max_modes: int = MAX_MODES):
    """PCA over the class's other models (semkp's ``ShapeModel.from_instances``), k ≤ max_modes."""
    import semkp_rs as sk

    others = np.stack([x for name, x in shapes.items() if name != test])
    for k in range(min(max_modes, len(others) - 1), -1, -1):
        try:  # a few classes have near-duplicate models, which span fewer modes
            return sk.ShapeModel.from_instances(others, n_components=k)
        except sk.InvalidParameterError:
            continue
    raise AssertionError("unreachable: k = 0 always builds")


def class_suite(root, setting: str, views_per_model: int = 8, seed: int = 0) -> list[Case]:
    """Cases of the class-level suite (see the module doc), in the test model's units."""
    rng = np.random.default_rng([seed, SETTINGS.index(setting)])
    cases = []
    for cls, (_, shapes) in class_models(root).items():
        for name, X in shapes.items():
            model = leave_one_out_basis(shapes, name)
            X0 = X - X.mean(0)
            size = float(np.sqrt(((X0**2).sum(1)).mean()))
            for _ in range(views_per_model):
                R = pascal_view(rng)
                depth = size * rng.uniform(3.5, 7.0)
                t = np.array([rng.uniform(-0.3, 0.3) * size, rng.uniform(-0.3, 0.3) * size, depth])
                uv = project(X0, R, t, CLASS_K)
                uv, w, bad = corrupt(rng, uv, setting)
                cases.append(Case(cls, name, uv, w, CLASS_K, R, t, X0, model.mean, model.basis, bad))
    return cases


def reference_format_model(rng, p: int, k: int):
    """Mean of unit mean per-axis spread and unit-norm, centred, mean-orthogonal modes."""
    mean = rng.normal(size=(p, 3))
    mean -= mean.mean(0)
    mean /= mean.std(0).mean()
    basis = rng.normal(size=(k, p, 3))
    basis -= basis.mean(1, keepdims=True)
    for i in range(k):
        basis[i] -= (basis[i] * mean).sum() / (mean**2).sum() * mean
        basis[i] /= np.linalg.norm(basis[i])
    return mean, basis


def deformable_suite(
    n: int,
    p: int = 10,
    k: int = 2,
    coeff_std: float = 1.0,
    sigma: float = 3.0,
    outliers: tuple[int, int] = (1, 2),
    seed: int = 0,
) -> list[Case]:
    """Cases of the synthetic deformable suite (see the module doc)."""
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n):
        mean, basis = reference_format_model(rng, p, k)
        c = rng.normal(scale=coeff_std, size=k)
        X = mean + np.tensordot(c, basis, 1)
        R = random_rotation(rng)
        t = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(6.0, 9.0)])
        uv = project(X, R, t, LINEMOD_K) + rng.normal(scale=sigma, size=(p, 2))
        w = np.ones(p)
        bad = np.zeros(0, dtype=int)
        if outliers[1] > 0:
            bad = rng.choice(p, size=int(rng.integers(outliers[0], outliers[1] + 1)), replace=False)
            uv[bad] += rng.normal(scale=40.0, size=(len(bad), 2))
            w[bad] = 0.05
        cases.append(Case("synthetic", str(i), uv, w, LINEMOD_K, R, t, X, mean, basis, bad))
    return cases
