"""Angular-rate noise terms of the rho methods: covariance arguments and the errors-in-variables bias.

With omega_meas = omega + n, n ~ (0, Sigma) (rad/s, Sigma rad^2/s^2, the own end-effector frame
Sigma_{e,i}), E[S(omega_meas)^T S(omega_meas)] = S(omega)^T S(omega) + tr(Sigma) I - Sigma; the
fits and the PE monitor subtract that term (`rate_noise_bias`), and E[n_w x n_v] (`_cross_bias`)
when the own angular- and linear-rate noise are correlated (C = E[n_w n_v^T], rad m / s^2).
Every function works on (3, 3) matrices or (B, 3, 3) stacks (one per batch row).
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.linalg3 import _I3, _swap


def _as_cov(cov, name: str) -> np.ndarray | None:
    """None, a variance (scalar, same on each axis), a (3,) diagonal or a (3, 3) covariance."""
    if cov is None:
        return None
    c = np.asarray(cov, dtype=float)
    if c.ndim == 0:
        c = float(c) * _I3
    elif c.shape == (3,):
        c = np.diag(c)
    if c.shape != (3, 3) or not np.isfinite(c).all():
        raise ValueError(f"{name} must be a variance, a (3,) diagonal or a (3, 3) matrix, got {cov!r}")
    if (c.diagonal() < 0.0).any():
        raise ValueError(f"{name} must have a non-negative diagonal, got {np.diag(c)}")
    return c


def _cov_rows(cov, batch: int | None, name: str = "omega_cov") -> np.ndarray | None:
    """A per-sample covariance argument as a (B, 3, 3) stack (B = 1 without batch), or None.

    Without batch: what `_as_cov` takes. With batch B: a (B, 3, 3) stack (one per row, each finite
    with a non-negative diagonal) or one covariance for every row in `_as_cov`'s forms (a (B,) of
    variances is not accepted: it would be ambiguous with the (3,) diagonal)."""
    if cov is None:
        return None
    if batch is not None:
        c = np.asarray(cov, dtype=float)
        if c.ndim == 3:
            if c.shape != (batch, 3, 3) or not np.isfinite(c).all():
                raise ValueError(f"{name} must be a finite ({batch}, 3, 3) stack or one covariance, "
                                 f"got shape {c.shape}")
            if (np.diagonal(c, axis1=1, axis2=2) < 0.0).any():
                raise ValueError(f"{name} must have a non-negative diagonal in every row")
            return c
        return np.broadcast_to(_as_cov(cov, name), (batch, 3, 3))
    return _as_cov(cov, name)[None]


def _cross_cov_rows(c, batch: int | None, name: str = "omega_vel_cov") -> np.ndarray | None:
    """A (3, 3) E[n_w n_v^T] (rad m / s^2; no sign constraint), or per row a (B, 3, 3) stack, as
    (B, 3, 3) (B = 1 without batch); None stays None."""
    if c is None:
        return None
    c = np.asarray(c, dtype=float)
    if batch is not None and c.ndim == 3:
        if c.shape != (batch, 3, 3) or not np.isfinite(c).all():
            raise ValueError(f"{name} must be a finite ({batch}, 3, 3) stack or one (3, 3) matrix, "
                             f"got shape {c.shape}")
        return c
    if c.shape != (3, 3) or not np.isfinite(c).all():
        raise ValueError(f"{name} must be a finite (3, 3) matrix, got {c!r}")
    return np.broadcast_to(c, (1 if batch is None else batch, 3, 3))


def rate_noise_bias(omega_cov: np.ndarray) -> np.ndarray:
    """E[S(n)^T S(n)] = tr(Sigma) I - Sigma for angular-rate noise n ~ (0, Sigma), rad^2/s^2.

    omega_cov: (3, 3) or (B, 3, 3) Sigma; returns the same shape. It is what one noisy sample
    adds on average to S(omega)^T S(omega) (errors-in-variables bias).
    """
    c = np.asarray(omega_cov, dtype=float)
    tr = c[..., 0, 0] + c[..., 1, 1] + c[..., 2, 2]
    return tr[..., None, None] * _I3 - 0.5 * (c + _swap(c))


def _cross_bias(omega_vel_cov: np.ndarray) -> np.ndarray:
    """E[n_w x n_v] (..., 3) for C = E[n_w n_v^T] (..., 3, 3): the bias of S(omega_meas)^T c_meas
    when c contains -v_i."""
    C = omega_vel_cov
    return np.stack((C[..., 1, 2] - C[..., 2, 1], C[..., 2, 0] - C[..., 0, 2], C[..., 0, 1] - C[..., 1, 0]),
                    axis=-1)
