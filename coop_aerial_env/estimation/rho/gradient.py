"""`RhoGradient`: the paper's gradient law for rho^i_j (eqs. 15-17, corrected).

rho^i_j (m) in Sigma_{e,i}; twists m/s, rad/s; sign convention of the residual in the
`coop_aerial_env.estimation.rho` docstring.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.base import RHO_STD_THRESHOLD, _check_gate, _ReferenceLSQ, _RhoBase, RhoStep
from coop_aerial_env.estimation.rho.linalg3 import _dot3


class RhoGradient(_ReferenceLSQ, _RhoBase):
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
        rho0: (N, 3) initial estimate, m (default 0); with batch (N, 3) or (B, N, 3).
        printed: run eq. 17 as printed (no S(omega)^T factor, consensus against itself, i.e.
            rho <- rho - alpha a_e (v_i - R_ij v_j - omega_i x rho)); diverges; errata test only.

        batch: None (one agent) or B (B agents, rows; `agent_index` an int or (B,) ints; every
            input and output then has a leading B axis: `batching.py`).
        std_threshold: m, the standard error below which `converged` holds (default
            `RHO_STD_THRESHOLD`, 0.1 m).

    `std` (N, 3) m: the law's data-driven standard error, sqrt(std_LS^2 + (rho - rho_LS)^2) per
    component against the compensated least-squares fit of the same samples (`_ReferenceLSQ`,
    base.py, says why); `reference_estimate` that fit. `converged`: `valid` and every component's
    std <= std_threshold (the flag `valid` alone raises while the law is still far off).
    `valid`: True once the PE monitor's windowed lambda_min has reached pe_threshold (latched).
    The estimate then converges at a rate ~ gain * a_e * lambda_min / pe_window per second.
    `steps`: gradient steps taken since reset (int; (B,) with batch). `a_r`: float, (B,) with
    batch (0 on the leader's rows).
    """

    def __init__(self, n_agents: int, agent_index=0, gain: float = 20.0, a_e: float = 1.0,
                 a_r: float = 0.1, step_limit: float = 1.0, gate: str = "full",
                 pe_window: float = 5.0, pe_threshold: float = 0.02, omega_cov=None,
                 rho0=None, printed: bool = False, batch: int | None = None,
                 std_threshold: float = RHO_STD_THRESHOLD) -> None:
        if not gain > 0.0:
            raise ValueError(f"gain must be > 0 s, got {gain!r}")
        if not a_e > 0.0:
            raise ValueError(f"a_e must be > 0, got {a_e!r}")
        if not a_r >= 0.0:
            raise ValueError(f"a_r must be >= 0, got {a_r!r}")
        if not 0.0 < step_limit < 2.0:
            raise ValueError(f"step_limit must be in (0, 2) (alpha a_e |omega|^2 < 2), got {step_limit!r}")
        super().__init__(n_agents, agent_index, rho0, pe_window, pe_threshold, omega_cov, batch)
        self._set_std_threshold(std_threshold)
        self.gain, self.a_e, self.step_limit = float(gain), float(a_e), float(step_limit)
        self._a_r = np.where(self._idx == 0, 0.0, float(a_r))  # (B,) 1/s^2, 0 for the leader
        self.gate = _check_gate(gate)
        self.printed = bool(printed)
        # the consensus term (a_r > 0 on some row) reads rho_others
        self.uses_rho_others = bool(np.any(self._a_r > 0.0))
        self.reset()

    def _fresh_state(self) -> dict:
        return {"_rho": self._rho0.copy(), "_steps": np.zeros(self._B, dtype=np.int64), **self._ref_state()}

    def reset(self, rows=None) -> None:
        """Restart the rows (None: all; else a (B,) bool mask) from rho0."""
        self.pe.reset(self._reset_state(rows))

    @property
    def a_r(self):
        """1/s^2, the consensus weight (0 for the leader); (B,) with batch."""
        return self._out(self._a_r.copy())

    @property
    def steps(self):
        """Gradient steps taken since reset (int; (B,) with batch)."""
        return self._out(self._steps.copy())

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None) -> None:
        """One control step (with batch every array has a leading B axis).

        v, omega: (3,) own end-effector twist in Sigma_{e,i} (m/s, rad/s).
        v_others, omega_others: (N, 3) every agent's end-effector twist in its own Sigma_{e,j}
            (row i ignored; omega_others unused here, may be None).
        psi: (N,) current psi^i_j estimates, rad (from the heading estimator).
        dt: s, > 0.
        rho_others: (N, 3) or None, row j = rho^j_i as estimated and sent by robot j (only its
            norm is used; NaN rows = not received, no consensus from that robot).
        omega_cov: (3, 3) (or variance) of this sample's omega noise, for the PE monitor; with
            batch also a (B, 3, 3) stack.
        """
        x = self._make_step(v, omega, v_others, None, psi, dt, omega_cov)
        self._step(x, self._rho_others(rho_others))

    def _step(self, x: RhoStep, rho_others) -> None:
        """`update` on checked inputs: x a `RhoStep` of the B rows, rho_others (B, N, 3) or None."""
        # PE monitor (eq. 18) on dt (S^T S - B), B from this sample's omega_cov, else the constructor's
        self.pe._push_once(x.pe_term(self._bias_const), x.dt)
        self._ref_push(x)  # the uncertainty's reference fit (never read by the law)
        gate = self._gate_open()
        if not gate.any():
            return
        S = x.S  # (B, 3, 3)
        c = x.c  # (B, N, 3): R_ij v_j - v_i
        a_r = self._a_r
        # the step condition alpha a_e |omega|^2 <= step_limit (and alpha a_r <= step_limit)
        lim = self.step_limit / np.maximum(np.maximum(self.a_e * x.w2, a_r), 1e-300)
        alpha = np.minimum(self.gain * x.dt, lim)  # (B,)
        rho = self._rho
        ST = x.ST
        if self.printed:
            # eq. 17 as printed: rho - alpha a_e (v_i - R v_j - omega x rho), consensus term = 0
            step = self.a_e * (c + rho @ ST)
        else:
            # eqs. 15-17 corrected: e_j = c_j - omega x rho_j, step_j = a_e S^T e_j - consensus
            e = c - rho @ ST
            step = self.a_e * (e @ S)  # row j: S^T e_j
            if rho_others is not None and np.any(a_r > 0.0):
                # consensus a_r (|rho^i_j| - |rho^j_i|) rho^i_j / |rho^i_j| (NaN rows: not received)
                n_own = np.sqrt(_dot3(rho, rho))  # (B, N)
                n_oth = np.sqrt(_dot3(rho_others, rho_others))
                ok = np.isfinite(n_oth) & (n_own > 1e-9) & self._others
                k = np.where(ok, (n_own - np.where(ok, n_oth, 0.0)) / np.maximum(n_own, 1e-9), 0.0)
                use = (a_r > 0.0) & ok.any(axis=1)
                step = np.where(use[:, None, None], step - a_r[:, None, None] * k[:, :, None] * rho, step)
        new = rho + alpha[:, None, None] * step * self._mask
        self._rho = np.where(gate[:, None, None], new, rho)
        self._steps = self._steps + gate
