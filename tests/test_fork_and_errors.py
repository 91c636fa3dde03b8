"""Batches in a fork()ed child, the batch error's index, and the rotation projection's edge cases."""

import multiprocessing as mp

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.synthetic import project_weak, random_rotation

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def _batch(n: int = 64) -> tuple[np.ndarray, sk.ShapeModel]:
    rng = np.random.default_rng(3)
    X = rng.normal(size=(8, 3))
    uv = np.stack([project_weak(X, random_rotation(rng), 60.0, np.array([320.0, 240.0])) for _ in range(n)])
    return uv, sk.ShapeModel(X)


def _child(queue) -> None:
    uv, model = _batch()
    queue.put(
        len(sk.fit_weak_perspective_batch(uv, model)) + len(sk.fit_full_perspective_batch(uv, K, model))
    )


def test_batches_work_in_a_forked_child_after_one_ran_in_the_parent():
    uv, model = _batch()
    assert len(sk.fit_full_perspective_batch(uv, K, model)) == 64  # the parent's pool now exists
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_child, args=(queue,))
    child.start()
    child.join(60)
    if child.is_alive():
        child.kill()
        pytest.fail("a batch fit hung in the forked child")
    assert child.exitcode == 0 and queue.get(timeout=5) == 128


def test_batch_error_names_the_lowest_failing_instance():
    uv, model = _batch(400)
    for bad in (7, 350):
        broken = uv.copy()
        broken[bad:] = broken[bad, 0]  # every keypoint at one point, from instance `bad` on
        with pytest.raises(sk.DegenerateInputError, match=f"instance {bad}:"):
            sk.fit_weak_perspective_batch(broken, model)


def test_rotation_projection_is_scale_free_and_refuses_zero():
    R = random_rotation(np.random.default_rng(1))
    for scale in (1e154, 1e-160, 3.0):
        assert np.allclose(sk.project_to_so3(scale * R), R, atol=1e-12)
    with pytest.raises(sk.InvalidInputError, match="zero matrix"):
        sk.project_to_so3(np.zeros((3, 3)))


@pytest.mark.parametrize("threads", [0, -1, 10**6, 1.5, True, "2"])
def test_detector_threads_are_bounded_typed_errors(threads):
    with pytest.raises(sk.InvalidParameterError, match="threads"):
        sk.KeypointDetector(threads=threads)


@pytest.fixture(scope="module")
def estimator():
    return sk.PoseEstimator.from_files(threads=1)


@pytest.mark.parametrize(
    "boxes, ids, error, message",
    [
        ([[10, 10, 50, 50]], "abc", sk.UnknownObjectError, "no object .abc. in"),
        ([[10, 10, 50, 50]], [1.7], sk.UnknownObjectError, "integers"),
        ([[10, 10, 50, 50]], [None], sk.UnknownObjectError, "integers"),
        (None, [1], sk.InvalidBoxError, "shape"),
        ([["a", 1, 2, 3]], [1], sk.InvalidBoxError, "numbers"),
        ([[10, 10, 50, 50], [20, 20, 50, 50]], [1], sk.InvalidBoxError, "2 boxes but 1"),
    ],
)
def test_image_side_type_errors_are_typed(estimator, boxes, ids, error, message):
    image = np.zeros((120, 160, 3), np.uint8)
    with pytest.raises(error, match=message):
        estimator.estimate(image, boxes, ids, color="rgb")
    with pytest.raises(error, match=message):
        estimator.detector.detect(image, boxes, ids, color="rgb")


def test_many_boxes_run_in_bounded_chunks_with_the_same_keypoints(estimator):
    from semkp_rs.detector import NETWORK_CHUNK

    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, size=(240, 320, 3), dtype=np.uint8)
    n = 2 * NETWORK_CHUNK + 3
    boxes = np.column_stack(
        [rng.uniform(0, 200, n), rng.uniform(0, 150, n), np.full(n, 60.0), np.full(n, 70.0)]
    )
    ids = [1] * n
    many = estimator.detector.detect(image, boxes, ids, color="rgb")
    one = [estimator.detector.detect(image, b, 1, color="rgb")[0] for b in boxes[[0, NETWORK_CHUNK, n - 1]]]
    assert len(many) == n
    for a, b in zip([many[0], many[NETWORK_CHUNK], many[n - 1]], one):
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-3)
    assert estimator.detector.detect(image, [], [], color="rgb") == []


def _fit_in_worker(args):
    model, uv = args
    return sk.fit_weak_perspective(uv, model)


def test_shape_models_and_results_pickle_and_cross_a_spawn_pool(rng):
    import pickle

    X = rng.normal(size=(8, 3)) * 30
    model = sk.ShapeModel.from_instances(
        X + rng.normal(size=(6, 8, 3)), n_components=2, keypoint_names=list("abcdefgh")
    )
    again = pickle.loads(pickle.dumps(model))
    for name in (
        "mean",
        "basis",
        "explained_variance",
        "coeff_std",
        "kept_keypoints",
        "keypoint_names",
        "scale",
    ):
        assert np.array_equal(getattr(again, name), getattr(model, name)), name
    R = sk.project_to_so3(rng.normal(size=(3, 3)))
    uv = (model.mean @ R.T)[:, :2] * 4 + 200
    wp = sk.fit_weak_perspective(uv, model)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    fp = sk.fit_full_perspective((model.mean @ R.T + [0, 0, 30])[:, :2] / 30 * 500 + [320, 240], K, model)
    batch = sk.fit_weak_perspective_batch(np.stack([uv, uv]), model)
    for result in (wp, fp, batch):
        copy = pickle.loads(pickle.dumps(result))
        assert type(copy) is type(result) and np.array_equal(copy.R, result.R)
        assert (
            np.array_equal(copy.status, result.status)
            if isinstance(result, sk.BatchResult)
            else copy.status == result.status
        )
    with mp.get_context("spawn").Pool(1) as pool:
        (remote,) = pool.map(_fit_in_worker, [(model, uv)])
    assert np.array_equal(remote.R, wp.R) and remote.residual == wp.residual
    for cls in (sk.ShapeModel, sk.FitResult, sk.BatchResult):
        with pytest.raises(sk.InvalidInputError, match="not a pickled"):
            cls._from_pickle(b"\x00")
    # Bytes of another version's layout (here: this one's without its format tag, as the layout
    # before the tag wrote them) are refused, never decoded into wrong numbers.
    for value in (wp, batch, model):
        decoder, (data,) = value.__reduce__()
        assert decoder(data) is not None
        with pytest.raises(sk.InvalidInputError, match="of this semkp version"):
            decoder(data[8:])
        with pytest.raises(sk.InvalidInputError, match="not a pickled"):
            decoder(data[:-3])  # truncated


@pytest.mark.parametrize(
    "option, match",
    [
        ({"lam": "1"}, "lam: must be a real number"),
        ({"lam": True}, "lam: must be a real number"),
        ({"lam": np.True_}, "lam: must be a real number"),
        ({"lam": np.array([1.0])}, "lam: must be a real number"),
        ({"lam": 10**400}, "lam: .* out of range"),
        ({"max_iter": 1.5}, "max_iter: must be an integer"),
        ({"max_iter": 2**63}, "max_iter: .* out of range"),
        ({"max_iter": 0}, "max_iter: must be >= 1"),
        ({"tol": "x"}, "tol: must be a real number"),
        ({"tol": 1 + 2j}, "tol: must be a real number"),
        ({"robust": "yes"}, "robust: must be True or False"),
        ({"robust_scale": [1.0]}, "robust_scale: must be a real number"),
    ],
)
def test_scalar_options_of_the_wrong_type_are_invalid_parameters(rng, option, match):
    X = rng.normal(size=(6, 3)) * 30
    uv = X[:, :2] * 4 + 200
    for fit in (sk.fit_weak_perspective, sk.fit_weak_perspective_batch):
        with pytest.raises(sk.InvalidParameterError, match=match):
            fit(uv if fit is sk.fit_weak_perspective else uv[None], sk.ShapeModel(X), **option)
    # numpy scalars are numbers
    assert sk.fit_weak_perspective(uv, sk.ShapeModel(X), lam=np.float32(1.0), max_iter=np.int64(40)).converged
