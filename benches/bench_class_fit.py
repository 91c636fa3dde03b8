"""Deformable fits on class-level and synthetic suites, beside their bounds and the reference code.

Runs every case of ``benches/fit_suites.py`` through, in one process and on the same inputs:

* semkp's weak- and full-perspective fits with **default settings** on the PCA basis learned
  without the test model (``semkp WP`` / ``semkp FP``), and the same with ``robust=False``;
* the fits with the exact CAD shape (rigid, k = 0) and OpenCV's SQPnP given the exact shape —
  what a class model can reach at best;
* the paper's reference MATLAB code (``PoseFromKpts_WP`` / ``PoseFromKpts_FP`` with their
  defaults, FP started from the WP rotation as its demo does) under GNU Octave, when
  ``--reference`` names a checkout of github.com/geopavlakos/object3d and ``octave`` is on the
  PATH; skipped otherwise. Its code is not part of semkp.

Prints the median geodesic rotation error per setting (pooled over classes) and per class.

    python benches/bench_class_fit.py --data ../shared/data/pascal3d_cad [--reference /path/object3d]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
import fit_suites  # noqa: E402

import semkp_rs as sk  # noqa: E402

HEATMAP_SIZE = 64  # the reference pipeline's heatmap frame
CROP_MARGIN = 1.2


def heatmap_frame(uv):
    """Keypoints in the 64-px heatmap frame of a square crop around them (a similarity of uv)."""
    lo, hi = uv.min(0), uv.max(0)
    side = float((hi - lo).max()) * CROP_MARGIN
    corner = 0.5 * (lo + hi) - 0.5 * side
    return (uv - corner) * (HEATMAP_SIZE / side)


def run_reference(root: Path, cases, method_rows):
    """The reference's WP and FP rotations for ``cases``, or None where Octave is unavailable."""
    if shutil.which("octave") is None:
        print("[reference skipped: octave is not on the PATH]")
        return None
    payload = []
    for c in cases:
        pc = np.concatenate([b.T for b in c.basis], 0) if len(c.basis) else np.zeros((0, len(c.uv)))
        norms = np.repeat([np.linalg.norm(b) for b in c.basis], 3)[:, None] if len(c.basis) else 1.0
        ho = np.linalg.solve(c.K, np.vstack([c.uv.T, np.ones(len(c.uv))]))
        payload.append(
            {
                "W_hp": heatmap_frame(c.uv).T.tolist(),
                "score": c.w.tolist(),
                "W_ho": ho.tolist(),
                "mu": c.mean.T.tolist(),
                "pc": (pc / norms).tolist() if len(c.basis) else [],
            }
        )
    with tempfile.TemporaryDirectory() as tmp:
        infile, outfile = Path(tmp) / "cases.json", Path(tmp) / "out.json"
        infile.write_text(json.dumps(payload))
        driver = Path(__file__).parent / "reference"
        cmd = [
            "octave",
            "--no-gui",
            "-q",
            "--path",
            str(driver),
            "--eval",
            f"run_reference('{root}', '{infile}', '{outfile}')",
        ]
        subprocess.run(cmd, check=True, capture_output=True, text=True)
        out = json.loads(outfile.read_text())
    return [(np.array(o["R_wp"]), np.array(o["R_fp"]), o["t_wp"], o["t_fp"]) for o in out]


def as_rotation(R):
    """The reference's rotation, projected onto SO(3) where rounding or a degenerate case left it
    off; None (scored 90°, as the reference's own pascal3d_res.m scores NaN) where not finite."""
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    return sk.project_to_so3(R) if np.isfinite(R).all() else None


def semkp_fits(c, **kw):
    model = sk.ShapeModel(c.mean, c.basis)
    t0 = time.perf_counter()
    wp = sk.fit_weak_perspective(c.uv, model, weights=c.w, **kw)
    t1 = time.perf_counter()
    fp = sk.fit_full_perspective(c.uv, c.K, model, weights=c.w, **kw)
    t2 = time.perf_counter()
    return wp.R, fp.R, t1 - t0, t2 - t1


def exact_fits(c):
    rigid = sk.ShapeModel(c.shape)
    wp = sk.fit_weak_perspective(c.uv, rigid, weights=c.w)
    fp = sk.fit_full_perspective(c.uv, c.K, rigid, weights=c.w)
    _, rvec, _ = cv2.solvePnP(c.shape, c.uv, c.K, None, flags=cv2.SOLVEPNP_SQPNP)
    return wp.R, fp.R, cv2.Rodrigues(rvec)[0]


def evaluate(cases, reference_root=None, robust_variants=True):
    """{method: array of rotation errors (deg)} over ``cases``, plus timings."""
    err: dict[str, list[float]] = {}
    times: dict[str, list[float]] = {}

    def add(name, R, c, dt=None):
        err.setdefault(name, []).append(90.0 if R is None else sk.rotation_error_deg(R, c.R))
        if dt is not None:
            times.setdefault(name, []).append(dt)

    for c in cases:
        Rw, Rf, tw, tf = semkp_fits(c)
        add("semkp WP", Rw, c, tw)
        add("semkp FP", Rf, c, tf)
        if robust_variants:
            try:
                Rw, Rf, tw, tf = semkp_fits(c, robust=False)
                add("semkp WP robust=False", Rw, c, tw)
                add("semkp FP robust=False", Rf, c, tf)
            except TypeError:
                pass
        Rw, Rf, Rs = exact_fits(c)
        add("exact shape WP", Rw, c)
        add("exact shape FP", Rf, c)
        add("exact shape SQPnP", Rs, c)
    if reference_root is not None:
        ref = run_reference(reference_root, cases, err)
        if ref is not None:
            for c, (Rw, Rf, tw, tf) in zip(cases, ref):
                add("reference WP", as_rotation(Rw), c, tw)
                add("reference FP", as_rotation(Rf), c, tf)
    return {k: np.array(v) for k, v in err.items()}, {k: np.array(v) for k, v in times.items()}


def report(title, cases, errors, times, per_group=True):
    print(f"\n## {title}: {len(cases)} cases")
    print(f"{'method':<24}{'median°':>9}{'mean°':>9}{'<30°':>8}{'ms/call':>9}")
    for name, e in errors.items():
        tm = f"{1e3 * np.median(times[name]):9.3f}" if name in times else " " * 9
        print(f"{name:<24}{np.median(e):9.2f}{np.mean(e):9.2f}{np.mean(e < 30):8.1%}{tm}")
    if per_group:
        groups = sorted({c.group for c in cases})
        names = [n for n in errors if not n.endswith("robust=False")]
        print("\nmedian° per class: " + " | ".join(names))
        idx = np.array([c.group for c in cases])
        for g in groups:
            m = idx == g
            print(f"{g:<11}" + "".join(f"{np.median(errors[n][m]):8.1f}" for n in names))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("../shared/data/pascal3d_cad"))
    ap.add_argument("--reference", type=Path, default=None, help="checkout of geopavlakos/object3d")
    ap.add_argument("--views", type=int, default=8, help="views per CAD model")
    ap.add_argument("--synthetic", type=int, default=500, help="cases of the synthetic deformable suite")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.reference is not None and not (args.reference / "code" / "PoseFromKpts_WP.m").exists():
        ap.error(f"--reference {args.reference} is not a checkout of geopavlakos/object3d")
    for setting in fit_suites.SETTINGS:
        cases = fit_suites.class_suite(args.data, setting, args.views, args.seed)
        errors, times = evaluate(cases, args.reference)
        report(f"class-level, {setting}", cases, errors, times)
    for coeff_std in (1.0, 0.5, 2.0):
        cases = fit_suites.deformable_suite(args.synthetic, coeff_std=coeff_std, seed=args.seed)
        errors, times = evaluate(cases, args.reference)
        report(
            f"synthetic deformable p=10 k=2, coefficients ~ N(0, {coeff_std:g}²), σ=3 px, "
            "1-2 outliers at weight 0.05",
            cases,
            errors,
            times,
            per_group=False,
        )


if __name__ == "__main__":
    main()
