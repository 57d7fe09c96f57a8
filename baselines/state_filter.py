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

Batch axis (issue 16): `AgentStateFilter(..., batch=B)` filters B agents (rows) at once: q_meas,
qdot_meas, tau_applied (B, 8), `reset(q_meas, qdot_meas, rows=None)` with rows a (B,) bool mask
(only those rows restart), `FilteredState` fields (B, ...). The Kalman gains depend only on the
step count since a row's reset (one schedule, common to the rows): each row keeps its own count.
`batch=None` is the single agent (the same code on one row).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.sim.vehicle import GRAVITY

__all__ = ["FilterParams", "AgentStateFilter"]


@dataclasses.dataclass(frozen=True)
class FilterParams:
    """Process-noise parameters of `AgentStateFilter` (SI units, see the module docstring)."""

    accel_std: float = 0.6             # m/s^2, white acceleration not explained by u + d
    disturbance_rate_std: float = 1.0  # m/s^2 per sqrt(s), random walk of d
    joint_accel_std: float = 8.0       # rad/s^2, white joint acceleration


class _LinearKF:
    """B rows of a bank of identical, independent linear Kalman filters (C channels), vectorised.

    x (B, C, n); F (n, n), G (n,) input column, Q (n, n), H (m, n), R per channel (C, m) diagonal,
    P0 (n, n) the covariance every row starts from.

    The covariance recursion (P, S, K) does not depend on the measurements, only on P0, F, Q, H and
    R: its per-step gains are computed once (`_extend`) and replayed - for every row, from the step
    count since the row's reset, in every episode - and after the recursion has reached its
    floating-point fixed point (P_k == P_{k-1} bit for bit, ~1000 steps at 120 Hz with the paper's
    noise) every later gain is the same. Each gain is the one the recursion itself would compute at
    that step (bit-identical). `batch=None`: x and P without the row axis (one row).
    """

    def __init__(self, F, G, Q, H, R, P0, batch: int | None = None):
        self.F, self.G, self.Q, self.H = F, G, Q, H
        self.R = R  # (C, m) measurement variances
        self.batch = batch
        nb = 1 if batch is None else batch
        n_ch, n = R.shape[0], F.shape[0]
        self._R_diag = np.einsum("cm,mk->cmk", self.R, np.eye(H.shape[0]))  # (C, m, m) diagonal R
        self._p0 = np.repeat(np.asarray(P0, dtype=float)[None], n_ch, axis=0)  # (C, n, n)
        self._x = np.zeros((nb, n_ch, n))
        self._k = np.zeros(nb, dtype=np.int64)  # steps since each row's reset
        # the recursion's gains K_k (C, n, m) and posterior covariances P_k (C, n, n), k = 0, 1, ...
        self._gains = np.empty((16, n_ch, n, H.shape[0]))
        self._covs = np.empty((16, n_ch, n, n))
        self._len = 0
        self._steady = False  # the last stored step is the recursion's fixed point

    def reset(self, x0: np.ndarray, rows: np.ndarray) -> None:
        """Rows `rows` (B,) bool restart from x0 (B, C, n) (their entries) and P0."""
        self._x[rows] = x0[rows]
        self._k[rows] = 0

    def _extend(self, k: int) -> None:
        """Store the recursion's steps up to k (or up to its fixed point)."""
        F, H = self.F, self.H
        while self._len <= k and not self._steady:
            if self._len == len(self._gains):  # grow the store
                self._gains = np.concatenate([self._gains, np.empty_like(self._gains)])
                self._covs = np.concatenate([self._covs, np.empty_like(self._covs)])
            prev = self._covs[self._len - 1] if self._len else self._p0
            P = F @ prev @ F.T + self.Q
            S = H @ P @ H.T + self._R_diag
            K = P @ H.T @ np.linalg.inv(S)
            P_post = P - K @ H @ P
            self._steady = bool(np.array_equal(P_post, prev))
            self._gains[self._len], self._covs[self._len] = K, P_post
            self._len += 1

    def step(self, u: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Predict with the input u (B, C) and correct with the measurement z (B, C, m); x (B, C, n)."""
        k = self._k
        self._extend(int(k.max()))
        K = self._gains[np.minimum(k, self._len - 1)]  # (B, C, n, m), the gain of each row's step
        self._k = k + 1
        x = self._x @ self.F.T + u[..., None] * self.G
        innov = z - x @ self.H.T
        self._x = x + np.einsum("bcnm,bcm->bcn", K, innov)
        return self._x

    @property
    def x(self) -> np.ndarray:
        """The state (B, C, n) (unbatched (C, n))."""
        return self._x[0] if self.batch is None else self._x

    @property
    def P(self) -> np.ndarray:
        """The posterior covariance (B, C, n, n) (unbatched (C, n, n)): P0 at a reset, else P_k of
        the row's last step."""
        k = self._k
        P = np.where((k == 0)[:, None, None, None], self._p0,
                     self._covs[np.clip(k - 1, 0, max(self._len - 1, 0))] if self._len else self._p0)
        return P[0] if self.batch is None else P


def _euler_rotations(rpy: np.ndarray) -> np.ndarray:
    """(B, 3, 3) R = Rz(psi) Ry(theta) Rx(phi) of (B, 3) ZYX angles (rad): `sim.rotations.euler_to_matrix`
    of every row, the same float operations."""
    c, s = np.cos(rpy), np.sin(rpy)
    cf, ct, cp = c[:, 0], c[:, 1], c[:, 2]
    sf, st, sp = s[:, 0], s[:, 1], s[:, 2]
    R = np.empty((len(rpy), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -st, ct * sf, ct * cf
    return R


def _pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B, C, 2) measurement pairs [a, b] per channel of a, b (B, C)."""
    z = np.empty(a.shape + (2,))
    z[:, :, 0], z[:, :, 1] = a, b
    return z


@dataclasses.dataclass
class FilteredState:
    """One agent's filtered paper-form state, own odometry frame: q (8,) [m, rad], qdot (8,)
    [m/s, rad/s] (world-axes linear velocity, Euler rates, joint rates), disturbance (3,) m/s^2
    (odometry axes). Of a batched filter: (B, 8), (B, 8), (B, 3)."""

    q: np.ndarray
    qdot: np.ndarray
    disturbance: np.ndarray


class AgentStateFilter:
    """Kalman filter of one agent's measurements (module docstring).

    Args:
        q_std, qdot_std: (8,) measurement-noise stds of the paper-form q and qdot (`env.noise`).
        vehicle_mass: kg, the vehicle's mass (input acceleration u = R f / m - g e3).
        dt: control period, s. params: `FilterParams`.
        batch: None (one agent) or B (B agents, rows; the stds, mass and dt common to them).
    """

    def __init__(self, q_std, qdot_std, vehicle_mass: float, dt: float, params: FilterParams | None = None,
                 batch: int | None = None):
        self.q_std, self.qdot_std = np.asarray(q_std, float), np.asarray(qdot_std, float)
        if self.q_std.shape != (8,) or self.qdot_std.shape != (8,):
            raise ValueError(f"q_std and qdot_std must be shape (8,), got {self.q_std.shape}, {self.qdot_std.shape}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        if batch is not None and (isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1):
            raise ValueError(f"batch must be None or an integer >= 1, got {batch!r}")
        self.batch = None if batch is None else int(batch)
        self._nb = 1 if batch is None else self.batch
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
        p0 = np.zeros((3, 3))
        p0[0, 0] = max(float(np.max(self.q_std[:3])), 1e-6) ** 2
        p0[1, 1] = max(float(np.max(self.qdot_std[:3])), 1e-6) ** 2
        p0[2, 2] = 4.0  # (m/s^2)^2: the payload's share of weight is unknown at the start
        self._base = _LinearKF(F, G, Q, H, R, p0, batch)
        Fj = F[:2, :2]
        Gj = np.array([0.5 * h * h, h])
        Qj = p.joint_accel_std ** 2 * np.outer(Gj, Gj)
        Hj = np.eye(2)
        Rj = np.column_stack([np.maximum(self.q_std[6:], 1e-6) ** 2, np.maximum(self.qdot_std[6:], 1e-6) ** 2])
        pj = np.diag([max(float(np.max(self.q_std[6:])), 1e-6) ** 2, max(float(np.max(self.qdot_std[6:])), 1e-6) ** 2])
        self._joints = _LinearKF(Fj, np.zeros(2), Qj, Hj, Rj, pj, batch)
        self._gravity = np.array([0.0, 0.0, GRAVITY])  # m/s^2, odometry axes (z up)
        self._no_input = np.zeros((self._nb, 2))  # the joints' filter has no input
        self._started = np.zeros(self._nb, dtype=bool)
        self._q = np.full((self._nb, 8), np.nan)     # filtered q, qdot, disturbance of every row
        self._qdot = np.full((self._nb, 8), np.nan)
        self._d = np.full((self._nb, 3), np.nan)
        self.state: FilteredState | None = None

    def _rows(self, x, name: str) -> np.ndarray:
        a = np.asarray(x, float)
        shape = (8,) if self.batch is None else (self._nb, 8)
        if a.shape != shape:
            raise ValueError(f"{name} must be shape {shape}, currently {a.shape}")
        return a[None] if self.batch is None else a

    def _state(self) -> FilteredState:
        if self.batch is None:
            return FilteredState(self._q[0].copy(), self._qdot[0].copy(), self._d[0].copy())
        return FilteredState(self._q.copy(), self._qdot.copy(), self._d.copy())

    def reset(self, q_meas, qdot_meas, rows=None) -> FilteredState:
        """Start from the first measurement (at rest: the initial velocity is taken as measured).
        Batched: q_meas, qdot_meas (B, 8), only the rows of the (B,) bool mask `rows` (None: all)."""
        q_meas, qdot_meas = self._rows(q_meas, "q_meas"), self._rows(qdot_meas, "qdot_meas")
        if rows is None:
            mask = np.ones(self._nb, dtype=bool)
        elif self.batch is None:
            raise ValueError("rows is for a batched filter (batch=B); reset(q_meas, qdot_meas) restarts this one")
        else:
            mask = np.asarray(rows, dtype=bool)
            if mask.shape != (self._nb,):
                raise ValueError(f"rows must be a ({self._nb},) bool mask, currently shape {mask.shape}")
        x0 = np.zeros((self._nb, 3, 3))  # [p, v, d = 0] per axis
        x0[:, :, :2] = _pairs(q_meas[:, :3], qdot_meas[:, :3])
        self._base.reset(x0, mask)
        self._joints.reset(_pairs(q_meas[:, 6:], qdot_meas[:, 6:]), mask)
        self._q[mask], self._qdot[mask], self._d[mask] = q_meas[mask], qdot_meas[mask], 0.0
        self._started |= mask
        self.state = self._state()
        return self.state

    def update(self, q_meas, qdot_meas, tau_applied, restarting=None) -> FilteredState:
        """Predict over the step just ended with its applied input, then correct with the new
        measurement. tau_applied (8,): [base force (body axes, N), torque, joint torques]
        (Pinocchio coordinates). Batched: every argument (B, 8). restarting: None or (B,) bool,
        rows the caller resets right after this update (their result is discarded): they need
        not have been reset before."""
        q_meas, qdot_meas = self._rows(q_meas, "q_meas"), self._rows(qdot_meas, "qdot_meas")
        started = self._started if restarting is None else self._started | np.asarray(restarting, dtype=bool)
        if not started.all():
            raise RuntimeError(f"AgentStateFilter.update called before reset() (rows "
                               f"{np.flatnonzero(~started).tolist()[:8]})")
        tau = self._rows(tau_applied, "tau_applied")
        if self.passthrough:
            self._q, self._qdot, self._d = q_meas.copy(), qdot_meas.copy(), np.zeros((self._nb, 3))
            self.state = self._state()
            return self.state
        R = _euler_rotations(q_meas[:, 3:6])  # (B, 3, 3) odometry <- body
        u = (R @ tau[:, :3, None])[:, :, 0] / self.mass - self._gravity  # (B, 3) m/s^2, odometry axes
        xb = self._base.step(u, _pairs(q_meas[:, :3], qdot_meas[:, :3]))
        xj = self._joints.step(self._no_input, _pairs(q_meas[:, 6:], qdot_meas[:, 6:]))
        q, qd = q_meas.copy(), qdot_meas.copy()
        q[:, :3], qd[:, :3] = xb[:, :, 0], xb[:, :, 1]
        q[:, 6:], qd[:, 6:] = xj[:, :, 0], xj[:, :, 1]
        self._q, self._qdot, self._d = q, qd, xb[:, :, 2].copy()
        self.state = self._state()
        return self.state
