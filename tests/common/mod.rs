//! Synthetic scenes with known pose, shared by the integration tests.
#![allow(dead_code)]

use nalgebra::{Matrix3, Vector2, Vector3};
use semkp::rotation::exp_so3;
use semkp::ShapeModel;

/// A small deterministic generator (SplitMix64) so tests need no RNG crate and never flake.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xD1B5_4A32_D192_ED03)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    pub fn vec3(&mut self) -> Vector3<f64> {
        Vector3::new(self.normal(), self.normal(), self.normal())
    }
    /// Uniform over SO(3) (from a uniform unit quaternion).
    pub fn rotation(&mut self) -> Matrix3<f64> {
        let q =
            nalgebra::Quaternion::new(self.normal(), self.normal(), self.normal(), self.normal());
        nalgebra::UnitQuaternion::from_quaternion(q)
            .to_rotation_matrix()
            .into_inner()
    }
    pub fn small_rotation(&mut self, angle: f64) -> Matrix3<f64> {
        exp_so3(&(self.vec3().normalize() * angle))
    }
}

/// A random deformable model: mean of `p` points with spread ~`size`, `k` modes of ~0.2·size.
pub fn random_model(rng: &mut Rng, p: usize, k: usize, size: f64) -> ShapeModel {
    let mean: Vec<Vector3<f64>> = (0..p).map(|_| rng.vec3() * size).collect();
    let basis: Vec<Vec<Vector3<f64>>> = (0..k)
        .map(|_| (0..p).map(|_| rng.vec3() * (0.2 * size)).collect())
        .collect();
    ShapeModel::new(mean, basis).expect("random model is valid")
}

pub fn coeffs(rng: &mut Rng, k: usize, amplitude: f64) -> Vec<f64> {
    (0..k).map(|_| rng.normal() * amplitude).collect()
}

/// Scaled-orthographic image: `u = s R̄ S(c) + t`.
pub fn project_weak(
    model: &ShapeModel,
    c: &[f64],
    r: &Matrix3<f64>,
    s: f64,
    t: Vector2<f64>,
) -> Vec<Vector2<f64>> {
    (0..model.num_keypoints())
        .map(|j| {
            let y = r * model.point(j, c);
            Vector2::new(y.x, y.y) * s + t
        })
        .collect()
}

pub fn camera() -> Matrix3<f64> {
    Matrix3::new(572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0)
}

/// Perspective image of `S(c)` posed by `(r, t)` through `k`.
pub fn project_full(
    model: &ShapeModel,
    c: &[f64],
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    k: &Matrix3<f64>,
) -> Vec<Vector2<f64>> {
    (0..model.num_keypoints())
        .map(|j| {
            let x = k * (r * model.point(j, c) + t);
            Vector2::new(x.x / x.z, x.y / x.z)
        })
        .collect()
}

pub fn add_noise(rng: &mut Rng, pts: &mut [Vector2<f64>], sigma: f64) {
    for x in pts.iter_mut() {
        *x += Vector2::new(rng.normal(), rng.normal()) * sigma;
    }
}

pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
