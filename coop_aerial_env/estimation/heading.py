"""Relative heading psi^i_j between end-effectors from their tilt (seed eqs. 11-12, corrected).

Conventions
-----------
- Frames: Sigma_{e,i} is agent i's end-effector (grasp) frame. Agent i measures its attitude
  `R_e` (3, 3) in its own odometry frame: the yaw of that frame is arbitrary (no shared heading
  reference), roll and pitch are gravity-referenced (IMU), so the gravity direction seen in
  Sigma_{e,i}, b_i = R_e^T e3 = [-sin(theta), cos(theta) sin(phi), cos(theta) cos(phi)], is common
  knowledge to every agent whatever its odometry frame.
- Relative heading: R_{e,i}^T R_{e,j} = Rz(psi^i_j). The end-effector z axes are parallel because
  the flat payload is held rigidly, so R_{e,j} = R_{e,i} Rz(psi^i_j) and the horizontal parts
  g_k = (b_k,x, b_k,y) of the gravity directions satisfy g_j = Rz(-psi^i_j) g_i. With
  alpha_k = atan2(g_k,y, g_k,x) the tilt direction of agent k,

      psi^i_j = alpha_i - alpha_j        (small angles: alpha ~ atan2(phi, -theta)).

- Angles in rad; estimates wrapped to (-pi, pi]. Agent 0 is the leader; nothing here depends on it.

The seed's eq. 11 ("theta_i/phi_i = theta_j/phi_j tan psi") is not this relation and eq. 12 has an
index typo (tan^-1(theta_j/phi_i)) and uses atan (ambiguous by pi): ALGORITHM-NOTES.md section 3.

Estimators
----------
- `HeadingPaper`: the paper's form, corrected: the wrapped circular mean of the per-sample
  differences alpha_i - alpha_j (each sample weighs 1). `printed=True` evaluates eq. 12 as printed
  (arithmetic mean of atan(theta_j/phi_i) - atan(theta_j/phi_j)) for the errata check only.
- `HeadingLSQ`: the tilt-weighted least-squares (2-D Wahba) form,
  psi = atan2(sum_k g_j^k x g_i^k, sum_k g_i^k . g_j^k), which weighs each sample by |g_i||g_j|
  (the samples where the tilt direction is well defined count most).

Both skip a sample for pair (i, j) when |g_i| or |g_j| (the sine of the tilt angle) is below
`k_tilt * attitude_noise`: there the tilt direction is noise. Both accumulate over the whole episode
(optionally with a forgetting factor), as eq. 12 sums over all K steps.

Interface (both classes): `reset()`; `update(R_e, tilts, dt=None) -> None`; `estimate` -> (N,) array of
psi^i_j in rad (entry i is 0); `valid` -> True once every pair j != i has at least `min_samples`
accepted samples; `valid_pairs` -> the same per pair, (N,) bool (entry i True); `counts` -> (N,)
accepted samples per pair; `std` -> (N,) standard error of each psi^i_j, rad (entry i 0; inf
without samples); `converged` -> `valid` and every pair's std <= `std_threshold` (rad, default
`HEADING_STD_THRESHOLD` = 0.05 rad).

Uncertainty: both estimates are the angle of a weighted sum of phasors, S = sum_k w_k
e^{i d_k} (d_k the sample's difference alpha_i - alpha_j; w_k = 1 for `HeadingPaper`, |g_i||g_j|
for `HeadingLSQ`). The mean resultant length R = |S| / W (W = sum w_k) gives the samples'
circular spread s = sqrt(-2 ln R) (the wrapped-normal standard deviation, rad), and the standard
error of the weighted mean direction is s sqrt(W2) / W (W2 = sum w_k^2; sqrt(n) for equal
weights; with forgetting the sums are the forgetting-weighted ones). It assumes independent
samples about one true heading: a bias shared by all samples (e.g. tilts that are not common
to the grippers) is not in it. `printed=True`: the sample standard deviation of the printed
terms over sqrt(n).

Batch (`batch=B`, the convention of `coop_aerial_env.estimation.rho.batching`): B agents at once
(rows; `agent_index` an int or (B,) ints): `update(R_e (B, 3, 3), tilts (B, N, 2))`, `estimate`
(B, N), `valid` (B,), `valid_pairs` / `counts` (B, N), `rotations` (B, N, 3, 3),
`reset(rows=None)` with a (B,) bool mask. `batch=None` is batch 1 without the leading axis.
`_step(R_e (B, 3, 3), tilts (B, N, 2))` is `update` without the checks (a pipeline's path).
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.batching import _agent_rows, _Batched

__all__ = ["HEADING_STD_THRESHOLD", "HeadingLSQ", "HeadingPaper", "tilt_direction"]

# rad: `converged` needs every pair's standard error at most this (0.05 rad = 2.9 deg turns a
# 0.8 m grasp vector by 0.04 m, under the rho methods' 0.1 m threshold).
HEADING_STD_THRESHOLD = 0.05


def tilt_direction(phi, theta) -> np.ndarray:
    """Horizontal part of the gravity direction in an end-effector frame.

    phi, theta: roll and pitch (rad, ZYX Euler, gravity-referenced), scalars or arrays of one
    shape S. Returns g with shape S + (2,): g = (-sin(theta), cos(theta) sin(phi)); |g| is the
    sine of the tilt angle and atan2(g_y, g_x) the tilt direction alpha.
    """
    phi = np.asarray(phi, dtype=float)
    theta = np.asarray(theta, dtype=float)
    return np.stack([-np.sin(theta), np.cos(theta) * np.sin(phi)], axis=-1)


class _HeadingBase(_Batched):
    """Shared bookkeeping of the heading estimators (see the module docstring).

    Per-row state (B rows): `_acc` (B, N) complex, the sum of the weighted phasors
    e^{i(alpha_i - alpha_j)}; `_counts` (B, N) accepted samples; `_psi` (B, N) rad; `_last_ok`
    (B, N) the pairs accepted at the last step.
    """

    def __init__(
        self,
        n_agents: int,
        agent_index=0,
        attitude_noise: float = 0.01,
        k_tilt: float = 3.0,
        min_samples: int = 10,
        forgetting: float = 1.0,
        batch: int | None = None,
        std_threshold: float = HEADING_STD_THRESHOLD,
    ) -> None:
        if int(n_agents) != n_agents or n_agents < 2:
            raise ValueError(f"n_agents must be an integer >= 2, got {n_agents!r}")
        self._init_batch(batch)
        idx = _agent_rows(agent_index, int(n_agents), self.batch)
        if not attitude_noise >= 0.0:
            raise ValueError(f"attitude_noise must be >= 0 rad, got {attitude_noise!r}")
        if not k_tilt >= 0.0:
            raise ValueError(f"k_tilt must be >= 0, got {k_tilt!r}")
        if int(min_samples) != min_samples or min_samples < 1:
            raise ValueError(f"min_samples must be an integer >= 1, got {min_samples!r}")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        self.n_agents = int(n_agents)
        self._idx = idx
        self.agent_index = int(idx[0]) if self.batch is None else idx.copy()
        self.attitude_noise = float(attitude_noise)
        self.k_tilt = float(k_tilt)
        self.min_samples = int(min_samples)
        self.forgetting = float(forgetting)
        if not std_threshold > 0.0:
            raise ValueError(f"std_threshold must be > 0 rad, got {std_threshold!r}")
        self.std_threshold = float(std_threshold)
        self._others = np.arange(self.n_agents)[None, :] != idx[:, None]  # (B, N)
        self.reset()

    def _fresh_state(self) -> dict:
        B, N = self._B, self.n_agents
        return {"_acc": np.zeros((B, N), dtype=complex), "_counts": np.zeros((B, N), dtype=np.int64),
                "_psi": np.zeros((B, N)), "_last_ok": np.zeros((B, N), dtype=bool),
                # the uncertainty's weight sums W, W2 (`std`)
                "_uW1": np.zeros((B, N)), "_uW2": np.zeros((B, N))}

    def reset(self, rows=None) -> None:
        """Forget every sample of the rows (None: all; else a (B,) bool mask)."""
        self._reset_state(rows)

    # -- per-form weighting --------------------------------------------------------------------
    def _terms(self, z_i: np.ndarray, z_j: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def update(self, R_e: np.ndarray, tilts: np.ndarray, dt: float | None = None) -> None:
        """Add one time step.

        R_e: (3, 3) this agent's end-effector attitude in its odometry frame (only its tilt, the
        third row R_e[2, :] = R_e^T e3, is used); (B, 3, 3) with batch.
        tilts: (N, 2) the (phi_j, theta_j) roll and pitch (rad, ZYX) of every agent's end-effector,
        as communicated; row i (own) is ignored; a row with a NaN (not received) is skipped;
        (B, N, 2) with batch.
        dt: unused (the estimate is a sample mean); accepted for a uniform interface.
        """
        R_e = self._lead(R_e, (3, 3), "R_e")
        tilts = self._lead(tilts, (self.n_agents, 2), "tilts")
        self._step(R_e, tilts)

    def _step(self, R_e: np.ndarray, tilts: np.ndarray) -> None:
        """`update` on checked inputs (float arrays (B, 3, 3) and (B, N, 2)); the pipeline's path."""
        B = self._B
        z_i = np.empty(B, dtype=complex)  # gravity direction in Sigma_{e,i}, horizontal part
        z_i.real, z_i.imag = R_e[:, 2, 0], R_e[:, 2, 1]
        phi, theta = tilts[..., 0], tilts[..., 1]
        z_j = -np.sin(theta) + 1j * (np.cos(theta) * np.sin(phi))  # (B, N), g_j as x + i y
        floor = self.k_tilt * self.attitude_noise
        own_ok = (np.abs(z_i) >= floor) & np.isfinite(z_i)
        ok = self._others & (np.abs(z_j) >= floor) & np.isfinite(z_j) & own_ok[:, None]
        self._last_ok = ok
        if self.forgetting < 1.0:
            self._acc = self._acc * self.forgetting
        any_ok = ok.any(axis=1)
        if any_ok.any():
            with np.errstate(divide="ignore", invalid="ignore"):
                terms = self._terms(z_i[:, None], z_j)
            self._acc = np.where(ok, self._acc + terms, self._acc)
            self._counts = self._counts + ok
            psi = np.where(self._others & (self._counts > 0), np.angle(self._acc), 0.0)
            self._psi = np.where(any_ok[:, None], psi, self._psi)
        # the uncertainty's weight sums (`std`; never read by the estimate)
        if self.forgetting < 1.0:
            self._uW1, self._uW2 = self._uW1 * self.forgetting, self._uW2 * (self.forgetting ** 2)
        if any_ok.any():
            w = np.where(ok, np.abs(terms), 0.0)  # the samples' weights (1 for the paper's unit phasors)
            self._uW1 = np.where(ok, self._uW1 + w, self._uW1)
            self._uW2 = np.where(ok, self._uW2 + w * w, self._uW2)

    @property
    def estimate(self) -> np.ndarray:
        """(N,) psi^i_j in rad, wrapped to (-pi, pi]; entry i is 0, pairs without samples 0;
        (B, N) with batch."""
        return self._out(self._psi.copy())

    @property
    def rotations(self) -> np.ndarray:
        """(N, 3, 3) R_ij = Rz(psi^i_j): maps Sigma_{e,j} components to Sigma_{e,i}; (B, N, 3, 3)
        with batch."""
        c, s = np.cos(self._psi), np.sin(self._psi)
        R = np.zeros(self._psi.shape + (3, 3))
        R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
        return self._out(R)

    @property
    def counts(self) -> np.ndarray:
        """(N,) accepted samples per pair (entry i is 0); (B, N) with batch."""
        return self._out(self._counts.copy())

    @property
    def valid_pairs(self) -> np.ndarray:
        """(N,) bool: pair j has >= min_samples accepted samples (entry i True); (B, N) with batch."""
        return self._out((self._counts >= self.min_samples) | ~self._others)

    @property
    def valid(self):
        """True once every pair j != i has >= `min_samples` samples with enough tilt; (B,) with
        batch."""
        return self._out(self._valid_rows())

    def _valid_rows(self) -> np.ndarray:
        return np.all((self._counts >= self.min_samples) | ~self._others, axis=1)

    def _std(self) -> np.ndarray:
        """(B, N) standard error of psi^i_j, rad (module docstring)."""
        W1, W2 = self._uW1, self._uW2
        has = self._others & (W1 > 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            R = np.minimum(np.abs(self._acc) / np.where(has, W1, 1.0), 1.0)
            spread = np.sqrt(-2.0 * np.log(R))
            se = spread * np.sqrt(W2) / np.where(has, W1, 1.0)
        se = np.where(np.isnan(se), np.inf, se)
        return np.where(has, se, np.where(self._others, np.inf, 0.0))

    @property
    def std(self) -> np.ndarray:
        """(N,) standard error of psi^i_j, rad (module docstring; entry i 0, a pair without
        samples inf); (B, N) with batch."""
        return self._out(self._std())

    @property
    def converged(self):
        """`valid` and every pair's std <= `std_threshold` (rad); bool, (B,) with batch."""
        return self._out(self._valid_rows() & np.all(self._std() <= self.std_threshold, axis=1))


class HeadingPaper(_HeadingBase):
    """The paper's heading estimate (eq. 12 corrected): wrapped circular mean of alpha_i - alpha_j.

    Each accepted sample contributes the unit phasor e^{i(alpha_i - alpha_j)}; the estimate is the
    angle of their sum (the circular mean, which is what averaging wrapped differences means).
    `printed=True` instead returns eq. 12 exactly as printed - the arithmetic mean of
    atan(theta_j/phi_i) - atan(theta_j/phi_j), index typo and pi-ambiguous atan included - for the
    errata test only (it is wrong in general; never use it for control; no forgetting).

    Args: n_agents (N >= 2), agent_index (this agent, i; with batch an int or (B,) ints),
    attitude_noise (rad, std of roll/pitch noise), k_tilt (samples with tilt sine below k_tilt *
    attitude_noise are skipped), min_samples (accepted samples per pair before `valid`),
    forgetting (per-sample factor in (0, 1]; 1 = plain sum over the episode), printed (bool),
    batch (None or B rows).
    """

    def __init__(self, n_agents: int, agent_index=0, attitude_noise: float = 0.01,
                 k_tilt: float = 3.0, min_samples: int = 10, forgetting: float = 1.0,
                 printed: bool = False, batch: int | None = None,
                 std_threshold: float = HEADING_STD_THRESHOLD) -> None:
        self.printed = bool(printed)
        super().__init__(n_agents, agent_index, attitude_noise, k_tilt, min_samples, forgetting, batch,
                         std_threshold)

    def _fresh_state(self) -> dict:
        state = super()._fresh_state()
        B, N = self._B, self.n_agents
        state.update(_printed_sum=np.zeros((B, N)), _printed_n=np.zeros((B, N), dtype=np.int64),
                     _printed_sq=np.zeros((B, N)))
        return state

    def _terms(self, z_i: np.ndarray, z_j: np.ndarray) -> np.ndarray:
        u_i = z_i / np.abs(z_i)
        return u_i * np.conj(z_j) / np.abs(z_j)

    def _std(self) -> np.ndarray:
        if not self.printed:
            return super()._std()
        n = self._printed_n
        has = self._others & (n > 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            mean = self._printed_sum / np.maximum(n, 1)
            var = np.maximum(self._printed_sq / np.maximum(n, 1) - mean * mean, 0.0) * n / np.maximum(n - 1, 1)
            se = np.sqrt(var / np.maximum(n, 1))
        return np.where(has, se, np.where(self._others, np.inf, 0.0))

    def _step(self, R_e: np.ndarray, tilts: np.ndarray) -> None:
        super()._step(R_e, tilts)
        if not self.printed:
            return
        # eq. 12 as printed: mean_k [atan(theta_j / phi_i) - atan(theta_j / phi_j)]
        phi_i = np.arctan2(R_e[:, 2, 1], R_e[:, 2, 2])[:, None]
        phi_j, theta_j = tilts[..., 0], tilts[..., 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            term = np.arctan(theta_j / phi_i) - np.arctan(theta_j / phi_j)
        ok = self._last_ok & np.isfinite(term)  # the same samples as the corrected form
        self._printed_sum = np.where(ok, self._printed_sum + np.where(ok, term, 0.0), self._printed_sum)
        self._printed_sq = np.where(ok, self._printed_sq + np.where(ok, term * term, 0.0), self._printed_sq)
        self._printed_n = self._printed_n + ok
        self._psi = np.where(self._printed_n > 0, self._printed_sum / np.maximum(self._printed_n, 1), 0.0)


class HeadingLSQ(_HeadingBase):
    """Tilt-weighted least-squares (2-D Wahba) heading: argmin_psi sum_k |g_i^k - Rz(psi) g_j^k|^2.

    Closed form psi = atan2(sum_k g_j^k x g_i^k, sum_k g_i^k . g_j^k) (a x b = a_x b_y - a_y b_x),
    i.e. the angle of sum_k z_i conj(z_j) with z = g_x + 1j g_y: each sample weighs |g_i||g_j|.
    Same arguments as `HeadingPaper` (without `printed`).
    """

    def _terms(self, z_i: np.ndarray, z_j: np.ndarray) -> np.ndarray:
        return z_i * np.conj(z_j)
