mod common;
use common::*;
use nalgebra::Vector3;
use semkp::full_perspective::fit_full_perspective;
use semkp::FitOptions;
#[test]
fn one() {
    let mut rng = Rng::new(1);
    let model = random_model(&mut rng, 10, 0, 1.0);
    let r = rng.rotation();
    let t = Vector3::new(0.1, 0.2, 5.0);
    let kpf = project_full(&model, &[], &r, &t, &camera());
    let o = FitOptions::default();
    let f = fit_full_perspective(&model, &kpf, &camera(), None, None, &o).unwrap();
    eprintln!("iters {}", f.iterations);
    let t0 = std::time::Instant::now();
    for _ in 0..100000 { std::hint::black_box(fit_full_perspective(&model, &kpf, &camera(), None, None, &o).unwrap()); }
    eprintln!("FP rigid {:.2} us", t0.elapsed().as_secs_f64() / 1e5 * 1e6);
}
