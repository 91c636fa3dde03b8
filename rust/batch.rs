//! Many instances of one shape model, fitted in parallel (rayon), buffers reused per thread.
//!
//! The fits run on a pool owned by this module and rebuilt in a forked child: rayon's global pool
//! would be copied into a `fork()`ed process (Python's `multiprocessing` default on Linux) without
//! its threads, and the child's first batch would wait for them forever.

use std::sync::{Arc, Mutex};

use nalgebra::{Matrix3, Vector2};
use rayon::prelude::*;

use crate::error::{InputError, Result};
use crate::fit::{FullPerspectiveFit, WeakPerspectiveFit};
use crate::full_perspective::{fit_full_perspective_with, FullPerspectiveScratch};
use crate::observations::FitOptions;
use crate::shape::ShapeModel;
use crate::weak_perspective::{fit_weak_perspective_with, WeakPerspectiveScratch};

/// A failed instance of a batch, with its index.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("instance {index}: {error}")]
pub struct BatchError {
    pub index: usize,
    pub error: InputError,
}

fn check_lengths(
    model: &ShapeModel,
    keypoints: &[Vector2<f64>],
    weights: Option<&[f64]>,
) -> Result<usize> {
    let p = model.num_keypoints();
    if keypoints.len() % p != 0 {
        return Err(InputError::Shape {
            name: "keypoints",
            expected: format!("(n, {p}, 2) to match the shape model"),
            got: format!("{} points", keypoints.len()),
        });
    }
    let n = keypoints.len() / p;
    if let Some(w) = weights {
        if w.len() != n * p {
            return Err(InputError::Shape {
                name: "weights",
                expected: format!("({n}, {p}) to match the keypoints"),
                got: format!("{} values", w.len()),
            });
        }
    }
    Ok(n)
}

/// The process's pool, tagged with the id of the process that built it.
static POOL: Mutex<Option<(u32, Arc<rayon::ThreadPool>)>> = Mutex::new(None);

/// The pool of this process, built on first use and again after a `fork()`.
fn pool() -> Arc<rayon::ThreadPool> {
    let pid = std::process::id();
    let mut slot = POOL.lock().unwrap_or_else(|e| e.into_inner());
    if let Some((owner, pool)) = slot.as_ref() {
        if *owner == pid {
            return pool.clone();
        }
    }
    // A pool inherited through fork() has no threads in this process; dropping it would wait on
    // them, so it is leaked.
    if let Some((_, stale)) = slot.take() {
        std::mem::forget(stale);
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let pool = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .or_else(|_| rayon::ThreadPoolBuilder::new().num_threads(1).build())
            .expect("a rayon pool of one thread can always be built"),
    );
    *slot = Some((pid, pool.clone()));
    pool
}

/// Collect per-instance results; the error reported is the one of the lowest failing index,
/// whatever order the threads finished in.
fn first_error<T>(
    results: Vec<std::result::Result<T, BatchError>>,
) -> std::result::Result<Vec<T>, BatchError> {
    let mut out = Vec::with_capacity(results.len());
    for r in results {
        out.push(r?);
    }
    Ok(out)
}

/// Fit every instance of a batch with `fit` (one scratch per thread): `keypoints` is `n × p` points,
/// `weights` `n × p`. Every instance is fitted; the failure of the lowest index is the error.
fn fit_batch<S, F>(
    keypoints: &[Vector2<f64>],
    model: &ShapeModel,
    weights: Option<&[f64]>,
    fit: impl Fn(&mut S, &[Vector2<f64>], Option<&[f64]>) -> Result<F> + Sync,
) -> std::result::Result<Vec<F>, BatchError>
where
    S: Default,
    F: Send,
{
    let p = model.num_keypoints();
    let n =
        check_lengths(model, keypoints, weights).map_err(|error| BatchError { index: 0, error })?;
    let results = pool().install(|| {
        (0..n)
            .into_par_iter()
            .map_init(S::default, |scratch, i| {
                let w = weights.map(|w| &w[i * p..(i + 1) * p]);
                fit(scratch, &keypoints[i * p..(i + 1) * p], w)
                    .map_err(|error| BatchError { index: i, error })
            })
            .collect()
    });
    first_error(results)
}

/// Weak-perspective fits of `n` instances: `keypoints` is `n × p` points, `weights` `n × p`.
/// Every instance is fitted; the failure of the lowest index is returned as the error.
pub fn fit_weak_perspective_batch(
    keypoints: &[Vector2<f64>],
    model: &ShapeModel,
    weights: Option<&[f64]>,
    opts: &FitOptions,
) -> std::result::Result<Vec<WeakPerspectiveFit>, BatchError> {
    fit_batch(
        keypoints,
        model,
        weights,
        |s: &mut WeakPerspectiveScratch, kp, w| fit_weak_perspective_with(s, kp, model, w, opts),
    )
}

/// Full-perspective fits of `n` instances seen by one camera `k`.
pub fn fit_full_perspective_batch(
    keypoints: &[Vector2<f64>],
    k: &Matrix3<f64>,
    model: &ShapeModel,
    weights: Option<&[f64]>,
    opts: &FitOptions,
) -> std::result::Result<Vec<FullPerspectiveFit>, BatchError> {
    fit_batch(
        keypoints,
        model,
        weights,
        |s: &mut FullPerspectiveScratch, kp, w| {
            fit_full_perspective_with(s, kp, k, model, w, None, opts)
        },
    )
}
