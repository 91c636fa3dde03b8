//! Noiseless recovery of known poses over SO(3), for rigid and deformable models.
mod common;
use common::*;
use nalgebra::{Vector2, Vector3};
use semkp::batch::{fit_full_perspective_batch, fit_weak_perspective_batch};
use semkp::full_perspective::fit_full_perspective;
use semkp::{fit_weak_perspective, rotation_error_deg, FitOptions, Prior, Robust};

const EXACT: FitOptions = FitOptions {
    lam: Prior::Fixed(0.0),
    robust: Robust::Off,
    max_iter: 200,
    tol: 1e-8,
};

#[test]
fn weak_perspective_is_exact_on_scaled_orthographic_data() {
    let mut rng = Rng::new(1);
    for &(p, k) in &[(6, 0), (10, 0), (10, 2), (12, 3), (20, 3)] {
        let mut exact = 0;
        let trials = 100;
        for _ in 0..trials {
            let model = random_model(&mut rng, p, k, 1.0);
            let c = coeffs(&mut rng, k, 1.0);
            let r = rng.rotation();
            let s = rng.range(20.0, 200.0);
            let t = Vector2::new(rng.range(0.0, 640.0), rng.range(0.0, 480.0));
            let fit =
                fit_weak_perspective(&project_weak(&model, &c, &r, s, t), &model, None, &EXACT)
                    .unwrap();
            if rotation_error_deg(&fit.rotation, &r) < 0.01 {
                exact += 1;
                assert!(
                    fit.converged(),
                    "{:?} after {} iterations",
                    fit.status,
                    fit.iterations
                );
                assert!(
                    (fit.projection.scale - s).abs() < 1e-6 * s,
                    "scale {} vs {s}",
                    fit.projection.scale
                );
                assert!((fit.projection.translation - t).norm() < 1e-5 * s);
                for (a, b) in fit.coeffs.iter().zip(&c) {
                    assert!((a - b).abs() < 1e-5);
                }
            }
        }
        // Rigid: always. Deformable: a rare local minimum is allowed (measured: ≤ 1%).
        let needed = if k == 0 { trials } else { trials * 97 / 100 };
        assert!(exact >= needed, "p={p} k={k}: {exact}/{trials} exact");
    }
}

#[test]
fn full_perspective_is_exact_on_perspective_data() {
    let mut rng = Rng::new(2);
    let cam = camera();
    for &(p, k) in &[(6, 0), (10, 0), (10, 2), (12, 3)] {
        for _ in 0..100 {
            let model = random_model(&mut rng, p, k, 1.0);
            let c = coeffs(&mut rng, k, 1.0);
            let r = rng.rotation();
            let t = Vector3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(8.0, 16.0),
            );
            let fit = fit_full_perspective(
                &project_full(&model, &c, &r, &t, &cam),
                &cam,
                &model,
                None,
                None,
                &EXACT,
            )
            .unwrap();
            assert!(fit.converged() && fit.projection.points_behind_camera == 0);
            assert!(rotation_error_deg(&fit.rotation, &r) < 0.01, "p={p} k={k}");
            assert!((fit.projection.translation - t).norm() < 1e-7 * t.norm());
            for (j, z) in fit.projection.depths.iter().enumerate() {
                assert!((z - (r * model.point(j, &c) + t).z).abs() < 1e-7 * t.z);
            }
        }
    }
}

#[test]
fn batches_equal_single_fits() {
    let mut rng = Rng::new(3);
    let cam = camera();
    let model = random_model(&mut rng, 10, 2, 1.0);
    let mut kps = Vec::new();
    for _ in 0..64 {
        let c = coeffs(&mut rng, 2, 1.0);
        let r = rng.rotation();
        let mut uv = project_full(&model, &c, &r, &Vector3::new(0.2, -0.1, 10.0), &cam);
        add_noise(&mut rng, &mut uv, 1.0);
        kps.extend(uv);
    }
    let opts = FitOptions::default();
    let fp = fit_full_perspective_batch(&kps, &cam, &model, None, &opts).unwrap();
    let wp = fit_weak_perspective_batch(&kps, &model, None, &opts).unwrap();
    for i in [0, 31, 63] {
        let one = fit_full_perspective(&kps[i * 10..(i + 1) * 10], &cam, &model, None, None, &opts)
            .unwrap();
        assert_eq!(one, fp[i]);
        assert_eq!(
            fit_weak_perspective(&kps[i * 10..(i + 1) * 10], &model, None, &opts).unwrap(),
            wp[i]
        );
    }
}
