"""What every rho method shares: one step's inputs and derived terms for B agents (`RhoStep`),
the input checks, the per-row parameters, the PE monitor and its gate (`_RhoBase`).

Frames and units as in the `coop_aerial_env.estimation.rho` docstring: the own twist v (m/s),
omega (rad/s) in Sigma_{e,i}; every agent's twist in its own Sigma_{e,j}; psi^i_j rad; rho m.
Batch convention: `batching.py` (row b = one agent; batch=None is batch 1 without the axis).
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.batching import _agent_rows, _Batched, _per_row
from coop_aerial_env.estimation.rho.linalg3 import _dot3, _rotate_z, _skew, _sts, _swap
from coop_aerial_env.estimation.rho.pe_monitor import PEMonitor
from coop_aerial_env.estimation.rho.rate_noise import _as_cov, _cov_rows, _cross_cov_rows, rate_noise_bias
from coop_aerial_env.estimation.rho.uncertainty import RHO_STD_THRESHOLD, kept_gain, residual_sum, sandwich_std  # noqa: F401 (re-exported)

_GATES = ("full", "partial", "none")


class RhoStep:
    """One control step's inputs of the rho methods of B agents (rows), and the terms several
    methods form from them, each computed once on first use.

    A pipeline builds one per step for every rho method of all its B agents and passes it to
    each method's `_step(x, rho_others)` (rho_others (B, N, 3) or None); the public `update`s
    check their arguments and build one per call. Nothing here is checked: the arrays must have
    the shapes below and rows must be the methods' rows (the same B, in the same order).

    Args:
        v, omega: (B, 3) own end-effector twist in Sigma_{e,i}, m/s, rad/s.
        v_others, omega_others: (B, N, 3) every agent's end-effector twist in its own Sigma_{e,j}
            (row b, entry j: agent j of row b's team; the own entry is ignored); omega_others may
            be None except for `RhoRef10`.
        psi: (B, N) rad, psi^i_j (the heading estimate of row b's agent i).
        dt: s, > 0, one for every row.
        omega_cov: None or (B, 3, 3) this sample's omega noise covariance (rad^2/s^2), each row
            finite with a non-negative diagonal.
        omega_vel_cov: None or (B, 3, 3) E[n_w n_v^T] of the own twist noise (rad m / s^2); read by
            `RhoLSQ` (compensate=True), `RhoFilteredLSQ` and `RhoLayout` (its inner fit), ignored
            by the others. It is a plain attribute: a pipeline may reassign it between methods
            (the per-agent pipeline passed it only to methods with an `omega_vel_cov` attribute,
            i.e. not to `RhoLayout`); the cached terms do not depend on it.

    Terms: `S` (B, 3, 3) S(omega); `ST` its transpose; `M` (B, 3, 3) S^T S, rad^2/s^2; `w2` (B,) |omega|^2;
    `c` (B, N, 3) c_j = R_ij v_j - v_i (R_ij = Rz(psi^i_j)), m/s, Sigma_{e,i};
    `bias(default)` tr(Sigma) I - Sigma of omega_cov (`default` when omega_cov is None);
    `pe_term(default)` dt (S^T S - bias(default)), the PE monitor's sample (one array per
    distinct default, so that a monitor shared by several methods takes it once).
    """

    __slots__ = ("v", "omega", "v_others", "omega_others", "psi", "dt", "omega_cov", "omega_vel_cov",
                 "_S", "_ST", "_M", "_w2", "_c", "_bias", "_pe")

    def __init__(self, v, omega, v_others, omega_others, psi, dt, omega_cov=None, omega_vel_cov=None) -> None:
        self.v, self.omega, self.v_others, self.omega_others = v, omega, v_others, omega_others
        self.psi, self.dt, self.omega_cov, self.omega_vel_cov = psi, float(dt), omega_cov, omega_vel_cov
        self._S = self._ST = self._M = self._w2 = self._c = self._bias = None
        self._pe = None

    @property
    def S(self) -> np.ndarray:
        """(B, 3, 3) S(omega), rad/s."""
        if self._S is None:
            self._S = _skew(self.omega)
        return self._S

    @property
    def ST(self) -> np.ndarray:
        """(B, 3, 3) S(omega)^T = S(-omega) (a contiguous array: faster in `@` than a view)."""
        if self._ST is None:
            self._ST = _skew(-self.omega)
        return self._ST

    @property
    def M(self) -> np.ndarray:
        """(B, 3, 3) S(omega)^T S(omega), rad^2/s^2."""
        if self._M is None:
            self._M = _sts(self.omega)
        return self._M

    @property
    def w2(self) -> np.ndarray:
        """(B,) |omega|^2, rad^2/s^2."""
        if self._w2 is None:
            self._w2 = _dot3(self.omega, self.omega)
        return self._w2

    @property
    def c(self) -> np.ndarray:
        """(B, N, 3) c_j = R_ij v_j - v_i, m/s, Sigma_{e,i}."""
        if self._c is None:
            self._c = _rotate_z(self.psi, self.v_others) - self.v[:, None, :]
        return self._c

    def bias(self, default):
        """(B, 3, 3) tr(Sigma) I - Sigma of this sample's omega_cov, rad^2/s^2; `default` (a
        method's constant (3, 3) bias, or None) when the step has none."""
        if self.omega_cov is None:
            return default
        if self._bias is None:
            self._bias = rate_noise_bias(self.omega_cov)
        return self._bias

    def pe_term(self, default) -> np.ndarray:
        """(B, 3, 3) dt (S^T S - B) rad^2/s, the PE monitor's sample, B = `bias(default)` (None:
        dt S^T S); formed once per distinct B."""
        b = self.bias(default)
        if self._pe is None:
            self._pe = {}
        hit = self._pe.get(id(b))
        if hit is None:
            term = (self.M * self.dt) if b is None else (self.M - b) * self.dt
            self._pe[id(b)] = (term, b)  # b kept alive so that its id stays unique
            return term
        return hit[0]


def _check_gate(gate: str) -> str:
    if gate not in _GATES:
        raise ValueError(f"gate must be one of {_GATES}, got {gate!r}")
    return gate


class _RhoBase(_Batched):
    """Input checks, per-row parameters and the PE monitor, shared by the rho methods.

    Per-row arrays (B rows): `_idx` (B,) agent index i; `_others` (B, N) bool, j != i;
    `_mask` (B, N, 1) float of `_others`; `_rho0` (B, N, 3) the prior (row i zero), m.
    Public: `agent_index` (int, or (B,) ints with batch), `rho0` ((N, 3), or (B, N, 3)), `batch`.
    """

    # whether `update` reads rho_others (the pipeline forms that array only for those that do)
    uses_rho_others = False

    def __init__(self, n_agents: int, agent_index, rho0, pe_window: float,
                 pe_threshold: float, omega_cov, batch: int | None = None) -> None:
        if int(n_agents) != n_agents or n_agents < 2:
            raise ValueError(f"n_agents must be an integer >= 2, got {n_agents!r}")
        self._init_batch(batch)
        self.n_agents = int(n_agents)
        B, N = self._B, self.n_agents
        self._idx = _agent_rows(agent_index, N, self.batch)
        self.agent_index = int(self._idx[0]) if self.batch is None else self._idx.copy()
        self._rows_all = np.arange(B)
        rho0 = np.zeros((N, 3)) if rho0 is None else rho0
        r0 = _per_row(rho0, (N, 3), self.batch, "rho0")
        if not np.all(np.isfinite(r0)):
            raise ValueError(f"rho0 must be a finite ({N}, 3) array, got shape {np.shape(rho0)}")
        r0[self._rows_all, self._idx] = 0.0
        self._rho0 = r0
        self.rho0 = self._out(r0)
        self.omega_cov = _as_cov(omega_cov, "omega_cov")
        self._bias_const = None if self.omega_cov is None else rate_noise_bias(self.omega_cov)
        self.pe = PEMonitor(pe_window, pe_threshold, batch=self.batch)
        self._others = np.arange(N)[None, :] != self._idx[:, None]
        self._mask = self._others[:, :, None].astype(float)

    # -- the public inputs -----------------------------------------------------------------------
    def _make_step(self, v, omega, v_others, omega_others, psi, dt, omega_cov, omega_vel_cov=None,
                   cov_name: str = "omega_cov") -> RhoStep:
        """Check `update`'s arguments (shapes (3,), (N, 3), (N,) - with batch (B, 3), (B, N, 3),
        (B, N)) and return the step's `RhoStep` (leading axis added without batch)."""
        pre, N = self._prefix, self.n_agents
        v = np.asarray(v, dtype=float)
        omega = np.asarray(omega, dtype=float)
        if v.shape != pre + (3,) or omega.shape != pre + (3,):
            raise ValueError(f"v and omega must be shape {pre + (3,)}, currently {v.shape} and {omega.shape}")
        v_others = self._lead(v_others, (N, 3), "v_others")
        if omega_others is not None:
            omega_others = self._lead(omega_others, (N, 3), "omega_others")
        psi = self._lead(psi, (N,), "psi")
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        if self.batch is None:
            v, omega = v[None], omega[None]
        return RhoStep(v, omega, v_others, omega_others, psi, dt, _cov_rows(omega_cov, self.batch, cov_name),
                       _cross_cov_rows(omega_vel_cov, self.batch))

    def _rho_others(self, rho_others) -> np.ndarray | None:
        """rho_others ((N, 3), with batch (B, N, 3)) with the leading axis, or None."""
        if rho_others is None:
            return None
        return self._lead(rho_others, (self.n_agents, 3), "rho_others")

    # -- the PE gate -------------------------------------------------------------------------------
    def _gate_open(self) -> np.ndarray:
        """(B,) bool: whether `self.gate` lets this step adapt the row ("full": eq. 18 holds now;
        "partial": some direction excited; "none": always)."""
        eig = self.pe._eig
        if self.gate == "full":
            return eig[:, 0] >= self.pe.threshold
        if self.gate == "partial":
            return eig[:, 2] >= self.pe.threshold
        return self._every

    def _fresh(self) -> None:
        """Re-solve a lazily evaluated fit (subclasses with `_dirty` (B,) and `_solve(rows)`) on
        the rows with new samples since the last read."""
        dirty = getattr(self, "_dirty", None)
        if dirty is not None and dirty.any():
            self._solve(dirty)

    @property
    def estimate(self) -> np.ndarray:
        """(N, 3) rho^i_j in Sigma_{e,i}, m (row i is 0); (B, N, 3) with batch."""
        self._fresh()
        return self._out(self._rho.copy())

    @property
    def valid(self):
        """Eq. 18 has held (the PE monitor's windowed lambda_min >= pe_threshold; latched):
        bool, (B,) with batch."""
        return self.pe.reached

    # -- uncertainty (issue 17 item 6; `uncertainty.py`) -------------------------------------------
    def _set_std_threshold(self, std_threshold) -> None:
        if not std_threshold > 0.0:
            raise ValueError(f"std_threshold must be > 0 m, got {std_threshold!r}")
        self.std_threshold = float(std_threshold)

    def _std(self) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    @property
    def std(self) -> np.ndarray:
        """(N, 3) standard error of each component of rho^i_j, m, Sigma_{e,i} (row i is 0; inf
        where the data say nothing, e.g. a direction the excitation never reached); (B, N, 3)
        with batch. How each method gets it: its class docstring."""
        self._fresh()
        return self._out(self._std())

    @property
    def converged(self):
        """`valid` and every component of every rho^i_j (j != i) with a standard error <=
        `std_threshold` (m; default `RHO_STD_THRESHOLD` = 0.1 m): bool, (B,) with batch."""
        valid = np.reshape(np.asarray(self.valid, dtype=bool), (self._B,))
        std = self._std_rows()
        return self._out(valid & (np.max(std, axis=(1, 2)) <= self.std_threshold))

    def _std_rows(self) -> np.ndarray:
        self._fresh()
        return self._std()


class _ReferenceLSQ:
    """The data-driven uncertainty of the gradient laws (`RhoGradient`, `RhoRef10`): the
    compensated least-squares problem of the same samples, kept beside the law.

    The paper's law is a stochastic-gradient iteration on the cost sum_k |c_k - S_k rho|^2 (plus
    consensus); its iterate rho_g differs from the truth by (rho_g - rho_LS), how far the iteration
    still is from the data's best fit, and (rho_LS - rho), the fit's own error. The first is known
    exactly from the data, the second has the least-squares standard error (`uncertainty.py`:
    sandwich form, errors-in-variables compensated with the known omega_cov through the PE
    monitor's term dt (S^T S - B)). So the reported per-component standard error is

        std_g = sqrt(std_LS^2 + (rho_g - rho_LS)^2),

    a root-mean-square error, large while the law lags its data (a slow gain, a gate closed, a
    shrinkage the compensation removes) and as small as the fit's only once the law has caught up.
    A variance of the iterate over a window would not do: a law that creeps slowly towards a wrong
    value has a small variance while far off. The reference solve keeps only the directions whose
    eigenvalue reaches `pe_threshold` (the others: inf). The angular-velocity / linear-velocity
    cross-covariance term is not compensated in the reference (these laws do not take it).
    Per-row state: `_uA` (B, 3, 3) compensated and `_uM` raw normal matrices (rad^2/s), `_ub`
    (B, N, 3) raw right-hand sides (rad m / s^2), `_uQ` (B, N) sums of dt |c_j|^2 (m^2/s), `_uW` (B,)
    samples.
    """

    def _ref_state(self) -> dict:
        B, N = self._B, self.n_agents
        return {"_uA": np.zeros((B, 3, 3)), "_uM": np.zeros((B, 3, 3)), "_ub": np.zeros((B, N, 3)),
                "_uQ": np.zeros((B, N)), "_uW": np.zeros(B)}

    def _ref_push(self, x: RhoStep) -> None:
        dt = x.dt
        c = x.c
        self._uA = self._uA + x.pe_term(self._bias_const)
        self._uM = self._uM + x.M * dt
        self._ub = self._ub + ((c @ x.S) * self._mask) * dt  # row j: dt S^T c_j
        self._uQ = self._uQ + _dot3(c, c) * self._mask[:, :, 0] * dt
        self._uW = self._uW + 1.0

    def _reference(self):
        """(rho_LS (B, N, 3), std_LS (B, N, 3)) of the reference fit."""
        A = self._uA
        G, drop_w, nk = kept_gain(A, self.pe.threshold)
        r0 = self._rho0
        resid = self._ub - r0 @ _swap(A)  # rows (b_j - A rho0_j)^T
        rho_ls = (r0 + resid @ _swap(G)) * self._mask
        rss = residual_sum(self._uQ, self._ub, self._uM, rho_ls)
        std = sandwich_std(G, self._uM, rss, self._uW, self._uW, nk, drop_w, self._others)
        return rho_ls, std

    def _std(self) -> np.ndarray:
        rho_ls, std = self._reference()
        gap = (self._rho - rho_ls) * self._mask
        with np.errstate(over="ignore", invalid="ignore"):
            out = np.sqrt(std * std + gap * gap)
        return np.where(np.isnan(out), np.inf, out)

    @property
    def reference_estimate(self) -> np.ndarray:
        """(N, 3) rho_LS, the compensated least-squares fit of the samples this law has seen, m,
        Sigma_{e,i}; (B, N, 3) with batch."""
        return self._out(self._reference()[0])
