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

Batches (issue 16): `ArmInverseKinematics(..., batch=B)` takes and returns every array with a
leading axis of B rows (scalars become (B,) arrays); `batch=None` is the single-vehicle form above,
computed as batch 1. The arm offset is the URDF's kinematic chain (Pinocchio's joint and frame
placements, the two joints' rotations about y) evaluated for all rows at once.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.batching import check_batch as _check_batch
import pinocchio as pin

__all__ = ["ReachError", "StateTarget", "ArmInverseKinematics"]


def _euler_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """(B, 3, 3) R = Rz(psi) Ry(theta) Rx(phi) of (B, 3) ZYX angles, rad (`rotations.euler_to_matrix`
    row by row, the same products)."""
    cf, sf = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    ct, st = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cp, sp = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    return np.stack([cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf,
                     sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf,
                     -st, ct * sf, ct * cf], axis=1).reshape(-1, 3, 3)


def _rot_y(a: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations by a (B,) rad about y."""
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    return R


def _rows(x, n: int) -> np.ndarray:
    """x as a float (n,) array (a scalar repeated)."""
    a = np.asarray(x, float)
    return a if a.shape == (n,) else np.full(n, a)


class ReachError(ValueError):
    """A gripper target the arm cannot reach (message names the target and the reach)."""


@dataclasses.dataclass
class StateTarget:
    """Desired 8-D state of one agent, paper form, own odometry frame: q (8,) [m, rad], qdot (8,)
    [m/s, rad/s] and qddot (8,) [m/s^2, rad/s^2] (world-axes linear part, Euler-angle rates,
    joint rates); (B, 8) each for B rows."""

    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray


class ArmInverseKinematics:
    """IK for one vehicle (module docstring), or B rows (`batch=B`).

    Args:
        urdf_path: the vehicle URDF (Pinocchio reads the arm's geometry from it).
        arm_nominal: (2,) nominal joint angles, rad (`env.vehicle.arm_nominal`).
        joint_limit: |eta| limit, rad (the URDF's revolute limits).
        batch: None (one vehicle) or B.
    """

    def __init__(self, urdf_path: str, arm_nominal, joint_limit: float = 3.0, batch: int | None = None):
        self.batch = _check_batch(batch)
        model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer())
        gid = model.getFrameId("gripper")
        self.arm_nominal = np.asarray(arm_nominal, dtype=float)
        if self.arm_nominal.shape != (2,):
            raise ValueError(f"arm_nominal must be shape (2,), currently {self.arm_nominal.shape}")
        self.joint_limit = float(joint_limit)
        j1 = model.getJointId("joint1")
        j2 = model.getJointId("joint2")
        if (model.joints[j1].shortname(), model.joints[j2].shortname()) != ("JointModelRY", "JointModelRY") or \
                model.parents[j2] != j1 or model.frames[gid].parentJoint != j2:
            raise ValueError(f"urdf {urdf_path!r}: the arm must be base -> joint1 -> joint2 -> gripper, both joints "
                             "revolute about y")
        # the chain base <- joint1 <- joint2 <- gripper: placements (R, p) in the parent's frame
        self._chain = [(np.array(model.jointPlacements[j].rotation), np.array(model.jointPlacements[j].translation))
                       for j in (j1, j2)]
        self._gripper_in_link2 = np.array(model.frames[gid].placement.translation)
        self.shoulder = self._chain[0][1].copy()  # base frame, m
        self.l1 = float(np.linalg.norm(self._chain[1][1]))
        self.l2 = float(np.linalg.norm(self._gripper_in_link2))

    # ------------------------------------------------------------ public (one vehicle or B rows)
    def arm_offset(self, eta) -> np.ndarray:
        """(3,) gripper position relative to the base origin, base axes, m, for joints eta (2,)
        rad (the URDF's forward kinematics); (B, 3) for eta (B, 2)."""
        eta = np.asarray(eta, float)
        if self.batch is None:
            return self._arm_offset(eta[None])[0]
        return self._arm_offset(eta)

    def arm_angles(self, base_position, rpy, gripper_position) -> np.ndarray:
        """(eta1, eta2), rad, that put the gripper at `gripper_position` (odometry frame, m) from a
        base at `base_position` with attitude `rpy` (elbow-up branch: eta2 <= 0). Raises ReachError
        out of reach or more than 1 mm off the arm's plane (the base's x-z plane). Batched: (B, 3)
        inputs, (B, 2) out; the error names the first row that fails."""
        args = [np.asarray(x, float) for x in (base_position, rpy, gripper_position)]
        if self.batch is None:
            return self._arm_angles(*(x[None] for x in args), batched=False)[0]
        return self._arm_angles(*args, batched=True)

    def solve(self, gripper_position, gripper_yaw, gripper_velocity, gripper_yaw_rate,
              gripper_acceleration, gripper_yaw_acceleration=0.0, roll=0.0,
              pitch=0.0, gripper_pitch=0.0, pitch_rate=0.0) -> StateTarget:
        """Desired 8-D state for a gripper target (odometry frame; m, m/s, m/s^2, rad, rad/s).

        roll, pitch: the base attitude to plan with (rad); gripper_pitch: the gripper's pitch
        (the payload's, 0 for a level payload). Raises ReachError when the shoulder angle this
        needs is beyond the joint limit. Batched: vectors (B, 3), angles and rates (B,) (or
        scalars, the same for every row)."""
        if self.batch is None:
            out = self._solve(*(np.asarray(x, float)[None] for x in (
                gripper_position, gripper_yaw, gripper_velocity, gripper_yaw_rate, gripper_acceleration,
                gripper_yaw_acceleration, roll, pitch, gripper_pitch, pitch_rate)), batched=False)
            return StateTarget(out.q[0], out.qdot[0], out.qddot[0])
        p = np.asarray(gripper_position, float)
        n = len(p)
        return self._solve(p, _rows(gripper_yaw, n), np.asarray(gripper_velocity, float), _rows(gripper_yaw_rate, n),
                           np.asarray(gripper_acceleration, float), _rows(gripper_yaw_acceleration, n), _rows(roll, n),
                           _rows(pitch, n), _rows(gripper_pitch, n), _rows(pitch_rate, n), batched=True)

    # ------------------------------------------------------------ the arithmetic, (B, ...) arrays
    def _arm_offset(self, eta: np.ndarray) -> np.ndarray:
        (R1, p1), (R2, p2) = self._chain
        A1 = R1 @ _rot_y(eta[:, 0])       # base <- link 1
        A2 = A1 @ (R2 @ _rot_y(eta[:, 1]))  # base <- link 2
        return p1 + A1 @ p2 + (A2 @ self._gripper_in_link2)

    def _arm_angles(self, base_position, rpy, gripper_position, batched: bool) -> np.ndarray:
        R = _euler_to_matrix(rpy)
        d = np.matmul(R.transpose(0, 2, 1), (gripper_position - base_position)[:, :, None])[:, :, 0] - self.shoulder
        r = np.hypot(d[:, 0], d[:, 2])
        l1, l2 = self.l1, self.l2

        def fail(mask, message):
            b = int(np.flatnonzero(mask)[0])
            prefix = f"row {b}: " if batched else ""
            raise ReachError(prefix + message(b))

        off = np.abs(d[:, 1]) > 1e-3
        if off.any():
            fail(off, lambda b: f"gripper target {np.round(gripper_position[b], 4).tolist()} is {d[b, 1]:.4f} m off "
                                f"the arm's plane (base y); a pitch arm cannot reach it")
        out = (r > l1 + l2 + 1e-9) | (r < abs(l1 - l2) - 1e-9)
        if out.any():
            fail(out, lambda b: f"gripper target {np.round(gripper_position[b], 4).tolist()} is {r[b]:.4f} m from the "
                                f"shoulder; the arm reaches [{abs(l1 - l2):.3f}, {l1 + l2:.3f}] m")
        # link k points along -z rotated by the cumulative joint angle about y: tip = l1 u(e1) + l2 u(e1+e2),
        # u(a) = (-sin a, 0, -cos a)
        c2 = np.clip((r * r - l1 ** 2 - l2 ** 2) / (2 * l1 * l2), -1.0, 1.0)
        e2 = -np.arccos(c2)
        phi_t = np.arctan2(-d[:, 0], -d[:, 2])  # direction of the target in the joint-angle convention
        e1 = phi_t - np.arctan2(l2 * np.sin(e2), l1 + l2 * np.cos(e2))
        eta = np.stack([e1, e2], axis=1)
        beyond = np.any(np.abs(eta) > self.joint_limit, axis=1)
        if beyond.any():
            fail(beyond, lambda b: f"gripper target {np.round(gripper_position[b], 4).tolist()} needs joints "
                                   f"{np.round(eta[b], 3).tolist()} rad beyond the limit {self.joint_limit}")
        return eta

    def _solve(self, pg, yaw, vg, yaw_rate, ag, yaw_acc, roll, pitch, gripper_pitch, pitch_rate,
               batched: bool) -> StateTarget:
        n = len(pg)
        nominal = self.arm_nominal[1]
        eta = np.empty((n, 2))
        eta[:, 0], eta[:, 1] = gripper_pitch - np.pi / 2 - pitch - nominal, nominal
        beyond = np.any(np.abs(eta) > self.joint_limit, axis=1)
        if beyond.any():
            b = int(np.flatnonzero(beyond)[0])
            raise ReachError(("" if not batched else f"row {b}: ") +
                             f"base pitch {pitch[b]:.3f} rad with gripper pitch {gripper_pitch[b]:.3f} rad needs "
                             f"shoulder {eta[b, 0]:.3f} rad beyond the limit {self.joint_limit}")
        q = np.empty((n, 8))
        q[:, 3], q[:, 4], q[:, 5], q[:, 6:] = roll, pitch, yaw, eta
        r = np.matmul(_euler_to_matrix(q[:, 3:6]), self._arm_offset(eta)[:, :, None])[:, :, 0]  # odometry axes
        # v = v_e - w x r, a = a_e - al x r - w x (w x r) with w = (0, 0, yaw rate), al = (0, 0, yaw
        # acceleration) vertical: w x r = w_z (-r_y, r_x, 0)
        wr = np.zeros((n, 3))
        wr[:, 0], wr[:, 1] = -(yaw_rate * r[:, 1]), yaw_rate * r[:, 0]
        q[:, :3] = pg - r
        qd = np.zeros((n, 8))
        qd[:, :3] = vg - wr
        qd[:, 4], qd[:, 5], qd[:, 6] = pitch_rate, yaw_rate, -pitch_rate
        qdd = np.zeros((n, 8))
        # al x r = al_z (-r_y, r_x, 0), w x (w x r) = w_z (-(w x r)_y, (w x r)_x, 0)
        qdd[:, 0] = (ag[:, 0] + yaw_acc * r[:, 1]) + yaw_rate * wr[:, 1]
        qdd[:, 1] = (ag[:, 1] - yaw_acc * r[:, 0]) - yaw_rate * wr[:, 0]
        qdd[:, 2] = ag[:, 2]
        qdd[:, 5] = yaw_acc
        return StateTarget(q, qd, qdd)
