"""`RhoLayout` (ours, KNOWN CONFIGURATION, assumption 3): the known grasp layout turned by one fitted
yaw per agent, fused over the team through the headings.

layout (N, 3) m in the payload frame; gamma rad (the payload frame's yaw in Sigma_{e,i});
rho^i_j (m) in Sigma_{e,i}. It uses more prior knowledge than the other rho methods: report it
separately.
"""

from __future__ import annotations

import math

import numpy as np

from coop_aerial_env.estimation.rho.base import _RhoBase, _Step
from coop_aerial_env.estimation.rho.filtered_lsq import RhoFilteredLSQ


class RhoLayout(_RhoBase):
    """rho^i_j from the KNOWN grasp layout and one estimated angle (ours; a known-configuration
    estimator - keep it apart from the measurement-only ones).

    Assumption 3 of the paper: the payload's configuration (the grasp points l_j in the payload
    frame) is known, the relative distances and headings are not. With the flat payload held
    rigidly (end-effector z parallel to the payload's z, assumption 2), every rho^i_j is the known
    layout difference d_ij = l_j - l_i turned by one unknown angle, the payload frame's yaw in
    Sigma_{e,i}, gamma_i (R_{P<-e,i} = Rz(gamma_i), as `payload_params.grasp_yaw`):

        rho^i_j = Rz(-gamma_i) d_ij      (so rho^i_j,z = d_ij,z = 0 for the flat payload).

    gamma_i is fitted to the velocity constraint through the normal equations A, b_j of a
    `RhoFilteredLSQ` run on the same data (prefiltered, bias-compensated): the least-squares cost
    sum_j rho_j^T A rho_j - 2 b_j^T rho_j restricted to rho_j = Rz(-gamma) d_ij is a trigonometric
    polynomial in gamma, a0 + a1 cos 2g + a2 sin 2g + b1 cos g + b2 sin g, minimised on a grid and
    refined by Newton steps. The errors-in-variables shrinkage that biases the free fit scales
    |rho| but hardly turns it, and the scale is known here, so the fit is nearly unbiased; one
    angle for N - 1 vectors has far less variance than 3 (N - 1) free components.

    Team fusion (`fuse=True`): R_{e,i}^T R_{e,j} = Rz(-gamma_i) Rz(gamma_j), so the heading is
    psi^i_j = gamma_j - gamma_i; each other agent's estimate rho^j_i (sent in `rho_others`) gives
    gamma_j = the angle turning rho^j_i onto d_ji = l_i - l_j, hence a candidate gamma_j - psi^i_j
    for gamma_i; the estimate is the circular mean of
    this agent's own angle (weight 2) and the candidates (weight 1 each). Run by every agent on
    the others' fused values this settles at own 2/(N+1), others 1/(N+1) each, close to the plain
    average of the N local angles (variance 0.375 of one for N = 3, against 1/3 for the average).
    A received rho^j_i that is exactly the prior (gamma_j = gamma0: agent j not informed yet, or
    informed only through this agent) is left out.

    Args:
        n_agents, agent_index: as `RhoGradient`. layout: (N, 3) grasp points, payload frame, m.
        fuse: fuse with the others' angles through the heading (needs rho_others).
        min_information: m^2 rad^2/s, the least information of the angle, I = mean over gamma of
            sum_j t_j^T A t_j (t_j = d rho_j / d gamma), for the own angle to be fitted; the
            floor used is max(min_information, fit.floor * sum_j |t_j|^2), the inner fit's noise
            floor carried to the angle (below it the own angle is the prior gamma0).
        gamma0: rad, the prior angle (the estimate before the fit is informed).
        fit options (tau, kappa, eig_floor, forgetting, omega_cov, omega_vel_cov, row_std,
        pe_window, pe_threshold) go to the inner `RhoFilteredLSQ`.

    `estimate` (N, 3) m; `gamma` this agent's angle (rad, own fit, fused if `fuse`);
    `gamma_local` the own fit alone; `information` (m^2 rad^2/s); `valid`: the own angle's
    information clears its floor, or (fuse) another agent's angle has been received.
    `pe`: the inner fit's monitor.
    """

    _GRID = np.linspace(-math.pi, math.pi, 73)[:-1]
    _C1, _S1, _C2, _S2 = np.cos(_GRID), np.sin(_GRID), np.cos(2 * _GRID), np.sin(2 * _GRID)

    def __init__(self, n_agents: int, agent_index: int = 0, layout=None, fuse: bool = True,
                 min_information: float = 0.01, gamma0: float = 0.0, tau: float = 0.25,
                 kappa: float = 4.0, eig_floor: float = 0.005, forgetting: float = 1.0,
                 omega_cov=None, omega_vel_cov=None, row_std=None, pe_window: float = 5.0,
                 pe_threshold: float = 0.02) -> None:
        if layout is None:
            raise ValueError("RhoLayout needs layout, the (N, 3) grasp points in the payload frame")
        lay = np.array(layout, dtype=float)
        if lay.shape != (int(n_agents), 3) or not np.all(np.isfinite(lay)):
            raise ValueError(f"layout must be a finite ({n_agents}, 3) array, got shape {lay.shape}")
        if not min_information > 0.0:
            raise ValueError(f"min_information must be > 0, got {min_information!r}")
        super().__init__(n_agents, agent_index, None, pe_window, pe_threshold, omega_cov)
        self.layout = lay
        self.fuse, self.min_information, self.gamma0 = bool(fuse), float(min_information), float(gamma0)
        self.fit = RhoFilteredLSQ(n_agents, agent_index, tau=tau, kappa=kappa, eig_floor=eig_floor,
                                  forgetting=forgetting, omega_cov=omega_cov,
                                  omega_vel_cov=omega_vel_cov, row_std=row_std,
                                  pe_window=pe_window, pe_threshold=pe_threshold)
        self.pe = self.fit.pe
        self._d = (lay - lay[self.agent_index]) * self._mask  # (N, 3) d_ij, payload frame
        self._q = np.stack([-self._d[:, 1], self._d[:, 0], np.zeros(self.n_agents)], axis=1)  # Rz(90) d
        self._d2 = float(np.sum(self._d[:, :2] ** 2))  # sum_j |t_j|^2, m^2
        # d_ji = l_i - l_j = -d_ij: what agent j's rho^j_i is turned onto (x, y components)
        self._d_ji = (-self._d[:, 0], -self._d[:, 1])
        self.reset()

    def reset(self) -> None:
        self.fit.reset()
        self._gamma_local = self.gamma0
        self._gamma = self.gamma0
        self._info = 0.0
        self._info_floor = self.min_information
        self._others_gamma = np.full(self.n_agents, np.nan)
        self._psi = np.zeros(self.n_agents)
        cg, sg = math.cos(self.gamma0), math.sin(self.gamma0)
        self._rho = (cg * self._d - sg * self._q) * self._mask
        self._dirty = False

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None, omega_vel_cov=None) -> None:
        """One control step; arguments as `RhoLSQ.update`; rho_others (N, 3), row j = rho^j_i as
        agent j estimates it (NaN rows: not received), used when `fuse`."""
        self.fit.update(v, omega, v_others, omega_others, psi, dt, omega_cov=omega_cov,
                        omega_vel_cov=omega_vel_cov)
        self._after_fit(np.asarray(psi, dtype=float), rho_others)

    def _step(self, x: _Step, rho_others) -> None:
        """`update` on checked inputs (`_Step`, as `RhoFilteredLSQ._step`)."""
        self.fit._step(x, None)
        self._after_fit(x.psi, rho_others)

    @property
    def uses_rho_others(self) -> bool:
        """The team fusion reads rho_others."""
        return self.fuse

    def _after_fit(self, psi: np.ndarray, rho_others) -> None:
        self._psi = psi
        if self.fuse and rho_others is not None:
            ro = np.asarray(rho_others, dtype=float)
            if ro.shape != (self.n_agents, 3):
                raise ValueError(f"rho_others must be shape ({self.n_agents}, 3), currently {ro.shape}")
            # gamma_j with Rz(gamma_j) rho^j_i = d_ji = -d_ij (2-D angle of one vector pair)
            dx, dy = self._d_ji  # -d_ij's x and y components
            cr = ro[:, 0] * dy - ro[:, 1] * dx
            dot = ro[:, 0] * dx + ro[:, 1] * dy
            ok = self._others & np.isfinite(cr) & np.isfinite(dot) & (np.hypot(cr, dot) > 1e-9)
            g = np.full(self.n_agents, np.nan)
            g[ok] = np.arctan2(cr[ok], dot[ok])
            # an agent whose own angle is not informed yet sends the prior: leave it out
            g[np.abs(np.angle(np.exp(1j * (g - self.gamma0)))) < 1e-12] = np.nan
            self._others_gamma = g
        self._dirty = True

    def _fit_gamma(self) -> None:
        A = 0.5 * (self.fit._A + self.fit._A.T)
        b = self.fit._b
        p, q = self._d, self._q
        # rho_j(g) = cos g p_j - sin g q_j  (= Rz(-g) d_j)
        pA, qA = p @ A, q @ A
        pAp, qAq, pAq = float((pA * p).sum()), float((qA * q).sum()), float((pA * q).sum())
        bp = float((b * p).sum())
        bq = float((b * q).sum())
        # J(g) = c^2 pAp - 2 c s pAq + s^2 qAq - 2 (c bp - s bq)
        self._info = float(qAq + pAp) * 0.5  # mean of t^T A t over g (t_j = -sin g p - cos g q)
        self._info_floor = max(self.min_information, self.fit.floor * self._d2)
        if self._info < self._info_floor:
            self._gamma_local = self.gamma0
            return
        a1, a2 = 0.5 * (pAp - qAq), -pAq
        b1, b2 = -2.0 * bp, 2.0 * bq

        grid = a1 * self._C2 + a2 * self._S2 + b1 * self._C1 + b2 * self._S1
        g = float(self._GRID[int(np.argmin(grid))])
        for _ in range(4):  # Newton on J'(g) = 0
            d1 = -2 * a1 * math.sin(2 * g) + 2 * a2 * math.cos(2 * g) - b1 * math.sin(g) + b2 * math.cos(g)
            d2 = -4 * a1 * math.cos(2 * g) - 4 * a2 * math.sin(2 * g) - b1 * math.cos(g) - b2 * math.sin(g)
            if d2 <= 0.0:
                break
            g -= d1 / d2
        self._gamma_local = math.atan2(math.sin(g), math.cos(g))

    def _solve(self) -> None:
        self._fit_gamma()
        g = self._gamma_local
        if self.fuse:
            cand = self._others_gamma - self._psi  # gamma_j - psi^i_j
            ok = np.isfinite(cand)
            own_w = 2.0 if self._info >= self._info_floor else 0.0
            s = own_w * math.sin(g) + float(np.sin(cand[ok]).sum())
            c = own_w * math.cos(g) + float(np.cos(cand[ok]).sum())
            if own_w > 0.0 or ok.any():
                g = math.atan2(s, c)
        self._gamma = g
        cg, sg = math.cos(g), math.sin(g)
        self._rho = (cg * self._d - sg * self._q) * self._mask
        self._dirty = False

    @property
    def estimate(self) -> np.ndarray:
        """(N, 3) rho^i_j = Rz(-gamma_i) (l_j - l_i) in Sigma_{e,i}, m (row i is 0)."""
        self._fresh()
        return self._rho.copy()

    @property
    def gamma(self) -> float:
        self._fresh()
        return float(self._gamma)

    @property
    def gamma_local(self) -> float:
        self._fresh()
        return float(self._gamma_local)

    @property
    def information(self) -> float:
        self._fresh()
        return self._info

    @property
    def valid(self) -> bool:
        """The angle's information clears its floor (own fit used), or - with `fuse` - some other
        agent's angle is in the fused estimate."""
        self._fresh()
        return self._info >= self._info_floor or (self.fuse and bool(np.isfinite(self._others_gamma).any()))
