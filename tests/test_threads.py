"""Eight threads sharing one estimator and one shape model give the single-thread results bit for bit."""

from concurrent.futures import ThreadPoolExecutor

import numpy as np

import semkp_rs as sk
from semkp_rs.cli import sample_dataset
from semkp_rs.datasets import BopDataset
from semkp_rs.synthetic import random_rotation


def _jobs():
    ds = BopDataset(sample_dataset(), targets_only=True)
    frames = {}
    for i in ds.instances:
        frames.setdefault(i.image_path, []).append(i)
    return ds, list(frames.values())


def test_eight_threads_of_estimate_and_fits_match_serial_runs_bit_for_bit():
    estimator = sk.PoseEstimator.from_files(threads=1)
    ds, frames = _jobs()
    images = {f[0].image_path: ds.load_rgb(f[0].image_path) for f in frames}

    def estimate(frame):
        poses = estimator.estimate(
            images[frame[0].image_path], [i.bbox_visib for i in frame], [i.obj_id for i in frame],
            color="rgb", K=frame[0].K,
        )  # fmt: skip
        return [(p.R.tobytes(), p.t.tobytes(), p.inliers.tobytes(), p.status) for p in poses]

    rng = np.random.default_rng(0)
    mean, basis = rng.normal(size=(10, 3)), 0.2 * rng.normal(size=(2, 10, 3))
    model = sk.ShapeModel(mean, basis)
    K = frames[0][0].K
    scenes = []
    for _ in range(24):
        X = mean + np.tensordot(rng.normal(size=2), basis, 1)
        uv = (K @ (X @ random_rotation(rng).T + [0.0, 0.0, 8.0]).T).T
        uv = uv[:, :2] / uv[:, 2:] + rng.normal(size=(10, 2))
        uv[3] += 40.0
        scenes.append(uv)

    def fits(uv):
        fp = sk.fit_full_perspective(uv, K, model)
        wp = sk.fit_weak_perspective(uv, model)
        batch = sk.fit_full_perspective_batch(np.stack([uv, uv]), K, model)
        return fp.R.tobytes(), fp.t.tobytes(), fp.coeffs.tobytes(), wp.R.tobytes(), batch.R.tobytes()

    serial = ([estimate(f) for f in frames], [fits(s) for s in scenes])
    with ThreadPoolExecutor(8) as pool:
        threaded = (list(pool.map(estimate, frames * 3))[: len(frames)], list(pool.map(fits, scenes)))
        again = list(pool.map(estimate, frames))
    assert threaded == serial
    assert again == serial[0]
