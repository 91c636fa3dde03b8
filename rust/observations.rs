//! Validation of fit inputs and their normalisation to unit spread.
//!
//! Every fit works on keypoints centred on their weighted centroid and divided by their weighted
//! RMS spread, so its thresholds are independent of image size and units.

use nalgebra::{Matrix2, Vector2};

use crate::error::{InputError, Result};
use crate::shape::{Axes, ShapeModel};

/// How strongly the shape coefficients are pulled towards the mean shape.
///
/// Both fits minimise `½ Σ d_j ‖r_j‖² + λ/2 Σ_i (c_i / σ_i)²` with pixel residuals `r_j` and the
/// model's coefficient spreads `σ_i` ([`ShapeModel::coeff_std`]). Under Gaussian keypoint noise of
/// σ px on a keypoint of weight 1 and a normal prior `c_i ~ N(0, σ_i²)`, the MAP estimate is
/// `λ = σ²`: the prior strength is the noise variance, in px².
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Prior {
    /// `λ = σ̂²`, the noise variance estimated from the fit's own residuals,
    /// `σ̂² = Σ d_j ‖r_j‖² / (2 n − 6 − k)` over its n keypoints: a first fit at `σ =`
    /// [`AUTO_PRIOR_START`] × the keypoint spread; λ re-estimated from all its residuals (outliers
    /// inflate it, which keeps the shape stiff while the robust loss looks for them); and after the
    /// robust loss, re-estimated from the inliers and polished, up to three times while it falls.
    /// With no residual degree of freedom (e.g. 4 keypoints and k = 2) the current value stays.
    Auto,
    /// A fixed λ in px² (≥ 0).
    Fixed(f64),
}

/// A robust loss on top of the confidence weights: a truncated quadratic, minimised by graduated
/// non-convexity (Yang, Antonante, Tzoumas, Carlone, RA-L 2020).
///
/// A keypoint is an inlier when its weighted residual satisfies `d_j ‖r_j‖² ≤ ĉ²`; the fit then
/// ignores the others. The fit reports which keypoints it kept.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Robust {
    /// Plain weighted least squares: every keypoint counts.
    Off,
    /// `ĉ =` [`AUTO_ROBUST_SCALE`] × the keypoint spread (the weighted RMS distance of the
    /// keypoints from their centroid, px): a semantic keypoint that far from where the fitted
    /// shape puts it lies on another part of the object — it is a wrong detection, not a noisy
    /// one. Scale-free, so it needs no noise level; the fraction was chosen on the class-level
    /// suite of `benches/bench_class_fit.py` from {0.25, 0.35, 0.4, 0.45} (docs/benchmarks.md).
    Auto,
    /// `ĉ` given in px (> 0), for a keypoint of weight 1.
    Scale(f64),
}

/// The first-fit prior of [`Prior::Auto`]: a noise level of 3% of the keypoints' RMS spread.
pub const AUTO_PRIOR_START: f64 = 0.03;
/// The inlier threshold of [`Robust::Auto`], relative to the keypoints' RMS spread.
pub const AUTO_ROBUST_SCALE: f64 = 0.4;

/// Options shared by both fits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Weight of the shape prior (see [`Prior`]).
    pub lam: Prior,
    /// Robust loss (see [`Robust`]).
    pub robust: Robust,
    /// Cap on the iterations of one start (alternation sweeps plus Levenberg–Marquardt steps), ≥ 1.
    pub max_iter: usize,
    /// Gradient tolerance, unit-free (see [`crate::lm`]); 0 runs to `max_iter`.
    pub tol: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            lam: Prior::Auto,
            robust: Robust::Auto,
            max_iter: 200,
            tol: 1e-8,
        }
    }
}

impl FitOptions {
    /// Plain weighted least squares with a fixed prior `lam` (px²): the round-1 behaviour.
    pub fn least_squares(lam: f64) -> Self {
        Self {
            lam: Prior::Fixed(lam),
            robust: Robust::Off,
            ..Self::default()
        }
    }

    pub(crate) fn validate(&self) -> Result<()> {
        if let Prior::Fixed(lam) = self.lam {
            if !(lam >= 0.0) || !lam.is_finite() {
                return Err(InputError::InvalidParameter {
                    name: "lam",
                    reason: format!("must be finite and >= 0, got {lam}"),
                });
            }
        }
        if let Robust::Scale(c) = self.robust {
            if !(c > 0.0) || !c.is_finite() {
                return Err(InputError::InvalidParameter {
                    name: "robust_scale",
                    reason: format!("must be finite and > 0 px, got {c}"),
                });
            }
        }
        if self.max_iter == 0 {
            return Err(InputError::InvalidParameter {
                name: "max_iter",
                reason: "must be >= 1".into(),
            });
        }
        if !(self.tol >= 0.0) || !self.tol.is_finite() {
            return Err(InputError::InvalidParameter {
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
    /// Principal axes of the weighted mean shape (planarity, the depth reversal), computed once.
    pub axes: Axes,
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
            return Err(InputError::Shape {
                name: "keypoints",
                expected: format!("({p}, 2) to match the shape model"),
                got: format!("({}, 2)", keypoints.len()),
            });
        }
        for (j, x) in keypoints.iter().enumerate() {
            if let Some(axis) = x.iter().position(|v| !v.is_finite()) {
                return Err(InputError::NonFinite {
                    name: "keypoints",
                    index: 2 * j + axis,
                });
            }
        }
        self.d.clear();
        match weights {
            Some(wt) => {
                if wt.len() != p {
                    return Err(InputError::Shape {
                        name: "weights",
                        expected: format!("({p},) to match the shape model"),
                        got: format!("({},)", wt.len()),
                    });
                }
                for (index, &value) in wt.iter().enumerate() {
                    if !value.is_finite() {
                        return Err(InputError::NonFinite {
                            name: "weights",
                            index,
                        });
                    }
                    if value < 0.0 {
                        return Err(InputError::NegativeWeight { index, value });
                    }
                }
                self.d.extend_from_slice(wt);
            }
            None => self.d.resize(p, 1.0),
        }
        let positive = self.d.iter().filter(|&&x| x > 0.0).count();
        if positive == 0 {
            return Err(InputError::AllZeroWeights);
        }
        if positive < 4 {
            return Err(InputError::TooFewKeypoints { count: positive });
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
        if !trace.is_finite() {
            // Overflow is not collinearity: say what it is.
            return Err(InputError::IllConditioned("keypoint spread"));
        }
        if !(big > 0.0) || !(small > 1e-12 * big) {
            return Err(InputError::DegenerateKeypoints);
        }
        let dref = &self.d;
        match Axes::of(model.mean(), |j| dref[j]) {
            Some(axes) if axes.collinear() => return Err(InputError::DegenerateShape),
            Some(axes) => self.axes = axes,
            // An overflowed scatter is not collinearity; the fit reports it as ill-conditioned.
            None => {
                self.axes = Axes {
                    values: [f64::NAN; 3],
                    vectors: nalgebra::Matrix3::repeat(f64::NAN),
                }
            }
        }
        self.centroid = centroid;
        self.spread = trace.sqrt();
        self.w.clear();
        self.w
            .extend(keypoints.iter().map(|x| (x - centroid) / trace.sqrt()));
        Ok(())
    }
}
