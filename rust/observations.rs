//! Validation of fit inputs and their normalisation to unit spread.
//!
//! Every fit works on keypoints centred on their weighted centroid and divided by their weighted
//! RMS spread, so its thresholds are independent of image size and units.

use nalgebra::{Matrix2, Vector2};

use crate::error::{FitError, Result};
use crate::shape::{is_collinear, ShapeModel};

/// Options shared by both fits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Tikhonov weight λ on the shape coefficients, in px² per unit coefficient² (≥ 0). For a PCA
    /// model (unit-variance coefficients) and unit weights, λ = σ² is the MAP estimate under
    /// keypoint noise of σ px and a standard normal prior on the coefficients.
    pub lam: f64,
    /// Cap on iterations (alternation sweeps plus Levenberg–Marquardt steps), ≥ 1.
    pub max_iter: usize,
    /// Gradient tolerance, unit-free (see [`crate::lm`]); 0 runs to `max_iter`.
    pub tol: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            lam: 1.0,
            max_iter: 200,
            tol: 1e-8,
        }
    }
}

impl FitOptions {
    pub(crate) fn validate(&self) -> Result<()> {
        if !(self.lam >= 0.0) || !self.lam.is_finite() {
            return Err(FitError::InvalidParameter {
                name: "lam",
                reason: format!("must be finite and >= 0, got {}", self.lam),
            });
        }
        if self.max_iter == 0 {
            return Err(FitError::InvalidParameter {
                name: "max_iter",
                reason: "must be >= 1".into(),
            });
        }
        if !(self.tol >= 0.0) || !self.tol.is_finite() {
            return Err(FitError::InvalidParameter {
                name: "tol",
                reason: format!("must be finite and >= 0, got {}", self.tol),
            });
        }
        Ok(())
    }
}

/// Validated keypoints and weights, normalised: `w = (keypoint - centroid) / spread`.
#[derive(Debug, Default, Clone)]
pub(crate) struct Observations {
    pub w: Vec<Vector2<f64>>,
    pub d: Vec<f64>,
    pub centroid: Vector2<f64>,
    pub spread: f64,
    pub weight_sum: f64,
}

impl Observations {
    /// Check `keypoints` (p) and `weights` (p, default all 1) against `model`, then normalise into `self`.
    pub fn load(
        &mut self,
        model: &ShapeModel,
        keypoints: &[Vector2<f64>],
        weights: Option<&[f64]>,
    ) -> Result<()> {
        let p = model.num_keypoints();
        if keypoints.len() != p {
            return Err(FitError::Shape {
                name: "keypoints",
                expected: format!("({p}, 2) to match the shape model"),
                got: format!("({}, 2)", keypoints.len()),
            });
        }
        for (j, x) in keypoints.iter().enumerate() {
            if let Some(axis) = x.iter().position(|v| !v.is_finite()) {
                return Err(FitError::NonFinite {
                    name: "keypoints",
                    index: 2 * j + axis,
                });
            }
        }
        self.d.clear();
        match weights {
            Some(wt) => {
                if wt.len() != p {
                    return Err(FitError::Shape {
                        name: "weights",
                        expected: format!("({p},) to match the shape model"),
                        got: format!("({},)", wt.len()),
                    });
                }
                for (index, &value) in wt.iter().enumerate() {
                    if !value.is_finite() {
                        return Err(FitError::NonFinite {
                            name: "weights",
                            index,
                        });
                    }
                    if value < 0.0 {
                        return Err(FitError::NegativeWeight { index, value });
                    }
                }
                self.d.extend_from_slice(wt);
            }
            None => self.d.resize(p, 1.0),
        }
        let positive = self.d.iter().filter(|&&x| x > 0.0).count();
        if positive == 0 {
            return Err(FitError::AllZeroWeights);
        }
        if positive < 4 {
            return Err(FitError::TooFewKeypoints { count: positive });
        }
        let sum: f64 = self.d.iter().sum();
        self.weight_sum = sum;
        let mut centroid = Vector2::zeros();
        for (x, &dj) in keypoints.iter().zip(&self.d) {
            centroid += x * (dj / sum);
        }
        let mut scatter = Matrix2::zeros();
        for (x, &dj) in keypoints.iter().zip(&self.d) {
            let e = x - centroid;
            scatter += e * e.transpose() * (dj / sum);
        }
        let trace = scatter.trace();
        let det = scatter.determinant();
        // Smallest eigenvalue over largest, from trace and determinant of the 2×2 scatter.
        let disc = (0.25 * trace * trace - det).max(0.0).sqrt();
        let (big, small) = (0.5 * trace + disc, 0.5 * trace - disc);
        if !(big > 0.0) || !(small > 1e-12 * big) || !trace.is_finite() {
            return Err(FitError::DegenerateKeypoints);
        }
        let dref = &self.d;
        if is_collinear(model.mean(), |j| dref[j]) {
            return Err(FitError::DegenerateShape);
        }
        self.centroid = centroid;
        self.spread = trace.sqrt();
        self.w.clear();
        self.w
            .extend(keypoints.iter().map(|x| (x - centroid) / trace.sqrt()));
        Ok(())
    }
}
