"""Inverse kinematics of a quadrotor with a 2-DOF pitch arm: desired gripper -> desired 8-D state.

Frames and units: positions in the agent's odometry frame (m), angles in rad, the paper's state
q = [x, y, z, phi, theta, psi, eta1, eta2] (ZYX Euler angles of the base, arm joints; eta = 0 is
the arm hanging down, (-pi/2, 0) straight out along base x). Both arm joints turn about the base y
axis, so the gripper frame's yaw is the base's yaw and its pitch (about base y) is
theta + eta1 + eta2 + pi/2 (0 at the nominal arm and a level base; checked against Pinocchio's
forward kinematics in the tests).

The gripper has 4 task DOF here (position, yaw); the 8-D state has 8. The rest is fixed by:

- base roll and pitch: given (zero for the paper's fully actuated controller; the thrust direction
  of the cascade in `thrust` mode);
- redundancy of the arm (documented choice): the elbow holds its nominal angle eta2 = eta2_nom and
  the shoulder absorbs the body's pitch, eta1 = gripper_pitch - pi/2 - theta - eta2_nom, so the
  gripper keeps the payload's pitch (a rigid grasp locks it: the closed chain's consistent target,
  SPEC "Mind the closed chain") and the arm's reach stays the nominal one;
- base position: the gripper target minus the arm's offset R(phi, theta, psi) p_arm(eta), from
  Pinocchio's forward kinematics of the URDF.

Velocities and accelerations for the controller's feed-forward: the base's desired yaw rate is
the gripper's; the joints' rates are -theta_dot (shoulder) and 0; the base's linear velocity and
acceleration are the gripper's minus the arm offset's rigid motion with the desired angular rate
about the vertical, omega x r and alpha x r + omega x (omega x r).

`ArmInverseKinematics.arm_angles` solves the arm alone (base pose given) for a gripper position in
the arm's plane, with `ReachError` (a ValueError) when it is out of reach or off the plane.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from coop_aerial_env.sim.rotations import euler_to_matrix

__all__ = ["ReachError", "StateTarget", "ArmInverseKinematics"]


def _cross_list(a, b) -> list:
    """a x b for two 3-sequences of floats, as a list (np.cross is ~20x slower on single vectors;
    numpy's element-wise arithmetic on (3,) arrays gives the same floats)."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]



class ReachError(ValueError):
    """A gripper target the arm cannot reach (message names the target and the reach)."""


@dataclasses.dataclass
class StateTarget:
    """Desired 8-D state of one agent, paper form, own odometry frame: q (8,) [m, rad], qdot (8,)
    [m/s, rad/s] and qddot (8,) [m/s^2, rad/s^2] (world-axes linear part, Euler-angle rates,
    joint rates)."""

    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray


class ArmInverseKinematics:
    """IK for one vehicle (module docstring).

    Args:
        urdf_path: the vehicle URDF (Pinocchio reads the arm's geometry from it).
        arm_nominal: (2,) nominal joint angles, rad (`env.vehicle.arm_nominal`).
        joint_limit: |eta| limit, rad (the URDF's revolute limits).
    """

    def __init__(self, urdf_path: str, arm_nominal, joint_limit: float = 3.0):
        self._model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer())
        self._data = self._model.createData()
        self._gid = self._model.getFrameId("gripper")
        self.arm_nominal = np.asarray(arm_nominal, dtype=float)
        if self.arm_nominal.shape != (2,):
            raise ValueError(f"arm_nominal must be shape (2,), currently {self.arm_nominal.shape}")
        self.joint_limit = float(joint_limit)
        j1 = self._model.getJointId("joint1")
        j2 = self._model.getJointId("joint2")
        self.shoulder = np.array(self._model.jointPlacements[j1].translation)  # base frame, m
        self.l1 = float(np.linalg.norm(self._model.jointPlacements[j2].translation))
        self.l2 = float(np.linalg.norm(self._model.frames[self._gid].placement.translation))
        self._offset_of: tuple = (None, None)  # (eta bytes, arm_offset) of the last solve

    def _arm_offset_cached(self, eta: np.ndarray) -> np.ndarray:
        """`arm_offset(eta)`, recomputed only when eta changes (the planned arm is mostly constant)."""
        key = eta.tobytes()  # bitwise (a float compare would take -0.0 for 0.0)
        if self._offset_of[0] != key:
            self._offset_of = (key, self.arm_offset(eta))
        return self._offset_of[1]

    def arm_offset(self, eta) -> np.ndarray:
        """(3,) gripper position relative to the base origin, base axes, m (Pinocchio FK)."""
        q = pin.neutral(self._model)
        q[7:] = eta
        pin.framesForwardKinematics(self._model, self._data, q)
        return np.array(self._data.oMf[self._gid].translation)

    def arm_angles(self, base_position, rpy, gripper_position) -> np.ndarray:
        """(eta1, eta2), rad, that put the gripper at `gripper_position` (odometry frame, m) from a
        base at `base_position` with attitude `rpy` (elbow-up branch: eta2 <= 0). Raises ReachError
        out of reach or more than 1 mm off the arm's plane (the base's x-z plane)."""
        R = euler_to_matrix(np.asarray(rpy, float))
        d = R.T @ (np.asarray(gripper_position, float) - np.asarray(base_position, float)) - self.shoulder
        if abs(d[1]) > 1e-3:
            raise ReachError(f"gripper target {np.round(gripper_position, 4).tolist()} is {d[1]:.4f} m off the arm's "
                             f"plane (base y); a pitch arm cannot reach it")
        r = float(np.hypot(d[0], d[2]))
        if r > self.l1 + self.l2 + 1e-9 or r < abs(self.l1 - self.l2) - 1e-9:
            raise ReachError(f"gripper target {np.round(gripper_position, 4).tolist()} is {r:.4f} m from the shoulder; "
                             f"the arm reaches [{abs(self.l1 - self.l2):.3f}, {self.l1 + self.l2:.3f}] m")
        # link k points along -z rotated by the cumulative joint angle about y: tip = l1 u(e1) + l2 u(e1+e2),
        # u(a) = (-sin a, 0, -cos a)
        c2 = np.clip((r * r - self.l1 ** 2 - self.l2 ** 2) / (2 * self.l1 * self.l2), -1.0, 1.0)
        e2 = -np.arccos(c2)
        phi_t = np.arctan2(-d[0], -d[2])  # direction of the target in the joint-angle convention
        e1 = phi_t - np.arctan2(self.l2 * np.sin(e2), self.l1 + self.l2 * np.cos(e2))
        eta = np.array([e1, e2])
        if np.any(np.abs(eta) > self.joint_limit):
            raise ReachError(f"gripper target {np.round(gripper_position, 4).tolist()} needs joints "
                             f"{np.round(eta, 3).tolist()} rad beyond the limit {self.joint_limit}")
        return eta

    def solve(self, gripper_position, gripper_yaw: float, gripper_velocity, gripper_yaw_rate: float,
              gripper_acceleration, gripper_yaw_acceleration: float = 0.0, roll: float = 0.0,
              pitch: float = 0.0, gripper_pitch: float = 0.0, pitch_rate: float = 0.0) -> StateTarget:
        """Desired 8-D state for a gripper target (odometry frame; m, m/s, m/s^2, rad, rad/s).

        roll, pitch: the base attitude to plan with (rad); gripper_pitch: the gripper's pitch
        (the payload's, 0 for a level payload). Raises ReachError when the shoulder angle this
        needs is beyond the joint limit."""
        eta = np.array([gripper_pitch - np.pi / 2 - pitch - self.arm_nominal[1], self.arm_nominal[1]])
        if np.any(np.abs(eta) > self.joint_limit):
            raise ReachError(f"base pitch {pitch:.3f} rad with gripper pitch {gripper_pitch:.3f} rad needs "
                             f"shoulder {eta[0]:.3f} rad beyond the limit {self.joint_limit}")
        rpy = np.array([roll, pitch, gripper_yaw])
        r = (euler_to_matrix(rpy) @ self._arm_offset_cached(eta)).tolist()  # odometry axes
        # element-wise in Python floats (the same operations as numpy's): w = (0, 0, yaw rate),
        # al = (0, 0, yaw acceleration); v = v_e - w x r, a = a_e - al x r - w x (w x r)
        w = (0.0, 0.0, float(gripper_yaw_rate))
        al = (0.0, 0.0, float(gripper_yaw_acceleration))
        wr = _cross_list(w, r)
        alr = _cross_list(al, r)
        wwr = _cross_list(w, wr)
        pg = np.asarray(gripper_position, float).tolist()
        vg = np.asarray(gripper_velocity, float).tolist()
        ag = np.asarray(gripper_acceleration, float).tolist()
        eta1, eta2 = eta.tolist()
        q = np.array([pg[0] - r[0], pg[1] - r[1], pg[2] - r[2], float(roll), float(pitch), float(gripper_yaw),
                      eta1, eta2])
        qd = np.array([vg[0] - wr[0], vg[1] - wr[1], vg[2] - wr[2], 0.0, float(pitch_rate), w[2],
                       -float(pitch_rate), 0.0])
        qdd = np.array([ag[0] - alr[0] - wwr[0], ag[1] - alr[1] - wwr[1], ag[2] - alr[2] - wwr[2],
                        0.0, 0.0, al[2], 0.0, 0.0])
        return StateTarget(q, qd, qdd)
