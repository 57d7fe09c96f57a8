"""Angular-rate noise terms of the rho methods: covariance arguments and the errors-in-variables bias.

With omega_meas = omega + n, n ~ (0, Sigma) (rad/s, Sigma rad^2/s^2, the own end-effector frame
Sigma_{e,i}), E[S(omega_meas)^T S(omega_meas)] = S(omega)^T S(omega) + tr(Sigma) I - Sigma; the
fits and the PE monitor subtract that term (`rate_noise_bias`), and E[n_w x n_v] (`_cross_bias`)
when the own angular- and linear-rate noise are correlated (C = E[n_w n_v^T], rad m / s^2).
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.linalg3 import _I3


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


def rate_noise_bias(omega_cov: np.ndarray) -> np.ndarray:
    """E[S(n)^T S(n)] = tr(Sigma) I - Sigma for angular-rate noise n ~ (0, Sigma), (3, 3) rad^2/s^2.

    It is what one noisy sample adds on average to S(omega)^T S(omega) (errors-in-variables bias).
    """
    c = np.asarray(omega_cov, dtype=float)
    return c.trace() * _I3 - 0.5 * (c + c.T)  # c.trace(): what np.trace calls


class _BiasCache:
    """`rate_noise_bias` of the last covariance given, recomputed only when the value changes
    (callers often pass the same constant every step; within one pipeline step the bias is formed
    once by `_Step`)."""

    __slots__ = ("_key", "_bias")

    def __init__(self) -> None:
        self._key = None
        self._bias = None

    def __call__(self, cov):
        if cov is None:
            return None
        if np.isscalar(cov):
            key = float(cov)
            if isinstance(self._key, float) and key == self._key:
                return self._bias
        else:
            key = np.array(cov, dtype=float)
            if (isinstance(self._key, np.ndarray) and key.shape == self._key.shape
                    and np.array_equal(key, self._key)):
                return self._bias
        self._bias = rate_noise_bias(_as_cov(cov, "omega_cov"))
        self._key = key
        return self._bias


def _cross_bias(omega_vel_cov: np.ndarray) -> np.ndarray:
    """E[n_w x n_v] for C = E[n_w n_v^T]: the bias of S(omega_meas)^T c_meas when c contains -v_i."""
    C = omega_vel_cov
    return np.array([C[1, 2] - C[2, 1], C[2, 0] - C[0, 2], C[0, 1] - C[1, 0]])
