"""`RhoFilteredLSQ` (ours, measurement only): `RhoLSQ` on the prefiltered velocity constraint,
compensated with the filtered noise covariance, with a solve floor referenced to the noise.

A (3, 3) rad^2/s and b (N, 3) rad m / s^2 in Sigma_{e,i}; tau s; rho^i_j (m) in Sigma_{e,i}.
"""

from __future__ import annotations

import functools

import numpy as np

from coop_aerial_env.estimation.rho.base import RHO_STD_THRESHOLD, _RhoBase, RhoStep
from coop_aerial_env.estimation.rho.linalg3 import _I3, _dot3, _inv3, _skew, _sts, _swap, eigvalsh3
from coop_aerial_env.estimation.rho.lsq import RhoLSQ
from coop_aerial_env.estimation.rho.rate_noise import _cross_bias, rate_noise_bias
from coop_aerial_env.estimation.rho.uncertainty import kept_gain, residual_sum, sandwich_std


@functools.lru_cache(maxsize=64)
def _ar1_fluctuation_gain(a: float) -> float:
    """(1 + r^2) / (1 - r^2) with r = 1 - a: how much the correlation of a one-pole-filtered white
    noise (pole r) inflates the variance of a running sum of its squares (1 for a = 1, no filter).
    Cached: a depends only on tau and dt, constant over an episode."""
    r = 1.0 - a
    return (1.0 + r * r) / max(1.0 - r * r, 1e-12)


class RhoFilteredLSQ(_RhoBase):
    """Least squares on the prefiltered velocity constraint, bias-compensated, with a solve floor
    referenced to the noise (ours; replaces `RhoLSQ`'s fixed eig_floor).

    Why (measured on paper-noise flights of the scripted baseline, frames local): `RhoLSQ` fits
    S(omega)^T S(omega) of the raw 120 Hz rates. The gripper's pitch rate carries the joint-rate
    noise (std 0.28 rad/s, variance 0.08 rad^2/s^2), while the flown yaw swing is only ~0.2 rad/s
    on two_bar (the team does not follow the commanded +-30 deg) and ~0.05 rad/s on three_triangle.
    The compensation subtracts the noise's *mean* contribution, but its *fluctuation* over an
    episode (std ~0.05 rad^2/s for the 25 s sum) is as large as the three_triangle excitation
    itself (compensated eigenvalues 0.005-0.05 rad^2/s). The fixed eig_floor (0.02 rad^2/s) then
    lets directions whose compensated eigenvalue is noise into the solve, and b / lambda with lambda
    ~ noise is the divergence (1-5 m errors in three_triangle seeds 1 and 5).

    What this does instead:

    1. Prefilter. Both sides of c = S(omega_i) rho (c = R_ij v_j - v_i) pass through the same
       first-order low-pass (time constant `tau`): for a constant rho the filtered signals satisfy
       the same relation exactly, the slow swing (0.2 Hz) passes, and the white rate noise above the
       cutoff - the part that carries no information - is removed before it enters the regressor.
       The noise covariance of the filtered rate follows P <- (1 - a)^2 P + a^2 Sigma_k
       (a = dt / (tau + dt)), and the errors-in-variables terms subtracted are those of P (and of
       the filtered own twist cross-covariance), so the compensation is exact for white noise.
    2. Solve floor from the noise. The running std of the compensation's fluctuation,
       s_A = sqrt(sum_k dt_k^2 2 lambda_max(B_k)^2 (1 + r^2) / (1 - r^2)) (r = 1 - a; B_k =
       tr(P_k) I - P_k), is tracked; only eigen-directions of A with eigenvalue >= max(eig_floor,
       kappa s_A) enter the solve, the rest keep the prior rho0 (0: in particular rho_z, which a
       yaw swing never excites, stays at the flat payload's 0).

    Everything else is `RhoLSQ`'s: A rho_j = b_j with A = sum_k dt [S(wf)^T S(wf) - B_k],
    b_j = sum_k dt [S(wf)^T cf_j - beta_k], regressor this agent's own omega_i, sign convention of
    the module docstring, lazy solve when `estimate` is read.

    Args:
        n_agents, agent_index: as `RhoGradient`.
        tau: s, prefilter time constant (>= 0; 0 = no prefilter). Default 0.25 s (0.64 Hz).
        kappa: significance of the solve floor (in units of s_A), >= 0.
        eig_floor: rad^2/s, absolute lower bound of the floor, > 0.
        forgetting: per-sample factor in (0, 1] on A, b (and s_A^2 by its square).
        omega_cov, omega_vel_cov: as `RhoLSQ` (constant defaults; per-sample values in `update`).
            Without them (noise-free) nothing is compensated and the floor is eig_floor.
        row_std: (3,) relative noise std of the constraint's rows (gripper axes) for a weighted
            fit, or None (unweighted). Measured: no gain on the recorded flights.
        instrument: use u = K wf as the instrument (sum S(u)^T S(wf) rho = sum S(u)^T cf), with
            K_a = snr_a / (1 + snr_a), snr_a the running excitation-to-noise power ratio of rate
            axis a (the gripper pitch rate, noise 0.28 rad/s, carries little excitation): the
            noise x noise products of that axis leave the normal equations; compensated terms
            tr(K P) I - P K and E[(K n_w) x n_v]. Needs omega_cov (ignored without it).
        pe_window, pe_threshold: the `PEMonitor`, fed with the compensated filtered matrix.
        rho0: (N, 3) prior, m (with batch also (B, N, 3)).
        batch: None or B (rows; `batching.py`): the prefilters, the noise covariances, s_A and the
            instrument gains are per row (a row reset restarts its filter from zero).

        std_threshold: m, for `converged` (default `RHO_STD_THRESHOLD`, 0.1 m).

    `std` (N, 3) m: the least-squares standard error of the filtered fit (`uncertainty.py`):
    s2_j G M G^T with G the solve's gain on the directions above the floor, M the meat -
    sum dt S(wf)^T L S(wf) (L the row weights, identity without row_std), sum dt S(u)^T S(u) with
    the instrument - and s2_j the residual variance of the filtered constraint at the estimate,
    times (1 + r) / (1 - r) (r = 1 - a the prefilter's pole: the filtered residuals are
    correlated over ~tau, so N filtered samples carry fewer than N samples' information);
    unsolved directions: inf. `converged`: `valid` and every std <= std_threshold.

    `valid`: at least two directions of A pass the floor now (a yaw swing excites two); the
    `PEMonitor` (eq. 18 on the compensated filtered matrix) is kept for reporting. `observed`: (3, 3) projector on
    the solved directions. `floor`: the current floor, rad^2/s. `normal_matrix`, `rhs`: A, b.
    (With batch each with a leading B axis.)
    """

    def __init__(self, n_agents: int, agent_index=0, tau: float = 0.25, kappa: float = 4.0,
                 eig_floor: float = 0.005, forgetting: float = 1.0, omega_cov=None,
                 omega_vel_cov=None, row_std=None, instrument: bool = False, pe_window: float = 5.0,
                 pe_threshold: float = 0.02, rho0=None, batch: int | None = None,
                 std_threshold: float = RHO_STD_THRESHOLD) -> None:
        if not tau >= 0.0:
            raise ValueError(f"tau must be >= 0 s, got {tau!r}")
        if not kappa >= 0.0:
            raise ValueError(f"kappa must be >= 0, got {kappa!r}")
        if not eig_floor > 0.0:
            raise ValueError(f"eig_floor must be > 0 rad^2/s, got {eig_floor!r}")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        super().__init__(n_agents, agent_index, rho0, pe_window, pe_threshold, omega_cov, batch)
        self._set_std_threshold(std_threshold)
        self.tau, self.kappa, self.eig_floor = float(tau), float(kappa), float(eig_floor)
        self.forgetting = float(forgetting)
        self.omega_vel_cov = None if omega_vel_cov is None else RhoLSQ._cross_cov(omega_vel_cov)
        if row_std is None:
            self._lam = None
        else:
            rs = np.asarray(row_std, dtype=float)
            if rs.shape != (3,) or not np.all(np.isfinite(rs)) or np.any(rs <= 0.0):
                raise ValueError(f"row_std must be 3 positive numbers, got {row_std!r}")
            w = (rs.min() / rs) ** 2  # weights, largest 1
            self._lam = w
            # E[S(n)^T L S(n)] = sum_ab P_ab S(e_a)^T L S(e_b): the (a, b) -> (3, 3) kernel
            E = _skew(_I3)
            self._bias_kernel = np.einsum("aki,k,bkj->abij", E, w, E)
        self.row_std = None if row_std is None else tuple(float(x) for x in row_std)
        self.instrument = bool(instrument)
        self.reset()

    def _fresh_state(self) -> dict:
        B, N = self._B, self.n_agents
        z3, z33 = np.zeros((B, 3)), np.zeros((B, 3, 3))
        no = np.zeros(B, dtype=bool)
        return {
            "_A": z33, "_b": np.zeros((B, N, 3)),
            "_var": np.zeros(B),  # s_A^2, (rad^2/s)^2
            "_pow": z3, "_noi": z3.copy(),  # running sums of wf_a^2 and P_aa (instrument gains)
            "_wf": z3.copy(), "_cf": np.zeros((B, N, 3)),  # filtered omega_i, filtered c
            "_started": no,  # the prefilter has had a sample (else it starts from a x, eq. below)
            "_P": z33.copy(), "_has_P": no.copy(),  # covariance of the filtered omega noise
            "_C": z33.copy(), "_has_C": no.copy(),  # cross-covariance of the filtered own omega / v noise
            "_rho": self._rho0.copy(), "_proj": z33.copy(), "_n_obs": np.zeros(B, dtype=np.int64),
            "_dirty": no.copy(),
            # the uncertainty's sums (`std`): Q_j, raw S^T L S, S^T L cf_j, the meat, sum w, sum w^2,
            # and the prefilter's correlation gain (1 + r) / (1 - r)
            "_uQ": np.zeros((B, N)), "_uM": z33.copy(), "_ub": np.zeros((B, N, 3)), "_umeat": z33.copy(),
            "_uW1": np.zeros(B), "_uW2": np.zeros(B), "_ug": np.ones(B),
        }

    def reset(self, rows=None) -> None:
        """Forget the rows' samples and filter states (None: all; else a (B,) bool mask)."""
        self.pe.reset(self._reset_state(rows))

    @staticmethod
    def _filter(x, prev, a, started):
        # from a zero state: the relation cf = S(wf) rho stays exact (linear, same start), and
        # the first raw sample's noise is not carried unfiltered for ~tau
        m = started.reshape((-1,) + (1,) * (x.ndim - 1))
        return np.where(m, prev + a * (x - prev), a * x)

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None, omega_vel_cov=None) -> None:
        """One control step; arguments as `RhoLSQ.update` (omega_others, rho_others unused)."""
        self._step(self._make_step(v, omega, v_others, None, psi, dt, omega_cov, omega_vel_cov), None)

    def _step(self, x: RhoStep, rho_others) -> None:
        """`update` on checked inputs (`RhoStep` of the B rows; rho_others ignored)."""
        dt = x.dt
        a = 1.0 if self.tau == 0.0 else dt / (self.tau + dt)
        started = self._started
        sig = self.omega_cov if x.omega_cov is None else x.omega_cov  # (3, 3), (B, 3, 3) or None
        cross = self.omega_vel_cov if x.omega_vel_cov is None else x.omega_vel_cov
        # 1. the prefilter: the same one-pole low-pass on omega_i and c
        wf = self._filter(x.omega, self._wf, a, started)
        cf = self._filter(x.c, self._cf, a, started)
        has_P = self._has_P
        P = self._P
        if sig is not None:  # P <- (1 - a)^2 P + a^2 Sigma (from a^2 Sigma after a (re)start)
            cont = (started & has_P)[:, None, None]
            P = np.where(cont, (1 - a) ** 2 * P + a * a * sig, a * a * sig)
            has_P = self._every.copy()
        Sw = _skew(wf)
        M0 = _sts(wf)
        var = self._var
        if has_P.any():
            hp = has_P[:, None, None]
            Bm = rate_noise_bias(P)
            pe_dt = np.where(hp, M0 - Bm, M0) * dt
            # 2. the fluctuation of the compensation: s_A^2 <- f^2 s_A^2 + 2 (dt tr P)^2 (1 + r^2)/(1 - r^2)
            lam_b = P[:, 0, 0] + P[:, 1, 1] + P[:, 2, 2]  # >= lambda_max(B), P PSD
            var = np.where(has_P, (self.forgetting ** 2) * var + 2.0 * (dt * lam_b) ** 2 * _ar1_fluctuation_gain(a),
                           var)
        else:
            pe_dt = M0 * dt
        has_C, C = self._has_C, self._C
        if cross is not None:
            cont = (started & has_C)[:, None, None]
            C = np.where(cont, (1 - a) ** 2 * C + a * a * cross, a * a * cross)
            has_C = self._every.copy()
        self._wf, self._cf, self._P, self._has_P, self._var = wf, cf, P, has_P, var
        self._C, self._has_C = C, has_C
        self._started = self._every.copy()
        self.pe._push(pe_dt, dt)  # eq. 18, unweighted
        mask = self._mask
        use_iv = has_P if self.instrument else np.zeros(self._B, dtype=bool)
        hc = has_C[:, None, None]
        M = s = None
        if not use_iv.all():
            if self._lam is None:
                M = None  # M dt = pe_dt (M = M0 - B, the monitor's matrix)
                s = (cf @ Sw) * mask  # row j: S(wf)^T cf_j
                s = np.where(hc, s - _cross_bias(C)[:, None, :] * mask, s)
            else:  # row-weighted: S^T L S and S^T L c, with their noise terms
                SL = _swap(Sw) * self._lam  # S^T L
                M = SL @ Sw
                M = np.where(has_P[:, None, None], M - np.einsum("zab,abij->zij", P, self._bias_kernel), M)
                s = (cf @ _swap(SL)) * mask
                s = np.where(hc, s - _cross_bias(C * self._lam[None, None, :])[:, None, :] * mask, s)
            Mdt = pe_dt if M is None else M * dt
        if use_iv.any():
            # instrument u = K wf, K_a = snr_a / (1 + snr_a): the rate axes whose excitation is
            # below their noise are shrunk out of the instrument (not of the regressor)
            iv = use_iv[:, None]
            Pd = np.diagonal(P, axis1=1, axis2=2)
            self._pow = np.where(iv, self._pow + wf * wf, self._pow)
            self._noi = np.where(iv, self._noi + Pd, self._noi)
            snr = np.maximum(self._pow - self._noi, 0.0) / np.maximum(self._noi, 1e-300)
            k = snr / (1.0 + snr)
            u = k * wf
            Su = _skew(u)
            kP = k[:, 0] * Pd[:, 0] + k[:, 1] * Pd[:, 1] + k[:, 2] * Pd[:, 2]
            M_iv = _swap(Su) @ Sw - (kP[:, None, None] * _I3 - P * k[:, None, :])
            s_iv = (cf @ Su) * mask
            s_iv = np.where(hc, s_iv - _cross_bias(k[:, :, None] * C)[:, None, :] * mask, s_iv)
            if s is None:
                Mdt, s = M_iv * dt, s_iv
            else:
                Mdt = np.where(use_iv[:, None, None], M_iv * dt, Mdt)
                s = np.where(use_iv[:, None, None], s_iv, s)
        if self.forgetting < 1.0:
            self._A = self._A * self.forgetting
            self._b = self._b * self.forgetting
        self._A = self._A + Mdt
        self._b = self._b + s * dt
        self._dirty = self._every.copy()
        self._push_uncertainty(Sw, M0, cf, use_iv, Su if use_iv.any() else None, a, dt)

    def _push_uncertainty(self, Sw, M0, cf, use_iv, Su, a: float, dt: float) -> None:
        """The raw filtered sums of `std` (never read by the fit): row weights L (instrument rows
        unweighted, as their fit), the meat S(u)^T S(u) on the instrument rows."""
        mask = self._mask
        if self._lam is None:
            Mraw, braw, q = M0, (cf @ Sw) * mask, _dot3(cf, cf)
        else:
            wv = np.where(use_iv[:, None], 1.0, self._lam)  # (B, 3)
            SL = _swap(Sw) * wv[:, None, :]  # S^T L
            Mraw = SL @ Sw
            braw = (cf @ _swap(SL)) * mask
            q = _dot3(cf * wv[:, None, :], cf)
        meat = Mraw if Su is None else np.where(use_iv[:, None, None], _swap(Su) @ Su, Mraw)
        f = self.forgetting
        if f < 1.0:
            self._uQ, self._uM, self._ub, self._umeat = self._uQ * f, self._uM * f, self._ub * f, self._umeat * f
            self._uW1, self._uW2 = self._uW1 * f, self._uW2 * (f * f)
        self._uQ = self._uQ + q * mask[:, :, 0] * dt
        self._uM = self._uM + Mraw * dt
        self._ub = self._ub + braw * dt
        self._umeat = self._umeat + meat * dt
        self._uW1, self._uW2 = self._uW1 + 1.0, self._uW2 + 1.0
        r = 1.0 - a
        self._ug = np.full(self._B, (1.0 + r) / max(1.0 - r, 1e-12))

    def _std(self) -> np.ndarray:
        """(B, N, 3) standard errors (class docstring), on the solved state."""
        G, drop_w, nk = kept_gain(self._A, self._floor())
        rss = residual_sum(self._uQ, self._ub, 0.5 * (self._uM + _swap(self._uM)), self._rho)
        return sandwich_std(G, self._umeat, rss, self._uW1, self._uW2, nk, drop_w, self._others, gain=self._ug)

    @property
    def floor(self):
        """rad^2/s: eigenvalues of A below max(eig_floor, kappa s_A) are not solved for (float;
        (B,) with batch)."""
        return self._out(self._floor())

    def _floor(self) -> np.ndarray:
        return np.maximum(self.eig_floor, self.kappa * np.sqrt(self._var))

    def _solve(self, rows: np.ndarray) -> None:
        """Solve A rho_j = b_j on the rows (B,) bool, along the directions of the symmetric part's
        eigenvectors whose eigenvalue clears the floor; the others keep rho0. The rows whose
        smallest eigenvalue (closed form) clears it take the plain solve; only the others are
        eigen-decomposed."""
        every = bool(rows.all())
        pick = (lambda a: a) if every else (lambda a: a[rows])
        A, b, r0, mask = pick(self._A), pick(self._b), pick(self._rho0), pick(self._mask)
        As = 0.5 * (A + _swap(A))
        floor = pick(self._floor())
        full = eigvalsh3(As)[:, 0] >= floor
        A_inv = _inv3(np.where(full[:, None, None], A, _I3))  # (the other rows are solved below)
        rho = (b @ _swap(A_inv)) * mask  # every direction: rows (A^-1 b_j)^T
        proj = np.broadcast_to(_I3, A.shape).copy()
        n_obs = np.full(len(A), 3, dtype=np.int64)
        part = ~full
        if part.any():
            Ap, bp, r0p, mp = A[part], b[part], r0[part], mask[part]
            lam, V = np.linalg.eigh(As[part])
            keep = lam >= floor[part][:, None]
            nk = keep.sum(axis=1)
            # some: the equations projected on the kept directions, Vk^T A Vk (k x k), solved
            # there; padded to (3, 3) with the identity on the dropped directions (block diagonal)
            Vk = V * keep[:, None, :]
            Ak = np.where(keep[:, :, None] & keep[:, None, :], _swap(V) @ Ap @ V, _I3)
            resid = bp - r0p @ _swap(Ap)  # rows (b_j - A rho0_j)^T
            some = (r0p + ((resid @ Vk) @ _swap(np.linalg.inv(Ak))) @ _swap(Vk)) * mp
            sel = np.where((nk == 0)[:, None, None], r0p, some)
            rho[part] = np.where((nk == 3)[:, None, None], rho[part], sel)
            proj[part] = np.where((nk == 3)[:, None, None], _I3, Vk @ _swap(Vk))
            n_obs[part] = nk
        if every:
            self._rho, self._proj, self._n_obs = rho, proj, n_obs
        else:
            self._rho, self._proj, self._n_obs = self._rho.copy(), self._proj.copy(), self._n_obs.copy()
            self._rho[rows], self._proj[rows], self._n_obs[rows] = rho, proj, n_obs
        self._dirty = self._dirty & ~rows

    @property
    def observed(self) -> np.ndarray:
        """(3, 3) projector onto the directions of Sigma_{e,i} the fit solved for ((B, 3, 3) with batch)."""
        self._fresh()
        return self._out(self._proj.copy())

    @property
    def valid(self):
        """At least two directions of A above the noise floor (a yaw swing excites two; this is
        the PE test of this estimator - eq. 18's full rank is not needed for those two); bool,
        (B,) with batch."""
        self._fresh()
        return self._out(self._n_obs >= 2)

    @property
    def normal_matrix(self) -> np.ndarray:
        """(3, 3) A, rad^2/s (compensated, prefiltered); (B, 3, 3) with batch."""
        return self._out(self._A.copy())

    @property
    def rhs(self) -> np.ndarray:
        """(N, 3) b, rad m / s^2 (row j: b_j, compensated, prefiltered); (B, N, 3) with batch."""
        return self._out(self._b.copy())
