"""Class-level fits: a held-out model in the span of a PCA basis, the planar choice by the
viewpoint prior, the benchmark's keypoint corruption and ground truth, and typed errors."""

from __future__ import annotations

import numpy as np
import pytest

import semkp_rs as sk
from semkp_rs.class_models import build_class_model
from semkp_rs.class_pose import ViewpointPrior, fit_class
from semkp_rs.evaluation import KeypointCorruption, held_out_class_models, viewpoint_truth
from semkp_rs.render.class_renders import viewpoint_rotation


def _orthographic(X, R, scale=80.0, t=(100.0, 90.0)):
    return scale * (X @ R.T)[:, :2] + np.asarray(t)


def test_leave_one_out_fit_recovers_a_model_in_the_span():
    """Instances planted as mean + 2 modes; the PCA of five of them fits the sixth (never seen,
    but in their span) from its noiseless projection with the exact rotation."""
    rng = np.random.default_rng(3)
    mean = rng.normal(size=(10, 3))
    modes = rng.normal(size=(2, 10, 3)) * 0.3
    instances = {f"{k:02d}": mean + np.tensordot(rng.normal(size=2), modes, 1) for k in range(6)}
    names = [f"kp{j}" for j in range(10)]
    models = {m: dict(zip(names, X)) for m, X in instances.items()}
    held = "05"
    cm = build_class_model("thing", {m: v for m, v in models.items() if m != held}, "planted")
    assert held not in cm.instances and cm.model.num_components <= 2
    for _ in range(20):
        R = viewpoint_rotation(rng.uniform(0, 360), rng.uniform(-10, 40), rng.uniform(-15, 15))
        fit = fit_class(_orthographic(instances[held], R), cm.model)
        assert sk.rotation_error_deg(fit.R, R) < 0.01
        assert fit.status == "converged"


def _square():
    """A vertical square facing −y (a TV screen's corners): planar."""
    return np.array([[-0.5, 0.0, -0.4], [0.5, 0.0, -0.4], [0.5, 0.0, 0.4], [-0.5, 0.0, 0.4]])


def test_planar_prior_picks_the_upright_solution():
    model = sk.ShapeModel(_square())
    prior = ViewpointPrior()
    for az, el in (
        (20.0, 30.0),
        (-35.0, 25.0),
        (160.0, 35.0),
        (70.0, 20.0),
        (40.0, 3.0),
        (250.0, 6.0),
        (300.0, 9.0),
    ):
        R = viewpoint_rotation(az, el, 5.0)
        uv = _orthographic(_square(), R)
        with_prior = fit_class(uv, model, planar="prior", prior=prior)
        by_residual = fit_class(uv, model, planar="residual", prior=prior)
        # Noiseless and orthographic: both mirror poses fit exactly; the mirror is seen from below
        # (elevation −el): outside the prior, or (low views) farther from its middle.
        assert sk.rotation_error_deg(with_prior.R, R) < 1e-4
        alts = [by_residual.R] + [a["R"] for a in by_residual.result.alternatives]
        assert min(sk.rotation_error_deg(A, R) for A in alts) < 1e-4
        assert prior.violation(with_prior.R) == 0.0
    with pytest.raises(sk.InvalidParameterError, match="planar must be one of"):
        fit_class(uv, model, planar="mirror")


def test_prior_violation_measures_degrees_outside():
    prior = ViewpointPrior((-10.0, 40.0), 15.0)
    assert prior.violation(viewpoint_rotation(123.0, 10.0, 3.0)) == 0.0
    assert prior.violation(viewpoint_rotation(0.0, 55.0, 0.0)) == pytest.approx(15.0)
    assert prior.violation(viewpoint_rotation(0.0, -30.0, 25.0)) == pytest.approx(30.0)


def test_corruption_keeps_four_points_and_stays_in_the_box():
    rng = np.random.default_rng(0)
    box = np.array([10.0, 20.0, 100.0, 50.0])
    uv = np.array([[30.0, 40.0]] * 5)
    heavy = KeypointCorruption(noise=0.0, drop=1.0, outliers=0.0)
    for _ in range(20):
        out, w = heavy.apply(rng, uv, box)
        assert (w > 0).sum() == 4  # never fewer than a fit needs
        np.testing.assert_array_equal(out[w > 0], uv[w > 0])
        assert np.all(out[w == 0] != uv[w == 0])  # a dropped point lies anywhere in the box
    moved = KeypointCorruption(noise=0.0, drop=0.0, outliers=1.0)
    out, w = moved.apply(rng, np.array([[-500.0, -500.0]] * 50), box)
    assert np.all(w == 1) and np.all(out >= box[:2]) and np.all(out <= box[:2] + box[2:])
    noisy = KeypointCorruption(noise=0.02, drop=0.0, outliers=0.0)
    out, _ = noisy.apply(rng, np.zeros((20000, 2)), box)
    assert np.std(out) == pytest.approx(2.0, rel=0.03)  # 2 % of the longer side, 100 px


def test_viewpoint_truth_turns_onto_the_ray():
    from semkp_rs.camera import project
    from semkp_rs.poses import ray_rotation

    K = np.array([[200.0, 0.0, 64.0], [0.0, 200.0, 64.0], [0.0, 0.0, 1.0]])
    R = viewpoint_rotation(30.0, 20.0)
    centre = np.array([0.1, -0.2, 0.05])
    t_axis = np.array([0.0, 0.0, 5.0]) - R @ centre  # the centre on the optical axis
    np.testing.assert_allclose(viewpoint_truth(R, t_axis, K, centre), R, atol=1e-12)
    # Off axis, weak perspective sees the object along its ray: turned back onto the ray, the
    # truth is the camera-frame rotation again.
    t_off = t_axis + np.array([1.5, -0.7, 0.0])
    u, v = project(centre[None], R, t_off, K)[0]
    np.testing.assert_allclose(ray_rotation(u, v, K) @ viewpoint_truth(R, t_off, K, centre), R, atol=1e-12)
    assert sk.rotation_error_deg(viewpoint_truth(R, t_off, K, centre), R) > 10.0


def test_full_perspective_reports_the_viewpoint_along_the_ray():
    """With K, the reported rotation is camera-frame and the viewpoint the one seen along the ray,
    as weak perspective reports it: an off-centre object gives the same viewpoint either way."""
    from semkp_rs.camera import project
    from semkp_rs.class_pose import viewpoint_rotation_of
    from semkp_rs.poses import ray_rotation

    rng = np.random.default_rng(5)
    X = rng.normal(size=(9, 3)) * [0.4, 0.6, 0.3]
    model = sk.ShapeModel(X)
    K = np.array([[300.0, 0.0, 112.0], [0.0, 300.0, 112.0], [0.0, 0.0, 1.0]])
    view = viewpoint_rotation(75.0, 18.0, -6.0)
    t = np.array([0.9, -0.6, 6.0])
    u, v = project(np.zeros((1, 3)), np.eye(3), t, K)[0]
    R = ray_rotation(u, v, K) @ view  # the camera-frame rotation of that viewpoint off-centre
    uv = project(X, R, t, K)
    fp = fit_class(uv, model, K=K)
    assert sk.rotation_error_deg(fp.R, R) < 1e-6
    assert sk.rotation_error_deg(viewpoint_rotation_of(fp, K), view) < 1e-6


def test_held_out_class_models_never_contain_the_held_out_models(tmp_path):
    from cad_fixture import write_cad_fixture

    cad = write_cad_fixture(tmp_path)
    models = held_out_class_models(cad, ["box", "wedge"])
    assert models["box"].instances == ("01", "02", "03")
    assert models["wedge"].keypoint_names == sorted(models["wedge"].keypoint_names)
    with pytest.raises(sk.DatasetError, match="no class 'sofa'"):
        held_out_class_models(cad, ["sofa"])
