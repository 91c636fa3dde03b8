//! The iteration loops allocate nothing: a fit run for 5 or for 150 iterations allocates the same.
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

mod common;
use common::*;
use nalgebra::Vector3;
use semkp::full_perspective::{fit_full_perspective_with, FullPerspectiveScratch};
use semkp::weak_perspective::{fit_weak_perspective_with, WeakPerspectiveScratch};
use semkp::FitOptions;

struct Counting;
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn count<T>(f: impl FnOnce() -> T) -> usize {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    std::hint::black_box(f());
    ALLOCATIONS.load(Ordering::Relaxed) - before
}

#[test]
fn iteration_count_does_not_change_allocations() {
    let mut rng = Rng::new(4);
    let cam = camera();
    let model = random_model(&mut rng, 10, 2, 1.0);
    let c = coeffs(&mut rng, 2, 1.0);
    let r = rng.rotation();
    let mut uv = project_full(&model, &c, &r, &Vector3::new(0.1, 0.2, 6.0), &cam);
    add_noise(&mut rng, &mut uv, 2.0);
    // Two gross outliers, so the robust loss re-weights and restarts.
    uv[1].x += 80.0;
    uv[6].y -= 90.0;
    // tol = 0 never passes the gradient test, so the loops run until their caps or a stall; the
    // defaults estimate the prior and run the robust loss.
    let short = FitOptions {
        max_iter: 5,
        tol: 0.0,
        ..FitOptions::default()
    };
    let long = FitOptions {
        max_iter: 150,
        tol: 0.0,
        ..FitOptions::default()
    };
    let mut wp = WeakPerspectiveScratch::default();
    let mut fp = FullPerspectiveScratch::default();
    // Warm the reusable buffers once.
    fit_weak_perspective_with(&mut wp, &uv, &model, None, &long).unwrap();
    fit_full_perspective_with(&mut fp, &uv, &cam, &model, None, None, &long).unwrap();
    let wp_short = count(|| fit_weak_perspective_with(&mut wp, &uv, &model, None, &short).unwrap());
    let wp_long = count(|| fit_weak_perspective_with(&mut wp, &uv, &model, None, &long).unwrap());
    let fp_short = count(|| {
        fit_full_perspective_with(&mut fp, &uv, &cam, &model, None, None, &short).unwrap()
    });
    let fp_long =
        count(|| fit_full_perspective_with(&mut fp, &uv, &cam, &model, None, None, &long).unwrap());
    assert_eq!(wp_short, wp_long);
    assert_eq!(fp_short, fp_long);
}
