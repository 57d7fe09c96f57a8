"""`RhoLayout` (ours, KNOWN CONFIGURATION, assumption 3): the known grasp layout turned by one fitted
yaw per agent, fused over the team through the headings.

layout (N, 3) m in the payload frame; gamma rad (the payload frame's yaw in Sigma_{e,i});
rho^i_j (m) in Sigma_{e,i}. It uses more prior knowledge than the other rho methods: report it
separately.
"""

from __future__ import annotations

import math

import numpy as np

from coop_aerial_env.estimation.rho.base import RHO_STD_THRESHOLD, _RhoBase, RhoStep
from coop_aerial_env.estimation.rho.batching import _per_row, _sum_n
from coop_aerial_env.estimation.rho.filtered_lsq import RhoFilteredLSQ
from coop_aerial_env.estimation.rho.linalg3 import _swap
from coop_aerial_env.estimation.rho.uncertainty import residual_sum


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
        n_agents, agent_index: as `RhoGradient`. layout: (N, 3) grasp points, payload frame, m
            (with batch also (B, N, 3): one layout per row).
        fuse: fuse with the others' angles through the heading (needs rho_others).
        min_information: m^2 rad^2/s, the least information of the angle, I = mean over gamma of
            sum_j t_j^T A t_j (t_j = d rho_j / d gamma), for the own angle to be fitted; the
            floor used is max(min_information, fit.floor * sum_j |t_j|^2), the inner fit's noise
            floor carried to the angle (below it the own angle is the prior gamma0).
        gamma0: rad, the prior angle (the estimate before the fit is informed).
        fit options (tau, kappa, eig_floor, forgetting, omega_cov, omega_vel_cov, row_std,
        pe_window, pe_threshold) go to the inner `RhoFilteredLSQ`.
        batch: None or B (rows; `batching.py`): the angle fit, the fusion and the inner fit per row.
        std_threshold: m, for `converged` (default `RHO_STD_THRESHOLD`, 0.1 m).

    `std` (N, 3) m: the angle's least-squares standard error carried to rho. Linearised at the
    estimate, the angle solves the 1-D normal equation sum_j t_j^T A t_j dgamma = sum_j t_j^T
    (b_j - A rho_j), t_j = d rho_j / d gamma, so var(gamma) = sum_j s2_j t_j^T M t_j /
    (sum_j t_j^T A t_j)^2 with the inner fit's meat M and residual variances s2_j (its prefilter
    gain included; `RhoFilteredLSQ`), evaluated at this estimator's rho_j, and std(rho_j,a) =
    |t_j,a| std(gamma): 0 for rho_z (the flat layout fixes it), inf while the own angle is not
    informed (also when the fused angle comes from the others only: their variances are not
    sent). With fusion the own angle's std is reported (conservative while the others' angles are
    as good: the fused mean then has less variance). `converged`: `valid` and every std <=
    std_threshold.

    `estimate` (N, 3) m; `gamma` this agent's angle (rad, own fit, fused if `fuse`);
    `gamma_local` the own fit alone; `information` (m^2 rad^2/s); `valid`: the own angle's
    information clears its floor, or (fuse) another agent's angle has been received.
    `pe`: the inner fit's monitor. (With batch: gamma, gamma_local, information, valid (B,).)
    """

    _GRID = np.linspace(-math.pi, math.pi, 73)[:-1]
    _C1, _S1, _C2, _S2 = np.cos(_GRID), np.sin(_GRID), np.cos(2 * _GRID), np.sin(2 * _GRID)

    def __init__(self, n_agents: int, agent_index=0, layout=None, fuse: bool = True,
                 min_information: float = 0.01, gamma0: float = 0.0, tau: float = 0.25,
                 kappa: float = 4.0, eig_floor: float = 0.005, forgetting: float = 1.0,
                 omega_cov=None, omega_vel_cov=None, row_std=None, pe_window: float = 5.0,
                 pe_threshold: float = 0.02, batch: int | None = None,
                 std_threshold: float = RHO_STD_THRESHOLD) -> None:
        if layout is None:
            raise ValueError("RhoLayout needs layout, the (N, 3) grasp points in the payload frame")
        lay_in = np.array(layout, dtype=float)
        try:
            lay = _per_row(lay_in, (int(n_agents), 3), batch, "layout")
        except ValueError:
            raise ValueError(f"layout must be a finite ({n_agents}, 3) array, got shape {lay_in.shape}") from None
        if not np.all(np.isfinite(lay)):
            raise ValueError(f"layout must be a finite ({n_agents}, 3) array, got shape {lay_in.shape}")
        if not min_information > 0.0:
            raise ValueError(f"min_information must be > 0, got {min_information!r}")
        super().__init__(n_agents, agent_index, None, pe_window, pe_threshold, omega_cov, batch)
        self._set_std_threshold(std_threshold)
        self.layout = self._out(lay)
        self.fuse, self.min_information, self.gamma0 = bool(fuse), float(min_information), float(gamma0)
        self.fit = RhoFilteredLSQ(n_agents, agent_index, tau=tau, kappa=kappa, eig_floor=eig_floor,
                                  forgetting=forgetting, omega_cov=omega_cov,
                                  omega_vel_cov=omega_vel_cov, row_std=row_std,
                                  pe_window=pe_window, pe_threshold=pe_threshold, batch=batch)
        self.pe = self.fit.pe
        N = self.n_agents
        self._d = (lay - lay[self._rows_all, self._idx][:, None, :]) * self._mask  # (B, N, 3) d_ij, payload frame
        self._q = np.stack([-self._d[..., 1], self._d[..., 0], np.zeros((self._B, N))], axis=-1)  # Rz(90) d
        self._d2 = _sum_n(self._d[..., 0] ** 2 + self._d[..., 1] ** 2)  # (B,) sum_j |t_j|^2, m^2
        # d_ji = l_i - l_j = -d_ij: what agent j's rho^j_i is turned onto (x, y components)
        self._d_ji = (-self._d[..., 0], -self._d[..., 1])
        self.reset()

    def _prior_rho(self) -> np.ndarray:
        cg, sg = math.cos(self.gamma0), math.sin(self.gamma0)
        return (cg * self._d - sg * self._q) * self._mask

    def _fresh_state(self) -> dict:
        B, N = self._B, self.n_agents
        g0 = np.full(B, self.gamma0)
        return {"_gamma_local": g0, "_gamma": g0.copy(), "_info": np.zeros(B),
                "_info_floor": np.full(B, self.min_information), "_others_gamma": np.full((B, N), np.nan),
                "_psi": np.zeros((B, N)), "_rho": self._prior_rho(), "_dirty": np.zeros(B, dtype=bool)}

    def reset(self, rows=None) -> None:
        """Restart the rows (None: all; else a (B,) bool mask) at the prior angle gamma0."""
        self.fit.reset(rows)
        self._reset_state(rows)

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None, omega_vel_cov=None) -> None:
        """One control step; arguments as `RhoLSQ.update`; rho_others (N, 3), row j = rho^j_i as
        agent j estimates it (NaN rows: not received), used when `fuse` (with batch (B, N, 3))."""
        x = self._make_step(v, omega, v_others, None, psi, dt, omega_cov, omega_vel_cov)
        self._step(x, self._rho_others(rho_others))

    def _step(self, x: RhoStep, rho_others) -> None:
        """`update` on checked inputs (`RhoStep` of the B rows, rho_others (B, N, 3) or None)."""
        self.fit._step(x, None)
        self._after_fit(x.psi, rho_others)

    @property
    def uses_rho_others(self) -> bool:
        """The team fusion reads rho_others."""
        return self.fuse

    def _after_fit(self, psi: np.ndarray, rho_others) -> None:
        self._psi = psi.copy()  # (B, N) psi^i_j, rad, for the fusion at the next solve
        if self.fuse and rho_others is not None:
            ro = rho_others
            # gamma_j with Rz(gamma_j) rho^j_i = d_ji = -d_ij (2-D angle of one vector pair)
            dx, dy = self._d_ji  # -d_ij's x and y components (B, N)
            cr = ro[..., 0] * dy - ro[..., 1] * dx
            dot = ro[..., 0] * dx + ro[..., 1] * dy
            ok = self._others & np.isfinite(cr) & np.isfinite(dot) & (np.hypot(cr, dot) > 1e-9)
            g = np.where(ok, np.arctan2(np.where(ok, cr, 0.0), np.where(ok, dot, 1.0)), np.nan)
            # an agent whose own angle is not informed yet sends the prior: leave it out
            with np.errstate(invalid="ignore"):
                prior = np.abs(np.angle(np.exp(1j * (g - self.gamma0)))) < 1e-12
            self._others_gamma = np.where(prior, np.nan, g)
        self._dirty = self._every.copy()

    def _fit_gamma(self) -> None:
        """The own angle gamma_i of every row: least squares on the inner fit's normal equations
        restricted to rho_j = Rz(-gamma) d_ij (a trigonometric polynomial), grid + Newton."""
        A = 0.5 * (self.fit._A + _swap(self.fit._A))
        b = self.fit._b
        p, q = self._d, self._q
        # rho_j(g) = cos g p_j - sin g q_j  (= Rz(-g) d_j)
        pA, qA = p @ A, q @ A
        pAp = _sum_n(_sum_n(pA * p))  # (B,) sums over the 3 components, then over j
        qAq = _sum_n(_sum_n(qA * q))
        pAq = _sum_n(_sum_n(pA * q))
        bp = _sum_n(_sum_n(b * p))
        bq = _sum_n(_sum_n(b * q))
        # J(g) = c^2 pAp - 2 c s pAq + s^2 qAq - 2 (c bp - s bq)
        self._info = (qAq + pAp) * 0.5  # mean of t^T A t over g (t_j = -sin g p - cos g q)
        self._info_floor = np.maximum(self.min_information, self.fit._floor() * self._d2)
        informed = self._info >= self._info_floor
        a1, a2 = 0.5 * (pAp - qAq), -pAq
        b1, b2 = -2.0 * bp, 2.0 * bq
        grid = (a1[:, None] * self._C2 + a2[:, None] * self._S2 + b1[:, None] * self._C1
                + b2[:, None] * self._S1)
        g = self._GRID[np.argmin(grid, axis=1)]
        going = self._every
        for _ in range(4):  # Newton on J'(g) = 0 (a row stops where J'' <= 0)
            s1, c1, s2, c2 = np.sin(g), np.cos(g), np.sin(2 * g), np.cos(2 * g)
            d1 = -2 * a1 * s2 + 2 * a2 * c2 - b1 * s1 + b2 * c1
            d2 = -4 * a1 * c2 - 4 * a2 * s2 - b1 * c1 - b2 * s1
            going = going & (d2 > 0.0)
            if not going.any():
                break
            g = np.where(going, g - d1 / np.where(going, d2, 1.0), g)
        self._gamma_local = np.where(informed, np.arctan2(np.sin(g), np.cos(g)), self.gamma0)

    def _solve(self, rows: np.ndarray) -> None:
        """The angle of the rows (B,) bool: own fit, fused with the others' (`fuse`)."""
        old = (self._gamma_local, self._info, self._info_floor)
        self._fit_gamma()
        g = self._gamma_local
        informed = self._info >= self._info_floor
        if self.fuse:
            cand = self._others_gamma - self._psi  # gamma_j - psi^i_j
            ok = np.isfinite(cand)
            own_w = np.where(informed, 2.0, 0.0)
            s = own_w * np.sin(g) + _sum_n(np.where(ok, np.sin(np.where(ok, cand, 0.0)), 0.0))
            c = own_w * np.cos(g) + _sum_n(np.where(ok, np.cos(np.where(ok, cand, 0.0)), 0.0))
            g = np.where(informed | ok.any(axis=1), np.arctan2(s, c), g)
        rho = (np.cos(g)[:, None, None] * self._d - np.sin(g)[:, None, None] * self._q) * self._mask
        r1 = rows[:, None, None]
        self._gamma = np.where(rows, g, self._gamma)
        self._rho = np.where(r1, rho, self._rho)
        self._gamma_local = np.where(rows, self._gamma_local, old[0])
        self._info = np.where(rows, self._info, old[1])
        self._info_floor = np.where(rows, self._info_floor, old[2])
        self._dirty = self._dirty & ~rows

    def _std(self) -> np.ndarray:
        """(B, N, 3) standard errors (class docstring), on the solved state."""
        fit = self.fit
        A = 0.5 * (fit._A + _swap(fit._A))
        g = self._gamma
        t = (-np.sin(g)[:, None, None] * self._d - np.cos(g)[:, None, None] * self._q) * self._mask
        tAt = _sum_n(_sum_n((t @ A) * t))  # (B,)
        tMt = _sum_n((t @ (0.5 * (fit._umeat + _swap(fit._umeat)))) * t)  # (B, N)
        rss = residual_sum(fit._uQ, fit._ub, 0.5 * (fit._uM + _swap(fit._uM)), self._rho)
        W1, dof = fit._uW1, 3.0 * fit._uW1 - 1.0
        ok = (self._info >= self._info_floor) & (dof >= 1.0) & (tAt > 0.0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            scale = (fit._uW2 / W1) * fit._ug / dof
            var_g = _sum_n(rss * tMt * self._mask[:, :, 0]) * scale / (tAt * tAt)
        std_g = np.where(ok & np.isfinite(var_g), np.sqrt(np.where(ok, np.maximum(var_g, 0.0), 0.0)), np.inf)
        at = np.abs(t)
        with np.errstate(invalid="ignore"):
            return np.where(self._others[:, :, None] & (at > 0.0), at * std_g[:, None, None], 0.0)

    @property
    def gamma(self):
        """rad, this agent's angle (fused if `fuse`); (B,) with batch."""
        self._fresh()
        return self._out(self._gamma.copy())

    @property
    def gamma_local(self):
        """rad, the own fit's angle alone; (B,) with batch."""
        self._fresh()
        return self._out(self._gamma_local.copy())

    @property
    def information(self):
        """m^2 rad^2/s, the own angle's information; (B,) with batch."""
        self._fresh()
        return self._out(self._info.copy())

    @property
    def valid(self):
        """The angle's information clears its floor (own fit used), or - with `fuse` - some other
        agent's angle is in the fused estimate; bool, (B,) with batch."""
        self._fresh()
        v = self._info >= self._info_floor
        if self.fuse:
            v = v | np.isfinite(self._others_gamma).any(axis=1)
        return self._out(v)
