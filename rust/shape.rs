//! Deformable shape model `S(c) = B0 + Σ c_i B_i`, given directly or learned by PCA from CAD instances.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::error::{InputError, Result};

/// How many principal components a PCA model keeps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Components {
    /// Exactly this many (0 gives a rigid model: the mean shape).
    Count(usize),
    /// The fewest whose cumulative explained variance reaches this fraction, in (0, 1].
    Variance(f64),
}

/// A mean shape of `p` 3D keypoints plus `k` deformation modes, all `p` points long.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "python", derive(serde::Serialize, serde::Deserialize))]
pub struct ShapeModel {
    mean: Vec<Vector3<f64>>,
    /// Mode-major: mode `i`, point `j` at `basis[i * p + j]`.
    basis: Vec<Vector3<f64>>,
    explained_variance: Vec<f64>,
    scale: f64,
    kept_keypoints: Vec<usize>,
    keypoint_names: Option<Vec<String>>,
    /// Standard deviation of each coefficient over the population: the prior is `c_i ~ N(0, σ_i²)`.
    coeff_std: Vec<f64>,
}

impl ShapeModel {
    /// A model from a mean `(p)` and modes `(k, p)`, in the caller's units.
    pub fn new(mean: Vec<Vector3<f64>>, basis: Vec<Vec<Vector3<f64>>>) -> Result<Self> {
        let p = mean.len();
        if p < 4 {
            return Err(InputError::InvalidShapeModel(format!(
                "the mean shape needs at least 4 keypoints, got {p}"
            )));
        }
        check_finite("mean", mean.iter())?;
        for (i, mode) in basis.iter().enumerate() {
            if mode.len() != p {
                return Err(InputError::InvalidShapeModel(format!(
                    "basis mode {i} has {} keypoints but the mean has {p}",
                    mode.len()
                )));
            }
        }
        let flat: Vec<Vector3<f64>> = basis.into_iter().flatten().collect();
        check_finite("basis", flat.iter())?;
        let all: Vec<usize> = (0..p).collect();
        if Axes::of(&mean, |_| 1.0).is_some_and(|a| a.collinear()) {
            return Err(InputError::InvalidShapeModel(
                "the mean shape's keypoints are collinear or coincide".into(),
            ));
        }
        let k = flat.len() / p;
        Ok(Self {
            mean,
            basis: flat,
            explained_variance: Vec::new(),
            scale: 1.0,
            kept_keypoints: all,
            keypoint_names: None,
            coeff_std: vec![1.0; k],
        })
    }

    /// The same model with its keypoints in the order `order` (a permutation of `0..p`):
    /// mean, modes, names and kept indices permuted; spreads, explained variance and scale kept.
    pub fn reordered(&self, order: &[usize]) -> Result<Self> {
        let p = self.num_keypoints();
        let mut seen = vec![false; p];
        for &j in order {
            if j >= p || std::mem::replace(&mut seen[j], true) {
                return Err(InputError::InvalidShapeModel(format!(
                    "order {order:?} is not a permutation of the {p} keypoints"
                )));
            }
        }
        if order.len() != p {
            return Err(InputError::InvalidShapeModel(format!(
                "order has {} entries for {p} keypoints",
                order.len()
            )));
        }
        let k = self.num_components();
        let mut out = self.clone();
        out.mean = order.iter().map(|&j| self.mean[j]).collect();
        out.basis = (0..k)
            .flat_map(|i| order.iter().map(move |&j| self.basis[i * p + j]))
            .collect();
        out.kept_keypoints = order.iter().map(|&j| self.kept_keypoints[j]).collect();
        out.keypoint_names = self
            .keypoint_names
            .as_ref()
            .map(|names| order.iter().map(|&j| names[j].clone()).collect());
        Ok(out)
    }

    /// The invariants every constructor establishes, checked again (for a model that was
    /// deserialised rather than built).
    pub fn check(&self) -> Result<()> {
        let p = self.mean.len();
        let bad = |why: String| Err(InputError::InvalidShapeModel(why));
        if p < 4 {
            return bad(format!(
                "the mean shape needs at least 4 keypoints, got {p}"
            ));
        }
        if self.basis.len() % p != 0 {
            return bad(format!(
                "{} basis points are not whole modes of {p}",
                self.basis.len()
            ));
        }
        let k = self.basis.len() / p;
        if self.coeff_std.len() != k || self.coeff_std.iter().any(|s| !(s.is_finite() && *s > 0.0))
        {
            return bad(format!("coeff_std must be {k} finite values > 0"));
        }
        if self.explained_variance.len() > k || self.kept_keypoints.len() != p {
            return bad("explained variance or kept keypoints of the wrong length".into());
        }
        if self.keypoint_names.as_ref().is_some_and(|n| n.len() != p) {
            return bad(format!("keypoint names must be {p}"));
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return bad(format!("scale must be > 0, got {}", self.scale));
        }
        check_finite("mean", self.mean.iter())?;
        check_finite("basis", self.basis.iter())?;
        if Axes::of(&self.mean, |_| 1.0).is_some_and(|a| a.collinear()) {
            return bad("the mean shape's keypoints are collinear or coincide".into());
        }
        Ok(())
    }

    /// PCA over `n` instances of `p` keypoints, `instances[(a * p + j) * 3 + axis]`; NaN marks a
    /// missing keypoint.
    ///
    /// Keypoints missing from any instance are dropped ([`Self::kept_keypoints`] says which stay).
    /// Each instance is centred and divided by its mean per-axis standard deviation, as the
    /// reference code does, so the model lives in normalised units; [`Self::scale`] (the mean of
    /// those divisors) converts back to the instances' units. Modes are scaled by their standard
    /// deviation over the instances, so coefficients of typical instances are of order 1.
    pub fn from_instances(
        instances: &[f64],
        n: usize,
        p: usize,
        components: Components,
    ) -> Result<Self> {
        if n == 0 || p == 0 || instances.len() != n * p * 3 {
            return Err(InputError::Shape {
                name: "instances",
                expected: "(n, p, 3) with n, p > 0".into(),
                got: format!("{} values for n={n}, p={p}", instances.len()),
            });
        }
        if let Some(index) = instances.iter().position(|x| x.is_infinite()) {
            return Err(InputError::NonFinite {
                name: "instances",
                index,
            });
        }
        match components {
            Components::Variance(v) if !(v > 0.0 && v <= 1.0) => {
                return Err(InputError::InvalidParameter {
                    name: "variance",
                    reason: format!("must lie in (0, 1], got {v}"),
                })
            }
            _ => {}
        }
        let point = |a: usize, j: usize| {
            let o = (a * p + j) * 3;
            Vector3::new(instances[o], instances[o + 1], instances[o + 2])
        };
        let kept: Vec<usize> = (0..p)
            .filter(|&j| (0..n).all(|a| point(a, j).iter().all(|x| x.is_finite())))
            .collect();
        let q = kept.len();
        if q < 4 {
            return Err(InputError::InvalidShapeModel(format!(
                "only {q} keypoints are present in every instance; at least 4 are needed"
            )));
        }
        // Centre and normalise each instance; rows of `data` are the flattened instances.
        let mut data = faer::Mat::<f64>::zeros(n, 3 * q);
        let mut scale_sum = 0.0;
        for a in 0..n {
            let pts: Vec<Vector3<f64>> = kept.iter().map(|&j| point(a, j)).collect();
            let centroid = pts.iter().sum::<Vector3<f64>>() / q as f64;
            let var = pts
                .iter()
                .map(|x| (x - centroid).component_mul(&(x - centroid)))
                .sum::<Vector3<f64>>()
                / q as f64;
            let size = var.map(f64::sqrt).mean();
            if !(size > 0.0) || !size.is_finite() {
                return Err(InputError::InvalidShapeModel(format!(
                    "instance {a} has all its kept keypoints at one point"
                )));
            }
            scale_sum += size;
            for (j, x) in pts.iter().enumerate() {
                for axis in 0..3 {
                    data[(a, 3 * j + axis)] = (x[axis] - centroid[axis]) / size;
                }
            }
        }
        let mut mean_row = vec![0.0; 3 * q];
        for (col, m) in mean_row.iter_mut().enumerate() {
            *m = (0..n).map(|a| data[(a, col)]).sum::<f64>() / n as f64;
        }
        for a in 0..n {
            for (col, m) in mean_row.iter().enumerate() {
                data[(a, col)] -= m;
            }
        }
        let mean: Vec<Vector3<f64>> = (0..q)
            .map(|j| Vector3::new(mean_row[3 * j], mean_row[3 * j + 1], mean_row[3 * j + 2]))
            .collect();
        if Axes::of(&mean, |_| 1.0).is_some_and(|a| a.collinear()) {
            return Err(InputError::InvalidShapeModel(
                "the mean shape's keypoints are collinear".into(),
            ));
        }

        let (modes, explained) = match (n, components) {
            (_, Components::Count(0)) => (Vec::new(), Vec::new()),
            (1, _) => return Err(InputError::InvalidShapeModel(
                "one instance has no variation to model: pass n_components=0 for its mean alone"
                    .into(),
            )),
            _ => principal_modes(&data, n, q, components)?,
        };
        let k = modes.len() / q;
        Ok(Self {
            mean,
            basis: modes,
            explained_variance: explained,
            scale: scale_sum / n as f64,
            kept_keypoints: kept,
            keypoint_names: None,
            coeff_std: vec![1.0; k],
        })
    }

    /// Attach keypoint names (one per model keypoint).
    pub fn with_keypoint_names(mut self, names: Vec<String>) -> Result<Self> {
        if names.len() != self.num_keypoints() {
            return Err(InputError::InvalidShapeModel(format!(
                "{} keypoint names given for {} keypoints",
                names.len(),
                self.num_keypoints()
            )));
        }
        self.keypoint_names = Some(names);
        Ok(self)
    }

    /// State the population spread of each coefficient (one finite value > 0 per mode), for a
    /// basis given in other units than one standard deviation per mode — e.g. unit-norm modes with
    /// the PCA's standard deviations `sqrt(eigenvalue / (n − 1))`.
    pub fn with_coeff_std(mut self, std: Vec<f64>) -> Result<Self> {
        let k = self.num_components();
        if std.len() != k {
            return Err(InputError::InvalidParameter {
                name: "coeff_std",
                reason: format!("{} values given for {k} modes", std.len()),
            });
        }
        if let Some((i, v)) = std
            .iter()
            .enumerate()
            .find(|(_, v)| !(**v > 0.0) || !v.is_finite())
        {
            return Err(InputError::InvalidParameter {
                name: "coeff_std",
                reason: format!("must be finite and > 0, but coeff_std[{i}] = {v}"),
            });
        }
        self.coeff_std = std;
        Ok(self)
    }

    /// Population standard deviation of each coefficient (1 per mode unless stated: a PCA model's
    /// modes are one standard deviation long, and a given basis is taken as such).
    pub fn coeff_std(&self) -> &[f64] {
        &self.coeff_std
    }

    /// Prior precision `1 / σ_i²` of coefficient `i`.
    #[inline]
    pub(crate) fn precision(&self, i: usize) -> f64 {
        1.0 / (self.coeff_std[i] * self.coeff_std[i])
    }

    /// `Σ_i (c_i / σ_i)²`.
    pub(crate) fn prior_energy(&self, coeffs: &[f64]) -> f64 {
        coeffs
            .iter()
            .enumerate()
            .map(|(i, c)| c * c * self.precision(i))
            .sum()
    }

    pub fn num_keypoints(&self) -> usize {
        self.mean.len()
    }

    pub fn num_components(&self) -> usize {
        self.basis.len() / self.mean.len()
    }

    pub fn mean(&self) -> &[Vector3<f64>] {
        &self.mean
    }

    /// Deformation mode `i` (p points).
    pub fn mode(&self, i: usize) -> &[Vector3<f64>] {
        let p = self.mean.len();
        &self.basis[i * p..(i + 1) * p]
    }

    /// Fraction of the instances' variance each kept mode explains (empty for a model given directly).
    pub fn explained_variance(&self) -> &[f64] {
        &self.explained_variance
    }

    /// Model units × `scale` = the units the model was built from (1 for a model given directly).
    pub fn scale(&self) -> f64 {
        self.scale
    }

    /// Indices of the input keypoints the model kept (all of them for a model given directly).
    pub fn kept_keypoints(&self) -> &[usize] {
        &self.kept_keypoints
    }

    pub fn keypoint_names(&self) -> Option<&[String]> {
        self.keypoint_names.as_deref()
    }

    /// Keypoint `j` of the shape `S(c)`.
    #[inline]
    pub fn point(&self, j: usize, coeffs: &[f64]) -> Vector3<f64> {
        let p = self.mean.len();
        let mut x = self.mean[j];
        for (i, c) in coeffs.iter().enumerate() {
            x += self.basis[i * p + j] * *c;
        }
        x
    }

    /// Write `S(c)` into `out` (p points).
    pub fn shape_into(&self, coeffs: &[f64], out: &mut [Vector3<f64>]) {
        for (j, x) in out.iter_mut().enumerate() {
            *x = self.point(j, coeffs);
        }
    }
}

/// Modes of the centred `n × 3q` data matrix by thin SVD: scaled by their standard deviation,
/// sign fixed so the largest entry is positive, with their explained-variance fractions.
fn principal_modes(
    data: &faer::Mat<f64>,
    n: usize,
    q: usize,
    components: Components,
) -> Result<(Vec<Vector3<f64>>, Vec<f64>)> {
    let svd = data
        .thin_svd()
        .map_err(|e| InputError::InvalidShapeModel(format!("PCA did not converge: {e:?}")))?;
    let sigma: Vec<f64> = svd.S().column_vector().iter().copied().collect();
    let total: f64 = sigma.iter().map(|s| s * s).sum();
    let fractions: Vec<f64> = if total > 0.0 {
        sigma.iter().map(|s| s * s / total).collect()
    } else {
        vec![0.0; sigma.len()]
    };
    // A mode must vary the normalised shape (coordinates of order 1) by more than rounding does:
    // identical instances otherwise give a "mode" of pure floating-point noise.
    let available = fractions
        .iter()
        .zip(&sigma)
        .filter(|&(&f, &s)| f > 1e-12 && s / ((n - 1) as f64).sqrt() > 1e-9)
        .count();
    if available == 0 && !matches!(components, Components::Count(0)) {
        return Err(InputError::InvalidShapeModel(format!(
            "the {n} instances do not vary (after centring and normalising): no mode to model; \
             pass n_components=0 for their mean alone"
        )));
    }
    let k = match components {
        Components::Count(k) if k > available => {
            return Err(InputError::InvalidParameter {
                name: "n_components",
                reason: format!("{k} requested but the instances span only {available} modes"),
            })
        }
        Components::Count(k) => k,
        Components::Variance(target) => {
            let mut cumulative = 0.0;
            let mut k = 0;
            // A little slack so a target of 1.0 is met despite rounding.
            while k < available && cumulative < target - 1e-12 {
                cumulative += fractions[k];
                k += 1;
            }
            k
        }
    };
    let v = svd.V();
    let mut modes = Vec::with_capacity(k * q);
    for i in 0..k {
        let std = sigma[i] / ((n - 1) as f64).sqrt();
        let col: Vec<f64> = (0..3 * q).map(|r| v[(r, i)]).collect();
        let largest = col
            .iter()
            .copied()
            .fold(0.0_f64, |m, x| if x.abs() > m.abs() { x } else { m });
        let sign = if largest < 0.0 { -1.0 } else { 1.0 };
        modes.extend(
            (0..q).map(|j| Vector3::new(col[3 * j], col[3 * j + 1], col[3 * j + 2]) * (sign * std)),
        );
    }
    Ok((modes, fractions[..k].to_vec()))
}

fn check_finite<'a>(name: &'static str, pts: impl Iterator<Item = &'a Vector3<f64>>) -> Result<()> {
    for (j, x) in pts.enumerate() {
        if let Some(axis) = x.iter().position(|v| !v.is_finite()) {
            return Err(InputError::NonFinite {
                name,
                index: 3 * j + axis,
            });
        }
    }
    Ok(())
}

/// Total weight and scatter `Σ w_j (x_j − x̄)(x_j − x̄)ᵀ` of 3D points.
pub(crate) struct Scatter {
    pub total: f64,
    pub matrix: Matrix3<f64>,
}

impl Scatter {
    pub fn of(pts: &[Vector3<f64>], weight: impl Fn(usize) -> f64) -> Self {
        let mut total = 0.0;
        let mut centroid = Vector3::zeros();
        for (j, x) in pts.iter().enumerate() {
            total += weight(j);
            centroid += x * weight(j);
        }
        centroid /= total;
        let mut matrix = Matrix3::zeros();
        for (j, x) in pts.iter().enumerate() {
            let e = x - centroid;
            matrix += e * e.transpose() * weight(j);
        }
        Self { total, matrix }
    }

    /// Weighted RMS distance to the centroid.
    pub fn spread(&self) -> f64 {
        (self.matrix.trace() / self.total).sqrt()
    }

    /// Eigen-decomposition, or `None` for a non-finite (overflowed) scatter, on which nalgebra's
    /// iteration would not terminate cleanly.
    pub fn eigen(&self) -> Option<SymmetricEigen<f64, nalgebra::U3>> {
        self.matrix
            .iter()
            .all(|v| v.is_finite())
            .then(|| SymmetricEigen::new(self.matrix))
    }
}

/// Principal axes of weighted 3D points: eigenvalues of their scatter, largest first, and the
/// matching unit axes as columns.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Axes {
    pub values: [f64; 3],
    pub vectors: Matrix3<f64>,
}

impl Axes {
    /// `None` for a non-finite (overflowed) scatter.
    pub fn of(pts: &[Vector3<f64>], weight: impl Fn(usize) -> f64) -> Option<Self> {
        let eig = Scatter::of(pts, weight).eigen()?;
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        Some(Self {
            values: order.map(|i| eig.eigenvalues[i]),
            vectors: Matrix3::from_columns(&order.map(|i| eig.eigenvectors.column(i).into_owned())),
        })
    }

    /// Whether the points lie (to relative spread 1e-6) on a line or at one point.
    pub fn collinear(&self) -> bool {
        !(self.values[0] > 0.0) || self.values[1] <= 1e-12 * self.values[0]
    }

    /// Thickness relative to the second axis, `sqrt(λ_min / λ_mid)`: 0 for coplanar points.
    pub fn thickness(&self) -> f64 {
        (self.values[2].max(0.0) / self.values[1]).sqrt()
    }
}
