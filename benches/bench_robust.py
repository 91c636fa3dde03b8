"""Breakdown curves: rotation error against the fraction of gross outliers, semkp vs OpenCV.

Scenes as in ``bench_fit.py`` (10 keypoints, ~100 mm objects at 500–800 mm, LINEMOD camera,
σ = 1 px), a fraction of the keypoints replaced by points anywhere within the object's image box
(enlarged by 50%), given full confidence (weight 1) or low confidence (0.3). Methods on the same
inputs: semkp's full-perspective fit with defaults (robust) and with ``robust=False``, OpenCV's
``solvePnPRansac`` (EPnP hypotheses, 8 px threshold, its defaults otherwise) and SQPnP, all given the
exact shape; a rigid and a deformable (k = 2) model. Prints the median rotation error and the
time per call; ``--png`` draws the share of scenes solved to within 5° against the outlier
fraction, one panel per model and outlier weight.

    python benches/bench_robust.py [--scenes 300] [--png docs/img/breakdown.png]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

import semkp_rs as sk
from semkp_rs.camera import project
from semkp_rs.synthetic import random_rotation

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
FRACTIONS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
#: A scene counts as solved below this rotation error (the PNG's y axis).
SOLVED_DEG = 5.0


def scene(rng, p, k, fraction, confidence):
    X = rng.normal(scale=50.0, size=(p, 3))
    basis = rng.normal(scale=10.0, size=(k, p, 3))
    c = rng.normal(size=k)
    shape = X + np.tensordot(c, basis, 1) if k else X
    R = random_rotation(rng)
    t = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(500, 800)])
    uv = project(shape, R, t, K) + rng.normal(size=(p, 2))
    w = np.ones(p)
    n_bad = int(round(fraction * p))
    if n_bad:
        lo, hi = uv.min(0), uv.max(0)
        pad = 0.25 * (hi - lo)
        bad = rng.choice(p, size=n_bad, replace=False)
        uv[bad] = rng.uniform(lo - pad, hi + pad, size=(n_bad, 2))
        w[bad] = confidence
    return X, basis, shape, R, t, uv, w


def run(rng, n, p, k, fraction, confidence):
    err = {}
    times = {}
    for _ in range(n):
        X, basis, shape, R, t, uv, w = scene(rng, p, k, fraction, confidence)
        model = sk.ShapeModel(X, basis) if k else sk.ShapeModel(X)
        for name, kw in [("semkp FP", {}), ("semkp FP robust=False", {"robust": False})]:
            t0 = time.perf_counter()
            Re = sk.fit_full_perspective(uv, K, model, weights=w, **kw).R
            times.setdefault(name, []).append(time.perf_counter() - t0)
            err.setdefault(name, []).append(sk.rotation_error_deg(Re, R))
        t0 = time.perf_counter()
        ok, rvec, _, _ = cv2.solvePnPRansac(
            shape, uv, K, None, reprojectionError=8.0, flags=cv2.SOLVEPNP_EPNP
        )
        times.setdefault("OpenCV RANSAC (exact shape)", []).append(time.perf_counter() - t0)
        e = (
            sk.rotation_error_deg(cv2.Rodrigues(rvec)[0], R)
            if ok and rvec is not None and rvec.size == 3
            else 180.0
        )
        err.setdefault("OpenCV RANSAC (exact shape)", []).append(e)
        t0 = time.perf_counter()
        ok, rvec, _ = cv2.solvePnP(shape, uv, K, None, flags=cv2.SOLVEPNP_SQPNP)
        times.setdefault("OpenCV SQPnP (exact shape)", []).append(time.perf_counter() - t0)
        # A failed solve (no solution returned) counts as the worst error, 180°.
        e = (
            sk.rotation_error_deg(cv2.Rodrigues(rvec)[0], R)
            if ok and rvec is not None and rvec.size == 3
            else 180.0
        )
        err.setdefault("OpenCV SQPnP (exact shape)", []).append(e)
    return (
        {m: np.median(v) for m, v in err.items()},
        {m: np.median(v) * 1e6 for m, v in times.items()},
        {m: float(np.mean(np.asarray(v) < SOLVED_DEG)) for m, v in err.items()},
    )


def _short(method: str) -> str:
    """A legend label that fits the panel."""
    return method.replace(" (exact shape)", "").replace(" robust=False", ", least sq.")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--png", default=None)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    curves = {}
    for k in (0, 2):
        for confidence in (1.0, 0.3):
            title = f"{'rigid' if k == 0 else 'deformable k=2'}, outlier weight {confidence:g}"
            print(f"\n## {title}: median rotation error (°) [median µs per call]")
            rows, solved = {}, {}
            for f in FRACTIONS:
                med, us, ok = run(rng, args.scenes, 10, k, f, confidence)
                for m in med:
                    rows.setdefault(m, []).append((med[m], us[m]))
                    solved.setdefault(m, []).append(ok[m])
            print(f"{'method':<30}" + "".join(f"{f:>14.0%}" for f in FRACTIONS))
            for m, vals in rows.items():
                print(f"{m:<30}" + "".join(f"{e:>8.2f} [{u:3.0f}]" for e, u in vals))
            curves[title] = solved
    if args.png:
        from semkp_rs.viz import line_plot, save_png

        x = np.array([100 * f for f in FRACTIONS])
        panels = [
            line_plot(
                [(_short(m), x, np.array(v)) for m, v in solved.items()],
                "outliers (%)", f"share within {SOLVED_DEG:g} deg", 50.0, from_origin=False, title=title,
            )
            for title, solved in curves.items()
        ]  # fmt: skip
        grid = np.concatenate([np.concatenate(panels[:2], 1), np.concatenate(panels[2:], 1)], 0)
        save_png(args.png, grid)
        print(f"\nwrote {args.png}")


if __name__ == "__main__":
    main()
