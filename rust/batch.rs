//! Many instances of one shape model, fitted in parallel (rayon), buffers reused per thread.

use nalgebra::{Matrix3, Vector2};
use rayon::prelude::*;

use crate::error::{FitError, Result};
use crate::full_perspective::{
    fit_full_perspective_with, FullPerspectiveFit, FullPerspectiveScratch,
};
use crate::observations::FitOptions;
use crate::shape::ShapeModel;
use crate::weak_perspective::{
    fit_weak_perspective_with, WeakPerspectiveFit, WeakPerspectiveScratch,
};

/// A failed instance of a batch, with its index.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("instance {index}: {error}")]
pub struct BatchError {
    pub index: usize,
    pub error: FitError,
}

fn check_lengths(
    model: &ShapeModel,
    keypoints: &[Vector2<f64>],
    weights: Option<&[f64]>,
) -> Result<usize> {
    let p = model.num_keypoints();
    if keypoints.len() % p != 0 {
        return Err(FitError::Shape {
            name: "keypoints",
            expected: format!("(n, {p}, 2) to match the shape model"),
            got: format!("{} points", keypoints.len()),
        });
    }
    let n = keypoints.len() / p;
    if let Some(w) = weights {
        if w.len() != n * p {
            return Err(FitError::Shape {
                name: "weights",
                expected: format!("({n}, {p}) to match the keypoints"),
                got: format!("{} values", w.len()),
            });
        }
    }
    Ok(n)
}

/// Weak-perspective fits of `n` instances: `keypoints` is `n × p` points, `weights` `n × p`.
/// Every instance is fitted; the first failure (lowest index) is returned as the error.
pub fn fit_weak_perspective_batch(
    model: &ShapeModel,
    keypoints: &[Vector2<f64>],
    weights: Option<&[f64]>,
    opts: &FitOptions,
) -> std::result::Result<Vec<WeakPerspectiveFit>, BatchError> {
    let p = model.num_keypoints();
    let n =
        check_lengths(model, keypoints, weights).map_err(|error| BatchError { index: 0, error })?;
    (0..n)
        .into_par_iter()
        .map_init(WeakPerspectiveScratch::default, |scratch, i| {
            let w = weights.map(|w| &w[i * p..(i + 1) * p]);
            fit_weak_perspective_with(scratch, model, &keypoints[i * p..(i + 1) * p], w, opts)
                .map_err(|error| BatchError { index: i, error })
        })
        .collect()
}

/// Full-perspective fits of `n` instances seen by one camera `k`.
pub fn fit_full_perspective_batch(
    model: &ShapeModel,
    keypoints: &[Vector2<f64>],
    k: &Matrix3<f64>,
    weights: Option<&[f64]>,
    opts: &FitOptions,
) -> std::result::Result<Vec<FullPerspectiveFit>, BatchError> {
    let p = model.num_keypoints();
    let n =
        check_lengths(model, keypoints, weights).map_err(|error| BatchError { index: 0, error })?;
    (0..n)
        .into_par_iter()
        .map_init(FullPerspectiveScratch::default, |scratch, i| {
            let w = weights.map(|w| &w[i * p..(i + 1) * p]);
            fit_full_perspective_with(
                scratch,
                model,
                &keypoints[i * p..(i + 1) * p],
                k,
                w,
                None,
                opts,
            )
            .map_err(|error| BatchError { index: i, error })
        })
        .collect()
}
