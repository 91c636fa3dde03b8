"""semkp's fits vs OpenCV's EPnP and SQPnP on the same inputs, interleaved in one run.

For each noise level (σ = 0, 1, 3 px) with and without 2 gross outliers (given weight 0.05 to
semkp; OpenCV takes no weights), every scene is solved by every method in turn, and the per-call
wall time from Python, the geodesic rotation error and the translation error are recorded. Prints
medians and the time ratios to EPnP; then the same for deformable models (p=10/k=2, p=12/k=3,
σ = 1 px; EPnP is given the instance's exact shape); then the batch throughput, rigid and
deformable. semkp runs with its defaults (robust loss on, prior estimated).

    python benches/bench_fit.py [--scenes 2000]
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


def scenes(rng, n, p, sigma, outliers):
    """Rigid 10-keypoint objects (~100 mm) at 500-800 mm, LINEMOD camera."""
    out = []
    for _ in range(n):
        X = rng.normal(scale=50.0, size=(p, 3))
        R = random_rotation(rng)
        t = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(500, 800)])
        uv = project(X, R, t, K) + rng.normal(scale=sigma, size=(p, 2))
        w = np.ones(p)
        if outliers:
            bad = rng.choice(p, size=outliers, replace=False)
            uv[bad] += rng.normal(scale=40.0, size=(outliers, 2))
            w[bad] = 0.05
        out.append((X, R, t, uv, w))
    return out


def run_methods(X, uv, w):
    model = sk.ShapeModel(X)
    res = {}
    t0 = time.perf_counter_ns()
    wp = sk.fit_weak_perspective(uv, model, weights=w)
    res["semkp WP"] = (time.perf_counter_ns() - t0, wp.R, None)
    t0 = time.perf_counter_ns()
    fp = sk.fit_full_perspective(uv, K, model, weights=w)
    res["semkp FP"] = (time.perf_counter_ns() - t0, fp.R, fp.t)
    for name, flag in [("OpenCV EPnP", cv2.SOLVEPNP_EPNP), ("OpenCV SQPnP", cv2.SOLVEPNP_SQPNP)]:
        t0 = time.perf_counter_ns()
        _, rvec, tvec = cv2.solvePnP(X, uv, K, None, flags=flag)
        dt = time.perf_counter_ns() - t0
        res[name] = (dt, cv2.Rodrigues(rvec)[0], tvec.ravel())
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    print(f"{args.scenes} scenes per condition, p=10, rigid model; times are per call from Python (µs)\n")
    header = ("condition", "method", "median µs", "× EPnP", "rot° med", "rot° mean", "t mm med")
    print(f"{header[0]:<22}{header[1]:<14}" + "".join(f"{h:>10}" for h in header[2:]))
    for sigma in (0.0, 1.0, 3.0):
        for outliers in (0, 2):
            data = scenes(rng, args.scenes, 10, sigma, outliers)
            times, rot, trans = {}, {}, {}
            for X, R, t, uv, w in data:
                for name, (dt, Re, te) in run_methods(X, uv, w).items():
                    times.setdefault(name, []).append(dt / 1e3)
                    rot.setdefault(name, []).append(sk.rotation_error_deg(Re, R))
                    if te is not None:
                        trans.setdefault(name, []).append(np.linalg.norm(te - t))
            epnp = np.median(times["OpenCV EPnP"])
            cond = f"σ={sigma:g} px, {outliers} outl."
            for name in times:
                tm = np.median(trans[name]) if name in trans else float("nan")
                med = np.median(times[name])
                print(
                    f"{cond:<22}{name:<14}{med:>10.1f}{med / epnp:>10.2f}"
                    f"{np.median(rot[name]):>10.3f}{np.mean(rot[name]):>10.3f}{tm:>10.2f}"
                )
                cond = ""
    deformable_speed(rng, args.scenes)
    # Batch throughput: one model, 10^5 instances, both cores.
    n = 100_000
    for k in (0, 2):
        X = rng.normal(scale=50.0, size=(10, 3))
        basis = rng.normal(scale=10.0, size=(k, 10, 3))
        model = sk.ShapeModel(X, basis) if k else sk.ShapeModel(X)
        kps = np.empty((n, 10, 2))
        for i in range(n):
            shape = X + np.tensordot(rng.normal(size=k), basis, 1) if k else X
            pose_t = np.array([0.0, 0.0, 650.0])
            kps[i] = project(shape, random_rotation(rng), pose_t, K) + rng.normal(size=(10, 2))
        for name, fn, fn_args in [
            ("WP batch", sk.fit_weak_perspective_batch, (kps, model)),
            ("FP batch", sk.fit_full_perspective_batch, (kps, K, model)),
        ]:
            t0 = time.perf_counter()
            res = fn(*fn_args)
            dt = time.perf_counter() - t0
            print(
                f"\n{name}, p=10, k={k}: {n / dt:,.0f} fits/s ({res.converged.mean():.1%} converged)", end=""
            )
    print()


def _epnp_rotation(shape, uv):
    return cv2.Rodrigues(cv2.solvePnP(shape, uv, K, None, flags=cv2.SOLVEPNP_EPNP)[1])[0]


def deformable_speed(rng, n):
    """Per-call time of deformable fits from Python against EPnP on the same points."""
    print("\ndeformable models, σ=1 px, per call from Python (µs); EPnP given the exact deformed shape")
    print(f"{'model':<14}{'method':<14}{'median µs':>10}{'× EPnP':>10}{'rot° med':>10}")
    for p, k in ((10, 2), (12, 3)):
        times, rot = {}, {}
        for _ in range(n):
            X = rng.normal(scale=50.0, size=(p, 3))
            basis = rng.normal(scale=10.0, size=(k, p, 3))
            shape = X + np.tensordot(rng.normal(size=k), basis, 1)
            R = random_rotation(rng)
            t = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), rng.uniform(500, 800)])
            uv = project(shape, R, t, K) + rng.normal(size=(p, 2))
            model = sk.ShapeModel(X, basis)
            for name, fn, fn_args in [
                ("semkp WP", sk.fit_weak_perspective, (uv, model)),
                ("semkp FP", sk.fit_full_perspective, (uv, K, model)),
                ("OpenCV EPnP", _epnp_rotation, (shape, uv)),
            ]:
                t0 = time.perf_counter_ns()
                Re = fn(*fn_args)
                times.setdefault(name, []).append((time.perf_counter_ns() - t0) / 1e3)
                Re = Re if isinstance(Re, np.ndarray) else Re.R
                rot.setdefault(name, []).append(sk.rotation_error_deg(Re, R))
        epnp = np.median(times["OpenCV EPnP"])
        label = f"p={p}, k={k}"
        for name in times:
            med = np.median(times[name])
            print(f"{label:<14}{name:<14}{med:>10.1f}{med / epnp:>10.2f}{np.median(rot[name]):>10.3f}")
            label = ""


if __name__ == "__main__":
    main()
