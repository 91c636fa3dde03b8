"""Type stubs of the Rust extension ``semkp_rs._core``."""

from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike

#: Every stop reason a fit reports, as results name them (each one is a ``semkp_rs.poses.Status``).
FIT_STATUSES: list[str]

class SemkpError(ValueError): ...
class ShapeModelError(SemkpError): ...
class ArgumentError(SemkpError): ...
class FitError(SemkpError): ...
class InvalidInputError(ArgumentError): ...
class InvalidWeightsError(FitError): ...
class DegenerateInputError(FitError): ...
class InvalidIntrinsicsError(ArgumentError): ...
class InvalidParameterError(ArgumentError): ...

class FitOptions:
    def __init__(
        self,
        lam: float | None = None,
        max_iter: int = 200,
        tol: float = 1e-8,
        *,
        robust: bool = True,
        robust_scale: float | None = None,
    ) -> None: ...
    @property
    def lam(self) -> float | None: ...
    @property
    def max_iter(self) -> int: ...
    @property
    def tol(self) -> float: ...
    @property
    def robust(self) -> bool: ...
    @property
    def robust_scale(self) -> float | None: ...
    def replace(
        self,
        *,
        lam: float | None = ...,
        max_iter: int = ...,
        tol: float = ...,
        robust: bool = ...,
        robust_scale: float | None = ...,
    ) -> FitOptions: ...

class ShapeModel:
    def __init__(
        self,
        mean: ArrayLike,
        basis: ArrayLike | None = None,
        keypoint_names: Sequence[str] | None = None,
        coeff_std: ArrayLike | None = None,
    ) -> None: ...
    @staticmethod
    def from_instances(
        instances: ArrayLike,
        n_components: int | None = None,
        variance: float = 0.95,
        keypoint_names: Sequence[str] | None = None,
    ) -> ShapeModel: ...
    @property
    def mean(self) -> FloatArray: ...
    @property
    def basis(self) -> FloatArray: ...
    @property
    def explained_variance(self) -> FloatArray: ...
    @property
    def coeff_std(self) -> FloatArray: ...
    @property
    def keypoint_names(self) -> list[str] | None: ...
    @property
    def scale(self) -> float: ...
    @property
    def kept_keypoints(self) -> list[int]: ...
    @property
    def num_keypoints(self) -> int: ...
    @property
    def num_components(self) -> int: ...
    def shape(self, coeffs: ArrayLike) -> FloatArray: ...
    def reordered(self, order: Sequence[int]) -> ShapeModel: ...

class FitResult:
    """One fit's pose, weak or full perspective (``projection`` says which); reading the other
    projection's attribute (``scale`` of a full-perspective result, ``depths`` or
    ``points_behind_camera`` of a weak-perspective one) raises AttributeError."""

    @property
    def projection(self) -> Literal["weak", "full"]: ...
    @property
    def R(self) -> FloatArray: ...
    @property
    def t(self) -> FloatArray:
        """(2,) px under weak perspective, (3,) in the model's units under full perspective."""
    @property
    def scale(self) -> float:
        """Pixels per model unit (weak perspective only)."""
    @property
    def coeffs(self) -> FloatArray: ...
    @property
    def depths(self) -> FloatArray:
        """Camera-frame depth of every model keypoint (full perspective only)."""
    @property
    def points_behind_camera(self) -> int:
        """Weighted keypoints at depth <= 0 (full perspective only)."""
    @property
    def residual(self) -> float: ...
    @property
    def iterations(self) -> int: ...
    @property
    def converged(self) -> bool: ...
    @property
    def status(self) -> str: ...
    @property
    def inliers(self) -> npt.NDArray[np.bool_]: ...
    @property
    def lam(self) -> float: ...
    @property
    def robust_scale(self) -> float | None: ...
    @property
    def alternatives(self) -> list[dict[str, FloatArray | float]]:
        """Dicts with R, t, coeffs, residual and, under weak perspective, scale."""

class BatchResult:
    def __len__(self) -> int: ...
    def __getitem__(self, index: int) -> FitResult: ...
    @property
    def projection(self) -> Literal["weak", "full"]: ...
    @property
    def R(self) -> FloatArray: ...
    @property
    def t(self) -> FloatArray: ...
    @property
    def scale(self) -> FloatArray: ...
    @property
    def coeffs(self) -> FloatArray: ...
    @property
    def residual(self) -> FloatArray: ...
    @property
    def iterations(self) -> npt.NDArray[np.uint64]: ...
    @property
    def converged(self) -> npt.NDArray[np.bool_]: ...
    @property
    def status(self) -> npt.NDArray[np.str_]: ...
    @property
    def inliers(self) -> npt.NDArray[np.bool_]: ...

def fit_weak_perspective(
    keypoints: ArrayLike,
    model: ShapeModel,
    weights: ArrayLike | None = None,
    lam: float | None = None,
    max_iter: int = 200,
    tol: float = 1e-8,
    *,
    robust: bool = True,
    robust_scale: float | None = None,
    options: FitOptions | None = None,
) -> FitResult: ...
def fit_full_perspective(
    keypoints: ArrayLike,
    K: ArrayLike,
    model: ShapeModel,
    weights: ArrayLike | None = None,
    lam: float | None = None,
    R0: ArrayLike | None = None,
    max_iter: int = 200,
    tol: float = 1e-8,
    *,
    robust: bool = True,
    robust_scale: float | None = None,
    options: FitOptions | None = None,
) -> FitResult: ...
def fit_weak_perspective_batch(
    keypoints: ArrayLike,
    model: ShapeModel,
    weights: ArrayLike | None = None,
    lam: float | None = None,
    max_iter: int = 200,
    tol: float = 1e-8,
    *,
    robust: bool = True,
    robust_scale: float | None = None,
    options: FitOptions | None = None,
) -> BatchResult: ...
def fit_full_perspective_batch(
    keypoints: ArrayLike,
    K: ArrayLike,
    model: ShapeModel,
    weights: ArrayLike | None = None,
    lam: float | None = None,
    max_iter: int = 200,
    tol: float = 1e-8,
    *,
    robust: bool = True,
    robust_scale: float | None = None,
    options: FitOptions | None = None,
) -> BatchResult: ...
def rotation_error_deg(R1: ArrayLike, R2: ArrayLike) -> float:
    """Geodesic angle of R1ᵀR2 in degrees. Nearly-orthonormal input (max |RᵀR − I| ≤ 1e-2 and
    det > 0, as BOP's 6-digit ground truth) is projected onto SO(3) first; a matrix further off
    or a reflection raises InvalidInputError saying how far off it is."""

def project_to_so3(m: ArrayLike) -> FloatArray: ...
def check_intrinsics(K: ArrayLike) -> FloatArray: ...
