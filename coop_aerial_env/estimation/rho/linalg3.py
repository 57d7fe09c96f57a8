"""Small numerical kernels of the rho methods on stacks of 3-vectors and (3, 3) matrices.

Every kernel takes arrays with any leading (batch) axes, (..., 3) or (..., 3, 3), and works
element by element with explicit sums over the fixed axes of length 3 - no numpy reductions, whose
summation order may depend on the array's shape - so that a row gives bit for bit the same result
whether it is computed alone or inside a batch. Frame-free: each returns its inputs' frame and
units (the callers' are Sigma_{e,i}, m, m/s, rad/s; `coop_aerial_env.estimation.rho` docstring).
"""

from __future__ import annotations

import math

import numpy as np

_TWO_PI_3 = 2.0 * math.pi / 3.0
_I3 = np.eye(3)
_I3.setflags(write=False)


def eigvalsh3(A) -> np.ndarray:
    """Eigenvalues (ascending) of symmetric (..., 3, 3) matrices, closed form (Smith 1961).

    Returns (..., 3). Accurate to ~1e-12 relative to the largest eigenvalue, ample for a PE
    threshold; vectorised over the leading axes (~30 elementwise operations per call, against one
    LAPACK call per matrix for `np.linalg.eigvalsh`: about 2x faster at 128 matrices). A: array
    or nested lists.
    """
    A = np.asarray(A, dtype=float)
    a00, a01, a02 = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    a11, a12, a22 = A[..., 1, 1], A[..., 1, 2], A[..., 2, 2]
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    diagonal = p1 <= 1e-30 * (q * q + 1e-300)
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
           + a02 * (a01 * a12 - b11 * a02))
    p3 = p * p * p
    r = det / (2.0 * np.where(diagonal, 1.0, p3))  # diagonal rows: p may be 0 (overwritten below)
    r = np.minimum(np.maximum(r, -1.0), 1.0)
    phi = np.arccos(r) / 3.0
    out = np.empty(A.shape[:-1])
    e_max = q + 2.0 * p * np.cos(phi)
    e_min = q + 2.0 * p * np.cos(phi + _TWO_PI_3)
    out[..., 0], out[..., 1], out[..., 2] = e_min, 3.0 * q - e_max - e_min, e_max
    if diagonal.any():  # (near) diagonal: the diagonal, sorted (the closed form divides by p ~ 0)
        d = np.sort(np.diagonal(A, axis1=-2, axis2=-1), axis=-1)
        out = np.where(diagonal[..., None], d, out)
    return out


def _dot3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a . b over the last axis (length 3), (...,), summed in the order 0, 1, 2."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _sts(w: np.ndarray) -> np.ndarray:
    """S(w)^T S(w) = |w|^2 I - w w^T, (..., 3, 3) for w (..., 3)."""
    return _dot3(w, w)[..., None, None] * _I3 - w[..., :, None] * w[..., None, :]


def _rotate_z(psi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Row-wise Rz(psi) x for x (..., 3) and psi (...,)."""
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty_like(x)
    out[..., 0] = c * x[..., 0] - s * x[..., 1]
    out[..., 1] = s * x[..., 0] + c * x[..., 1]
    out[..., 2] = x[..., 2]
    return out


def _skew(w: np.ndarray) -> np.ndarray:
    """S(w) (..., 3, 3) for w (..., 3): S(w) b = w x b."""
    w = np.asarray(w, dtype=float)
    out = np.zeros(w.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def _swap(A: np.ndarray) -> np.ndarray:
    """The transpose of each matrix of a (..., m, n) stack (a view)."""
    return np.swapaxes(A, -1, -2)


def _inv3(A: np.ndarray) -> np.ndarray:
    """Inverses of well-conditioned (..., 3, 3) matrices by the adjugate (no LAPACK call; a
    singular matrix gives inf / nan, without a warning)."""
    a, b, c = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    d, e, f = A[..., 1, 0], A[..., 1, 1], A[..., 1, 2]
    g, h, i = A[..., 2, 0], A[..., 2, 1], A[..., 2, 2]
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    out = np.empty(A.shape)
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = co0, c * h - b * i, b * f - c * e
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = co1, a * i - c * g, c * d - a * f
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2] = co2, b * g - a * h, a * e - b * d
    with np.errstate(divide="ignore", invalid="ignore"):
        return out / det[..., None, None]
