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

Estimators (all share `PEMonitor`, eq. 18)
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

- `RhoFilteredLSQ` - ours, measurement only: `RhoLSQ` on the prefiltered constraint (the same
  low-pass on omega and c keeps it exact), compensated with the filtered noise covariance, solved
  only along directions whose eigenvalue clears the compensation's own fluctuation (the cause of
  `RhoLSQ`'s divergence under the paper's noise: see its docstring).
- `RhoLayout` - ours, KNOWN CONFIGURATION (assumption 3): the known layout differences turned by
  one fitted angle per agent (the payload frame's yaw in Sigma_{e,i}), fused over the team through
  the headings. It uses more prior knowledge than the others; report it separately.

PE (eq. 18): S(omega)^T S(omega) = |omega|^2 I - omega omega^T has omega in its null space, so a
yaw-only swing (omega along z) never excites rho_z; `PEMonitor` reports the eigenvalues of the
windowed sum so the unexcited directions are visible, and the estimators leave them at the prior.

Interface (all): `reset()`; `update(v, omega, v_others, omega_others, psi, dt,
rho_others=None, omega_cov=None) -> None`; `estimate` -> (N, 3) rho^i_j, m; `valid` -> bool (see
each class); `pe` -> the `PEMonitor`.
"""

from __future__ import annotations

import collections
import functools
import math

import numpy as np

__all__ = ["PEMonitor", "RhoFilteredLSQ", "RhoGradient", "RhoLSQ", "RhoLayout", "RhoRef10", "eigvalsh3",
           "rate_noise_bias"]

_TWO_PI_3 = 2.0 * math.pi / 3.0
_RESUM_EVERY = 4096  # pushes between exact re-summations of a sliding window (float drift)
_GATES = ("full", "partial", "none")
_I3 = np.eye(3)
_I3.setflags(write=False)
# columns of [c, s k_x, s k_y, s k_z, -s k_x, -s k_y, -s k_z] giving c I + s S(k), row-major
_RODRIGUES_TAKE = np.array([0, 6, 2, 3, 0, 4, 5, 1, 0])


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
    return np.dot(w, w) * _I3 - w[:, None] * w  # w[:, None] * w: np.outer's own product


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise a x b for (N, 3) arrays (np.cross is several times slower on small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _rotate_z(psi: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Row-wise Rz(psi_j) x_j for x (N, 3)."""
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty_like(x)
    out[:, 0] = c * x[:, 0] - s * x[:, 1]
    out[:, 1] = s * x[:, 0] + c * x[:, 1]
    out[:, 2] = x[:, 2]
    return out


def _skew(w: np.ndarray) -> np.ndarray:
    """S(w) (3, 3), S(w) b = w x b (entries as Python floats: the same values, fewer numpy scalars)."""
    w0, w1, w2 = w.tolist() if isinstance(w, np.ndarray) else w
    return np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])


def _as_cov(cov, name: str) -> np.ndarray | None:
    """None, a variance (scalar, same on each axis), a (3,) diagonal or a (3, 3) covariance."""
    if cov is None:
        return None
    c = np.asarray(cov, dtype=float)
    if c.ndim == 0:
        c = float(c) * _I3
    elif c.shape == (3,):
        c = np.diag(c)
    if c.shape != (3, 3) or not np.isfinite(c).all():
        raise ValueError(f"{name} must be a variance, a (3,) diagonal or a (3, 3) matrix, got {cov!r}")
    if (c.diagonal() < 0.0).any():
        raise ValueError(f"{name} must have a non-negative diagonal, got {np.diag(c)}")
    return c


def rate_noise_bias(omega_cov: np.ndarray) -> np.ndarray:
    """E[S(n)^T S(n)] = tr(Sigma) I - Sigma for angular-rate noise n ~ (0, Sigma), (3, 3) rad^2/s^2.

    It is what one noisy sample adds on average to S(omega)^T S(omega) (errors-in-variables bias).
    """
    c = np.asarray(omega_cov, dtype=float)
    return c.trace() * _I3 - 0.5 * (c + c.T)  # c.trace(): what np.trace calls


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
    (callers often pass the same constant every step; within one pipeline step the bias is formed
    once by `_Step`)."""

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


class _Step:
    """One control step's inputs of the rho methods (already checked), and the terms several of
    them form from those inputs, each computed once on first use (private).

    The public `update`s check their arguments and build one per call; the estimation pipeline
    builds one per agent step and hands it to every rho method of that agent (`_step`), so that
    S(omega), S(omega)^T S(omega), c = R_ij v_j - v_i, the rate-noise bias and the PE monitors'
    sample dt (S^T S - B) are formed once instead of once per method - the same operations on the
    same inputs, hence the same values.

    v, omega (3,) m/s, rad/s, own end-effector twist in Sigma_{e,i}; v_others, omega_others (N, 3)
    every agent's twist in its own Sigma_{e,j} (omega_others may be None); psi (N,) rad; dt s > 0;
    omega_cov: None or this sample's (3, 3) omega noise covariance (rad^2/s^2) as the method uses
    it; omega_vel_cov: None or the checked (3, 3) E[n_w n_v^T]; bias_of: cov -> tr(cov) I - cov
    (a `_BiasCache` or `rate_noise_bias`). memo: a dict where a method may leave what another
    method in the same state would form from this step (see `RhoFilteredLSQ._step`).
    """

    __slots__ = ("v", "omega", "v_others", "omega_others", "psi", "dt", "omega_cov", "omega_vel_cov",
                 "_bias_of", "_S", "_M", "_w2", "_c", "_bias", "_pe", "memo")

    def __init__(self, v, omega, v_others, omega_others, psi, dt, omega_cov, omega_vel_cov, bias_of) -> None:
        self.v, self.omega, self.v_others, self.omega_others = v, omega, v_others, omega_others
        self.psi, self.dt, self.omega_cov, self.omega_vel_cov = psi, dt, omega_cov, omega_vel_cov
        self._bias_of = bias_of
        self._S = self._M = self._w2 = self._c = self._bias = None
        self._pe = None
        self.memo = {}  # terms of one method's state shared with another in the same state

    @property
    def S(self) -> np.ndarray:
        """(3, 3) S(omega)."""
        if self._S is None:
            self._S = _skew(self.omega)
        return self._S

    @property
    def M(self) -> np.ndarray:
        """(3, 3) S(omega)^T S(omega), rad^2/s^2."""
        if self._M is None:
            self._M = _sts(self.omega)
        return self._M

    @property
    def w2(self) -> float:
        """|omega|^2, rad^2/s^2."""
        if self._w2 is None:
            self._w2 = float(np.dot(self.omega, self.omega))
        return self._w2

    @property
    def c(self) -> np.ndarray:
        """(N, 3) c_j = R_ij v_j - v_i, m/s, Sigma_{e,i}."""
        if self._c is None:
            self._c = _rotate_z(self.psi, self.v_others) - self.v
        return self._c

    def bias(self, default):
        """tr(Sigma) I - Sigma of this sample's omega_cov; `default` (the method's constant bias or
        None) when the step has none."""
        if self.omega_cov is None:
            return default
        if self._bias is None:
            self._bias = self._bias_of(self.omega_cov)
        return self._bias

    def pe_term(self, default):
        """dt (S^T S - B) (3, 3) rad^2/s, the PE monitor's sample, B = `bias(default)` (none: dt S^T S);
        formed once per distinct B."""
        b = self.bias(default)
        key = id(b)
        if self._pe is None:
            self._pe = {}
        term = self._pe.get(key)
        if term is None:
            term = (self.M * self.dt) if b is None else (self.M - b) * self.dt
            self._pe[key] = (term, b)  # b kept alive so that its id stays unique
            return term
        return term[0]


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
        self._last_term = None

    def update(self, omega: np.ndarray, dt: float, omega_cov=None) -> bool:
        """Push one angular-rate sample omega (3,) rad/s held for dt s; returns `excited`."""
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        M = _sts(np.asarray(omega, dtype=float))
        bias = self._bias if omega_cov is None else self._cache(omega_cov)
        if bias is not None:
            M = M - bias
        return self.push(M * dt, dt)

    def _push_once(self, M_dt: np.ndarray, dt: float) -> None:
        """`push`, unless this very array was the last one pushed: the rho methods' `_step`
        path, so that one monitor shared by several methods of an agent (the pipeline shares
        those that would see the same samples, `_Step.pe_term` being one array per step) takes
        each sample once."""
        if M_dt is self._last_term:
            return
        self._last_term = M_dt
        self.push(M_dt, dt)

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

    # whether `update` reads rho_others (the pipeline forms that array only for those that do)
    uses_rho_others = False

    def _fresh(self) -> None:
        """Re-solve a lazily evaluated fit (subclasses with `_dirty` and `_solve`) if new samples
        arrived since the last read."""
        if getattr(self, "_dirty", False):
            self._solve()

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

    _rotate_z = staticmethod(_rotate_z)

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
        v = x.v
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
        self._step(_Step(v, omega, v_others, omega_others, psi, dt, omega_cov, None, self._cache), rho_others)

    def _step(self, x: _Step, rho_others) -> None:
        """`update` on checked inputs (`_Step`, omega_others given)."""
        self.pe._push_once(x.pe_term(self._bias_const), x.dt)
        if not self._gate_open():
            return
        v, omega, dt = x.v, x.omega, x.dt
        R = self._R
        X = np.empty((self.n_agents, 3, 2))  # (N, 3, 2), = np.stack((omega_others, v_others), axis=2)
        X[:, :, 0] = x.omega_others
        X[:, :, 1] = x.v_others
        RX = R @ X
        a_w, a_v = RX[:, :, 0], RX[:, :, 1]  # R_hat omega_j, R_hat v_j
        S = x.S
        e_w = a_w - omega
        e_v = a_v - v - self._rho @ S.T
        # rho step
        w2 = x.w2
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
            # + c I + sin(th) S(k), one addition per entry (x - y is x + (-y) exactly)
            sk = sn[:, None] * k
            dR += np.concatenate((c[:, None], sk, -sk), axis=1)[:, _RODRIGUES_TAKE].reshape(-1, 3, 3)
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


# ---------------------------------------------------------------------------------------------
# (d) ours: prefiltered, bias-compensated least squares with a noise-referenced solve floor
# ---------------------------------------------------------------------------------------------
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


# ---------------------------------------------------------------------------------------------
# (e) ours, known configuration: the layout's shape, one yaw per agent from the constraint
# ---------------------------------------------------------------------------------------------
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
