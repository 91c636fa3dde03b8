mod common;
use common::*;
use nalgebra::{Vector2, Vector3};
use semkp::full_perspective::fit_full_perspective;
use semkp::{fit_weak_perspective, rotation_error_deg, FitOptions};

#[test]
fn explore() {
    let mut rng = Rng::new(1);
    let opts = FitOptions { lam: 0.0, ..Default::default() };
    for &(p, k, amp, z0) in &[(10, 0, 1.0, 4.0), (10, 2, 1.0, 4.0), (12, 3, 1.0, 4.0), (6, 0, 1.0, 4.0), (6, 1, 1.0, 4.0), (10, 3, 2.0, 6.0), (10, 2, 1.0, 2.5)] {
        let mut errs = vec![];
        let mut fp_errs = vec![];
        let mut iters = vec![];
        let mut nconv = 0;
        for _ in 0..200 {
            let model = random_model(&mut rng, p, k, 1.0);
            let c = coeffs(&mut rng, k, amp);
            let r = rng.rotation();
            let kp = project_weak(&model, &c, &r, 100.0, Vector2::new(320.0, 240.0));
            let fit = fit_weak_perspective(&model, &kp, None, &opts).unwrap();
            errs.push(rotation_error_deg(&fit.rotation, &r));
            iters.push(fit.iterations as f64);
            if fit.converged { nconv += 1; }
            let t = Vector3::new(rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), rng.range(z0, 2.0 * z0));
            let kpf = project_full(&model, &c, &r, &t, &camera());
            let f = fit_full_perspective(&model, &kpf, &camera(), None, None, &opts).unwrap();
            fp_errs.push(rotation_error_deg(&f.rotation, &r));
        }
        let mut e2 = errs.clone();
        let bad = errs.iter().filter(|&&e| e > 0.01).count();
        let fbad = fp_errs.iter().filter(|&&e| e > 0.01).count();
        println!("p={p} k={k} amp={amp} z0={z0}: WP median {:.2e} bad {bad} max {:.3}  conv {nconv} iters {:.0} | FP median {:.2e} bad {fbad} max {:.3}",
            median(&mut e2), errs.iter().cloned().fold(0.0, f64::max), median(&mut iters),
            median(&mut fp_errs.clone()), fp_errs.iter().cloned().fold(0.0, f64::max));
    }
    let model = random_model(&mut rng, 10, 2, 1.0);
    let c = coeffs(&mut rng, 2, 1.0);
    let r = rng.rotation();
    let kp = project_weak(&model, &c, &r, 100.0, Vector2::new(320.0, 240.0));
    let t = Vector3::new(0.1, 0.2, 5.0);
    let kpf = project_full(&model, &c, &r, &t, &camera());
    let o = FitOptions::default();
    let n = 20000;
    let t0 = std::time::Instant::now();
    for _ in 0..n { std::hint::black_box(fit_weak_perspective(&model, &kp, None, &o).unwrap()); }
    println!("WP {:.2} us", t0.elapsed().as_secs_f64() / n as f64 * 1e6);
    let t0 = std::time::Instant::now();
    for _ in 0..n { std::hint::black_box(fit_full_perspective(&model, &kpf, &camera(), None, None, &o).unwrap()); }
    println!("FP {:.2} us", t0.elapsed().as_secs_f64() / n as f64 * 1e6);
    let model = random_model(&mut rng, 10, 0, 1.0);
    let kp = project_weak(&model, &[], &r, 100.0, Vector2::new(320.0, 240.0));
    let kpf = project_full(&model, &[], &r, &t, &camera());
    let t0 = std::time::Instant::now();
    for _ in 0..n { std::hint::black_box(fit_weak_perspective(&model, &kp, None, &o).unwrap()); }
    println!("WP rigid {:.2} us", t0.elapsed().as_secs_f64() / n as f64 * 1e6);
    let t0 = std::time::Instant::now();
    for _ in 0..n { std::hint::black_box(fit_full_perspective(&model, &kpf, &camera(), None, None, &o).unwrap()); }
    println!("FP rigid {:.2} us", t0.elapsed().as_secs_f64() / n as f64 * 1e6);
}
