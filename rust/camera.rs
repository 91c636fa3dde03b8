//! Pinhole intrinsics `K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`.

use nalgebra::{Matrix3, Vector2, Vector3};

use crate::error::{InputError, Result};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub skew: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Validate a 3×3 camera matrix: finite, upper-triangular, positive focal lengths, `K[2,2] > 0`
    /// (the matrix is divided by it).
    pub fn from_matrix(k: &Matrix3<f64>) -> Result<Self> {
        if let Some(index) = k.transpose().iter().position(|v| !v.is_finite()) {
            return Err(InputError::NonFinite { name: "K", index });
        }
        if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 {
            return Err(InputError::InvalidIntrinsics(format!(
                "it must be upper-triangular, but K[1,0]={}, K[2,0]={}, K[2,1]={}",
                k[(1, 0)],
                k[(2, 0)],
                k[(2, 1)]
            )));
        }
        let w = k[(2, 2)];
        if !(w > 0.0) {
            return Err(InputError::InvalidIntrinsics(format!(
                "K[2,2] must be positive (normally 1), got {w}"
            )));
        }
        let (fx, fy) = (k[(0, 0)] / w, k[(1, 1)] / w);
        if !(fx > 0.0 && fy > 0.0 && (fx * fy).is_normal()) {
            return Err(InputError::InvalidIntrinsics(format!(
                "the focal lengths must be positive (K is singular otherwise), got fx={fx}, fy={fy}"
            )));
        }
        if !(1e-3..=1e3).contains(&(fx / fy)) {
            return Err(InputError::InvalidIntrinsics(format!(
                "the aspect ratio fx/fy = {} is outside [1e-3, 1e3]",
                fx / fy
            )));
        }
        Ok(Self {
            fx,
            fy,
            skew: k[(0, 1)] / w,
            cx: k[(0, 2)] / w,
            cy: k[(1, 2)] / w,
        })
    }

    /// Mean focal length: pixels per unit of `x/z`.
    pub fn focal(&self) -> f64 {
        0.5 * (self.fx + self.fy)
    }

    /// Pixel of a camera-frame point (`z` must be non-zero).
    #[inline]
    pub fn project(&self, x: &Vector3<f64>) -> Vector2<f64> {
        let (a, b) = (x.x / x.z, x.y / x.z);
        Vector2::new(self.fx * a + self.skew * b + self.cx, self.fy * b + self.cy)
    }

    /// `K⁻¹ [u, v, 1]ᵀ`: the ray through a pixel, with unit depth.
    #[inline]
    pub fn ray(&self, u: &Vector2<f64>) -> Vector3<f64> {
        let b = (u.y - self.cy) / self.fy;
        Vector3::new((u.x - self.cx - self.skew * b) / self.fx, b, 1.0)
    }
}
