"""`RhoRef10`: the ref. [10] comparator as ALGORITHM-NOTES.md 2.4 reconstructs it, R_ij in SO(3)
and rho^i_j (6 DOF) from the twist residuals.

rho^i_j (m) in Sigma_{e,i}; R_ij maps Sigma_{e,j} components to Sigma_{e,i}; twists m/s, rad/s.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.base import RHO_STD_THRESHOLD, _check_gate, _ReferenceLSQ, _RhoBase, RhoStep
from coop_aerial_env.estimation.rho.batching import _per_row
from coop_aerial_env.sim.rotations import cross3

# columns of [c, s k_x, s k_y, s k_z, -s k_x, -s k_y, -s k_z] giving c I + s S(k), row-major
_RODRIGUES_TAKE = np.array([0, 6, 2, 3, 0, 4, 5, 1, 0])


class RhoRef10(_ReferenceLSQ, _RhoBase):
    """Ref. [10]-type adaptive relative-kinematics estimator: R_ij in SO(3) and rho^i_j (6 DOF).

    Reconstruction (ALGORITHM-NOTES.md 2.4; [10] itself was not available): gradient descent on
    J = k_w/2 |e_w|^2 + k_v/2 |e_v|^2 with e_w = R_hat omega_j - omega_i and
    e_v = R_hat v_j - v_i - omega_i x rho_hat. For a left perturbation R_hat <- exp(S(d)) R_hat,
    dJ/dd = k_w (R_hat omega_j) x e_w + k_v (R_hat v_j) x e_v, so

        R_hat <- exp(-alpha_R S(dJ/dd)) R_hat,      rho_hat <- rho_hat + alpha_rho S(omega_i)^T e_v.

    The tilt-based heading is not used (psi is accepted and ignored): this is what the paper
    calls estimating the six-DOF pose. With only a yaw swing about a fixed point the yaw of R_hat
    and the direction of rho trade off (R_hat v_j = omega x rho_hat has a one-parameter family of
    solutions), which is why it fares worse than the 4-DOF method.

    Args:
        n_agents, agent_index: as `RhoGradient`.
        gain_rho: s, alpha_rho = gain_rho * dt, clipped so alpha_rho |omega_i|^2 <= step_limit.
        gain_rot: s, alpha_R = gain_rot * dt, clipped so alpha_R (k_w |omega_j|^2 + k_v |v_j|^2)
            <= step_limit.
        k_w: weight of the angular-rate residual (m^2: it is added to a velocity residual).
        k_v: weight of the linear-velocity residual.
        step_limit: in (0, 2).
        gate: as `RhoGradient`; default "none" ([10] adapts continuously).
        pe_window, pe_threshold, omega_cov: for the PE monitor (validity only unless gated).
        rho0: (N, 3) initial rho, m. R0: (N, 3, 3) initial R_ij (default identity); with batch
            either also (B, N, 3) / (B, N, 3, 3).
        batch: None or B (rows; `batching.py`).
        std_threshold: m, for `converged` (default `RHO_STD_THRESHOLD`, 0.1 m).

    `std` (N, 3) m: as `RhoGradient`'s, against the compensated least-squares fit of the same
    samples with the heading psi it is given (which this law itself ignores: the reference is
    what the tilt heading and the data say). `converged`: `valid` and every std <= std_threshold.
    `estimate` (N, 3) rho^i_j; `rotation` (N, 3, 3) R_hat_ij; `heading` (N,) its yaw, rad
    (with batch each with a leading B axis).
    `valid`: True once eq. 18 has held (PE monitor latched), as for `RhoGradient`.
    """

    def __init__(self, n_agents: int, agent_index=0, gain_rho: float = 20.0,
                 gain_rot: float = 20.0, k_w: float = 1.0, k_v: float = 1.0,
                 step_limit: float = 1.0, gate: str = "none", pe_window: float = 5.0,
                 pe_threshold: float = 0.02, omega_cov=None, rho0=None, R0=None,
                 batch: int | None = None, std_threshold: float = RHO_STD_THRESHOLD) -> None:
        for name, val in (("gain_rho", gain_rho), ("gain_rot", gain_rot)):
            if not val > 0.0:
                raise ValueError(f"{name} must be > 0 s, got {val!r}")
        for name, val in (("k_w", k_w), ("k_v", k_v)):
            if not val >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {val!r}")
        if not 0.0 < step_limit < 2.0:
            raise ValueError(f"step_limit must be in (0, 2), got {step_limit!r}")
        super().__init__(n_agents, agent_index, rho0, pe_window, pe_threshold, omega_cov, batch)
        self._set_std_threshold(std_threshold)
        self.gain_rho, self.gain_rot = float(gain_rho), float(gain_rot)
        self.k_w, self.k_v, self.step_limit = float(k_w), float(k_v), float(step_limit)
        self.gate = _check_gate(gate)
        N = self.n_agents
        if R0 is None:
            R0 = np.broadcast_to(np.eye(3), (N, 3, 3))
        R0 = _per_row(R0, (N, 3, 3), self.batch, "R0")
        R0[self._rows_all, self._idx] = np.eye(3)
        self._R0 = R0
        self.R0 = self._out(R0)
        self._kwv = np.broadcast_to(np.array([self.k_w, self.k_v]), (self._B, N, 3, 2))
        self.reset()

    def _fresh_state(self) -> dict:
        return {"_rho": self._rho0.copy(), "_R": self._R0.copy(), "_steps": np.zeros(self._B, dtype=np.int64),
                **self._ref_state()}

    def reset(self, rows=None) -> None:
        """Restart the rows (None: all; else a (B,) bool mask) from rho0, R0."""
        self.pe.reset(self._reset_state(rows))

    @property
    def steps(self):
        """Adaptation steps taken since reset (int; (B,) with batch)."""
        return self._out(self._steps.copy())

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None) -> None:
        """One control step; same arguments as `RhoGradient.update` (omega_others required, psi
        and rho_others ignored)."""
        if omega_others is None:
            raise ValueError("omega_others is required by RhoRef10 (it estimates R_ij from omega_j)")
        self._step(self._make_step(v, omega, v_others, omega_others, psi, dt, omega_cov), None)

    def _step(self, x: RhoStep, rho_others) -> None:
        """`update` on checked inputs (`RhoStep` of the B rows, omega_others given; rho_others
        ignored)."""
        self.pe._push_once(x.pe_term(self._bias_const), x.dt)
        self._ref_push(x)  # the uncertainty's reference fit (never read by the law)
        gate = self._gate_open()
        if not gate.any():
            return
        B, N = self._B, self.n_agents
        v, omega, dt = x.v, x.omega, x.dt
        R = self._R  # (B, N, 3, 3)
        X = np.empty((B, N, 3, 2))  # = np.stack((omega_others, v_others), axis=3)
        X[..., 0] = x.omega_others
        X[..., 1] = x.v_others
        RX = R @ X
        a_w, a_v = RX[..., 0], RX[..., 1]  # R_hat omega_j, R_hat v_j  (B, N, 3)
        S = x.S
        e_w = a_w - omega[:, None, :]
        e_v = a_v - v[:, None, :] - self._rho @ x.ST
        # rho step: alpha_rho S(omega_i)^T e_v, alpha_rho |omega_i|^2 <= step_limit
        alpha_rho = np.minimum(self.gain_rho * dt, self.step_limit / np.maximum(x.w2, 1e-300))
        rho = self._rho + alpha_rho[:, None, None] * (e_v @ S) * self._mask
        # rotation step: R_hat <- exp(S(d)) R_hat, d = -alpha_R grad (batched Rodrigues)
        grad = cross3(self.k_w * a_w, e_w) + cross3(self.k_v * a_v, e_v)
        h = np.einsum("bnij,bnij->bn", X * X, self._kwv)  # k_w |omega_j|^2 + k_v |v_j|^2
        alpha_R = np.minimum(self.gain_rot * dt, self.step_limit / np.maximum(h, 1e-300))
        d = grad * (-alpha_R * self._others)[:, :, None]
        th = np.sqrt(np.einsum("bij,bij->bi", d, d))
        moving = th > 1e-12
        turn = moving.any(axis=1)  # (B,): a row turns every R_ij once any of its R_ij moves
        if turn.any():
            k = d / np.where(moving, th, 1.0)[:, :, None]
            c, sn = np.cos(th), np.sin(th)
            dR = (1.0 - c)[:, :, None, None] * (k[:, :, :, None] * k[:, :, None, :])
            # + c I + sin(th) S(k), one addition per entry (x - y is x + (-y) exactly)
            sk = sn[:, :, None] * k
            dR += np.concatenate((c[:, :, None], sk, -sk), axis=2)[:, :, _RODRIGUES_TAKE].reshape(B, N, 3, 3)
            R = np.where(turn[:, None, None, None], dR @ R, R)
        steps = self._steps + gate
        polar = gate & (steps % 64 == 0)
        if polar.any():  # re-orthonormalise (polar factor) against round-off drift
            u, _, vt = np.linalg.svd(R[polar])
            R = R.copy()
            R[polar] = u @ vt
        g4 = gate[:, None, None, None]
        self._R = np.where(g4, R, self._R)
        self._rho = np.where(g4[:, :, :, 0], rho, self._rho)
        self._steps = steps

    @property
    def rotation(self) -> np.ndarray:
        """(N, 3, 3) R_hat_ij, Sigma_{e,j} -> Sigma_{e,i} (row i is I); (B, N, 3, 3) with batch."""
        return self._out(self._R.copy())

    @property
    def heading(self) -> np.ndarray:
        """(N,) yaw of R_hat_ij, rad (comparable with psi^i_j when the z axes are parallel);
        (B, N) with batch."""
        return self._out(np.arctan2(self._R[..., 1, 0], self._R[..., 0, 0]))
