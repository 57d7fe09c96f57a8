"""`RhoLSQ` (ours): bias-compensated least squares on the normal equations of the velocity
constraint, recursive or windowed, solved only along the excited directions.

A (3, 3) rad^2/s and b (N, 3) rad m / s^2 in Sigma_{e,i}; rho^i_j (m) in Sigma_{e,i}.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.base import RHO_STD_THRESHOLD, _RhoBase, RhoStep
from coop_aerial_env.estimation.rho.linalg3 import _I3, _dot3, _inv3, _swap, eigvalsh3
from coop_aerial_env.estimation.rho.pe_monitor import _WindowSum
from coop_aerial_env.estimation.rho.rate_noise import _cross_bias
from coop_aerial_env.estimation.rho.uncertainty import kept_gain, residual_sum, sandwich_std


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
        rho0: (N, 3) prior, m (with batch also (B, N, 3)).
        batch: None or B (rows; `batching.py`). The lazy solve runs on the rows with new
            samples only (closed-form inverse where every direction is excited, an eigen-
            decomposition on the others).

        std_threshold: m, for `converged` (default `RHO_STD_THRESHOLD`, 0.1 m).

    `std` (N, 3) m: the least-squares standard error from the normal equations and the residual
    variance (`uncertainty.py`): s2_j G M G^T with G the solve's gain on the solved directions, M
    the raw (uncompensated) normal matrix - the sandwich of the compensated solve, sigma^2 A^-1
    when compensate=False - and s2_j the residual sum of squares of rho^i_j at the estimate per
    degree of freedom (forgetting: times W2 / W1); directions left at the prior: inf. It needs
    the raw sums Q_j = sum w dt |c_j|^2, sum w dt S^T S, sum w dt S^T c_j and the sample weights,
    kept beside A and b (and in the same window). `converged`: `valid` and every std <= std_threshold.

    `valid`: True once eq. 18 has held (the PE monitor's windowed, compensated lambda_min
    >= pe_threshold; latched). `observed` -> (3, 3) projector onto the directions in the solve ((B, 3, 3) with batch).
    """

    def __init__(self, n_agents: int, agent_index=0, mode: str = "recursive",
                 forgetting: float = 1.0, window: float = 10.0, compensate: bool = True,
                 omega_cov=None, omega_vel_cov=None, eig_floor: float | None = None,
                 pe_window: float = 5.0, pe_threshold: float = 0.02, rho0=None,
                 batch: int | None = None, std_threshold: float = RHO_STD_THRESHOLD) -> None:
        if mode not in ("recursive", "window"):
            raise ValueError(f"mode must be 'recursive' or 'window', got {mode!r}")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        if not window > 0.0:
            raise ValueError(f"window must be > 0 s, got {window!r}")
        super().__init__(n_agents, agent_index, rho0, pe_window, pe_threshold, omega_cov, batch)
        self._set_std_threshold(std_threshold)
        self.mode, self.forgetting, self.window = mode, float(forgetting), float(window)
        self.compensate = bool(compensate)
        self.omega_vel_cov = None if omega_vel_cov is None else self._cross_cov(omega_vel_cov)
        self.eig_floor = float(pe_threshold if eig_floor is None else eig_floor)
        if not self.eig_floor > 0.0:
            raise ValueError(f"eig_floor must be > 0 rad^2/s, got {eig_floor!r}")
        # A, b, then the uncertainty's raw sums Q, M, b_raw and the sample count (one window)
        self._win = _WindowSum(self.window, ((3, 3), (self.n_agents, 3), (self.n_agents,), (3, 3), (self.n_agents, 3),
                                             ()), self._B) if mode == "window" else None
        self.reset()

    @staticmethod
    def _cross_cov(c) -> np.ndarray:
        """A constant (3, 3) E[n_w n_v^T] (rad m / s^2), checked finite."""
        c = np.asarray(c, dtype=float)
        if c.shape != (3, 3) or not np.isfinite(c).all():
            raise ValueError(f"omega_vel_cov must be a finite (3, 3) matrix, got {c!r}")
        return c

    def _fresh_state(self) -> dict:
        B, N = self._B, self.n_agents
        return {"_A": np.zeros((B, 3, 3)), "_b": np.zeros((B, N, 3)), "_dirty": np.zeros(B, dtype=bool),
                "_rho": self._rho0.copy(), "_proj": np.zeros((B, 3, 3)),
                # the uncertainty's raw sums (`std`): Q_j, S^T S, S^T c_j, sum w, sum w^2
                "_uQ": np.zeros((B, N)), "_uM": np.zeros((B, 3, 3)), "_ub": np.zeros((B, N, 3)),
                "_uW1": np.zeros(B), "_uW2": np.zeros(B)}

    def reset(self, rows=None) -> None:
        """Forget the rows' samples (None: all; else a (B,) bool mask); their estimate is rho0."""
        m = self._reset_state(rows)
        if self._win is not None:
            self._win.reset(m)
            self._A, self._b, self._uQ, self._uM, self._ub, self._uW1 = self._win.sums
            self._uW2 = self._uW1
        self.pe.reset(m)

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None, omega_vel_cov=None) -> None:
        """One control step; arguments as `RhoGradient.update` (omega_others, rho_others unused),
        plus omega_vel_cov, this sample's (3, 3) E[n_w n_v^T] (overrides the constructor's; with
        batch also a (B, 3, 3) stack)."""
        cross = omega_vel_cov if self.compensate else None
        self._step(self._make_step(v, omega, v_others, None, psi, dt, omega_cov, cross), None)

    def _step(self, x: RhoStep, rho_others) -> None:
        """`update` on checked inputs (`RhoStep` of the B rows; rho_others ignored)."""
        dt = x.dt
        s = s_raw = (x.c @ x.S) * self._mask  # (B, N, 3), row j: S^T c_j
        Mc_dt = x.pe_term(self._bias_const)  # dt (S^T S - B), dt S^T S without a covariance
        if self.compensate:
            Mdt = Mc_dt
            cross = self.omega_vel_cov if x.omega_vel_cov is None else x.omega_vel_cov
            if cross is not None:  # E[n_w x n_v], the right-hand side's errors-in-variables term
                s = s - _cross_bias(cross)[..., None, :] * self._mask
        else:
            Mdt = x.M * dt
        self.pe._push_once(Mc_dt, dt)  # eq. 18 on the compensated matrix whatever the fit does
        sdt = s * dt
        # the uncertainty's raw terms (never read by the fit)
        c = x.c
        q_dt = _dot3(c, c) * self._mask[:, :, 0] * dt
        Mraw_dt = Mdt if not self.compensate else x.M * dt
        braw_dt = s_raw * dt
        if self._win is None:  # recursive: A <- f A + dt (S^T S - B), b <- f b + dt (S^T c - beta)
            if self.forgetting < 1.0:
                f = self.forgetting
                self._A = self._A * f
                self._b = self._b * f
                self._uQ, self._uM, self._ub = self._uQ * f, self._uM * f, self._ub * f
                self._uW1, self._uW2 = self._uW1 * f, self._uW2 * (f * f)
            self._A = self._A + Mdt
            self._b = self._b + sdt
            self._uQ, self._uM, self._ub = self._uQ + q_dt, self._uM + Mraw_dt, self._ub + braw_dt
            self._uW1, self._uW2 = self._uW1 + 1.0, self._uW2 + 1.0
        else:
            self._win.push((Mdt, sdt, q_dt, Mraw_dt, braw_dt, self._every.astype(float)), dt)
            self._A, self._b, self._uQ, self._uM, self._ub, self._uW1 = self._win.sums
            self._uW2 = self._uW1
        self._dirty = self._every.copy()

    def _solve(self, rows: np.ndarray) -> None:
        """Solve A rho_j = b_j on the rows (B,) bool, along the directions with eigenvalue >= eig_floor."""
        A = 0.5 * (self._A + _swap(self._A))
        full = rows & (eigvalsh3(A)[:, 0] >= self.eig_floor)  # every direction excited: plain solve
        part = rows & ~full
        if full.all():
            self._rho = (self._b @ _inv3(A)) * self._mask  # A^-1 symmetric: rows b_j^T A^-1
            self._proj = np.broadcast_to(_I3, A.shape).copy()
        else:
            rho, proj = self._rho.copy(), self._proj.copy()
            if full.any():
                rho[full] = (self._b[full] @ _inv3(A[full])) * self._mask[full]
                proj[full] = _I3
            if part.any():  # the excited directions only; the others keep rho0
                Ap, r0 = A[part], self._rho0[part]
                lam, V = np.linalg.eigh(Ap)
                keep = lam >= self.eig_floor
                Vk = V * keep[:, None, :]  # the kept eigenvectors, the others zeroed
                inv = (Vk / np.where(keep, lam, 1.0)[:, None, :]) @ _swap(Vk)
                resid = self._b[part] - r0 @ Ap  # A symmetric: (A rho0_j)^T = rho0_j^T A
                sol = (r0 + resid @ inv) * self._mask[part]
                rho[part] = np.where(keep.any(axis=1)[:, None, None], sol, r0)
                proj[part] = Vk @ _swap(Vk)
            self._rho, self._proj = rho, proj
        self._dirty = self._dirty & ~rows

    def _std(self) -> np.ndarray:
        """(B, N, 3) standard errors (class docstring), on the solved state."""
        A = 0.5 * (self._A + _swap(self._A))
        G, drop_w, nk = kept_gain(A, self.eig_floor)
        rss = residual_sum(self._uQ, self._ub, self._uM, self._rho)
        return sandwich_std(G, self._uM, rss, self._uW1, self._uW2, nk, drop_w, self._others)

    @property
    def observed(self) -> np.ndarray:
        """(3, 3) projector onto the directions of Sigma_{e,i} the fit used ((B, 3, 3) with batch)."""
        self._fresh()
        return self._out(self._proj.copy())

    @property
    def normal_matrix(self) -> np.ndarray:
        """(3, 3) A (rad^2/s); (B, 3, 3) with batch."""
        return self._out(self._A.copy())
