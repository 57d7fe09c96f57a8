"""Rigid-body model of one aerial manipulator (quadrotor + 2-DOF arm), without payload.

Pinocchio (`pin`) computes every model term from the same URDF that PyBullet simulates
(`coop_aerial_env/sim/assets/aerial_manipulator.urdf`); nothing here is hand-derived.

Coordinates (Pinocchio free-flyer; every method says which it takes):

    q (9,) = [x, y, z, qx, qy, qz, qw, eta1, eta2]
             base origin (= base COM) in the world frame (m), base orientation as a unit quaternion
             (x, y, z, w) world <- base, arm joint angles (rad; 0 = hanging down).
    v (8,) = [vx, vy, vz, wx, wy, wz, deta1, deta2]
             base linear velocity (m/s) and angular velocity (rad/s), both in BASE axes (Pinocchio's
             body twist of the base), joint rates (rad/s).

The equations of motion are M(q) dv/dt + C(q, v) v + g(q) = tau + tau_ext, with tau (8,) the
generalized force dual to v: [body-frame force at the base origin (N), body-frame torque (N m),
joint torques (N m)]. Pinocchio's C satisfies dM/dt = C + C^T, so the generalized momentum p = M v
obeys dp/dt = tau + tau_ext + C^T v - g (SPEC "Seed errata", ALGORITHM-NOTES section 4).

The paper's form (eq. 1) is q_paper (8,) = [x, y, z, phi, theta, psi, eta1, eta2] (ZYX Euler angles,
R = Rz(psi) Ry(theta) Rx(phi), rad) and qdot_paper its time derivative (world-frame linear velocity,
Euler rates, joint rates); `from_paper` / `to_paper` convert. `from_world` converts the simulator's
true state (PyBullet: world-frame base COM velocity and world-frame angular velocity).

"World" means whichever frame q is expressed in: the world frame, or an agent's odometry frame
(SPEC "Conventions": z vertical, a yaw and translation away from the world). M, C and g do not
depend on the base position or yaw, so the model is valid in either.

Quadrotor input (SPEC "Seed errata", underactuation): u (6,) = [T (N, thrust along base z), Mx, My,
Mz (N m, base axes), tau1, tau2 (N m)], applied as the body wrench at the base origin; in these
coordinates tau = B u with the constant B (8, 6) of `RobotModel.B`.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from coop_aerial_env.sim.rotations import (
    euler_rate_matrix,
    euler_to_matrix_quat_rate_floats,
    matrix_to_euler,
    quat_to_matrix,
)
from coop_aerial_env.sim.vehicle import GRAVITY, load_vehicle

__all__ = ["RobotModel"]

_FRAMES = {"world_aligned": pin.LOCAL_WORLD_ALIGNED, "local": pin.LOCAL}


def _vector(x, n: int, name: str) -> np.ndarray:
    """`x` as a float array of shape (n,), or a ValueError naming `name` and the bad shape."""
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must be shape ({n},), currently {a.shape}")
    return a


class RobotModel:
    """Pinocchio model of one aerial manipulator without payload.

    Args:
        urdf_path: URDF to load; default `load_vehicle().urdf_path` (the simulated vehicle). The
            base link's centre of mass must be at its link origin (true for our URDF): the base
            origin of q is then PyBullet's base position, and `from_world` needs no COM shift.
        gripper_frame: name of the URDF frame that is the grasp point / end-effector Sigma_e.

    Attributes:
        nq: 9, size of q.  nv: 8, size of v.
        mass: total mass of the vehicle, kg.
        B: (8, 6) constant input map, tau = B @ u with u = [T, Mx, My, Mz, tau1, tau2].

    One `pin.Data` is reused by every call, so a method's result is a fresh copy but calls are not
    thread-safe. Each method computes only what it returns.
    """

    nq = 9
    nv = 8

    def __init__(self, urdf_path: str | None = None, gripper_frame: str = "gripper"):
        path = load_vehicle().urdf_path if urdf_path is None else str(urdf_path)
        self._model = pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer())
        if (self._model.nq, self._model.nv) != (self.nq, self.nv):
            raise ValueError(
                f"urdf {path!r} gives nq={self._model.nq}, nv={self._model.nv}; expected a free-flying "
                f"base with 2 revolute joints (nq=9, nv=8)"
            )
        base_com = np.asarray(self._model.inertias[1].lever)
        if np.linalg.norm(base_com) > 1e-9:
            raise ValueError(
                f"urdf {path!r}: base COM must be at the base link origin, currently {base_com} m"
            )
        if not self._model.existFrame(gripper_frame):
            raise ValueError(f"urdf {path!r} has no frame named gripper_frame={gripper_frame!r}")
        self._model.gravity = pin.Motion(np.array([0.0, 0.0, -GRAVITY]), np.zeros(3))
        self._data = self._model.createData()
        self._gripper_id = self._model.getFrameId(gripper_frame)
        self.urdf_path = path
        self.mass = float(pin.computeTotalMass(self._model))
        B = np.zeros((self.nv, 6))
        B[2, 0] = 1.0  # thrust along base z
        B[3:8, 1:6] = np.eye(5)  # body torques and joint torques
        B.setflags(write=False)
        self.B = B
        # Pinocchio >= 3 returns the full symmetric M from Python's crba; check once, not per call.
        q_test = pin.neutral(self._model)
        q_test[7:] = [0.3, -0.7]
        M = pin.crba(self._model, self._data, q_test)
        self._symmetrize = not np.allclose(M, M.T, rtol=0.0, atol=1e-12)

    # ------------------------------------------------------------------ dynamics (Pinocchio q, v)
    def mass_matrix(self, q) -> np.ndarray:
        """(8, 8) joint-space inertia matrix M(q) for v = [base lin, base ang (base axes), joints]."""
        q = _vector(q, self.nq, "q")
        M = pin.crba(self._model, self._data, q)
        if self._symmetrize:
            return np.triu(M) + np.triu(M, 1).T
        return M.copy()

    def coriolis(self, q, v) -> np.ndarray:
        """(8, 8) Pinocchio Coriolis matrix C(q, v): C v are the velocity terms, dM/dt = C + C^T."""
        q, v = _vector(q, self.nq, "q"), _vector(v, self.nv, "v")
        return pin.computeCoriolisMatrix(self._model, self._data, q, v).copy()

    def gravity(self, q) -> np.ndarray:
        """(8,) generalized gravity g(q) (N, N m): the tau that holds the vehicle still (hover)."""
        q = _vector(q, self.nq, "q")
        return pin.computeGeneralizedGravity(self._model, self._data, q).copy()

    def nonlinear(self, q, v) -> np.ndarray:
        """(8,) bias forces C(q, v) v + g(q) (N, N m), Pinocchio's nonLinearEffects."""
        q, v = _vector(q, self.nq, "q"), _vector(v, self.nv, "v")
        return pin.nonLinearEffects(self._model, self._data, q, v).copy()

    def momentum(self, q, v) -> np.ndarray:
        """(8,) generalized momentum p = M(q) v (N s for the base-force rows, N m s for the rest)."""
        v = _vector(v, self.nv, "v")
        return self.mass_matrix(q) @ v

    # ------------------------------------------------------------------ gripper kinematics
    def gripper_jacobian(self, q, frame: str = "world_aligned") -> np.ndarray:
        """(6, 8) Jacobian of the gripper frame, rows [linear (m/s); angular (rad/s)] per unit v.

        frame="world_aligned" (pin.LOCAL_WORLD_ALIGNED): the velocity of the gripper point in the axes
        of the frame q is expressed in; its transpose maps a wrench [f; m] acting at the gripper
        point, in those axes, to generalized forces. frame="local" (pin.LOCAL): in gripper axes.
        """
        if frame not in _FRAMES:
            raise ValueError(f"frame must be one of {sorted(_FRAMES)}, currently {frame!r}")
        q = _vector(q, self.nq, "q")
        return pin.computeFrameJacobian(self._model, self._data, q, self._gripper_id, _FRAMES[frame]).copy()

    def gripper_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Gripper placement: (position (3,) in the world/odometry frame, m;
        rotation (3, 3) world <- gripper)."""
        q = _vector(q, self.nq, "q")
        pin.forwardKinematics(self._model, self._data, q)
        oMg = pin.updateFramePlacement(self._model, self._data, self._gripper_id)
        return oMg.translation.copy(), oMg.rotation.copy()

    def gripper_twist(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """Gripper twist in GRIPPER axes (pin.LOCAL): (linear velocity of the gripper origin (3,) m/s,
        angular velocity (3,) rad/s). Rotate by `gripper_pose(q)[1]` for world axes."""
        q, v = _vector(q, self.nq, "q"), _vector(v, self.nv, "v")
        pin.forwardKinematics(self._model, self._data, q, v)
        twist = pin.getFrameVelocity(self._model, self._data, self._gripper_id, pin.LOCAL)
        return twist.linear.copy(), twist.angular.copy()

    def gripper_pose_twist(self, q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Gripper pose and twist from one forward-kinematics pass: (position (3,) world/odometry
        frame, m; rotation (3, 3) world <- gripper; linear (3,) m/s and angular (3,) rad/s velocity in
        GRIPPER axes). Equal to `gripper_pose(q)` and `gripper_twist(q, v)` together."""
        q, v = _vector(q, self.nq, "q"), _vector(v, self.nv, "v")
        pin.forwardKinematics(self._model, self._data, q, v)
        oMg = pin.updateFramePlacement(self._model, self._data, self._gripper_id)
        twist = pin.getFrameVelocity(self._model, self._data, self._gripper_id, pin.LOCAL)
        return oMg.translation.copy(), oMg.rotation.copy(), twist.linear.copy(), twist.angular.copy()

    def gripper_pose_twist_batch(self, q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`gripper_pose_twist` for K states at once: q (K, 9), v (K, 8) Pinocchio coordinates ->
        (position (K, 3) m, rotation (K, 3, 3) world <- gripper, linear (K, 3) m/s, angular (K, 3)
        rad/s in gripper axes). One forward-kinematics pass per state."""
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.nq or v.shape != (len(q), self.nv):
            raise ValueError(f"q, v must be shapes (K, {self.nq}), (K, {self.nv}), currently {q.shape}, {v.shape}")
        k = len(q)
        pos, rot, lin, ang = np.empty((k, 3)), np.empty((k, 3, 3)), np.empty((k, 3)), np.empty((k, 3))
        model, data, gid, local = self._model, self._data, self._gripper_id, pin.LOCAL
        fk, placement, velocity = pin.forwardKinematics, pin.updateFramePlacement, pin.getFrameVelocity
        for i in range(k):
            fk(model, data, q[i], v[i])
            oMg = placement(model, data, gid)
            twist = velocity(model, data, gid, local)
            pos[i], rot[i], lin[i], ang[i] = oMg.translation, oMg.rotation, twist.linear, twist.angular
        return pos, rot, lin, ang

    def _gripper_twist_tilt_rows(self, q: np.ndarray, v: np.ndarray) -> list[tuple[list, list, list]]:
        """For K states q (K, 9), v (K, 8) (float64, unchecked): per state (gripper linear velocity,
        angular velocity, both 3 floats in GRIPPER axes; the bottom row (R20, R21, R22) of the
        gripper rotation world <- gripper) as Python floats: the values of
        `gripper_pose_twist_batch`, read straight off Pinocchio's results."""
        model, data, gid, local = self._model, self._data, self._gripper_id, pin.LOCAL
        fk, placement, velocity = pin.forwardKinematics, pin.updateFramePlacement, pin.getFrameVelocity
        out = []
        for qi, vi in zip(q, v):
            fk(model, data, qi, vi)
            bottom = placement(model, data, gid).rotation[2].tolist()
            twist = velocity(model, data, gid, local)
            out.append((twist.linear.tolist(), twist.angular.tolist(), bottom))
        return out

    def communicated(self, q_paper: np.ndarray, qdot_paper: np.ndarray) -> np.ndarray:
        """(B, 8) what each of B agents sends the others, from its paper-form state q_paper, qdot_paper
        (B, 8) (its measurements, any frame with z vertical): its gripper's linear (3) and angular
        (3) velocity in gripper axes (m/s, rad/s) and the gripper's roll and pitch (ZYX, rad). One
        Pinocchio forward-kinematics pass per agent (each agent's numbers do not depend on the
        others)."""
        q, v = self._from_paper_rows(q_paper.tolist(), np.ascontiguousarray(qdot_paper, dtype=float))
        rows = self._gripper_twist_tilt_rows(q, v)
        out = np.array([lin + ang + bottom for lin, ang, bottom in rows]).reshape(len(rows), 9)
        roll = np.arctan2(out[:, 7], out[:, 8])
        pitch = -np.arcsin(np.minimum(np.maximum(out[:, 6], -1.0), 1.0))
        out[:, 6], out[:, 7] = roll, pitch
        return out[:, :8]

    # ------------------------------------------------------------------ coordinate conversions
    def from_paper(self, q_paper, qdot_paper) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio (q (9,), v (8,)) from the paper's form.

        q_paper (8,) = [x, y, z (m), phi, theta, psi (ZYX Euler, rad), eta1, eta2 (rad)];
        qdot_paper (8,) = [world linear velocity (m/s), Euler rates (rad/s), joint rates (rad/s)].
        """
        q_paper = _vector(q_paper, 8, "q_paper")
        qdot_paper = _vector(qdot_paper, 8, "qdot_paper")
        # = euler_to_matrix, matrix_to_quat and euler_rate_matrix of q_paper[3:6] (bit-identical)
        qp = q_paper.tolist()
        rots, quat, rates = euler_to_matrix_quat_rate_floats((qp[3:6],))
        # the products as numpy forms them (matmul's BLAS kernels round differently from a plain
        # dot product in floats; R.T is a transposed view, as before)
        lin = np.array(rots).reshape(3, 3).T @ qdot_paper[:3]
        ang = np.array(rates).reshape(3, 3) @ qdot_paper[3:6]
        q = np.array(qp[:3] + quat + qp[6:])
        v = np.empty(8)
        v[:3], v[3:6], v[6:] = lin, ang, qdot_paper[6:]
        return q, v

    def from_paper_batch(self, q_paper, qdot_paper) -> tuple[np.ndarray, np.ndarray]:
        """`from_paper` for K states at once: q_paper, qdot_paper (K, 8) -> Pinocchio q (K, 9), v (K, 8).
        Row by row the same arithmetic as `from_paper` (bit-identical), in one numpy pass."""
        qp, qdp = np.asarray(q_paper, dtype=float), np.asarray(qdot_paper, dtype=float)
        if qp.ndim != 2 or qp.shape[1] != 8 or qdp.shape != qp.shape:
            raise ValueError(f"q_paper, qdot_paper must be shape (K, 8), currently {qp.shape}, {qdp.shape}")
        return self._from_paper_rows(qp.tolist(), qdp)

    def _from_paper_rows(self, rows: list, qdp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`from_paper_batch` of K rows of 8 Python floats (q_paper) and the float64 (K, 8) array
        qdp, unchecked: the rotations, quaternions and rate matrices in Python floats, q built from
        them in one array, the two products by numpy's matmul (as `from_paper`: its BLAS kernels
        round differently from plain floats) straight into v."""
        k = len(rows)
        rots, quats, rates = euler_to_matrix_quat_rate_floats([r[3:6] for r in rows])
        flat: list = []
        for r, i in zip(rows, range(0, 4 * k, 4)):
            flat += r[0:3]
            flat += quats[i:i + 4]
            flat += r[6:8]
        q = np.array(flat).reshape(k, self.nq)
        v = np.empty((k, self.nv))
        v3 = v[:, :, None]
        np.matmul(np.array(rots).reshape(k, 3, 3).transpose(0, 2, 1), qdp[:, :3, None], out=v3[:, 0:3])
        np.matmul(np.array(rates).reshape(k, 3, 3), qdp[:, 3:6, None], out=v3[:, 3:6])
        v[:, 6:] = qdp[:, 6:]
        return q, v

    def to_paper(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """The paper's (q_paper (8,), qdot_paper (8,)) from Pinocchio (q, v); see `from_paper`.

        Raises ValueError at the ZYX singularity |theta| = pi/2, where Euler rates are undefined.
        """
        q, v = _vector(q, self.nq, "q"), _vector(v, self.nv, "v")
        quat = q[3:7] / np.linalg.norm(q[3:7])
        R = quat_to_matrix(quat)
        rpy = matrix_to_euler(R)
        if abs(np.cos(rpy[1])) < 1e-9:
            raise ValueError(f"pitch theta={rpy[1]} rad is at the ZYX Euler singularity; no Euler rates")
        rpy_dot = np.linalg.solve(euler_rate_matrix(rpy), v[3:6])
        q_paper = np.concatenate([q[:3], rpy, q[7:]])
        qdot_paper = np.concatenate([R @ v[:3], rpy_dot, v[6:]])
        return q_paper, qdot_paper

    def from_world(
        self, position, quat_xyzw, lin_vel_world, ang_vel_world, joint_pos, joint_vel
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio (q (9,), v (8,)) from a simulator's true state.

        Args:
            position: (3,) base COM position, world, m (PyBullet `getBasePositionAndOrientation`).
            quat_xyzw: (4,) base orientation world <- base, (x, y, z, w); normalised here.
            lin_vel_world: (3,) base COM velocity, world axes, m/s (PyBullet `getBaseVelocity`[0]).
            ang_vel_world: (3,) base angular velocity, world axes, rad/s (`getBaseVelocity`[1]).
            joint_pos, joint_vel: (2,) arm joint angles (rad) and rates (rad/s).
        """
        position = _vector(position, 3, "position")
        quat = _vector(quat_xyzw, 4, "quat_xyzw")
        norm = np.linalg.norm(quat)
        if not np.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"quat_xyzw must be a non-zero finite quaternion, currently {quat}")
        quat = quat / norm
        R = quat_to_matrix(quat)
        q = np.concatenate([position, quat, _vector(joint_pos, 2, "joint_pos")])
        v = np.concatenate(
            [
                R.T @ _vector(lin_vel_world, 3, "lin_vel_world"),
                R.T @ _vector(ang_vel_world, 3, "ang_vel_world"),
                _vector(joint_vel, 2, "joint_vel"),
            ]
        )
        return q, v
