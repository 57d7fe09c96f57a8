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
accepted samples per pair.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["HeadingLSQ", "HeadingPaper", "tilt_direction"]


def tilt_direction(phi, theta) -> np.ndarray:
    """Horizontal part of the gravity direction in an end-effector frame.

    phi, theta: roll and pitch (rad, ZYX Euler, gravity-referenced), scalars or arrays of one
    shape S. Returns g with shape S + (2,): g = (-sin(theta), cos(theta) sin(phi)); |g| is the
    sine of the tilt angle and atan2(g_y, g_x) the tilt direction alpha.
    """
    phi = np.asarray(phi, dtype=float)
    theta = np.asarray(theta, dtype=float)
    return np.stack([-np.sin(theta), np.cos(theta) * np.sin(phi)], axis=-1)


class _HeadingBase:
    """Shared bookkeeping of the heading estimators (see the module docstring)."""

    def __init__(
        self,
        n_agents: int,
        agent_index: int = 0,
        attitude_noise: float = 0.01,
        k_tilt: float = 3.0,
        min_samples: int = 10,
        forgetting: float = 1.0,
    ) -> None:
        if int(n_agents) != n_agents or n_agents < 2:
            raise ValueError(f"n_agents must be an integer >= 2, got {n_agents!r}")
        if not 0 <= agent_index < n_agents:
            raise ValueError(f"agent_index must be in [0, {n_agents}), got {agent_index!r}")
        if not attitude_noise >= 0.0:
            raise ValueError(f"attitude_noise must be >= 0 rad, got {attitude_noise!r}")
        if not k_tilt >= 0.0:
            raise ValueError(f"k_tilt must be >= 0, got {k_tilt!r}")
        if int(min_samples) != min_samples or min_samples < 1:
            raise ValueError(f"min_samples must be an integer >= 1, got {min_samples!r}")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        self.n_agents = int(n_agents)
        self.agent_index = int(agent_index)
        self.attitude_noise = float(attitude_noise)
        self.k_tilt = float(k_tilt)
        self.min_samples = int(min_samples)
        self.forgetting = float(forgetting)
        self._others = np.arange(self.n_agents) != self.agent_index
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self._acc = np.zeros(self.n_agents, dtype=complex)  # sum of weighted e^{i(alpha_i - alpha_j)}
        self._counts = np.zeros(self.n_agents, dtype=np.int64)
        self._psi = np.zeros(self.n_agents)
        self._last_ok = np.zeros(self.n_agents, dtype=bool)

    # -- per-form weighting --------------------------------------------------------------------
    def _terms(self, z_i: complex, z_j: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def update(self, R_e: np.ndarray, tilts: np.ndarray, dt: float | None = None) -> None:
        """Add one time step.

        R_e: (3, 3) this agent's end-effector attitude in its odometry frame (only its tilt, the
        third row R_e[2, :] = R_e^T e3, is used).
        tilts: (N, 2) the (phi_j, theta_j) roll and pitch (rad, ZYX) of every agent's end-effector,
        as communicated; row i (own) is ignored; a row with a NaN (not received) is skipped.
        dt: unused (the estimate is a sample mean); accepted for a uniform interface.
        """
        R_e = np.asarray(R_e, dtype=float)
        tilts = np.asarray(tilts, dtype=float)
        if R_e.shape != (3, 3):
            raise ValueError(f"R_e must be shape (3, 3), currently {R_e.shape}")
        if tilts.shape != (self.n_agents, 2):
            raise ValueError(f"tilts must be shape ({self.n_agents}, 2), currently {tilts.shape}")
        self._step(R_e, tilts)

    def _step(self, R_e: np.ndarray, tilts: np.ndarray) -> None:
        """`update` on checked inputs (float arrays (3, 3) and (N, 2)); the pipeline's path."""
        b = R_e[2]  # gravity direction in Sigma_{e,i}
        z_i = complex(b[0], b[1])
        phi, theta = tilts[:, 0], tilts[:, 1]
        z_j = -np.sin(theta) + 1j * (np.cos(theta) * np.sin(phi))
        floor = self.k_tilt * self.attitude_noise
        ok = self._others & (np.abs(z_j) >= floor) & np.isfinite(z_j)
        if not (abs(z_i) >= floor and math.isfinite(z_i.real) and math.isfinite(z_i.imag)):
            ok[:] = False
        self._last_ok = ok
        if self.forgetting < 1.0:
            self._acc *= self.forgetting
        if ok.any():
            self._acc[ok] += self._terms(z_i, z_j[ok])
            self._counts[ok] += 1
            self._psi = np.where(self._others & (self._counts > 0), np.angle(self._acc), 0.0)

    @property
    def estimate(self) -> np.ndarray:
        """(N,) psi^i_j in rad, wrapped to (-pi, pi]; entry i is 0, pairs without samples 0."""
        return self._psi.copy()

    @property
    def rotations(self) -> np.ndarray:
        """(N, 3, 3) R_ij = Rz(psi^i_j): maps Sigma_{e,j} components to Sigma_{e,i}."""
        c, s = np.cos(self._psi), np.sin(self._psi)
        R = np.zeros((self.n_agents, 3, 3))
        R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
        return R

    @property
    def counts(self) -> np.ndarray:
        """(N,) accepted samples per pair (entry i is 0)."""
        return self._counts.copy()

    @property
    def valid_pairs(self) -> np.ndarray:
        """(N,) bool: pair j has >= min_samples accepted samples (entry i True)."""
        return (self._counts >= self.min_samples) | ~self._others

    @property
    def valid(self) -> bool:
        """True once every pair j != i has >= `min_samples` samples with enough tilt."""
        return bool(np.all(self.valid_pairs))


class HeadingPaper(_HeadingBase):
    """The paper's heading estimate (eq. 12 corrected): wrapped circular mean of alpha_i - alpha_j.

    Each accepted sample contributes the unit phasor e^{i(alpha_i - alpha_j)}; the estimate is the
    angle of their sum (the circular mean, which is what averaging wrapped differences means).
    `printed=True` instead returns eq. 12 exactly as printed - the arithmetic mean of
    atan(theta_j/phi_i) - atan(theta_j/phi_j), index typo and pi-ambiguous atan included - for the
    errata test only (it is wrong in general; never use it for control; no forgetting).

    Args: n_agents (N >= 2), agent_index (this agent, i), attitude_noise (rad, std of roll/pitch
    noise), k_tilt (samples with tilt sine below k_tilt * attitude_noise are skipped), min_samples
    (accepted samples per pair before `valid`), forgetting (per-sample factor in (0, 1]; 1 = plain
    sum over the episode), printed (bool).
    """

    def __init__(self, n_agents: int, agent_index: int = 0, attitude_noise: float = 0.01,
                 k_tilt: float = 3.0, min_samples: int = 10, forgetting: float = 1.0,
                 printed: bool = False) -> None:
        self.printed = bool(printed)
        super().__init__(n_agents, agent_index, attitude_noise, k_tilt, min_samples, forgetting)

    def reset(self) -> None:
        super().reset()
        self._printed_sum = np.zeros(self.n_agents)
        self._printed_n = np.zeros(self.n_agents, dtype=np.int64)

    def _terms(self, z_i: complex, z_j: np.ndarray) -> np.ndarray:
        u_i = z_i / abs(z_i)
        return u_i * np.conj(z_j) / np.abs(z_j)

    def update(self, R_e: np.ndarray, tilts: np.ndarray, dt: float | None = None) -> None:
        super().update(R_e, tilts, dt)
        if not self.printed:
            return
        # eq. 12 as printed: mean_k [atan(theta_j / phi_i) - atan(theta_j / phi_j)]
        R_e = np.asarray(R_e, dtype=float)
        phi_i = math.atan2(R_e[2, 1], R_e[2, 2])
        tilts = np.asarray(tilts, dtype=float)
        phi_j, theta_j = tilts[:, 0], tilts[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            term = np.arctan(theta_j / phi_i) - np.arctan(theta_j / phi_j)
        ok = self._last_ok & np.isfinite(term)  # the same samples as the corrected form
        self._printed_sum[ok] += term[ok]
        self._printed_n[ok] += 1
        self._psi = np.where(self._printed_n > 0, self._printed_sum / np.maximum(self._printed_n, 1), 0.0)


class HeadingLSQ(_HeadingBase):
    """Tilt-weighted least-squares (2-D Wahba) heading: argmin_psi sum_k |g_i^k - Rz(psi) g_j^k|^2.

    Closed form psi = atan2(sum_k g_j^k x g_i^k, sum_k g_i^k . g_j^k) (a x b = a_x b_y - a_y b_x),
    i.e. the angle of sum_k z_i conj(z_j) with z = g_x + 1j g_y: each sample weighs |g_i||g_j|.
    Same arguments as `HeadingPaper` (without `printed`).
    """

    def _terms(self, z_i: complex, z_j: np.ndarray) -> np.ndarray:
        return z_i * np.conj(z_j)
