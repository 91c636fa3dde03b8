"""The ``semkp`` command line."""

from __future__ import annotations

import argparse
import sys

import numpy as np

import semkp_rs as sk
from semkp_rs.synthetic import project, random_rotation


def demo(args: argparse.Namespace) -> int:
    """Fit a deformable model to synthetic keypoints with known pose and print the errors."""
    rng = np.random.default_rng(args.seed)
    p, k = 10, 2
    # A PCA class model learned from 50 random "CAD instances" of a 10-keypoint object (mm).
    base = rng.normal(scale=60.0, size=(p, 3))
    modes = rng.normal(scale=12.0, size=(k, p, 3))
    instances = base + np.einsum("nk,kpd->npd", rng.normal(size=(50, k)), modes)
    model = sk.ShapeModel.from_instances(instances, n_components=k)
    K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
    coeffs = rng.normal(size=k)
    R = random_rotation(rng)
    # Model units are normalised (per-axis spread 1); model.scale converts them back to mm.
    t = np.array([0.3, -0.2, 8.0])
    X = model.shape(coeffs)
    keypoints = project(X, R, t, K)
    keypoints += rng.normal(scale=args.noise, size=keypoints.shape)
    weights = np.ones(p)
    if args.outliers:
        keypoints[:2] += rng.normal(scale=40.0, size=(2, 2))
        weights[:2] = 0.05
    print(
        f"model: {model.num_keypoints} keypoints, {model.num_components} modes, "
        f"explained variance {np.round(model.explained_variance, 3).tolist()}"
    )
    print(f"keypoint noise σ = {args.noise} px, outliers: {'2 (weight 0.05)' if args.outliers else 'none'}")
    wp = sk.fit_weak_perspective(keypoints, model, weights=weights, lam=max(args.noise, 1e-3) ** 2)
    fp = sk.fit_full_perspective(keypoints, K, model, weights=weights, lam=max(args.noise, 1e-3) ** 2)
    np.set_printoptions(precision=4, suppress=True)
    print("\nground truth      R =\n", R, "\n                  t =", t * model.scale, "mm")
    print("\nfull perspective  R =\n", fp.R, "\n                  t =", fp.t * model.scale, "mm")
    print(f"\n{'method':<18}{'rot. error (deg)':>18}{'trans. error':>15}{'iterations':>12}{'converged':>11}")
    print(
        f"{'weak perspective':<18}{sk.rotation_error_deg(wp.R, R):>18.4f}{'—':>15}"
        f"{wp.iterations:>12}{wp.converged!s:>11}"
    )
    print(
        f"{'full perspective':<18}{sk.rotation_error_deg(fp.R, R):>18.4f}"
        f"{np.linalg.norm(fp.t - t) * model.scale:>12.2f} mm{fp.iterations:>12}{fp.converged!s:>11}"
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="semkp", description="6-DoF object pose from semantic keypoints.")
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser(
        "demo", help="fit a shape model to built-in synthetic keypoints and print the pose error"
    )
    d.add_argument("--noise", type=float, default=1.0, help="keypoint noise σ in pixels (default 1)")
    d.add_argument("--outliers", action="store_true", help="corrupt two keypoints and give them low weight")
    d.add_argument("--seed", type=int, default=7, help="random seed of the synthetic scene")
    d.set_defaults(func=demo)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except sk.SemkpError as exc:
        print(f"semkp: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
