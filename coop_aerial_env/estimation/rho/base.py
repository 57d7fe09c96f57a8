"""What every rho method shares: one step's inputs and derived terms (`_Step`), the input checks,
the PE monitor and its gate (`_RhoBase`).

Frames and units as in the `coop_aerial_env.estimation.rho` docstring: the own twist v (m/s),
omega (rad/s) in Sigma_{e,i}; every agent's twist in its own Sigma_{e,j}; psi^i_j rad; rho m.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.linalg3 import _rotate_z, _skew, _sts
from coop_aerial_env.estimation.rho.pe_monitor import PEMonitor
from coop_aerial_env.estimation.rho.rate_noise import _as_cov, _BiasCache, rate_noise_bias

_GATES = ("full", "partial", "none")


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


def _check_gate(gate: str) -> str:
    if gate not in _GATES:
        raise ValueError(f"gate must be one of {_GATES}, got {gate!r}")
    return gate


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
