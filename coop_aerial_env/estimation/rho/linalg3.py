"""Small numerical kernels of the rho methods on 3-vectors and (3, 3) matrices.

Plain-float closed forms that beat numpy's general routines on arrays this small: the eigenvalues
of a symmetric (3, 3) matrix, S(w) and S(w)^T S(w), row-wise cross products and z rotations of
(N, 3) arrays, a (3, 3) inverse by the adjugate. Frame-free: each returns its inputs' frame and
units (the callers' are Sigma_{e,i}, m, m/s, rad/s; `coop_aerial_env.estimation.rho` docstring).
"""

from __future__ import annotations

import math

import numpy as np

_TWO_PI_3 = 2.0 * math.pi / 3.0
_I3 = np.eye(3)
_I3.setflags(write=False)


def eigvalsh3(A) -> tuple[float, float, float]:
    """Eigenvalues (ascending) of a symmetric (3, 3) matrix, closed form (Smith 1961).

    About 2 us, against ~10 us for `np.linalg.eigvalsh` on one 3x3; accurate to ~1e-12 relative
    to the largest, ample for a PE threshold. A: (3, 3) array or nested lists.
    """
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = A.tolist() if isinstance(A, np.ndarray) else A
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 <= 1e-30 * (q * q + 1e-300):
        d = sorted((a00, a11, a22))
        return d[0], d[1], d[2]
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
           + a02 * (a01 * a12 - b11 * a02))
    r = det / (2.0 * p ** 3)
    r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
    phi = math.acos(r) / 3.0
    e_max = q + 2.0 * p * math.cos(phi)
    e_min = q + 2.0 * p * math.cos(phi + _TWO_PI_3)
    return e_min, 3.0 * q - e_max - e_min, e_max


def _sts(w: np.ndarray) -> np.ndarray:
    """S(w)^T S(w) = |w|^2 I - w w^T, (3, 3)."""
    return np.dot(w, w) * _I3 - w[:, None] * w  # w[:, None] * w: np.outer's own product


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b for (N, 3) arrays (np.cross is several times slower on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _rotate_z(psi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Row-wise Rz(psi_j) x_j for x (N, 3)."""
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty_like(x)
    out[:, 0] = c * x[:, 0] - s * x[:, 1]
    out[:, 1] = s * x[:, 0] + c * x[:, 1]
    out[:, 2] = x[:, 2]
    return out


def _skew(w: np.ndarray) -> np.ndarray:
    """S(w) (3, 3), S(w) b = w x b (entries as Python floats: the same values, fewer numpy scalars)."""
    w0, w1, w2 = w.tolist() if isinstance(w, np.ndarray) else w
    return np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])


def _inv3(A: np.ndarray) -> np.ndarray:
    """Inverse of a well-conditioned (3, 3) matrix by its adjugate (a few us; no LAPACK call)."""
    (a, b, c), (d, e, f), (g, h, i) = A.tolist()
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    return np.array([[co0, c * h - b * i, b * f - c * e],
                     [co1, a * i - c * g, c * d - a * f],
                     [co2, b * g - a * h, a * e - b * d]]) / det
