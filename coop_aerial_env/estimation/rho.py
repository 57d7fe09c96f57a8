"""Relative grasp-point vectors rho^i_j from end-effector twists (seed eqs. 14-18, corrected).

Conventions
-----------
- rho^i_j (m): vector from agent i's end-effector (grasp point) to agent j's, in Sigma_{e,i}
  (agent i's end-effector frame). Agent 0 is the leader. One estimator object runs on agent i and
  estimates rho^i_j for every j; its `estimate` is an (N, 3) array whose row j is rho^i_j (row i
  is 0).
- Twists: v_k (m/s) and omega_k (rad/s) are agent k's end-effector linear and angular velocity in
  Sigma_{e,k}. R_ij = Rz(psi^i_j) maps Sigma_{e,j} components to Sigma_{e,i}
  (R_{e,i}^T R_{e,j} = Rz(psi^i_j), see `heading.py`).
- Rigid payload, all vectors in one frame: v_j = v_i + omega x rho. In Sigma_{e,i}:

      R_ij v_j = v_i + omega_i x rho^i_j,     omega_i = R_ij omega_j.

  Sign used everywhere here: the residual is

      e = c - S(omega_i) rho_hat,    c := R_ij v_j - v_i,    S(a) b = a x b,

  so e = 0 at the truth. (The seed's eqs. 14-15 carry the opposite sign of the omega x rho term,
  which holds only for rho pointing from j to i: ALGORITHM-NOTES.md section 3.)
- The regressor is this agent's own measured omega_i (not R_ij omega_j), so that the noise of the
  regressor is this agent's angular-rate noise, whose covariance the caller knows.

Estimators (all three share `PEMonitor`, eq. 18)
-----------------------------------------------
- `RhoGradient` - the paper's gradient law (eqs. 15-17 corrected). The cost
  J = a_e/2 |e|^2 + a_r/2 (|rho^i_j| - |rho^j_i|)^2 has the gradient
  dJ/drho = -a_e S(omega_i)^T e + a_r (|rho^i_j| - |rho^j_i|) rho^i_j / |rho^i_j|, so

      rho <- rho + alpha [a_e S(omega_i)^T e - a_r (|rho^i_j| - |rho^j_i|) rho^i_j / |rho^i_j|],

  with rho^j_i the estimate robot j sends (the seed's eq. 17 compares rho^i_j with itself and drops
  the S(omega)^T factor: `printed=True` runs it as printed, which diverges). alpha = gain * dt and
  the step is clipped so that alpha * a_e * |omega|^2 <= step_limit < 2 (and alpha * a_r <=
  step_limit): the noise-free error obeys Delta <- (I - alpha a_e S^T S) Delta, stable iff
  alpha a_e |omega|^2 < 2. a_r = 0 for the leader (agent 0), as in the paper's Section 5.2.
- `RhoRef10` - the ref. [10] comparator as ALGORITHM-NOTES.md 2.4 reconstructs it: an adaptive
  estimate of the full relative rotation R_ij in SO(3) and of rho, driven by the twist residuals
  e_w = R_hat omega_j - omega_i and e_v = R_hat v_j - v_i - omega_i x rho_hat (6 DOF; it ignores the
  tilt-based heading).
- `RhoLSQ` - ours: least squares on the normal equations sum S^T S rho = sum S^T c, windowed or
  recursive (forgetting factor), solved only along directions the excitation reached (others keep
  the prior), with the errors-in-variables bias removed: with omega_meas = omega + n,
  E[S(omega_meas)^T S(omega_meas)] = S^T S + (tr(Sigma) I - Sigma), Sigma = cov(n), which the
  plain fit reads as extra excitation and so shrinks |rho|. The compensated normal matrix
  subtracts that term each sample (and, if the caller gives the cross-covariance of the own
  linear- and angular-rate noise, the matching term of the right-hand side).

PE (eq. 18): S(omega)^T S(omega) = |omega|^2 I - omega omega^T has omega in its null space, so a
yaw-only swing (omega along z) never excites rho_z; `PEMonitor` reports the eigenvalues of the
windowed sum so the unexcited directions are visible, and the estimators leave them at the prior.

Interface (all three): `reset()`; `update(v, omega, v_others, omega_others, psi, dt,
rho_others=None, omega_cov=None) -> None`; `estimate` -> (N, 3) rho^i_j, m; `valid` -> bool (see
each class); `pe` -> the `PEMonitor`.
"""

from __future__ import annotations

import collections
import math

import numpy as np

__all__ = ["PEMonitor", "RhoGradient", "RhoLSQ", "RhoRef10", "eigvalsh3", "rate_noise_bias"]

_TWO_PI_3 = 2.0 * math.pi / 3.0
_RESUM_EVERY = 4096  # pushes between exact re-summations of a sliding window (float drift)
_GATES = ("full", "partial", "none")
_I3 = np.eye(3)
_I3.setflags(write=False)


# ---------------------------------------------------------------------------------------------
# small numerical kernels
# ---------------------------------------------------------------------------------------------
def eigvalsh3(A) -> tuple[float, float, float]:
    """Eigenvalues (ascending) of a symmetric (3, 3) matrix, closed form (Smith 1961).

    About 2 us, against ~10 us for `np.linalg.eigvalsh` on one 3x3; accurate to ~1e-12 relative
    to the largest, ample for a PE threshold. A: (3, 3) array or nested lists.
    """
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = A.tolist() if isinstance(A, np.ndarray) else A
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    q = (a00 + a11 + a22) / 3.0
    if p1 <= 1e-30 * (q * q + 1e-300):
        d = sorted((a00, a11, a22))
        return d[0], d[1], d[2]
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1) / 6.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02)
           + a02 * (a01 * a12 - b11 * a02))
    r = det / (2.0 * p ** 3)
    r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
    phi = math.acos(r) / 3.0
    e_max = q + 2.0 * p * math.cos(phi)
    e_min = q + 2.0 * p * math.cos(phi + _TWO_PI_3)
    return e_min, 3.0 * q - e_max - e_min, e_max


def _sts(w: np.ndarray) -> np.ndarray:
    """S(w)^T S(w) = |w|^2 I - w w^T, (3, 3)."""
    return np.dot(w, w) * _I3 - np.outer(w, w)


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b for (N, 3) arrays (np.cross is several times slower on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _as_cov(cov, name: str) -> np.ndarray | None:
    """None, a variance (scalar, same on each axis), a (3,) diagonal or a (3, 3) covariance."""
    if cov is None:
        return None
    c = np.asarray(cov, dtype=float)
    if c.ndim == 0:
        c = float(c) * np.eye(3)
    elif c.shape == (3,):
        c = np.diag(c)
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        raise ValueError(f"{name} must be a variance, a (3,) diagonal or a (3, 3) matrix, got {cov!r}")
    if np.any(np.diag(c) < 0.0):
        raise ValueError(f"{name} must have a non-negative diagonal, got {np.diag(c)}")
    return c


def rate_noise_bias(omega_cov: np.ndarray) -> np.ndarray:
    """E[S(n)^T S(n)] = tr(Sigma) I - Sigma for angular-rate noise n ~ (0, Sigma), (3, 3) rad^2/s^2.

    It is what one noisy sample adds on average to S(omega)^T S(omega) (errors-in-variables bias).
    """
    c = np.asarray(omega_cov, dtype=float)
    return np.trace(c) * np.eye(3) - 0.5 * (c + c.T)


def _inv3(A: np.ndarray) -> np.ndarray:
    """Inverse of a well-conditioned (3, 3) matrix by its adjugate (a few us; no LAPACK call)."""
    (a, b, c), (d, e, f), (g, h, i) = A.tolist()
    co0, co1, co2 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * co0 + b * co1 + c * co2
    return np.array([[co0, c * h - b * i, b * f - c * e],
                     [co1, a * i - c * g, c * d - a * f],
                     [co2, b * g - a * h, a * e - b * d]]) / det


class _BiasCache:
    """`rate_noise_bias` of the last covariance given, recomputed only when the value changes
    (callers often pass the same constant every step)."""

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


class _WindowSum:
    """Running sums of per-sample terms over the last `window` seconds (sliding window).

    `push(terms, dt)` adds a tuple of arrays (summed in place into `sums`, one per term) held for
    dt s and drops the oldest samples while the span exceeds the window (the newest always stays);
    every _RESUM_EVERY pushes the sums (and the span) are re-added exactly, against float drift.
    Shared by `PEMonitor` and `RhoLSQ(mode="window")`.
    """

    def __init__(self, window: float, zeros: tuple) -> None:
        self.window = float(window)
        self._zeros = tuple(np.array(z, dtype=float) for z in zeros)
        self.reset()

    def reset(self) -> None:
        self._buf: collections.deque = collections.deque()
        self.sums = [z.copy() for z in self._zeros]
        self.span = 0.0
        self._pushes = 0

    def push(self, terms: tuple, dt: float) -> None:
        self._buf.append((terms, dt))
        for acc, t in zip(self.sums, terms):
            acc += t
        self.span += dt
        while self.span > self.window * (1.0 + 1e-9) and len(self._buf) > 1:
            old, old_dt = self._buf.popleft()
            for acc, t in zip(self.sums, old):
                acc -= t
            self.span -= old_dt
        self._pushes += 1
        if self._pushes % _RESUM_EVERY == 0:
            self.sums = [np.sum([t[k] for t, _ in self._buf], axis=0) for k in range(len(self.sums))]
            self.span = float(sum(d for _, d in self._buf))


def _check_gate(gate: str) -> str:
    if gate not in _GATES:
        raise ValueError(f"gate must be one of {_GATES}, got {gate!r}")
    return gate


# ---------------------------------------------------------------------------------------------
# PE monitor (eq. 18)
# ---------------------------------------------------------------------------------------------
class PEMonitor:
    """Persistent-excitation monitor of eq. 18: the windowed sum of S(omega)^T S(omega).

    Holds P = sum_{k in window} dt_k [S(omega_k)^T S(omega_k) - B_k] (rad^2/s) over the last
    `window` seconds, with B_k = tr(Sigma_k) I - Sigma_k the expected contribution of the rate
    noise (Sigma_k = the omega noise covariance, 0 if unknown), so that noise alone does not pass
    for excitation.

    Args:
        window: s, length of the sliding window (eq. 18's T), > 0.
        threshold: rad^2/s, lambda_min(P) >= threshold counts as excited. The default 0.02 is
            ~5 % of what the paper's +-30 deg, 0.2 Hz yaw swing puts on its excited axes in 5 s
            (~0.5 rad^2/s each); under the paper's noise P fluctuates by several 0.01 rad^2/s,
            so raise it there.
        omega_cov: default angular-rate noise covariance (variance, (3,) or (3, 3), rad^2/s^2),
            used when `update` gets none.

    `update(omega, dt, omega_cov=None) -> bool` (excited now). Read-outs: `matrix` (3, 3),
    `eigenvalues` (3,) ascending, `lambda_min`, `lambda_max`, `excited` (lambda_min >= threshold
    in the current window), `partially_excited` (lambda_max >= threshold), `estimate`
    (= lambda_min), `valid` (= `reached`: excited at least once since reset; latched, because
    the information gathered stays in the estimators' memory).
    """

    def __init__(self, window: float = 5.0, threshold: float = 0.02, omega_cov=None) -> None:
        if not window > 0.0:
            raise ValueError(f"window must be > 0 s, got {window!r}")
        if not threshold > 0.0:
            raise ValueError(f"threshold must be > 0 rad^2/s, got {threshold!r}")
        self.window = float(window)
        self.threshold = float(threshold)
        self._bias = None if omega_cov is None else rate_noise_bias(_as_cov(omega_cov, "omega_cov"))
        self._cache = _BiasCache()
        self._win = _WindowSum(self.window, (np.zeros((3, 3)),))
        self.reset()

    def reset(self) -> None:
        """Empty the window and clear the latch."""
        self._win.reset()
        self._eig = (0.0, 0.0, 0.0)
        self._reached = False

    def update(self, omega: np.ndarray, dt: float, omega_cov=None) -> bool:
        """Push one angular-rate sample omega (3,) rad/s held for dt s; returns `excited`."""
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        M = _sts(np.asarray(omega, dtype=float))
        bias = self._bias if omega_cov is None else self._cache(omega_cov)
        if bias is not None:
            M = M - bias
        return self.push(M * dt, dt)

    def push(self, M_dt: np.ndarray, dt: float) -> bool:
        """Push an already formed dt * (S^T S - B) (3, 3); used by estimators that build it."""
        self._win.push((M_dt,), dt)
        self._eig = eigvalsh3(self._win.sums[0])
        if self._eig[0] >= self.threshold:
            self._reached = True
        return self._eig[0] >= self.threshold

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) windowed sum of dt (S^T S - B), rad^2/s, in Sigma_{e,i}."""
        return self._win.sums[0].copy()

    @property
    def eigenvalues(self) -> np.ndarray:
        """(3,) eigenvalues of `matrix`, ascending, rad^2/s."""
        return np.array(self._eig)

    @property
    def lambda_min(self) -> float:
        return self._eig[0]

    @property
    def lambda_max(self) -> float:
        return self._eig[2]

    @property
    def excited(self) -> bool:
        """Eq. 18 holds in the current window: lambda_min >= threshold."""
        return self._eig[0] >= self.threshold

    @property
    def partially_excited(self) -> bool:
        """At least one direction excited in the current window: lambda_max >= threshold."""
        return self._eig[2] >= self.threshold

    @property
    def reached(self) -> bool:
        """Eq. 18 held at some step since reset (latched)."""
        return self._reached

    @property
    def estimate(self) -> float:
        return self._eig[0]

    @property
    def valid(self) -> bool:
        return self._reached


# ---------------------------------------------------------------------------------------------
# shared input handling
# ---------------------------------------------------------------------------------------------
class _RhoBase:
    """Input checks, the residual's right-hand side c_j and the PE monitor, shared."""

    def __init__(self, n_agents: int, agent_index: int, rho0, pe_window: float,
                 pe_threshold: float, omega_cov) -> None:
        if int(n_agents) != n_agents or n_agents < 2:
            raise ValueError(f"n_agents must be an integer >= 2, got {n_agents!r}")
        if not 0 <= agent_index < n_agents:
            raise ValueError(f"agent_index must be in [0, {n_agents}), got {agent_index!r}")
        self.n_agents = int(n_agents)
        self.agent_index = int(agent_index)
        if rho0 is None:
            rho0 = np.zeros((self.n_agents, 3))
        rho0 = np.array(rho0, dtype=float)
        if rho0.shape != (self.n_agents, 3) or not np.all(np.isfinite(rho0)):
            raise ValueError(f"rho0 must be a finite ({self.n_agents}, 3) array, got shape {rho0.shape}")
        rho0[self.agent_index] = 0.0
        self.rho0 = rho0
        self.omega_cov = _as_cov(omega_cov, "omega_cov")
        self._bias_const = None if self.omega_cov is None else rate_noise_bias(self.omega_cov)
        self.pe = PEMonitor(pe_window, pe_threshold)
        self._others = np.arange(self.n_agents) != self.agent_index
        self._mask = self._others[:, None].astype(float)
        self._cache = _BiasCache()

    def _check(self, v, omega, v_others, omega_others, psi, dt):
        v = np.asarray(v, dtype=float)
        omega = np.asarray(omega, dtype=float)
        if v.shape != (3,) or omega.shape != (3,):
            raise ValueError(f"v and omega must be shape (3,), currently {v.shape} and {omega.shape}")
        v_others = np.asarray(v_others, dtype=float)
        if v_others.shape != (self.n_agents, 3):
            raise ValueError(f"v_others must be shape ({self.n_agents}, 3), currently {v_others.shape}")
        if omega_others is not None:
            omega_others = np.asarray(omega_others, dtype=float)
            if omega_others.shape != (self.n_agents, 3):
                raise ValueError(
                    f"omega_others must be shape ({self.n_agents}, 3), currently {omega_others.shape}")
        psi = np.asarray(psi, dtype=float)
        if psi.shape != (self.n_agents,):
            raise ValueError(f"psi must be shape ({self.n_agents},), currently {psi.shape}")
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        return v, omega, v_others, omega_others, psi

    @staticmethod
    def _rotate_z(psi: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Row-wise Rz(psi_j) x_j for x (N, 3)."""
        c, s = np.cos(psi), np.sin(psi)
        out = np.empty_like(x)
        out[:, 0] = c * x[:, 0] - s * x[:, 1]
        out[:, 1] = s * x[:, 0] + c * x[:, 1]
        out[:, 2] = x[:, 2]
        return out

    def _bias(self, omega_cov) -> np.ndarray | None:
        if omega_cov is None:
            return self._bias_const
        return self._cache(omega_cov)

    def _gate_open(self) -> bool:
        """Whether `self.gate` lets this step adapt ("full": eq. 18 holds now; "partial": some
        direction excited; "none": always)."""
        if self.gate == "full":
            return self.pe.excited
        if self.gate == "partial":
            return self.pe.partially_excited
        return True

    @property
    def estimate(self) -> np.ndarray:
        """(N, 3) rho^i_j in Sigma_{e,i}, m (row i is 0)."""
        return self._rho.copy()

    @property
    def valid(self) -> bool:
        """Eq. 18 has held (the PE monitor's windowed lambda_min >= pe_threshold; latched)."""
        return self.pe.reached


# ---------------------------------------------------------------------------------------------
# (a) the paper's gradient law, corrected
# ---------------------------------------------------------------------------------------------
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
        self.pe.update(omega, dt, self._bias_cov(omega_cov))
        if not self._gate_open():
            return
        S = _skew(omega)
        c = self._rotate_z(psi, v_others) - v  # (N, 3): R_ij v_j - v_i
        w2 = float(np.dot(omega, omega))
        alpha = self.gain * dt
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

    def _bias_cov(self, omega_cov):
        return self.omega_cov if omega_cov is None else omega_cov


# ---------------------------------------------------------------------------------------------
# (b) the ref. [10] comparator (reconstruction)
# ---------------------------------------------------------------------------------------------
class RhoRef10(_RhoBase):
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
        rho0: (N, 3) initial rho, m. R0: (N, 3, 3) initial R_ij (default identity).

    `estimate` (N, 3) rho^i_j; `rotation` (N, 3, 3) R_hat_ij; `heading` (N,) its yaw, rad.
    `valid`: True once eq. 18 has held (PE monitor latched), as for `RhoGradient`.
    """

    def __init__(self, n_agents: int, agent_index: int = 0, gain_rho: float = 20.0,
                 gain_rot: float = 20.0, k_w: float = 1.0, k_v: float = 1.0,
                 step_limit: float = 1.0, gate: str = "none", pe_window: float = 5.0,
                 pe_threshold: float = 0.02, omega_cov=None, rho0=None, R0=None) -> None:
        for name, val in (("gain_rho", gain_rho), ("gain_rot", gain_rot)):
            if not val > 0.0:
                raise ValueError(f"{name} must be > 0 s, got {val!r}")
        for name, val in (("k_w", k_w), ("k_v", k_v)):
            if not val >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {val!r}")
        if not 0.0 < step_limit < 2.0:
            raise ValueError(f"step_limit must be in (0, 2), got {step_limit!r}")
        super().__init__(n_agents, agent_index, rho0, pe_window, pe_threshold, omega_cov)
        self.gain_rho, self.gain_rot = float(gain_rho), float(gain_rot)
        self.k_w, self.k_v, self.step_limit = float(k_w), float(k_v), float(step_limit)
        self.gate = _check_gate(gate)
        if R0 is None:
            R0 = np.broadcast_to(np.eye(3), (self.n_agents, 3, 3))
        R0 = np.array(R0, dtype=float)
        if R0.shape != (self.n_agents, 3, 3):
            raise ValueError(f"R0 must be shape ({self.n_agents}, 3, 3), currently {R0.shape}")
        self.R0 = R0
        self._kwv = np.broadcast_to(np.array([self.k_w, self.k_v]), (self.n_agents, 3, 2))
        self.reset()

    def reset(self) -> None:
        self._rho = self.rho0.copy()
        self._R = self.R0.copy()
        self._R[self.agent_index] = np.eye(3)
        self.pe.reset()
        self.steps = 0

    def update(self, v, omega, v_others, omega_others, psi, dt, rho_others=None,
               omega_cov=None) -> None:
        """One control step; same arguments as `RhoGradient.update` (omega_others required, psi
        and rho_others ignored)."""
        v, omega, v_others, omega_others, psi = self._check(v, omega, v_others, omega_others, psi, dt)
        if omega_others is None:
            raise ValueError("omega_others is required by RhoRef10 (it estimates R_ij from omega_j)")
        self.pe.update(omega, dt, self.omega_cov if omega_cov is None else omega_cov)
        if not self._gate_open():
            return
        R = self._R
        X = np.stack((omega_others, v_others), axis=2)  # (N, 3, 2)
        RX = R @ X
        a_w, a_v = RX[:, :, 0], RX[:, :, 1]  # R_hat omega_j, R_hat v_j
        S = _skew(omega)
        e_w = a_w - omega
        e_v = a_v - v - self._rho @ S.T
        # rho step
        w2 = float(np.dot(omega, omega))
        alpha_rho = min(self.gain_rho * dt, self.step_limit / max(w2, 1e-300))
        rho = self._rho + alpha_rho * (e_v @ S) * self._mask
        # rotation step: R_hat <- exp(S(d)) R_hat, d = -alpha_R grad (batched Rodrigues)
        grad = _cross_rows(self.k_w * a_w, e_w) + _cross_rows(self.k_v * a_v, e_v)
        h = np.einsum("nij,nij->n", X * X, self._kwv)  # k_w |omega_j|^2 + k_v |v_j|^2
        alpha_R = np.minimum(self.gain_rot * dt, self.step_limit / np.maximum(h, 1e-300))
        d = grad * (-alpha_R * self._others)[:, None]
        th = np.sqrt(np.einsum("ij,ij->i", d, d))
        moving = th > 1e-12
        if moving.any():
            k = d / np.where(moving, th, 1.0)[:, None]
            c, sn = np.cos(th), np.sin(th)
            dR = (1.0 - c)[:, None, None] * (k[:, :, None] * k[:, None, :])
            dR[:, 0, 0] += c
            dR[:, 1, 1] += c
            dR[:, 2, 2] += c
            sk = sn[:, None] * k
            dR[:, 0, 1] -= sk[:, 2]
            dR[:, 0, 2] += sk[:, 1]
            dR[:, 1, 2] -= sk[:, 0]
            dR[:, 1, 0] += sk[:, 2]
            dR[:, 2, 0] -= sk[:, 1]
            dR[:, 2, 1] += sk[:, 0]
            R = dR @ R
        self.steps += 1
        if self.steps % 64 == 0:  # re-orthonormalise (polar factor) against round-off drift
            u, _, vt = np.linalg.svd(R)
            R = u @ vt
        self._R = R
        self._rho = rho

    @property
    def rotation(self) -> np.ndarray:
        """(N, 3, 3) R_hat_ij, Sigma_{e,j} -> Sigma_{e,i} (row i is I)."""
        return self._R.copy()

    @property
    def heading(self) -> np.ndarray:
        """(N,) yaw of R_hat_ij, rad (comparable with psi^i_j when the z axes are parallel)."""
        return np.arctan2(self._R[:, 1, 0], self._R[:, 0, 0])


# ---------------------------------------------------------------------------------------------
# (c) ours: bias-compensated least squares
# ---------------------------------------------------------------------------------------------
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
        if c.shape != (3, 3) or not np.all(np.isfinite(c)):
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
        S = _skew(omega)
        M = _sts(omega)
        c = self._rotate_z(psi, v_others) - v
        s = (c @ S) * self._mask  # row j: S^T c_j
        bias = self._bias(omega_cov)
        if bias is not None:
            Mc = M - bias
        else:
            Mc = M
        if self.compensate:
            M = Mc
            cross = self.omega_vel_cov if omega_vel_cov is None else self._cross_cov(omega_vel_cov)
            if cross is not None:
                s = s - _cross_bias(cross)[None, :] * self._mask
        self.pe.push(Mc * dt, dt)  # eq. 18 on the compensated matrix whatever the fit does
        Mdt, sdt = M * dt, s * dt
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
        if self._dirty:
            self._solve()
        return self._rho.copy()  # the lazy solve first; otherwise as `_RhoBase.estimate`

    @property
    def observed(self) -> np.ndarray:
        """(3, 3) projector onto the directions of Sigma_{e,i} the fit used."""
        if self._dirty:
            self._solve()
        return self._proj.copy()

    @property
    def normal_matrix(self) -> np.ndarray:
        """(3, 3) A (rad^2/s)."""
        return self._A.copy()
