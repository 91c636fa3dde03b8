//! Fuzzing the fit entry points: random and malformed inputs give `Ok` with finite output or an
//! `Err`, never a panic. CI runs proptest's default 256 cases per property; the long run is
//! `PROPTEST_CASES=1000000 cargo test --release --test fuzz`.
use nalgebra::{Matrix3, Vector2, Vector3};
use proptest::prelude::*;
use semkp::batch::fit_full_perspective_batch;
use semkp::full_perspective::fit_full_perspective;
use semkp::{fit_weak_perspective, Components, FitOptions, Prior, Robust, ShapeModel};

/// Mostly ordinary values, with NaN, ±inf, zeros, huge and tiny magnitudes mixed in.
fn wild() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -500.0..500.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(0.0),
        1 => prop::num::f64::NORMAL,
        1 => -1e-300..1e-300f64,
    ]
}

/// Usually an ordinary value everywhere (so fits run), sometimes wild anywhere.
fn mostly_ordinary() -> impl Strategy<Value = f64> {
    prop_oneof![40 => -500.0..500.0f64, 1 => wild()]
}

fn points3(n: usize) -> impl Strategy<Value = Vec<Vector3<f64>>> {
    let v = || mostly_ordinary();
    prop::collection::vec(
        (v(), v(), v()).prop_map(|(a, b, c)| Vector3::new(a, b, c)),
        n,
    )
}

/// Mean, modes, keypoints, optional weights, K entries, λ.
type Setup = (
    Vec<Vector3<f64>>,
    Vec<Vec<Vector3<f64>>>,
    Vec<Vector2<f64>>,
    Option<Vec<f64>>,
    [f64; 5],
    f64,
);

fn setup() -> impl Strategy<Value = Setup> {
    (4usize..9, 0usize..3).prop_flat_map(|(p, k)| {
        (
            points3(p),
            prop::collection::vec(points3(p), k),
            prop::collection::vec(
                (mostly_ordinary(), mostly_ordinary()).prop_map(|(a, b)| Vector2::new(a, b)),
                p,
            ),
            prop::option::of(prop::collection::vec(
                prop_oneof![30 => 0.0..2.0f64, 1 => wild()],
                p,
            )),
            [wild(), wild(), wild(), wild(), wild()],
            prop_oneof![Just(0.0), 0.0..100.0f64, wild()],
        )
    })
}

fn finite_matrix(m: &Matrix3<f64>) -> bool {
    m.iter().all(|v| v.is_finite())
}

proptest! {
    #[test]
    fn fits_never_panic_and_return_finite_results((mean, basis, kp, w, kv, lam) in setup()) {
        let Ok(model) = ShapeModel::new(mean, basis) else { return Ok(()) };
        let opts = FitOptions { lam: Prior::Fixed(lam), robust: Robust::Off, max_iter: 60, tol: 1e-8 };
        let defaults = FitOptions { max_iter: 60, ..FitOptions::default() };
        for o in [&opts, &defaults] {
            if let Ok(fit) = fit_weak_perspective(&kp, &model, w.as_deref(), o) {
                prop_assert!(finite_matrix(&fit.rotation) && fit.projection.scale.is_finite() && fit.residual.is_finite());
                prop_assert!((fit.rotation.determinant() - 1.0).abs() < 1e-9);
                prop_assert!(fit.lam.is_finite() && fit.iterations <= 60);
            }
        }
        let k = Matrix3::new(kv[0], kv[1], kv[2], 0.0, kv[3], kv[4], 0.0, 0.0, 1.0);
        for o in [&opts, &defaults] {
            if let Ok(fit) = fit_full_perspective(&kp, &k, &model, w.as_deref(), None, o) {
                prop_assert!(finite_matrix(&fit.rotation) && fit.projection.translation.iter().all(|v| v.is_finite()));
                prop_assert!(fit.projection.depths.iter().all(|v| v.is_finite()) && fit.residual.is_finite());
                prop_assert!(fit.iterations <= 60);
            }
        }
        // A plausible camera too, so the fits get past K validation.
        let good_k = Matrix3::new(500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0);
        let _ = fit_full_perspective(&kp, &good_k, &model, w.as_deref(), Some(&Matrix3::identity()), &opts);
        let doubled: Vec<Vector2<f64>> = kp.iter().chain(&kp).copied().collect();
        let _ = fit_full_perspective_batch(&doubled, &good_k, &model, None, &opts);
    }

    #[test]
    fn pca_never_panics(n in 1usize..6, p in 1usize..8, values in prop::collection::vec(wild(), 0..150), var in wild(), count in 0usize..6) {
        let take = (n * p * 3).min(values.len());
        let _ = ShapeModel::from_instances(&values[..take], n, p, Components::Variance(var));
        let _ = ShapeModel::from_instances(&values[..take], n, p, Components::Count(count));
    }
}
