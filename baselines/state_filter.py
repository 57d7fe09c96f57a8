"""Per-agent state filter: a Kalman filter on the noisy paper-form measurements of one agent.

The paper's controller (eqs. 34-36) is fed the measured state; at the paper's noise (position
0.2 m, velocity 0.4 m/s, joint angles 0.1 rad, joint rates 0.2 rad/s, SPEC "Measurement noise") a
sliding-mode law fed raw measurements turns the noise straight into thrust and torque (SPEC: a
prototype tilted ~10 deg and saturated its rotors on 45 % of the ticks). The filter below is the
one addition made to the measurement path; the control law is unchanged.

Base translation (own odometry frame, per axis x, y, z independently): state [p (m), v (m/s),
d (m/s^2)], with d an unknown, slowly varying acceleration (the grasp reaction, the arm's coupling,
model error), driven by the known input acceleration u = R f_body / m - g e3 computed from the
`tau_applied` slice (the base force actually applied over the step just ended):

    p+ = p + v dt + (u + d) dt^2 / 2,   v+ = v + (u + d) dt,   d+ = d
    process noise: white acceleration (std `accel_std` m/s^2) and a random walk of d
    (`disturbance_rate_std` m/s^2 per sqrt(s)); measurements p and v with the env's known stds.

Arm joints (rad, rad/s): state [eta, eta_dot] with a white-acceleration model (std
`joint_accel_std` rad/s^2); measurements eta and eta_dot with the known stds. Attitude (roll,
pitch, yaw) and Euler rates pass through: their noise (0.01 rad, 0.02 rad/s) is small against the
attitude loop's bandwidth.

The known noise stds are the sensor specification (`env.noise`); with zero noise the filter
passes the measurements through unchanged (no lag).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.sim.rotations import euler_to_matrix
from coop_aerial_env.sim.vehicle import GRAVITY

__all__ = ["FilterParams", "AgentStateFilter"]


@dataclasses.dataclass(frozen=True)
class FilterParams:
    """Process-noise parameters of `AgentStateFilter` (SI units, see the module docstring)."""

    accel_std: float = 0.6             # m/s^2, white acceleration not explained by u + d
    disturbance_rate_std: float = 1.0  # m/s^2 per sqrt(s), random walk of d
    joint_accel_std: float = 8.0       # rad/s^2, white joint acceleration


class _LinearKF:
    """A bank of identical, independent linear Kalman filters (one per channel), vectorised.

    x (C, n), P (C, n, n); F (n, n), G (n,) input column, Q (n, n), H = I (every state component
    measured except those with infinite measurement variance), R per channel (C, m) diagonal.

    The covariance recursion (P, S, K) does not depend on the measurements, only on P0, F, Q, H and
    R: its per-step gains are computed once (`_gain`) and replayed - in later episodes from the
    same P0, and after the recursion has reached its floating-point fixed point (P_k == P_{k-1}
    bit for bit, ~1000 steps at 120 Hz with the paper's noise), where every later gain is the
    same. Each gain is the one the recursion itself would compute at that step (bit-identical).
    """

    def __init__(self, F, G, Q, H, R):
        self.F, self.G, self.Q, self.H = F, G, Q, H
        self.R = R  # (C, m) measurement variances
        self._R_diag = np.einsum("cm,mk->cmk", self.R, np.eye(H.shape[0]))  # (C, m, m) diagonal R
        self.x = None
        self.P = None
        self._p0 = None        # the P0 the stored gains start from
        self._gains = []       # K (C, n, m) of step k
        self._covs = []        # P (C, n, n) after step k
        self._steady = False   # the last stored step is the recursion's fixed point
        self._k = 0            # steps since reset

    def reset(self, x0: np.ndarray, p0: np.ndarray) -> None:
        self.x = x0.copy()
        self.P = np.repeat(p0[None], len(x0), axis=0)
        if self._p0 is None or not np.array_equal(self._p0, self.P):
            self._p0 = self.P.copy()
            self._gains, self._covs, self._steady = [], [], False
        self._k = 0

    def _gain(self, k: int) -> np.ndarray:
        """K of step k (steps counted from reset), extending the stored recursion if needed."""
        if k < len(self._gains):
            return self._gains[k]
        if self._steady:
            return self._gains[-1]
        F, H = self.F, self.H
        prev = self._covs[-1] if self._covs else self._p0
        P = F @ prev @ F.T + self.Q
        S = H @ P @ H.T + self._R_diag
        K = P @ H.T @ np.linalg.inv(S)
        P_post = P - K @ H @ P
        self._steady = bool(np.array_equal(P_post, prev))
        self._gains.append(K)
        self._covs.append(P_post)
        return K

    def step(self, u: np.ndarray, z: np.ndarray) -> np.ndarray:
        k = self._k
        K = self._gain(k)
        self.P = self._covs[min(k, len(self._covs) - 1)]
        self._k = k + 1
        x = self.x @ self.F.T + u[:, None] * self.G[None]
        innov = z - x @ self.H.T
        self.x = x + np.einsum("cnm,cm->cn", K, innov)
        return self.x


@dataclasses.dataclass
class FilteredState:
    """One agent's filtered paper-form state, own odometry frame: q (8,) [m, rad], qdot (8,)
    [m/s, rad/s] (world-axes linear velocity, Euler rates, joint rates), disturbance (3,) m/s^2."""

    q: np.ndarray
    qdot: np.ndarray
    disturbance: np.ndarray


class AgentStateFilter:
    """Kalman filter of one agent's measurements (module docstring).

    Args:
        q_std, qdot_std: (8,) measurement-noise stds of the paper-form q and qdot (`env.noise`).
        vehicle_mass: kg, the vehicle's mass (input acceleration u = R f / m - g e3).
        dt: control period, s. params: `FilterParams`.
    """

    def __init__(self, q_std, qdot_std, vehicle_mass: float, dt: float, params: FilterParams | None = None):
        self.q_std, self.qdot_std = np.asarray(q_std, float), np.asarray(qdot_std, float)
        if self.q_std.shape != (8,) or self.qdot_std.shape != (8,):
            raise ValueError(f"q_std and qdot_std must be shape (8,), got {self.q_std.shape}, {self.qdot_std.shape}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        self.mass, self.dt = float(vehicle_mass), float(dt)
        self.params = params or FilterParams()
        self.passthrough = not (np.any(self.q_std) or np.any(self.qdot_std))
        p, h = self.params, self.dt
        F = np.array([[1.0, h, 0.5 * h * h], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
        G = np.array([0.5 * h * h, h, 0.0])
        # a white acceleration of std accel_std held over each step, and d's random walk
        Q = p.accel_std ** 2 * np.outer(G, G) + np.diag([0.0, 0.0, p.disturbance_rate_std ** 2 * h])
        H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        R = np.column_stack([np.maximum(self.q_std[:3], 1e-6) ** 2, np.maximum(self.qdot_std[:3], 1e-6) ** 2])
        self._base = _LinearKF(F, G, Q, H, R)
        Fj = F[:2, :2]
        Gj = np.array([0.5 * h * h, h])
        Qj = p.joint_accel_std ** 2 * np.outer(Gj, Gj)
        Hj = np.eye(2)
        Rj = np.column_stack([np.maximum(self.q_std[6:], 1e-6) ** 2, np.maximum(self.qdot_std[6:], 1e-6) ** 2])
        self._joints = _LinearKF(Fj, np.zeros(2), Qj, Hj, Rj)
        self._gravity = np.array([0.0, 0.0, GRAVITY])  # m/s^2, odometry axes (z up)
        self._no_input = np.zeros(2)  # the joints' filter has no input
        self.state: FilteredState | None = None

    def reset(self, q_meas, qdot_meas) -> FilteredState:
        """Start from the first measurement (at rest: the initial velocity is taken as measured)."""
        q_meas, qdot_meas = np.asarray(q_meas, float), np.asarray(qdot_meas, float)
        x0 = np.column_stack([q_meas[:3], qdot_meas[:3], np.zeros(3)])
        p0 = np.zeros((3, 3))
        p0[0, 0] = max(float(np.max(self.q_std[:3])), 1e-6) ** 2
        p0[1, 1] = max(float(np.max(self.qdot_std[:3])), 1e-6) ** 2
        p0[2, 2] = 4.0  # (m/s^2)^2: the payload's share of weight is unknown at the start
        self._base.reset(x0, p0)
        xj = np.column_stack([q_meas[6:], qdot_meas[6:]])
        pj = np.diag([max(float(np.max(self.q_std[6:])), 1e-6) ** 2, max(float(np.max(self.qdot_std[6:])), 1e-6) ** 2])
        self._joints.reset(xj, pj)
        self.state = FilteredState(q_meas.copy(), qdot_meas.copy(), np.zeros(3))
        return self.state

    def update(self, q_meas, qdot_meas, tau_applied) -> FilteredState:
        """Predict over the step just ended with its applied input, then correct with the new
        measurement. tau_applied (8,): [base force (body axes, N), torque, joint torques]."""
        q_meas, qdot_meas = np.asarray(q_meas, float), np.asarray(qdot_meas, float)
        if self.state is None:
            raise RuntimeError("AgentStateFilter.update called before reset()")
        if self.passthrough:
            self.state = FilteredState(q_meas.copy(), qdot_meas.copy(), np.zeros(3))
            return self.state
        R = euler_to_matrix(q_meas[3:6])
        u = R @ np.asarray(tau_applied, float)[:3] / self.mass - self._gravity
        z = np.empty((3, 2))  # = np.column_stack([q_meas[:3], qdot_meas[:3]])
        z[:, 0], z[:, 1] = q_meas[:3], qdot_meas[:3]
        xb = self._base.step(u, z)
        zj = np.empty((2, 2))
        zj[:, 0], zj[:, 1] = q_meas[6:], qdot_meas[6:]
        xj = self._joints.step(self._no_input, zj)
        q = q_meas.copy()
        qd = qdot_meas.copy()
        q[:3], qd[:3] = xb[:, 0], xb[:, 1]
        q[6:], qd[6:] = xj[:, 0], xj[:, 1]
        self.state = FilteredState(q, qd, xb[:, 2].copy())
        return self.state
