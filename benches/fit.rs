//! criterion: single fits and batches of 10⁴ for p=10,k=2 and p=12,k=3 (plus rigid p=10).
use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use nalgebra::{Matrix3, Vector2, Vector3};
use semkp::batch::{fit_full_perspective_batch, fit_weak_perspective_batch};
use semkp::full_perspective::fit_full_perspective;
use semkp::{fit_weak_perspective, FitOptions, ShapeModel};

/// Deterministic inputs: a LINEMOD-like camera, objects ~10 spreads away, σ = 1 px noise.
struct Scene {
    model: ShapeModel,
    keypoints: Vec<Vector2<f64>>,
    k: Matrix3<f64>,
}

fn lcg(state: &mut u64) -> f64 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

fn scene(p: usize, k: usize, n: usize) -> Scene {
    let mut s = 42u64;
    let v3 = |s: &mut u64| Vector3::new(lcg(s), lcg(s), lcg(s));
    let mean: Vec<Vector3<f64>> = (0..p).map(|_| v3(&mut s) * 50.0).collect();
    let basis: Vec<Vec<Vector3<f64>>> = (0..k)
        .map(|_| (0..p).map(|_| v3(&mut s) * 10.0).collect())
        .collect();
    let model = ShapeModel::new(mean, basis).expect("valid model");
    let cam = Matrix3::new(572.4, 0.0, 325.3, 0.0, 573.6, 242.0, 0.0, 0.0, 1.0);
    let mut keypoints = Vec::with_capacity(n * p);
    for _ in 0..n {
        let r = semkp::rotation::exp_so3(&(v3(&mut s) * 3.0));
        let t = Vector3::new(
            30.0 * lcg(&mut s),
            30.0 * lcg(&mut s),
            600.0 + 100.0 * lcg(&mut s),
        );
        let c: Vec<f64> = (0..k).map(|_| lcg(&mut s)).collect();
        for j in 0..p {
            let x = cam * (r * model.point(j, &c) + t);
            keypoints.push(Vector2::new(
                x.x / x.z + lcg(&mut s),
                x.y / x.z + lcg(&mut s),
            ));
        }
    }
    Scene {
        model,
        keypoints,
        k: cam,
    }
}

fn single(c: &mut Criterion) {
    let opts = FitOptions::default();
    for &(p, k) in &[(10, 0), (10, 2), (12, 3)] {
        let sc = scene(p, k, 256);
        let mut g = c.benchmark_group(format!("single p={p} k={k}"));
        let mut i = 0;
        g.bench_function("weak perspective", |b| {
            b.iter_batched(
                || {
                    i = (i + 1) % 256;
                    i
                },
                |i| fit_weak_perspective(&sc.keypoints[i * p..(i + 1) * p], &sc.model, None, &opts),
                BatchSize::SmallInput,
            )
        });
        g.bench_function("full perspective", |b| {
            b.iter_batched(
                || {
                    i = (i + 1) % 256;
                    i
                },
                |i| {
                    fit_full_perspective(
                        &sc.keypoints[i * p..(i + 1) * p],
                        &sc.k,
                        &sc.model,
                        None,
                        None,
                        &opts,
                    )
                },
                BatchSize::SmallInput,
            )
        });
        g.finish();
    }
}

fn batch(c: &mut Criterion) {
    let opts = FitOptions::default();
    let n = 10_000;
    for &(p, k) in &[(10, 0), (10, 2), (12, 3)] {
        let sc = scene(p, k, n);
        let mut g = c.benchmark_group(format!("batch 1e4 p={p} k={k}"));
        g.sample_size(10);
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function("weak perspective", |b| {
            b.iter(|| fit_weak_perspective_batch(&sc.keypoints, &sc.model, None, &opts))
        });
        g.bench_function("full perspective", |b| {
            b.iter(|| fit_full_perspective_batch(&sc.keypoints, &sc.k, &sc.model, None, &opts))
        });
        g.finish();
    }
}

criterion_group!(benches, single, batch);
criterion_main!(benches);
