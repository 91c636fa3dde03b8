"""BOP results files: write / read / check round trip, the checker's rules, and evaluate's output."""

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.bop_results import Estimate, check_results, estimate_of, read_results, write_results
from semkp_rs.cli import sample_dataset
from semkp_rs.evaluation import evaluate
from semkp_rs.synthetic import random_rotation


def _estimates(rng, times=(0.5, 0.5, 0.25)):
    ids = [(2, 801, 1), (2, 801, 5), (2, 802, 1)]
    return [
        Estimate(s, i, o, 0.7, random_rotation(rng), rng.normal(size=3) * 100, t)
        for (s, i, o), t in zip(ids, times)
    ]


def test_round_trip(rng, tmp_path):
    est = _estimates(rng)
    path = write_results(tmp_path / "r.csv", est)
    back = read_results(path)
    assert [(e.scene_id, e.im_id, e.obj_id, e.time) for e in back] == [
        (e.scene_id, e.im_id, e.obj_id, e.time) for e in est
    ]
    for a, b in zip(est, back):
        assert np.allclose(a.R, b.R, atol=1e-8) and np.allclose(a.t, b.t, atol=1e-6)
    check_results(path)
    assert not list(tmp_path.glob(".r.csv.*"))  # no temporary file left


def test_the_checkers_rules(rng, tmp_path):
    # One time per image: the rule bop_toolkit's checker rejected our earlier files on.
    with pytest.raises(sk.DatasetError, match="scene 2 and image 801 is not the same"):
        write_results(tmp_path / "r.csv", _estimates(rng, times=(0.5, 0.4, 0.25)))
    assert not (tmp_path / "r.csv").exists()
    bad = _estimates(rng)
    bad[1] = Estimate(2, 801, 5, float("nan"), bad[1].R, bad[1].t, 0.5)
    with pytest.raises(sk.DatasetError, match="score"):
        write_results(tmp_path / "r.csv", bad)
    good = write_results(tmp_path / "g.csv", _estimates(rng))
    lines = good.read_text().splitlines()
    for text, message in [
        ("scene,im,obj,score,R,t,time\n" + "\n".join(lines[1:]), "header"),
        ("\n".join(lines[:1] + ["2,801,1,0.7,1 0 0 0 1 0 0 0,0 0 1,0.5"]), "malformed"),
        ("\n".join(lines[:1] + ["2,801,1,0.7,1 0 0 0 1 0 0 0 1,0 0 1"]), "columns"),
        ("\n".join(lines[:1] + ["2,x,1,0.7,1 0 0 0 1 0 0 0 1,0 0 1,0.5"]), "malformed"),
        ("\n".join(lines[:1] + ["2,801,1,0.7,1 0 0 0 1 0 0 0 1,0 0 1,-3"]), "time"),
    ]:
        (tmp_path / "x.csv").write_text(text)
        with pytest.raises(sk.DatasetError, match=message):
            check_results(tmp_path / "x.csv")


def test_evaluate_writes_files_the_checker_accepts(tmp_path):
    estimator = sk.PoseEstimator.from_files(threads=1)
    evaluate(sample_dataset(), tmp_path, estimator, image_ids=(801, 801), overlays=0, progress=False)
    for name in ("results.csv", "results_epnp.csv", "results_fp-uniform.csv"):
        est = read_results(tmp_path / name)
        assert len(est) == 8 and len({e.time for e in est}) == 1 and est[0].time > 0


def test_one_row_builder_for_every_writer():
    R, t = np.eye(3), np.array([1.0, 2.0, 300.0])
    e = estimate_of(2, 801, 5, R=R.tolist(), t=t.tolist(), pose_score=None, image_time=0.25)
    # A pose without a score (no pose-score calibration) scores 0; lists become arrays.
    assert e == Estimate(2, 801, 5, 0.0, e.R, e.t, 0.25)
    assert np.array_equal(e.R, R) and e.t.dtype == np.float64
    assert estimate_of(2, 801, 5, R=R, t=t, pose_score=0.8, image_time=0.25).score == 0.8
    assert estimate_of(2, 801, 5, R=R, t=t, pose_score=0.8, image_time=0.25, failed=True) is None
    # No metric pose, no row: a failed fit, a JSON null (read as NaN), a non-finite or odd shape.
    nulled = [[1.0, None, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    for bad_R, bad_t in ((None, t), (R, None), (nulled, t), (R, [1.0, float("inf"), 3.0]), (R[:2], t)):
        assert estimate_of(2, 801, 5, R=bad_R, t=bad_t, pose_score=0.5, image_time=0.25) is None
