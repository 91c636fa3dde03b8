"""Pose hypotheses scored against the heatmaps: a planted wrong argmax with the right second peak."""

from __future__ import annotations

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.codec import HeatmapCodec
from semkp_rs.fitting import fit_object
from semkp_rs.hypotheses import (
    REFINE_TOLERANCE,
    draw_subsets,
    heatmap_score,
    hypothesis_fit,
    local_peaks,
    project_pose,
    sample_heatmaps,
)
from semkp_rs.poses import Method, Weighting
from semkp_rs.synthetic import random_rotation

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def _scene(seed: int, wrong: int):
    """An 8-keypoint rigid object, its heatmaps with ``wrong`` keypoints' argmax (value 1) planted
    where a second, consistent pose — the object turned half round — puts them, and their true
    place second (value 0.7): a symmetric-looking object's confusion."""
    rng = np.random.default_rng(seed)
    model = sk.ShapeModel(rng.normal(scale=40.0, size=(8, 3)))
    R, t = random_rotation(rng), np.array([10.0, -5.0, 700.0])
    cam = model.mean @ R.T + t
    uv = (cam @ K.T)[:, :2] / (cam @ K.T)[:, 2:]
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    box = np.r_[lo - 10, hi - lo + 20]
    codec = HeatmapCodec(128, 32)
    crop = codec.crop(box)
    heat = codec.to_heatmap(crop, uv)
    maps = codec.targets(heat)
    half_turn = np.diag([-1.0, -1.0, 1.0])
    cam2 = model.mean @ (R @ half_turn).T + t
    decoys = codec.to_heatmap(crop, (cam2 @ K.T)[:, :2] / (cam2 @ K.T)[:, 2:])
    for j in range(wrong):
        maps[j] = np.maximum(0.7 * codec.targets(heat[j : j + 1])[0], codec.targets(decoys[j : j + 1])[0])
    return model, R, t, uv, codec, crop, maps


def _base(model, codec, crop, maps):
    from semkp_rs.heatmaps import decode_heatmaps

    pos, conf = decode_heatmaps(maps)
    kp = codec.to_image(crop, pos)
    return fit_object(1, model, kp, conf, K=K, dist=None, method=Method.FP, weighting=Weighting.CONFIDENCE,
                      options=sk.FitOptions(), name="thing")  # fmt: skip


def _hypotheses(base, model, maps, crop, codec, samples):
    return hypothesis_fit(
        base, model, maps, crop, codec, K=K, method=Method.FP, weighting=Weighting.CONFIDENCE,
        options=sk.FitOptions(), samples=samples, rng=np.random.default_rng(0),
    )  # fmt: skip


def test_local_peaks_and_sampling():
    maps = np.zeros((2, 8, 8), np.float32)
    maps[0, 2, 3], maps[0, 6, 6] = 1.0, 0.5
    pos, val = local_peaks(maps, k=3)
    assert np.allclose(pos[0, :2], [[3.5, 2.5], [6.5, 6.5]]) and np.allclose(val[0], [1.0, 0.5, 0.0])
    assert np.all(val[1] == 0)  # no maximum at all
    assert sample_heatmaps(maps, np.array([[3.5, 2.5], [100.0, 0.0]])).tolist() == [1.0, 0.0]
    assert heatmap_score(maps[:1], np.array([[3.5, 2.5]])) == pytest.approx(0.0)
    weights, pick = draw_subsets(np.array([[1.0, 0.5, 0.0]] * 8), 50, np.random.default_rng(0))
    assert (weights.sum(axis=1) == 6).all() and set(np.unique(pick)) <= {0, 1}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hypotheses_recover_the_pose_a_wrong_argmax_spoils(seed):
    model, R, t, uv, codec, crop, maps = _scene(seed, wrong=5)  # most: the plain fit takes the decoy
    base = _base(model, codec, crop, maps)
    assert base.pose is None or sk.rotation_error_deg(base.pose.R, R) > 5.0  # the plain fit is spoilt
    pose = _hypotheses(base, model, maps, crop, codec, 128)
    assert sk.rotation_error_deg(pose.R, R) < 2.0 and np.linalg.norm(pose.t - t) < 10.0
    if base.pose is not None:  # the score orders the right pose above the spoilt one
        spoilt = heatmap_score(maps, codec.to_heatmap(crop, project_pose(base.pose, model, base.coeffs, K)))
        assert pose.heatmap_score > spoilt + 0.1
    again = _hypotheses(base, model, maps, crop, codec, 128)
    assert np.array_equal(again.R, pose.R)  # deterministic with a seed


def test_a_right_plain_fit_is_kept():
    model, R, t, uv, codec, crop, maps = _scene(4, wrong=0)
    base = _base(model, codec, crop, maps)
    pose = _hypotheses(base, model, maps, crop, codec, 32)
    assert sk.rotation_error_deg(pose.R, R) < 1.0


@pytest.mark.parametrize("bad", [-1, 1.5, "8", 10**6, True])
def test_hypotheses_option_is_validated(bad):
    det = sk.KeypointDetector(threads=1)
    with pytest.raises(sk.InvalidParameterError, match="hypotheses"):
        sk.PoseEstimator(det, {}, hypotheses=bad)


def test_the_pipeline_with_hypotheses_is_deterministic_and_scored():
    frame = sk.BopDataset(sk.files.asset_path("lmo_sample"), split="test")
    insts = frame.instances[:4]
    image = frame.load_rgb(insts[0].image_path)
    args = ([i.bbox_visib for i in insts], [i.obj_id for i in insts])

    def poses(**kw):
        return sk.PoseEstimator.from_files(threads=1, **kw).estimate(image, *args, color="rgb", K=insts[0].K)

    a, b, plain = poses(hypotheses=16), poses(hypotheses=16), poses(hypotheses=0)
    for p, q, r in zip(a, b, plain):
        assert np.array_equal(p.R, q.R) and p.heatmap_score == q.heatmap_score
        assert p.pose_score == q.pose_score and 0.0 <= p.pose_score <= 1.0 and p.heatmaps is None
        # The best-scoring hypothesis explains the heatmaps at least as well as the plain fit
        # (within the refit's tolerance), and every pose is scored.
        assert np.log(0.02) <= r.heatmap_score <= 0.0 and 0.0 <= r.pose_score <= 1.0
        assert p.heatmap_score >= r.heatmap_score - REFINE_TOLERANCE


def test_cli_hypotheses_option(tmp_path, capsys):
    from semkp_rs.cli import main, sample_dataset

    with pytest.raises(SystemExit) as stop:  # argparse's own type check: one line, exit 2
        main(["evaluate", "--dataset", str(sample_dataset()), "--out", str(tmp_path / "e"),
              "--hypotheses", "2.5"])  # fmt: skip
    assert stop.value.code == 2 and "Traceback" not in capsys.readouterr().err
    for bad in ("-1", "100000"):
        assert main(["evaluate", "--dataset", str(sample_dataset()), "--out", str(tmp_path / "e"),
                     "--hypotheses", bad, "--method", "fp"]) == 2  # fmt: skip
        err = capsys.readouterr().err
        assert "hypotheses" in err and "Traceback" not in err
    assert main(["evaluate", "--dataset", str(sample_dataset()), "--out", str(tmp_path / "e"),
                 "--hypotheses", "8", "--method", "fp", "--overlays", "0"]) == 0  # fmt: skip
    assert (tmp_path / "e" / "results.csv").is_file()


def test_hypotheses_and_the_second_look_give_the_serial_results_on_more_threads():
    frame = sk.BopDataset(sk.files.asset_path("lmo_sample"), split="test")
    insts = [i for i in frame.instances if i.im_id == frame.instances[0].im_id]
    image = frame.load_rgb(insts[0].image_path)
    runs = [
        sk.PoseEstimator.from_files(threads=t, second_look=True).estimate(
            image, [i.bbox_visib for i in insts], [i.obj_id for i in insts], color="rgb", K=insts[0].K
        )
        for t in (1, 2)
    ]
    for a, b in zip(*runs):
        assert np.array_equal(a.R, b.R) and np.array_equal(a.t, b.t) and np.array_equal(a.box, b.box)
        assert a.pose_score == b.pose_score and a.heatmap_score == b.heatmap_score


def test_a_class_prior_keeps_two_channels_on_one_corner_from_turning_a_monitor_edge_on():
    """The class network's heatmaps of a real monitor seen from the front (tests/data): its left and
    right channels each peak on one corner, their second peaks on the other. The heatmaps alone
    prefer the monitor edge-on (the argmax pairs on two points), the class's viewpoint prior a
    monitor seen from the front."""
    from pathlib import Path

    from semkp_rs.class_fit import DEFAULT_PRIOR, class_solution, prior_penalty
    from semkp_rs.heatmaps import decode_heatmaps

    data = np.load(Path(__file__).parent / "data" / "monitor_heatmaps.npz")
    maps, box, model = data["heatmaps"].astype(np.float32), data["box"], sk.ShapeModel(data["mean"])
    codec = HeatmapCodec(128, 32)  # the class network's geometry (its crop margin, the default)
    crop = codec.crop(box)
    pos, conf = decode_heatmaps(maps)
    kp = codec.to_image(crop, pos)
    solution = class_solution("prior", DEFAULT_PRIOR)
    base = fit_object(1, model, kp, conf, K=None, dist=None, method=Method.WP, weighting=Weighting.CONFIDENCE,
                      options=sk.FitOptions(), name="tvmonitor", solution=solution)  # fmt: skip

    def run(penalty):
        return hypothesis_fit(
            base, model, maps, crop, codec, K=None, method=Method.WP, weighting=Weighting.CONFIDENCE,
            options=sk.FitOptions(), samples=64, rng=np.random.default_rng(0), solution=solution,
            penalty=penalty,
        )  # fmt: skip

    plain, prior = run(None), run(prior_penalty(DEFAULT_PRIOR, None))
    assert DEFAULT_PRIOR.violation(plain.R) > 20.0  # edge-on, turned far outside the prior
    assert DEFAULT_PRIOR.violation(prior.R) == 0.0
    got = codec.to_heatmap(crop, project_pose(prior.pose, model, prior.coeffs, None))
    assert np.ptp(got[:, 0]) > 20 and np.ptp(got[:, 1]) > 15  # four corners apart: a monitor, not a line
