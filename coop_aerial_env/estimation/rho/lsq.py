"""`RhoLSQ` (ours): bias-compensated least squares on the normal equations of the velocity
constraint, recursive or windowed, solved only along the excited directions.

A (3, 3) rad^2/s and b (N, 3) rad m / s^2 in Sigma_{e,i}; rho^i_j (m) in Sigma_{e,i}.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.base import _RhoBase, _Step
from coop_aerial_env.estimation.rho.linalg3 import _I3, _inv3, eigvalsh3
from coop_aerial_env.estimation.rho.pe_monitor import _WindowSum
from coop_aerial_env.estimation.rho.rate_noise import _cross_bias


class RhoLSQ(_RhoBase):
    """Least squares on the normal equations A rho_j = b_j, bias-compensated, gated by eq. 18.

    A = sum_k w_k dt_k [S(omega_k)^T S(omega_k) - B_k]    (3, 3), shared by all j (one regressor)
    b_j = sum_k w_k dt_k [S(omega_k)^T c_jk - beta_k]      (N, 3)

    with B_k = tr(Sigma_k) I - Sigma_k (Sigma_k: the omega_i noise covariance of sample k) and
    beta_k = E[n_w x n_v] from the cross-covariance C = E[n_w n_v^T] of this agent's own angular-
    and linear-rate noise (zero when they are independent; they are not when both come from the
    same joint-rate noise through the gripper Jacobian). Assumes zero-mean noise, independent
    between samples and between agents, and a known covariance; w_k = forgetting^(K-k)
    (mode="recursive") or a sliding window of `window` s (mode="window").

    The solve keeps only the eigen-directions of A with eigenvalue >= eig_floor (default:
    pe_threshold); the other directions keep the prior rho0, so a yaw-only swing leaves rho_z
    where it started instead of fitting noise. It runs lazily when `estimate` is read.

    Args:
        n_agents, agent_index: as `RhoGradient`.
        mode: "recursive" (forgetting factor; 1 = the whole episode) or "window".
        forgetting: per-sample factor in (0, 1] (mode="recursive").
        window: s, for mode="window".
        compensate: subtract the errors-in-variables terms (False = plain least squares).
        omega_cov: constant omega noise covariance (variance, (3,) or (3, 3), rad^2/s^2); a
            per-sample `omega_cov` in `update` overrides it (e.g. propagated through each tick's
            gripper Jacobian).
        omega_vel_cov: constant (3, 3) E[n_w n_v^T] (rad m / s^2) of the own twist noise, or
            None; per-sample override in `update`.
        eig_floor: rad^2/s, smallest eigenvalue of A used in the solve.
        pe_window, pe_threshold: the `PEMonitor` (fed with the same compensated matrix).
        rho0: (N, 3) prior, m.

    `valid`: True once eq. 18 has held (the PE monitor's windowed, compensated lambda_min
    >= pe_threshold; latched). `observed` -> (3, 3) projector onto the directions in the solve.
    """

    def __init__(self, n_agents: int, agent_index: int = 0, mode: str = "recursive",
                 forgetting: float = 1.0, window: float = 10.0, compensate: bool = True,
                 omega_cov=None, omega_vel_cov=None, eig_floor: float | None = None,
                 pe_window: float = 5.0, pe_threshold: float = 0.02, rho0=None) -> None:
        if mode not in ("recursive", "window"):
            raise ValueError(f"mode must be 'recursive' or 'window', got {mode!r}")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        if not window > 0.0:
            raise ValueError(f"window must be > 0 s, got {window!r}")
        super().__init__(n_agents, agent_index, rho0, pe_window, pe_threshold, omega_cov)
        self.mode, self.forgetting, self.window = mode, float(forgetting), float(window)
        self.compensate = bool(compensate)
        self.omega_vel_cov = None if omega_vel_cov is None else self._cross_cov(omega_vel_cov)
        self.eig_floor = float(pe_threshold if eig_floor is None else eig_floor)
        if not self.eig_floor > 0.0:
            raise ValueError(f"eig_floor must be > 0 rad^2/s, got {eig_floor!r}")
        self.reset()

    @staticmethod
    def _cross_cov(c) -> np.ndarray:
        c = np.asarray(c, dtype=float)
        if c.shape != (3, 3) or not np.isfinite(c).all():
            raise ValueError(f"omega_vel_cov must be a finite (3, 3) matrix, got {c!r}")
        return c

    def reset(self) -> None:
        self._A = np.zeros((3, 3))
        self._b = np.zeros((self.n_agents, 3))
        self._win = _WindowSum(self.window, (self._A, self._b))
        self._dirty = True
        self._rho = self.rho0.copy()
        self._proj = np.zeros((3, 3))
        self.pe.reset()

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None, omega_vel_cov=None) -> None:
        """One control step; arguments as `RhoGradient.update` (omega_others, rho_others unused),
        plus omega_vel_cov, this sample's (3, 3) E[n_w n_v^T] (overrides the constructor's)."""
        v, omega, v_others, _, psi = self._check(v, omega, v_others, omega_others, psi, dt)
        cross = None if (omega_vel_cov is None or not self.compensate) else self._cross_cov(omega_vel_cov)
        self._step(_Step(v, omega, v_others, None, psi, dt, omega_cov, cross, self._cache), rho_others)

    def _step(self, x: _Step, rho_others) -> None:
        """`update` on checked inputs (`_Step`)."""
        dt = x.dt
        s = (x.c @ x.S) * self._mask  # row j: S^T c_j
        Mc_dt = x.pe_term(self._bias_const)  # dt (S^T S - B), dt S^T S without a covariance
        if self.compensate:
            Mdt = Mc_dt
            cross = self.omega_vel_cov if x.omega_vel_cov is None else x.omega_vel_cov
            if cross is not None:
                s = s - _cross_bias(cross)[None, :] * self._mask
        else:
            Mdt = x.M * dt
        self.pe._push_once(Mc_dt, dt)  # eq. 18 on the compensated matrix whatever the fit does
        sdt = s * dt
        if self.mode == "recursive":
            if self.forgetting < 1.0:
                self._A *= self.forgetting
                self._b *= self.forgetting
            self._A += Mdt
            self._b += sdt
        else:
            self._win.push((Mdt, sdt), dt)
            self._A, self._b = self._win.sums
        self._dirty = True

    def _solve(self) -> None:
        A = 0.5 * (self._A + self._A.T)
        if eigvalsh3(A)[0] >= self.eig_floor:  # every direction excited: plain solve
            self._rho = (self._b @ _inv3(A)) * self._mask  # A^-1 symmetric: rows b_j^T A^-1
            self._proj = _I3.copy()
            self._dirty = False
            return
        lam, V = np.linalg.eigh(A)
        keep = lam >= self.eig_floor
        if keep.any():
            Vk = V[:, keep]
            inv = (Vk / lam[keep]) @ Vk.T
            resid = self._b - self.rho0 @ A  # A symmetric: (A rho0_j)^T = rho0_j^T A
            self._rho = (self.rho0 + resid @ inv) * self._mask
            self._proj = Vk @ Vk.T
        else:
            self._rho = self.rho0.copy()
            self._proj = np.zeros((3, 3))
        self._dirty = False

    @property
    def estimate(self) -> np.ndarray:
        """(N, 3) rho^i_j in Sigma_{e,i}, m (row i is 0); unexcited directions hold rho0."""
        self._fresh()
        return self._rho.copy()  # the lazy solve first; otherwise as `_RhoBase.estimate`

    @property
    def observed(self) -> np.ndarray:
        """(3, 3) projector onto the directions of Sigma_{e,i} the fit used."""
        self._fresh()
        return self._proj.copy()

    @property
    def normal_matrix(self) -> np.ndarray:
        """(3, 3) A (rad^2/s)."""
        return self._A.copy()
