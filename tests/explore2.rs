mod common;
use common::*;
use nalgebra::Vector2;
use semkp::{fit_weak_perspective, FitOptions};
#[test]
fn one() {
    let mut rng = Rng::new(1);
    let model = random_model(&mut rng, 10, 2, 1.0);
    let c = coeffs(&mut rng, 2, 1.0);
    let r = rng.rotation();
    let kp = project_weak(&model, &c, &r, 100.0, Vector2::new(320.0, 240.0));
    let f = fit_weak_perspective(&model, &kp, None, &FitOptions::default()).unwrap();
    println!("{:?}", f.iterations);
}
