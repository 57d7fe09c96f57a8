"""The paper's planner (Section 3.2, eqs. 19-20, corrected) and the follower's frame relation.

Frames: world = the leader's odometry frame (the mission is given in it); each agent's odometry
frame O_i with p_W = Rz(gamma_i) p_Oi + d_i; gripper frame Sigma_{e,i} (its yaw is the base's).
Units: m, rad, s.

Planner (every agent plans its own gripper, decentralised; eq. 20's first line with the agent
itself as the reference robot i):

    r_g = sum_{j != i} rho^i_j / N                                   (eq. 19, agent i's gripper frame)
    R_e,i^d = R_o^d Rz(gamma_grasp,i)                                (its gripper's desired attitude)
    p_e,i^d = p_o^d - R_e,i^d r_g                                    (eq. 20, rotated into the world)

with R_o^d, p_o^d the payload's desired pose (the mission, eqs. 38-39: `sim/mission.py` - the PE
swing about the leader's grasp point, optionally also about a horizontal axis, then the 0.1 m/s
transport) and gamma_grasp,i the gripper's yaw in the payload frame, known from the grasp layout
(the paper's assumption 3). Eq. 20 as printed subtracts r_g (a gripper-frame vector) from a world
position and adds the gripper-frame rho^i_j: both must be rotated into the world first (SPEC
"Seed errata"); with that, the j-line of eq. 20 and the i-line applied by robot j give the same
target, so each agent can use its own estimates. Velocities and accelerations follow from the
rigid motion: v = v_o - omega x (R r_g), a = a_o - alpha x r - omega x (omega x r), with alpha from
the mission by finite differences.

Frame relation (local odometry frames): a follower j knows its own gripper pose in O_j, its
estimates rho^j_0 (gripper frame) and psi^j_0 (R_e,j^T R_e,0 = Rz(psi^j_0)), and the leader's
broadcast gripper pose in the world. Then

    yaw of the leader's gripper in O_j = yaw_e,j + psi^j_0,   gamma_j = yaw_e,0^W - that
    p_e,0 in O_j = p_e,j + R_e,j rho^j_0,                      d_j = p_e,0^W - Rz(gamma_j) p_e,0^Oj

Both are constants of the episode, so `FrameEstimator` low-pass filters them (time constant
`time_constant` s) against the measurement noise. The leader's frame is the world frame.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from coop_aerial_env.sim.mission import PHASE_PE, Mission, PayloadReference
from coop_aerial_env.sim.rotations import rot_z, wrap_angle, yaw_of
from coop_aerial_env.sim.scenario import initial_base_layout

__all__ = ["GripperTrajectory", "OdometryFrame", "FrameEstimator", "geometric_centroid", "grasp_yaws",
           "nominal_rho", "nominal_heading", "plan_gripper", "PayloadPlanner", "ReferenceSmoother"]


def _cross_list(a, b) -> list:
    """a x b for two 3-sequences of floats, as a list (np.cross is ~20x slower on single vectors;
    numpy's element-wise arithmetic on (3,) arrays gives the same floats)."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _clip(x, lo, hi):
    """np.clip of one float (NaN stays NaN, ties keep x), without numpy's per-call overhead."""
    return lo if x < lo else (hi if x > hi else x)


def _wrap(a: float) -> float:
    """`rotations.wrap_angle` of one Python float, rad (the same float operations)."""
    return -((-a + math.pi) % (2.0 * math.pi) - math.pi)



@dataclasses.dataclass
class GripperTrajectory:
    """Desired gripper motion at one time in one frame (world or an odometry frame):
    position (3,) m, velocity (3,) m/s, acceleration (3,) m/s^2 (that frame's axes); yaw, yaw_rate,
    yaw_acceleration (rad, rad/s, rad/s^2) about the vertical; pitch (rad, about the gripper's y:
    the payload's tilt seen by this gripper)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float
    yaw_rate: float
    yaw_acceleration: float
    pitch: float = 0.0


@dataclasses.dataclass
class OdometryFrame:
    """An odometry frame relative to the world: p_W = Rz(yaw) p_O + translation (m, rad)."""

    translation: np.ndarray
    yaw: float

    def to_odometry(self, traj: GripperTrajectory) -> GripperTrajectory:
        """A world-frame trajectory expressed in this odometry frame."""
        Rt = rot_z(self.yaw).T
        return GripperTrajectory(Rt @ (traj.position - self.translation), Rt @ traj.velocity, Rt @ traj.acceleration,
                                 _wrap(float(traj.yaw - self.yaw)), traj.yaw_rate, traj.yaw_acceleration,
                                 traj.pitch)


def geometric_centroid(rho: np.ndarray) -> np.ndarray:
    """Eq. 19: r_g = sum_{j != i} rho^i_j / N, (3,) m, in agent i's gripper frame (rho (N, 3) with
    row i = 0)."""
    rho = np.asarray(rho, dtype=float)
    if rho.ndim != 2 or rho.shape[1] != 3:
        raise ValueError(f"rho must be shape (N, 3), currently {rho.shape}")
    return rho.sum(axis=0) / len(rho)


def grasp_yaws(scenario) -> np.ndarray:
    """(N,) yaw of each gripper in the payload frame, rad (the known layout: each vehicle faces its
    grasp point from outside the payload, `sim.scenario.initial_base_layout`)."""
    return initial_base_layout(scenario.payload)[1]


def nominal_rho(grasp_points: np.ndarray, yaws: np.ndarray, i: int) -> np.ndarray:
    """rho^i_j of the known layout for a level payload, (N, 3) m in gripper i's frame."""
    return (rot_z(yaws[i]).T @ (grasp_points - grasp_points[i]).T).T


def nominal_heading(yaws: np.ndarray, i: int) -> np.ndarray:
    """psi^i_j of the known layout, (N,) rad (R_e,i^T R_e,j = Rz(gamma_j - gamma_i))."""
    return wrap_angle(yaws - yaws[i])


def plan_gripper(ref: PayloadReference, angular_acceleration: np.ndarray, centroid: np.ndarray,
                 grasp_yaw: float, grasp_rotation: np.ndarray | None = None) -> GripperTrajectory:
    """Eq. 20 (corrected): agent i's desired gripper trajectory in the world frame from the
    payload's desired motion `ref`, its angular acceleration (3,) rad/s^2, r_g (3,) in gripper i's
    frame (eq. 19) and gripper i's yaw in the payload frame. grasp_rotation: rot_z(grasp_yaw)
    (3, 3), payload <- gripper, if the caller keeps it."""
    Rz = rot_z(grasp_yaw) if grasp_rotation is None else grasp_rotation
    R_e = ref.rotation @ Rz
    r = (-R_e @ centroid).tolist()  # from the payload origin to the gripper, world axes
    w, al = ref.angular_velocity.tolist(), np.asarray(angular_acceleration).tolist()
    p_o, v_o, a_o = ref.position.tolist(), ref.linear_velocity.tolist(), ref.linear_acceleration.tolist()
    wr = _cross_list(w, r)
    alr = _cross_list(al, r)
    wwr = _cross_list(w, wr)
    pos = np.array([p_o[k] + r[k] for k in range(3)])
    vel = np.array([v_o[k] + wr[k] for k in range(3)])
    acc = np.array([a_o[k] + alr[k] + wwr[k] for k in range(3)])
    pitch = float(-np.arcsin(_clip(R_e[2, 0], -1.0, 1.0)))
    return GripperTrajectory(pos, vel, acc, yaw_of(R_e), float(w[2]), float(al[2]), pitch)


class PayloadPlanner:
    """The mission's payload reference with its angular acceleration (world frame).

    The mission is known to the leader and broadcast (`env.scenario.mission`): the leader evaluates
    it and every agent receives the same reference (one instance shared by the policy's agents,
    memoised per time); `at(t)` returns
    (PayloadReference, alpha (3,) rad/s^2), alpha by a finite difference of the mission's angular
    velocity: the backward difference over the last step (the previous call), or a forward
    difference of step `h` s at the first call."""

    def __init__(self, scenario, h: float = 1e-3):
        self.mission = Mission(scenario)
        self.h = float(h)
        self._last: tuple | None = None
        self._prev: tuple | None = None

    def at(self, t: float) -> tuple[PayloadReference, np.ndarray]:
        if self._last is not None and self._last[0] == t:
            return self._last[1]
        out = self._at(t)
        self._last = (t, out)
        return out

    def _at(self, t: float) -> tuple[PayloadReference, np.ndarray]:
        ref = self.mission.at(t)
        prev, self._prev = self._prev, (t, ref)
        if ref.phase != PHASE_PE:
            return ref, np.zeros(3)  # transport: level, no rotation
        if prev is not None and prev[1].phase == ref.phase and 0.0 < t - prev[0] <= 0.1:
            return ref, (ref.angular_velocity - prev[1].angular_velocity) / (t - prev[0])  # backward difference
        plus = self.mission.at(t + self.h)
        if plus.phase != ref.phase:
            return ref, np.zeros(3)
        return ref, (plus.angular_velocity - ref.angular_velocity) / self.h


class FrameEstimator:
    """A follower's estimate of its odometry frame relative to the world (module docstring).

    Args: time_constant (s) of the first-order low-pass on the raw frame estimates; dt (s).
    The leader (`is_leader=True`) returns the identity frame.
    """

    def __init__(self, dt: float, time_constant: float = 2.0, is_leader: bool = False):
        if not dt > 0 or not time_constant > 0:
            raise ValueError(f"dt and time_constant must be > 0 s, got {dt!r}, {time_constant!r}")
        self.alpha = float(dt / (time_constant + dt))
        self.is_leader = bool(is_leader)
        self.frame = OdometryFrame(np.zeros(3), 0.0)
        self._n = 0

    def reset(self) -> None:
        self.frame = OdometryFrame(np.zeros(3), 0.0)
        self._n = 0

    @staticmethod
    def raw(own_gripper_position, own_gripper_yaw, rho_to_leader, heading_to_leader, own_gripper_rotation,
            leader_position_world, leader_yaw_world) -> OdometryFrame:
        """One unfiltered frame estimate (module docstring); positions m, yaws rad;
        own_gripper_rotation (3, 3) odometry <- own gripper."""
        yaw_leader_o = own_gripper_yaw + heading_to_leader
        gamma = _wrap(float(leader_yaw_world - yaw_leader_o))
        p_leader_o = np.asarray(own_gripper_position) + own_gripper_rotation @ np.asarray(rho_to_leader)
        d = np.asarray(leader_position_world) - rot_z(gamma) @ p_leader_o
        return OdometryFrame(d, gamma)

    def update(self, raw: OdometryFrame | None) -> OdometryFrame:
        """Fold one raw estimate into the filtered frame (None for the leader)."""
        if self.is_leader or raw is None:
            return self.frame
        if self._n == 0:
            self.frame = OdometryFrame(raw.translation.copy(), raw.yaw)
        else:
            a = self.alpha
            # average while few samples are in (fast start), then the fixed time constant
            a = max(a, 1.0 / (self._n + 1))
            dyaw = _wrap(float(raw.yaw - self.frame.yaw))
            self.frame = OdometryFrame((1 - a) * self.frame.translation + a * raw.translation,
                                       _wrap(float(self.frame.yaw + a * dyaw)))
        self._n += 1
        return self.frame


class ReferenceSmoother:
    """A critically damped second-order tracking filter on one agent's world-frame gripper plan.

    The mission's velocity is discontinuous: the PE swing starts at its peak yaw rate (t = 0, the
    team at rest) and stops at t = pe_duration with a step of the yaw rate back to 0 (for two_bar
    the follower's gripper jumps between 0 and ~0.5 m/s). An underactuated vehicle must tilt to
    follow a velocity step and the feed-forward of a step is an impulse. Per component (position
    x, y, z and yaw) the filter state (x_f, v_f) follows the raw plan (x, v, a):

        a_f = a + omega^2 (x - x_f) + 2 omega (v - v_f)

    so a velocity step dv is followed with a peak acceleration of 2 omega dv (at the step, then
    decaying with time constant ~1/omega) instead of an impulse; on smooth
    parts the filtered plan converges to the raw one. It starts at the raw position with zero
    velocity (the team is at rest). Every agent filters its own plan with the same filter; the
    filter is linear, so the plans of a rigid payload stay consistent up to the filter's lag
    during rotations (millimetres for the PE swing at omega = 2 rad/s).

    Args: dt (s), omega (rad/s; `None` or 0 disables the filter).
    """

    def __init__(self, dt: float, omega: float | None = 2.0):
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        if omega is not None and omega < 0:
            raise ValueError(f"omega must be >= 0 rad/s or None, got {omega!r}")
        self.dt, self.omega = float(dt), (float(omega) if omega else 0.0)
        self._x: list | None = None  # filter state [x, y, z (m), yaw (rad)] and its rate, floats
        self._v: list | None = None

    def reset(self) -> None:
        self._x = self._v = None

    def __call__(self, traj: GripperTrajectory) -> GripperTrajectory:
        if self.omega == 0.0:
            return traj
        # per component [x, y, z, yaw] in Python floats (the same float operations as numpy's)
        x = traj.position.tolist() + [float(traj.yaw)]
        v = traj.velocity.tolist() + [float(traj.yaw_rate)]
        a = traj.acceleration.tolist() + [float(traj.yaw_acceleration)]
        if self._x is None:
            self._x, self._v = list(x), [0.0, 0.0, 0.0, 0.0]
        else:
            # yaw continuous: the raw yaw is unwrapped next to the filtered one
            x[3] = self._x[3] + _wrap(x[3] - self._x[3])
        xf, vf = self._x, self._v
        w = self.omega
        w2, w1 = w * w, 2.0 * w
        acc = [a[k] + w2 * (x[k] - xf[k]) + w1 * (v[k] - vf[k]) for k in range(4)]
        out = GripperTrajectory(np.array(xf[:3]), np.array(vf[:3]), np.array(acc[:3]), _wrap(xf[3]),
                                vf[3], acc[3], traj.pitch)
        # semi-implicit Euler step to the next control time
        dt = self.dt
        self._v = vf = [vf[k] + acc[k] * dt for k in range(4)]
        self._x = [xf[k] + vf[k] * dt for k in range(4)]
        return out
