//! Round 2 of the core: the robust loss, the automatic prior, stop reasons and the planar ambiguity.
mod common;
use common::*;
use nalgebra::{Vector2, Vector3};
use semkp::full_perspective::fit_full_perspective;
use semkp::{
    fit_weak_perspective, rotation_error_deg, FitOptions, FitStatus, Prior, Robust, ShapeModel,
};

/// A rigid 10-point object at 6-10 units, σ = 1 px; `bad` keypoints then replaced by points
/// anywhere in the object's image box enlarged by 50%, at full weight.
struct OutlierScene {
    model: ShapeModel,
    clean: Vec<Vector2<f64>>,
    uv: Vec<Vector2<f64>>,
    rotation: nalgebra::Matrix3<f64>,
    outliers: Vec<usize>,
}

fn anywhere_in_box(rng: &mut Rng, uv: &mut [Vector2<f64>], bad: &[usize]) {
    let (mut lo, mut hi) = (uv[0], uv[0]);
    for x in uv.iter() {
        lo = lo.inf(x);
        hi = hi.sup(x);
    }
    let pad = (hi - lo) * 0.25;
    for &j in bad {
        uv[j] = Vector2::new(
            rng.range(lo.x - pad.x, hi.x + pad.x),
            rng.range(lo.y - pad.y, hi.y + pad.y),
        );
    }
}

fn outlier_scene(rng: &mut Rng, bad: usize) -> OutlierScene {
    let model = random_model(rng, 10, 0, 1.0);
    let rotation = rng.rotation();
    let t = Vector3::new(
        rng.range(-0.5, 0.5),
        rng.range(-0.5, 0.5),
        rng.range(6.0, 10.0),
    );
    let mut clean = project_full(&model, &[], &rotation, &t, &camera());
    add_noise(rng, &mut clean, 1.0);
    let mut uv = clean.clone();
    let outliers: Vec<usize> = (0..bad).map(|i| (3 * i + 1) % 10).collect();
    anywhere_in_box(rng, &mut uv, &outliers);
    OutlierScene {
        model,
        clean,
        uv,
        rotation,
        outliers,
    }
}

/// RMS distance of the keypoints from their centroid, px.
fn spread(uv: &[Vector2<f64>]) -> f64 {
    let c = uv.iter().sum::<Vector2<f64>>() / uv.len() as f64;
    (uv.iter().map(|x| (x - c).norm_squared()).sum::<f64>() / uv.len() as f64).sqrt()
}

#[test]
fn robust_fits_drop_confident_outliers_and_flag_them() {
    let mut rng = Rng::new(11);
    let (mut robust_err, mut ls_err, mut clean_err) = (Vec::new(), Vec::new(), Vec::new());
    let (mut gross, mut gross_found) = (0, 0);
    let (mut wp_gross, mut wp_found, mut wp_err) = (0, 0, Vec::new());
    let trials = 100;
    let cam = camera();
    let defaults = FitOptions::default();
    for _ in 0..trials {
        let sc = outlier_scene(&mut rng, 2);
        let fit = |uv: &[Vector2<f64>], o: &FitOptions| {
            fit_full_perspective(uv, &cam, &sc.model, None, None, o).unwrap()
        };
        let clean = fit(&sc.clean, &defaults);
        let robust = fit(&sc.uv, &defaults);
        let plain = fit(&sc.uv, &FitOptions::least_squares(0.0));
        clean_err.push(rotation_error_deg(&clean.rotation, &sc.rotation));
        robust_err.push(rotation_error_deg(&robust.rotation, &sc.rotation));
        ls_err.push(rotation_error_deg(&plain.rotation, &sc.rotation));
        // Every outlier moved by more than the keypoint spread must be flagged.
        let s = spread(&sc.clean);
        for &j in &sc.outliers {
            if (sc.uv[j] - sc.clean[j]).norm() > s {
                gross += 1;
                gross_found += usize::from(!robust.inliers[j]);
            }
        }
        assert!(plain.inliers.iter().all(|&x| x));
        assert_eq!(plain.robust_scale, None);
        assert!(robust.robust_scale.is_some_and(|c| c > 0.0));
        // Weak perspective on a scaled-orthographic image with outliers of the same kind.
        let r = sc.rotation;
        let mut uvw = project_weak(&sc.model, &[], &r, 80.0, Vector2::new(320.0, 240.0));
        add_noise(&mut rng, &mut uvw, 1.0);
        let before = uvw.clone();
        anywhere_in_box(&mut rng, &mut uvw, &sc.outliers);
        let wp = fit_weak_perspective(&uvw, &sc.model, None, &defaults).unwrap();
        let sw = spread(&before);
        for &j in &sc.outliers {
            if (uvw[j] - before[j]).norm() > sw {
                wp_gross += 1;
                wp_found += usize::from(!wp.inliers[j]);
            }
        }
        wp_err.push(rotation_error_deg(&wp.rotation, &r));
    }
    let (rob, ls, clean) = (
        median(&mut robust_err),
        median(&mut ls_err),
        median(&mut clean_err),
    );
    assert!(
        gross_found * 100 >= gross * 95,
        "FP flagged {gross_found}/{gross} gross outliers"
    );
    assert!(
        wp_found * 100 >= wp_gross * 95,
        "WP flagged {wp_found}/{wp_gross} gross outliers"
    );
    assert!(rob < 1.3 * clean, "robust {rob}° vs outlier-free {clean}°");
    assert!(
        ls > 3.0 * rob,
        "least squares {ls}° should be far worse than robust {rob}°"
    );
    let wp_med = median(&mut wp_err);
    assert!(wp_med < 1.0, "WP median {wp_med}°");
}

#[test]
fn defaults_are_exact_on_noiseless_data() {
    let mut rng = Rng::new(12);
    let cam = camera();
    for &(p, k) in &[(8, 0), (10, 2), (12, 3)] {
        let mut exact = 0;
        for _ in 0..40 {
            let model = random_model(&mut rng, p, k, 1.0);
            let c = coeffs(&mut rng, k, 1.0);
            let r = rng.rotation();
            let t = Vector3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(8.0, 16.0),
            );
            let uv = project_full(&model, &c, &r, &t, &cam);
            let fit = fit_full_perspective(&uv, &cam, &model, None, None, &FitOptions::default())
                .unwrap();
            assert!(
                fit.inliers.iter().all(|&x| x),
                "noiseless keypoints are inliers"
            );
            if rotation_error_deg(&fit.rotation, &r) < 0.01 {
                exact += 1;
                assert!(
                    fit.lam < 1e-6,
                    "the estimated prior vanishes without noise: {}",
                    fit.lam
                );
            }
            let s = 100.0;
            let uvw = project_weak(&model, &c, &r, s, Vector2::new(320.0, 240.0));
            let wp = fit_weak_perspective(&uvw, &model, None, &FitOptions::default()).unwrap();
            assert!(wp.inliers.iter().all(|&x| x));
        }
        assert!(
            exact >= 39,
            "p={p} k={k}: {exact}/40 exact with default options"
        );
    }
}

#[test]
fn coefficient_spread_is_the_prior_unit() {
    // Scaling the modes by a and stating coeff_std = 1/a is the same model: same pose, c × 1/a.
    let mut rng = Rng::new(13);
    let model = random_model(&mut rng, 10, 2, 1.0);
    let a = 4.0;
    let scaled_basis: Vec<Vec<Vector3<f64>>> = (0..2)
        .map(|i| model.mode(i).iter().map(|x| x * a).collect())
        .collect();
    let scaled = ShapeModel::new(model.mean().to_vec(), scaled_basis)
        .unwrap()
        .with_coeff_std(vec![1.0 / a; 2])
        .unwrap();
    let c = coeffs(&mut rng, 2, 1.0);
    let r = rng.rotation();
    let mut uv = project_weak(&model, &c, &r, 80.0, Vector2::new(300.0, 200.0));
    add_noise(&mut rng, &mut uv, 2.0);
    let opts = FitOptions::least_squares(4.0);
    let f1 = fit_weak_perspective(&uv, &model, None, &opts).unwrap();
    let f2 = fit_weak_perspective(&uv, &scaled, None, &opts).unwrap();
    let angle = rotation_error_deg(&f1.rotation, &f2.rotation);
    assert!(angle < 1e-4, "{angle}°");
    for (x, y) in f1.coeffs.iter().zip(&f2.coeffs) {
        assert!(
            (x - y * a).abs() < 1e-5 * (1.0 + x.abs()),
            "{x} vs {}",
            y * a
        );
    }
    assert!(ShapeModel::new(model.mean().to_vec(), vec![])
        .unwrap()
        .with_coeff_std(vec![1.0])
        .is_err());
    assert!(model.clone().with_coeff_std(vec![1.0, 0.0]).is_err());
    assert!(model.with_coeff_std(vec![1.0, f64::NAN]).is_err());
}

#[test]
fn every_fit_says_why_it_stopped() {
    let mut rng = Rng::new(14);
    let model = random_model(&mut rng, 10, 2, 1.0);
    let r = rng.rotation();
    let mut uv = project_full(
        &model,
        &[0.3, -0.2],
        &r,
        &Vector3::new(0.0, 0.0, 8.0),
        &camera(),
    );
    add_noise(&mut rng, &mut uv, 1.0);
    let capped = FitOptions {
        max_iter: 1,
        tol: 0.0,
        ..FitOptions::default()
    };
    let fit = fit_full_perspective(&uv, &camera(), &model, None, None, &capped).unwrap();
    assert_eq!(fit.status, FitStatus::MaxIterations);
    assert!(!fit.converged() && fit.iterations <= 1);
    let wp = fit_weak_perspective(&uv, &model, None, &capped).unwrap();
    assert!(matches!(
        wp.status,
        FitStatus::MaxIterations | FitStatus::Stalled
    ));
    assert!(!wp.converged() && wp.iterations <= 1);
    let fine =
        fit_full_perspective(&uv, &camera(), &model, None, None, &FitOptions::default()).unwrap();
    assert_eq!(fine.status, FitStatus::Converged);
    assert!(fine.converged() && fine.iterations <= 200);
    assert_eq!(
        FitStatus::PointsBehindCamera.as_str(),
        "points_behind_camera"
    );
}

/// Four coplanar keypoints (a TV monitor's corners), as the paper's failure case.
fn monitor() -> ShapeModel {
    let corners = vec![
        Vector3::new(-0.38, 0.0, -0.24),
        Vector3::new(0.38, 0.0, -0.24),
        Vector3::new(0.38, 0.0, 0.3),
        Vector3::new(-0.38, 0.0, 0.3),
    ];
    ShapeModel::new(corners, vec![]).unwrap()
}

#[test]
fn planar_shapes_return_both_solutions_and_perspective_picks_the_truth() {
    let mut rng = Rng::new(15);
    let model = monitor();
    let cam = camera();
    let trials = 300;
    let (mut wp_found, mut fp_found, mut fp_right) = (0, 0, 0);
    for _ in 0..trials {
        let r = rng.rotation();
        let t = Vector3::new(
            rng.range(-0.2, 0.2),
            rng.range(-0.2, 0.2),
            rng.range(1.5, 3.0),
        );
        let uv = project_full(&model, &[], &r, &t, &cam);
        let Ok(fp) = fit_full_perspective(&uv, &cam, &model, None, None, &FitOptions::default())
        else {
            continue; // an edge-on view projects the corners onto a line
        };
        let near = |rot: &nalgebra::Matrix3<f64>| rotation_error_deg(rot, &r) < 0.5;
        if near(&fp.rotation) {
            fp_right += 1;
        }
        if near(&fp.rotation) || fp.alternatives.iter().any(|a| near(&a.rotation)) {
            fp_found += 1;
        }
        // Weak perspective on the scaled-orthographic image: the reversal is an exact tie.
        let uvw = project_weak(&model, &[], &r, 300.0, Vector2::new(320.0, 240.0));
        let wp = fit_weak_perspective(&uvw, &model, None, &FitOptions::default()).unwrap();
        if near(&wp.rotation) || wp.alternatives.iter().any(|a| near(&a.rotation)) {
            wp_found += 1;
        }
        assert!(
            wp.alternatives.len() == 1,
            "a planar shape always reports its reversal"
        );
    }
    assert!(
        wp_found >= trials * 99 / 100,
        "WP: truth among solutions {wp_found}/{trials}"
    );
    assert!(
        fp_found >= trials * 99 / 100,
        "FP: truth among solutions {fp_found}/{trials}"
    );
    assert!(
        fp_right >= trials * 95 / 100,
        "FP picked the truth {fp_right}/{trials}"
    );
}

#[test]
fn invalid_robust_scale_is_rejected() {
    let mut rng = Rng::new(16);
    let model = random_model(&mut rng, 6, 0, 1.0);
    let uv = project_weak(&model, &[], &rng.rotation(), 50.0, Vector2::new(0.0, 0.0));
    for c in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let opts = FitOptions {
            robust: Robust::Scale(c),
            ..FitOptions::default()
        };
        assert!(fit_weak_perspective(&uv, &model, None, &opts).is_err());
    }
    let opts = FitOptions {
        lam: Prior::Fixed(-1.0),
        ..FitOptions::default()
    };
    assert!(fit_weak_perspective(&uv, &model, None, &opts).is_err());
}

#[test]
fn no_fit_spends_more_than_max_iter() {
    let mut rng = Rng::new(17);
    let cam = camera();
    for max_iter in 1..12 {
        for k in [0, 2] {
            let model = random_model(&mut rng, 10, k, 1.0);
            let c = coeffs(&mut rng, k, 1.0);
            let r = rng.rotation();
            let mut uv = project_full(&model, &c, &r, &Vector3::new(0.1, 0.0, 7.0), &cam);
            add_noise(&mut rng, &mut uv, 2.0);
            uv[3] += Vector2::new(90.0, -60.0);
            let opts = FitOptions {
                max_iter,
                tol: 0.0,
                ..FitOptions::default()
            };
            let wp = fit_weak_perspective(&uv, &model, None, &opts).unwrap();
            let fp = fit_full_perspective(&uv, &cam, &model, None, None, &opts).unwrap();
            assert!(
                wp.iterations <= max_iter,
                "WP {} > {max_iter}",
                wp.iterations
            );
            assert!(
                fp.iterations <= max_iter,
                "FP {} > {max_iter}",
                fp.iterations
            );
            assert!(
                !wp.converged() && !fp.converged(),
                "tol = 0 never converges"
            );
        }
    }
}
