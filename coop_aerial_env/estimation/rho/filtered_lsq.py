"""`RhoFilteredLSQ` (ours, measurement only): `RhoLSQ` on the prefiltered velocity constraint,
compensated with the filtered noise covariance, with a solve floor referenced to the noise.

A (3, 3) rad^2/s and b (N, 3) rad m / s^2 in Sigma_{e,i}; tau s; rho^i_j (m) in Sigma_{e,i}.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from coop_aerial_env.estimation.rho.base import _RhoBase, _Step
from coop_aerial_env.estimation.rho.linalg3 import _I3, _inv3, _skew, _sts
from coop_aerial_env.estimation.rho.lsq import RhoLSQ
from coop_aerial_env.estimation.rho.rate_noise import _as_cov, _cross_bias, rate_noise_bias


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
        rho0: (N, 3) prior, m.

    `valid`: at least two directions of A pass the floor now (a yaw swing excites two); the
    `PEMonitor` (eq. 18 on the compensated filtered matrix) is kept for reporting. `observed`: (3, 3) projector on
    the solved directions. `floor`: the current floor, rad^2/s. `normal_matrix`, `rhs`: A, b.
    Cost (update + estimate read, N = 3, measured on the shared 2-core machine under load ~4):
    216 us, against 104 us for `RhoLSQ` and 220 us for `RhoRef10` in the same run.
    """

    def __init__(self, n_agents: int, agent_index: int = 0, tau: float = 0.25, kappa: float = 4.0,
                 eig_floor: float = 0.005, forgetting: float = 1.0, omega_cov=None,
                 omega_vel_cov=None, row_std=None, instrument: bool = False, pe_window: float = 5.0,
                 pe_threshold: float = 0.02, rho0=None) -> None:
        if not tau >= 0.0:
            raise ValueError(f"tau must be >= 0 s, got {tau!r}")
        if not kappa >= 0.0:
            raise ValueError(f"kappa must be >= 0, got {kappa!r}")
        if not eig_floor > 0.0:
            raise ValueError(f"eig_floor must be > 0 rad^2/s, got {eig_floor!r}")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        super().__init__(n_agents, agent_index, rho0, pe_window, pe_threshold, omega_cov)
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
            E = np.array([_skew(e) for e in _I3])
            self._bias_kernel = np.einsum("aki,k,bkj->abij", E, w, E)
        self.row_std = None if row_std is None else tuple(float(x) for x in row_std)
        self.instrument = bool(instrument)
        self.reset()

    def reset(self) -> None:
        self._A = np.zeros((3, 3))
        self._b = np.zeros((self.n_agents, 3))
        self._var = 0.0  # s_A^2, (rad^2/s)^2
        self._pow = np.zeros(3)  # running sums of wf_a^2 and P_aa (instrument gains)
        self._noi = np.zeros(3)
        self._wf = None  # filtered omega_i (3,), filtered c (N, 3)
        self._cf = None
        self._P = None  # (3, 3) covariance of the filtered omega noise
        self._C = None  # (3, 3) cross-covariance of the filtered own omega / v noise
        self._rho = self.rho0.copy()
        self._proj = np.zeros((3, 3))
        self._n_obs = 0
        self._dirty = False
        self.pe.reset()

    @staticmethod
    def _filter(x, prev, a):
        # from a zero state: the relation cf = S(wf) rho stays exact (linear, same start), and
        # the first raw sample's noise is not carried unfiltered for ~tau
        return a * x if prev is None else prev + a * (x - prev)

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None, omega_vel_cov=None) -> None:
        """One control step; arguments as `RhoLSQ.update` (omega_others, rho_others unused)."""
        v, omega, v_others, _, psi = self._check(v, omega, v_others, omega_others, psi, dt)
        cov = None if omega_cov is None else self._cov3(omega_cov)
        cross = None if omega_vel_cov is None else RhoLSQ._cross_cov(omega_vel_cov)
        self._step(_Step(v, omega, v_others, None, psi, dt, cov, cross, rate_noise_bias), rho_others)

    def _step(self, x: _Step, rho_others) -> None:
        """`update` on checked inputs (`_Step`; its omega_cov a (3, 3) array or None)."""
        dt = x.dt
        a = 1.0 if self.tau == 0.0 else dt / (self.tau + dt)
        first = self._wf is None
        sig = self.omega_cov if x.omega_cov is None else x.omega_cov
        cross = self.omega_vel_cov if x.omega_vel_cov is None else x.omega_vel_cov
        # The prefilter, the filtered noise covariance P, s_A^2 and the monitor's sample depend
        # only on (their state, a, forgetting, this step's omega, c and covariance): another fit
        # of this agent in the same state (the very same state arrays, as after sharing them the
        # step before - e.g. rho_lsq_filtered and rho_layout's inner fit) reuses what the first
        # one formed this step (`_Step.memo`); the state arrays are never changed in place.
        key = ("filtered", id(self._wf), id(self._cf), id(self._P), self._var, a, self.forgetting, id(sig))
        shared = x.memo.get(key)
        if shared is None:
            wf = self._filter(x.omega, self._wf, a)
            cf = self._filter(x.c, self._cf, a)
            P = self._P
            if sig is not None:
                P = a * a * sig if (first or P is None) else (1 - a) ** 2 * P + a * a * sig
            Sw = _skew(wf)
            M0 = _sts(wf)
            B = None if P is None else rate_noise_bias(P)
            var = self._var
            if P is not None:
                lam_b = P[0, 0] + P[1, 1] + P[2, 2]  # >= lambda_max(B), P PSD
                var = (self.forgetting ** 2) * var + 2.0 * (dt * lam_b) ** 2 * _ar1_fluctuation_gain(a)
            pe_dt = (M0 if B is None else M0 - B) * dt
            # the previous state kept too, so that the ids in the key stay unique this step
            shared = (wf, cf, P, var, Sw, pe_dt, (self._wf, self._cf, self._P, sig))
            x.memo[key] = shared
        self._wf, self._cf, self._P, self._var, Sw, pe_dt, _ = shared
        if cross is not None:
            self._C = a * a * cross if (first or self._C is None) else (1 - a) ** 2 * self._C + a * a * cross
        wf = self._wf
        self.pe.push(pe_dt, dt)  # eq. 18, unweighted
        if self.instrument and self._P is not None:
            # instrument u = K wf, K_a = snr_a / (1 + snr_a): the rate axes whose excitation is
            # below their noise are shrunk out of the instrument (not of the regressor)
            self._pow += wf * wf
            self._noi += self._P.diagonal()
            snr = np.maximum(self._pow - self._noi, 0.0) / np.maximum(self._noi, 1e-300)
            k = snr / (1.0 + snr)
            u = k * wf
            Su = _skew(u)
            M = Su.T @ Sw - (float(np.dot(k, self._P.diagonal())) * _I3 - self._P * k[None, :])
            s = (self._cf @ Su) * self._mask
            if self._C is not None:
                s = s - _cross_bias(k[:, None] * self._C)[None, :] * self._mask
        elif self._lam is None:
            M = None  # M dt = pe_dt (M = M0 - B, the monitor's matrix)
            s = (self._cf @ Sw) * self._mask  # row j: S(wf)^T cf_j
            if self._C is not None:
                s = s - _cross_bias(self._C)[None, :] * self._mask
        else:  # row-weighted: S^T L S and S^T L c, with their noise terms
            SL = Sw.T * self._lam  # S^T L
            M = SL @ Sw
            if self._P is not None:
                M = M - np.einsum("ab,abij->ij", self._P, self._bias_kernel)
            s = (self._cf @ SL.T) * self._mask
            if self._C is not None:
                s = s - _cross_bias(self._C * self._lam[None, :])[None, :] * self._mask
        if self.forgetting < 1.0:
            self._A *= self.forgetting
            self._b *= self.forgetting
        self._A += pe_dt if M is None else M * dt
        self._b += s * dt
        self._dirty = True

    @staticmethod
    def _cov3(cov) -> np.ndarray:
        """A per-sample covariance: (3, 3) arrays pass as they are (checked finite), the rest
        through `_as_cov`."""
        if isinstance(cov, np.ndarray) and cov.shape == (3, 3):
            if not np.isfinite(cov).all():
                raise ValueError(f"omega_cov must be finite, got {cov!r}")
            return cov
        return _as_cov(cov, "omega_cov")

    @property
    def floor(self) -> float:
        """rad^2/s: eigenvalues of A below max(eig_floor, kappa s_A) are not solved for."""
        return max(self.eig_floor, self.kappa * math.sqrt(self._var))

    def _solve(self) -> None:
        A = self._A
        lam, V = np.linalg.eigh(0.5 * (A + A.T))
        keep = lam >= self.floor
        self._n_obs = int(np.count_nonzero(keep))
        if keep.all():
            self._rho = (self._b @ _inv3(A).T) * self._mask  # rows: (A^-1 b_j)^T
            self._proj = _I3.copy()
        elif keep.any():
            Vk = V[:, keep]
            Ak = Vk.T @ A @ Vk  # the equations projected on the kept directions
            resid = self._b - self.rho0 @ A.T  # rows (b_j - A rho0_j)^T
            self._rho = (self.rho0 + (resid @ Vk) @ np.linalg.inv(Ak).T @ Vk.T) * self._mask
            self._proj = Vk @ Vk.T
        else:
            self._rho = self.rho0.copy()
            self._proj = np.zeros((3, 3))
        self._dirty = False

    @property
    def estimate(self) -> np.ndarray:
        """(N, 3) rho^i_j in Sigma_{e,i}, m (row i is 0); directions below the floor hold rho0."""
        self._fresh()
        return self._rho.copy()

    @property
    def observed(self) -> np.ndarray:
        """(3, 3) projector onto the directions of Sigma_{e,i} the fit solved for."""
        self._fresh()
        return self._proj.copy()

    @property
    def valid(self) -> bool:
        """At least two directions of A above the noise floor (a yaw swing excites two; this is
        the PE test of this estimator - eq. 18's full rank is not needed for those two)."""
        self._fresh()
        return self._n_obs >= 2

    @property
    def normal_matrix(self) -> np.ndarray:
        """(3, 3) A, rad^2/s (compensated, prefiltered)."""
        return self._A.copy()

    @property
    def rhs(self) -> np.ndarray:
        """(N, 3) b, rad m / s^2 ... (row j: b_j, compensated, prefiltered)."""
        return self._b.copy()
