"""The mission: the payload's desired trajectory (paper Section 5.1, eqs. 38-39), world frame.

Phase 1, persistent excitation (0 <= t < pe_duration): the payload swings about the leader's grasp
point. Its yaw follows eq. 38's follower yaw, delta_psi(t) = A sin(2 pi f t) (A = 30 deg, f = 0.2 Hz
by default), so the follower orbits the leader's grasp point and the leader yields in yaw while
holding its gripper in place - the rigid-grasp-consistent reading of eq. 38 (SPEC, "Mind the closed
chain"). With `pe_tilt_amplitude` B > 0 the payload also tilts, by B sin(4 pi f t), about the
horizontal axis through the leader's grasp point perpendicular to the leader-to-centroid direction:
a second rotation axis, so that S(omega)^T S(omega) summed over the window has full rank and
rho_z becomes observable (the seed's yaw-only manoeuvre cannot excite it; eq. 18 errata).
Both swings return to zero at t = pe_duration when f * pe_duration is an integer (1 by default).

Phase 2, transport (t >= pe_duration): eq. 39 - the payload frame's origin moves from `start` at
`speed` m/s along each axis, each axis stopping at the goal; attitude level with yaw 0.

`PayloadReference.at(t)` returns the desired payload pose and twist at time t.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.sim.rotations import skew
from coop_aerial_env.sim.scenario import Scenario

PHASE_PE, PHASE_TRANSPORT = 0, 1


@dataclasses.dataclass
class PayloadReference:
    """Desired payload state at one time, world frame.

    position (3,): payload-frame origin (geometric centroid), m. rotation (3, 3): world <- payload.
    linear_velocity (3,) m/s and angular_velocity (3,) rad/s, world axes; linear_acceleration (3,)
    m/s^2. phase: PHASE_PE or PHASE_TRANSPORT.
    """

    position: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    phase: int


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors: np.cross's arithmetic, without its per-call overhead (~10 us)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = skew(axis)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


class Mission:
    """The desired payload trajectory of a scenario (see the module docstring)."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        m = scenario.mission
        self.start = np.asarray(m.start, dtype=float)
        self.goal = np.asarray(m.goal, dtype=float)
        self.pivot = self.start + scenario.payload.grasp_points[0]  # leader's grasp point, world
        inward = -scenario.payload.grasp_points[0]
        inward = inward / np.linalg.norm(inward)
        self.tilt_axis = np.cross([0.0, 0.0, 1.0], inward)  # horizontal, perpendicular to leader->centroid
        self.tilt_axis /= np.linalg.norm(self.tilt_axis)
        delta = self.goal - self.start
        self._direction = np.sign(delta)
        self._axis_time = np.abs(delta) / m.speed  # s after the PE phase at which each axis arrives

    def at(self, t: float) -> PayloadReference:
        m = self.scenario.mission
        if t < m.pe_duration:
            w = 2 * np.pi * m.pe_frequency
            yaw, yaw_d, yaw_dd = (m.pe_yaw_amplitude * np.sin(w * t), m.pe_yaw_amplitude * w * np.cos(w * t),
                                  -m.pe_yaw_amplitude * w * w * np.sin(w * t))
            tilt, tilt_d, tilt_dd = (m.pe_tilt_amplitude * np.sin(2 * w * t),
                                     2 * w * m.pe_tilt_amplitude * np.cos(2 * w * t),
                                     -4 * w * w * m.pe_tilt_amplitude * np.sin(2 * w * t))
            ez = np.array([0.0, 0.0, 1.0])
            r_yaw = _axis_rotation(ez, yaw)
            rot = r_yaw @ _axis_rotation(self.tilt_axis, tilt)
            omega = yaw_d * ez + tilt_d * (r_yaw @ self.tilt_axis)
            # d(omega)/dt: yaw_dd ez + tilt_dd r_yaw a + tilt_d (yaw_d ez x r_yaw a)
            ra = r_yaw @ self.tilt_axis
            alpha = yaw_dd * ez + tilt_dd * ra + tilt_d * yaw_d * _cross(ez, ra)
            r = rot @ (self.start - self.pivot)
            pos = self.pivot + r
            vel = _cross(omega, r)
            acc = _cross(alpha, r) + _cross(omega, vel)
            return PayloadReference(pos, rot, vel, omega, acc, PHASE_PE)
        tau = t - m.pe_duration
        moving = tau < self._axis_time
        pos = np.where(moving, self.start + self._direction * m.speed * tau, self.goal)
        vel = np.where(moving, self._direction * m.speed, 0.0)
        return PayloadReference(pos, np.eye(3), vel, np.zeros(3), np.zeros(3), PHASE_TRANSPORT)
