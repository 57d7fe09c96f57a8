"""`RhoGradient`: the paper's gradient law for rho^i_j (eqs. 15-17, corrected).

rho^i_j (m) in Sigma_{e,i}; twists m/s, rad/s; sign convention of the residual in the
`coop_aerial_env.estimation.rho` docstring.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.base import _check_gate, _RhoBase, _Step


class RhoGradient(_RhoBase):
    """The paper's gradient law for rho^i_j (eqs. 15-17 corrected), gated by the PE monitor.

    Args:
        n_agents: N >= 2. agent_index: i, this agent (0 = leader).
        gain: s, alpha = gain * dt (the paper's learning rate per step). Default 20 s: the
            +-30 deg / 0.2 Hz swing (mean |omega|^2 ~0.2 rad^2/s^2 on its two excited axes)
            then contracts the excited error by ~e^-4 per second.
        a_e: weight of the velocity residual (dimensionless).
        a_r: 1/s^2, weight of the consensus term |rho^i_j| - |rho^j_i|; forced to 0 for the
            leader (agent 0), as the paper sets it (Section 5.2).
        step_limit: the clip of alpha * a_e * |omega|^2 (and alpha * a_r), in (0, 2).
        gate: "full" - step only while eq. 18 holds (lambda_min >= threshold); "partial" - step
            while any direction is excited (lambda_max >= threshold; the step is orthogonal to
            omega, so unexcited directions stay put); "none" - always step.
        pe_window, pe_threshold: of the `PEMonitor` (s, rad^2/s).
        omega_cov: angular-rate noise covariance for the PE monitor's compensation (optional).
        rho0: (N, 3) initial estimate, m (default 0).
        printed: run eq. 17 as printed (no S(omega)^T factor, consensus against itself, i.e.
            rho <- rho - alpha a_e (v_i - R_ij v_j - omega_i x rho)); diverges; errata test only.

    `valid`: True once the PE monitor's windowed lambda_min has reached pe_threshold (latched).
    The estimate then converges at a rate ~ gain * a_e * lambda_min / pe_window per second.
    """

    def __init__(self, n_agents: int, agent_index: int = 0, gain: float = 20.0, a_e: float = 1.0,
                 a_r: float = 0.1, step_limit: float = 1.0, gate: str = "full",
                 pe_window: float = 5.0, pe_threshold: float = 0.02, omega_cov=None,
                 rho0=None, printed: bool = False) -> None:
        if not gain > 0.0:
            raise ValueError(f"gain must be > 0 s, got {gain!r}")
        if not a_e > 0.0:
            raise ValueError(f"a_e must be > 0, got {a_e!r}")
        if not a_r >= 0.0:
            raise ValueError(f"a_r must be >= 0, got {a_r!r}")
        if not 0.0 < step_limit < 2.0:
            raise ValueError(f"step_limit must be in (0, 2) (alpha a_e |omega|^2 < 2), got {step_limit!r}")
        super().__init__(n_agents, agent_index, rho0, pe_window, pe_threshold, omega_cov)
        self.gain, self.a_e, self.step_limit = float(gain), float(a_e), float(step_limit)
        self.a_r = 0.0 if self.agent_index == 0 else float(a_r)
        self.gate = _check_gate(gate)
        self.printed = bool(printed)
        self.reset()

    def reset(self) -> None:
        self._rho = self.rho0.copy()
        self.pe.reset()
        self.steps = 0  # gradient steps taken

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None) -> None:
        """One control step.

        v, omega: (3,) own end-effector twist in Sigma_{e,i} (m/s, rad/s).
        v_others, omega_others: (N, 3) every agent's end-effector twist in its own Sigma_{e,j}
            (row i ignored; omega_others unused here, may be None).
        psi: (N,) current psi^i_j estimates, rad (from the heading estimator).
        dt: s, > 0.
        rho_others: (N, 3) or None, row j = rho^j_i as estimated and sent by robot j (only its
            norm is used; NaN rows = not received, no consensus from that robot).
        omega_cov: (3, 3) (or variance) of this sample's omega noise, for the PE monitor.
        """
        v, omega, v_others, _, psi = self._check(v, omega, v_others, omega_others, psi, dt)
        self._step(_Step(v, omega, v_others, None, psi, dt, omega_cov, None, self._cache), rho_others)

    def _step(self, x: _Step, rho_others) -> None:
        """`update` on checked inputs (`_Step`)."""
        # PE monitor on dt (S^T S - B), B from this sample's omega_cov, else the constructor's
        self.pe._push_once(x.pe_term(self._bias_const), x.dt)
        if not self._gate_open():
            return
        S = x.S
        c = x.c  # (N, 3): R_ij v_j - v_i
        w2 = x.w2
        alpha = self.gain * x.dt
        lim = self.step_limit / max(self.a_e * w2, self.a_r, 1e-300)
        alpha = min(alpha, lim)
        rho = self._rho
        if self.printed:
            # eq. 17 as printed: rho - alpha a_e (v_i - R v_j - omega x rho), consensus term = 0
            step = self.a_e * (c + rho @ S.T)
        else:
            e = c - rho @ S.T  # (N, 3): e_j = c_j - omega x rho_j
            step = self.a_e * (e @ S)  # row j: S^T e_j
            if self.a_r > 0.0 and rho_others is not None:
                ro = np.asarray(rho_others, dtype=float)
                if ro.shape != (self.n_agents, 3):
                    raise ValueError(
                        f"rho_others must be shape ({self.n_agents}, 3), currently {ro.shape}")
                n_own = np.sqrt(np.einsum("ij,ij->i", rho, rho))
                n_oth = np.sqrt(np.einsum("ij,ij->i", ro, ro))
                ok = np.isfinite(n_oth) & (n_own > 1e-9) & self._others
                if ok.any():
                    k = np.where(ok, (n_own - np.where(ok, n_oth, 0.0)) / np.maximum(n_own, 1e-9), 0.0)
                    step = step - self.a_r * k[:, None] * rho
        self._rho = rho + alpha * step * self._mask
        self.steps += 1

    @property
    def uses_rho_others(self) -> bool:
        """The consensus term (a_r > 0) reads rho_others."""
        return self.a_r > 0.0
