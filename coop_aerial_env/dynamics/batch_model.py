"""Batched rigid-body model of B aerial manipulators (free-flying base + revolute arm chain).

`BatchRobotModel` evaluates, for B states at once (every array carries a leading batch axis B,
no Python loop over B), the terms that `RobotModel` gets from Pinocchio one agent at a time: the
gripper's forward kinematics, its frame Jacobians and their time variation, the CRBA mass matrix,
Pinocchio's Coriolis matrix (`computeCoriolisMatrix`, the factorisation with dM/dt = C + C^T), the
generalized gravity and the momentum-observer terms. The chain (joint placements and axes, body
inertias, gripper frame placement, gravity) is read once from the Pinocchio model of the URDF that
`RobotModel` builds; the algebra is numpy on stacked arrays (one pass per body of the chain).

Coordinates are Pinocchio's free-flyer ones (see `coop_aerial_env.dynamics.robot_model`):

    q (B, 9) = [x, y, z (m, world), qx, qy, qz, qw (world <- base), eta1, eta2 (rad)]
    v (B, 8) = [base linear velocity (m/s), base angular velocity (rad/s), both in BASE axes,
                deta1, deta2 (rad/s)]

As in Pinocchio the quaternion is used as given (not normalised): pass unit quaternions.

What each method returns ("world" = the frame q is expressed in, world or odometry):

    ====================  =============  ==========================================================
    method / field        shape          content, frame, units
    ====================  =============  ==========================================================
    from_paper            (B,9), (B,8)   (q, v) from q_paper = [x,y,z m; phi,theta,psi ZYX rad;
                                         eta rad], qdot_paper = [world lin. vel m/s; Euler rates
                                         rad/s; joint rates rad/s] (= RobotModel.from_paper)
    communicated          (B, 8)         gripper linear (m/s) and angular (rad/s) velocity in
                                         GRIPPER axes, gripper roll, pitch (ZYX, rad)
                                         (= RobotModel.communicated)
    kinematics            GripperKinematics (fields below), pin.forwardKinematics + frame terms
      .position           (B, 3)         gripper frame origin, world, m
      .rotation           (B, 3, 3)      world <- gripper
      .base_rotation      (B, 3, 3)      world <- base
      .jacobian           (B, 6, 8)      LOCAL_WORLD_ALIGNED: [lin (m/s); ang (rad/s)] of the
                                         gripper point per unit v, world axes
      .jacobian_local     (B, 6, 8)      LOCAL: the same in gripper axes (= R_e^T jacobian)
      .twist_local        (B, 6)         [lin m/s; ang rad/s] of the gripper, gripper axes
      .jacobian_dot       (B, 6, 8)      d(jacobian)/dt, LOCAL_WORLD_ALIGNED
                                         (pin.getFrameJacobianTimeVariation), per s
    mass_matrix           (B, 8, 8)      M(q) (pin.crba, symmetric), kg / kg m / kg m^2
    coriolis_matrix       (B, 8, 8)      C(q, v) of pin.computeCoriolisMatrix; C v = velocity
                                         terms, dM/dt = C + C^T
    gravity               (B, 8)         g(q) (pin.computeGeneralizedGravity), N / N m
    nonlinear             (B, 8)         C v + g (pin.nonLinearEffects), N / N m
    observer_terms        (B,8), (B,8)   p = M v (N s / N m s), beta = C^T v - g (N / N m)
    dynamics              (M, C, g)      the three above from one pass
    ====================  =============  ==========================================================

Method: every spatial quantity is expressed in the base frame b at the current instant, taken as
an inertial frame (M, C and g are invariant under a constant change of inertial frame, and the
base-frame Jacobian columns of the free flyer are the identity). Spatial vectors are [linear;
angular] at b's origin; a revolute joint k with axis u_k (b axes) through p_k has the column
S_k = [p_k x u_k; u_k]; body velocities V_k = V_parent + S_k deta_k. Pinocchio's Coriolis matrix
(rnea.hxx, CoriolisMatrixForward/BackwardStep) is, for a chain,

    C[i, j] = S_i^T (Yc_k dS_j + Bc_k S_j),   k = the later (outer) of the bodies of dofs i and j,

with S_j the column of dof j, dS_j = V_body(j) x S_j, Yc_k and Bc_k the sums over bodies >= k of
the body inertias Y_n and of B_n = 1/2 (V_n x* Y_n - Y_n V_n x + (Y_n V_n) xbar*) (Pinocchio's
`Y.variation(V/2)` plus `addForceCrossMatrix(Y V / 2)`); M[i, j] = S_i^T Yc_k S_j (CRBA) and
g_i = -S_i^T Yc_body(i) [R^T g_world; 0].
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from coop_aerial_env.dynamics.robot_model import RobotModel

__all__ = ["BatchRobotModel", "GripperKinematics"]

_REVOLUTE_AXES = {
    "JointModelRX": (1.0, 0.0, 0.0),
    "JointModelRY": (0.0, 1.0, 0.0),
    "JointModelRZ": (0.0, 0.0, 1.0),
}


def _scatter_map(entries, n_in: int, n_out: int) -> np.ndarray:
    """(n_in, n_out) matrix L with (x @ L)[out] = sign * x[in] for each (out, in, sign): a linear
    map of 0/+-1 entries with one non-zero per column, so x @ L is exact (a signed copy)."""
    L = np.zeros((n_in, n_out))
    for out, src, sign in entries:
        L[src, out] = sign
    L.setflags(write=False)
    return L


# S(a) (3, 3) row-major from a (3,): S(a) b = a x b
_SKEW3 = [(1, 2, -1.0), (2, 1, 1.0), (3, 2, 1.0), (5, 0, -1.0), (6, 1, -1.0), (7, 0, 1.0)]
_SKEW_MAP = _scatter_map(_SKEW3, 3, 9)


def _block6(block: int, entries) -> list:
    """The skew entries of a 3x3 block (0: lin-lin, 1: lin-ang, 2: ang-lin, 3: ang-ang) of a
    row-major 6x6 matrix, from the 3 components of a 6-vector starting at `src`."""
    r0, c0 = divmod(block, 2)
    out = []
    for flat, src, sign in entries:
        r, c = divmod(flat, 3)
        out.append(((3 * r0 + r) * 6 + 3 * c0 + c, src, sign))
    return out


def _from6(block: int, src0: int, sign: float) -> list:
    return [(o, src0 + s, sign * g) for o, s, g in _block6(block, _SKEW3)]


# crm(V) = [[S(w), S(l)], [0, S(w)]] for V = [l; w] (motion cross product V x .)
_CRM_MAP = _scatter_map(_from6(0, 3, 1.0) + _from6(1, 0, 1.0) + _from6(3, 3, 1.0), 6, 36)
# F(h) = [[0, -S(h_l)], [-S(h_l), -S(h_a)]] with F(h) u = u x* h (force cross product)
_FBAR_MAP = _scatter_map(_from6(1, 0, -1.0) + _from6(2, 0, -1.0) + _from6(3, 3, -1.0), 6, 36)

# Eigen's Quaternion::toRotationMatrix (which Pinocchio's free flyer uses): with t = 2 (x, y, z),
# entry r of R = 1 - (a + b) on the diagonal, a +- b off it, where a, b are products t_i q_j taken
# from the (3, 4) outer product t q^T, flat index 4 i + j.
_QR_A = np.array([5, 4, 8, 4, 0, 9, 8, 9, 0])    # tyy, txy, txz, txy, txx, tyz, txz, tyz, txx
_QR_B = np.array([10, 11, 7, 11, 10, 3, 7, 3, 5])  # tzz, twz, twy, twz, tzz, twx, twy, twx, tyy
_QR_S = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])
_DIAG9 = np.array([0, 4, 8])

# Shepperd's quaternion of a rotation matrix (`matrix_to_quat` / euler_to_matrix_quat_rate_floats):
# case 3 (trace > 0) or i = 0, 1, 2 (largest diagonal entry). Per case and component (x, y, z, w):
# either 0.25 s (diag) or (m[a] + sign m[b]) / s with a, b flat indices 3 r + c of the matrix.
_SH_A = np.zeros((4, 4), dtype=np.intp)
_SH_B = np.zeros((4, 4), dtype=np.intp)
_SH_S = np.zeros((4, 4))
_SH_DIAG = np.zeros((4, 4), dtype=bool)
for _i in range(3):
    _j, _k = (_i + 1) % 3, (_i + 2) % 3
    _SH_DIAG[_i, _i] = True
    _SH_A[_i, _j], _SH_B[_i, _j], _SH_S[_i, _j] = 3 * _j + _i, 3 * _i + _j, 1.0
    _SH_A[_i, _k], _SH_B[_i, _k], _SH_S[_i, _k] = 3 * _k + _i, 3 * _i + _k, 1.0
    _SH_A[_i, 3], _SH_B[_i, 3], _SH_S[_i, 3] = 3 * _k + _j, 3 * _j + _k, -1.0
_SH_A[3, :3], _SH_B[3, :3], _SH_S[3, :3] = (7, 2, 3), (5, 6, 1), -1.0  # m21-m12, m02-m20, m10-m01
_SH_DIAG[3, 3] = True
_SH_RAD = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]])  # 1 + m_ii - m_jj - m_kk per case i


@dataclasses.dataclass(frozen=True)
class GripperKinematics:
    """Gripper-frame kinematics of B states (module docstring table; "world" = q's frame).

    Attributes:
        position: (B, 3) gripper frame origin, world, m.
        rotation: (B, 3, 3) world <- gripper.
        base_rotation: (B, 3, 3) world <- base.
        jacobian: (B, 6, 8) LOCAL_WORLD_ALIGNED Jacobian, rows [linear (m/s); angular (rad/s)] of
            the gripper point per unit v, world axes.
        jacobian_local: (B, 6, 8) LOCAL Jacobian, the same in gripper axes.
        twist_local: (B, 6) gripper [linear (m/s); angular (rad/s)] velocity, gripper axes.
        jacobian_dot: (B, 6, 8) time derivative of `jacobian` (LOCAL_WORLD_ALIGNED, per s).
    """

    position: np.ndarray
    rotation: np.ndarray
    base_rotation: np.ndarray
    jacobian: np.ndarray
    jacobian_local: np.ndarray
    twist_local: np.ndarray
    jacobian_dot: np.ndarray


def _rows(x, n: int, name: str, batch: int | None = None) -> np.ndarray:
    """`x` as a float array of shape (B, n) (B = `batch` if given), else a ValueError naming
    `name` and the bad shape."""
    a = np.asarray(x, dtype=float)
    if a.ndim != 2 or a.shape[1] != n or (batch is not None and a.shape[0] != batch):
        want = f"({'B' if batch is None else batch}, {n})"
        raise ValueError(f"{name} must be shape {want}, currently {a.shape}")
    return a


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (length 3) of broadcastable arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _motion_cross(V: np.ndarray, U: np.ndarray) -> np.ndarray:
    """V x U (spatial motion cross product) of 6-vectors [lin; ang] over the last axis."""
    lin = _cross(V[..., 3:], U[..., :3]) + _cross(V[..., :3], U[..., 3:])
    return np.concatenate([lin, _cross(V[..., 3:], U[..., 3:])], axis=-1)


def _skew_batch(a: np.ndarray) -> np.ndarray:
    """S(a) (..., 3, 3) of a (..., 3), exact (a signed copy of the entries)."""
    return (a.reshape(-1, 3) @ _SKEW_MAP).reshape(a.shape[:-1] + (3, 3))


def _spatial6(V: np.ndarray, L: np.ndarray) -> np.ndarray:
    """The 6x6 matrix (..., 6, 6) of the 6-vectors V (..., 6) under the scatter map L (6, 36)."""
    return (V.reshape(-1, 6) @ L).reshape(V.shape[:-1] + (6, 6))


class BatchRobotModel:
    """Pinocchio's model terms of B aerial manipulators at once (module docstring).

    Args:
        urdf_path: URDF to load; default the simulated vehicle (as `RobotModel`).
        gripper_frame: name of the URDF frame of the grasp point Sigma_e.

    Attributes:
        nq: 9, nv: 8 (sizes of one row of q and v).
        mass: total mass of one vehicle, kg.
        B: (8, 6) constant input map tau = B @ u (as `RobotModel.B`).
        gravity_world: (3,) gravity acceleration in the world frame, m/s^2 (Pinocchio model's).

    The URDF must give a free-flying base (identity joint placement) followed by a serial chain of
    revolute joints (RX, RY, RZ or unaligned), each the child of the previous one. Every method
    takes arrays with a leading batch axis B (B >= 1) and is stateless (thread-safe).
    """

    nq = 9
    nv = 8

    def __init__(self, urdf_path: str | None = None, gripper_frame: str = "gripper"):
        ref = RobotModel(urdf_path, gripper_frame)  # loads and checks the model, sets gravity
        model = ref._model
        self.urdf_path, self.mass, self.B = ref.urdf_path, ref.mass, ref.B
        gravity = model.gravity
        if np.any(gravity.angular != 0.0):
            raise ValueError(f"model gravity must be a pure linear acceleration, currently {gravity}")
        self.gravity_world = np.array(gravity.linear, dtype=float)
        nb = model.njoints - 1  # bodies: the base, then one per revolute joint
        if model.joints[1].shortname() != "JointModelFreeFlyer" or not model.jointPlacements[1].isIdentity():
            raise ValueError(f"urdf {self.urdf_path!r}: joint 1 must be a free flyer at the identity placement")
        axes, placements = [], []
        for k in range(2, model.njoints):
            joint = model.joints[k]
            name = joint.shortname()
            if model.parents[k] != k - 1:
                raise ValueError(f"urdf {self.urdf_path!r}: joint {model.names[k]!r} does not continue a serial chain")
            if name in _REVOLUTE_AXES:
                axis = np.array(_REVOLUTE_AXES[name])
            elif name == "JointModelRevoluteUnaligned":
                axis = np.array(joint.extract().axis, dtype=float)
            else:
                raise ValueError(f"urdf {self.urdf_path!r}: joint {model.names[k]!r} is {name}; only revolute joints are supported")
            axes.append(axis)
            placements.append(model.jointPlacements[k])
        self._nb = nb
        # per revolute joint k (body k): R0 Rq(t) = cos t * _rot_c + sin t * _rot_s + _rot_1
        # (Rodrigues: Rq = cos I + sin S(a) + (1 - cos) a a^T, R0 the joint placement rotation)
        self._rot_c, self._rot_s, self._rot_1, self._offset, self._axis0 = [], [], [], [], []
        for axis, M0 in zip(axes, placements):
            R0 = np.array(M0.rotation)
            S = _skew_batch(axis)
            aa = np.outer(axis, axis)
            self._rot_c.append(R0 @ (np.eye(3) - aa))
            self._rot_s.append(R0 @ S)
            self._rot_1.append(R0 @ aa)
            self._offset.append(np.array(M0.translation))
            self._axis0.append(R0 @ axis)  # the axis in the parent body's axes
        # body inertias in their joint frames: mass, centre of mass, rotational inertia about it
        self._mass = np.array([model.inertias[k].mass for k in range(1, nb + 1)])
        self._lever = np.array([np.array(model.inertias[k].lever) for k in range(1, nb + 1)])
        self._inertia_c = np.array([np.array(model.inertias[k].inertia) for k in range(1, nb + 1)])
        # the gripper frame: its body and placement in that body
        frame = model.frames[model.getFrameId(gripper_frame)]
        self._grip_body = frame.parentJoint - 1
        self._grip_R = np.array(frame.placement.rotation)
        self._grip_p = np.array(frame.placement.translation)
        # dof -> body; the body of each dof supports the dofs of bodies <= it (serial chain)
        body_of = np.array([0] * 6 + list(range(1, nb)))
        self._grip_cols = body_of <= self._grip_body  # (nv,) dofs that move the gripper
        # flat gather indices into Z (B, nb, nv, 2 nv + 1) of `_dynamics_pass`: M upper triangle
        # (symmetric), C, g, each from the outer body k = max(body(i), body(j))
        nv, w = self.nv, 2 * self.nv + 1
        i, j = np.meshgrid(np.arange(nv), np.arange(nv), indexing="ij")
        k = np.maximum(body_of[i], body_of[j])
        lo, hi = np.minimum(i, j), np.maximum(i, j)
        self._idx_M = (k * nv * w + lo * w + hi).ravel()
        self._idx_C = (k * nv * w + i * w + nv + j).ravel()
        self._idx_g = body_of * nv * w + np.arange(nv) * w + 2 * nv
        self._idx_all = np.concatenate([self._idx_M, self._idx_C, self._idx_g])
        self._base_cols = np.eye(6)

    # ------------------------------------------------------------------ input checks
    def _check_qv(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        q = _rows(q, self.nq, "q")
        return q, _rows(v, self.nv, "v", len(q))

    # ------------------------------------------------------------------ the chain in the base frame
    def _chain(self, q: np.ndarray) -> tuple[list, list, np.ndarray]:
        """Body placements in the base frame b and the joint columns.

        Returns (R: list of nb arrays (B, 3, 3) b <- body k, p: list of nb arrays (B, 3) body k's
        joint origin in b (m), S: (B, 6, nv) the columns of the dofs in b, [lin; ang] at b's
        origin; base columns the identity)."""
        n = len(q)
        eye = np.broadcast_to(np.eye(3), (n, 3, 3))
        R, p = [eye], [np.zeros((n, 3))]
        S = np.zeros((n, 6, self.nv))
        S[:, :, :6] = self._base_cols
        for k in range(1, self._nb):
            t = q[:, 6 + k]
            c, s = np.cos(t)[:, None, None], np.sin(t)[:, None, None]
            R_loc = c * self._rot_c[k - 1] + s * self._rot_s[k - 1] + self._rot_1[k - 1]
            if k == 1:  # the parent is the base: identity placement in b
                R_k, p_k = R_loc, np.broadcast_to(self._offset[0], (n, 3))
                u = np.broadcast_to(self._axis0[0], (n, 3))
            else:
                Rp = R[k - 1]
                R_k = Rp @ R_loc
                p_k = p[k - 1] + Rp @ self._offset[k - 1]
                u = Rp @ self._axis0[k - 1]
            R.append(R_k)
            p.append(p_k)
            S[:, :3, 5 + k] = _cross(p_k, u)
            S[:, 3:, 5 + k] = u
        return R, p, S

    def _velocities(self, S: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(B, nb, 6) body spatial velocities in b ([lin; ang] at b's origin, m/s, rad/s)."""
        V = np.empty((len(v), self._nb, 6))
        V[:, 0] = v[:, :6]
        for k in range(1, self._nb):
            V[:, k] = V[:, k - 1] + S[:, :, 5 + k] * v[:, 5 + k, None]
        return V

    def _inertias(self, R: list, p: list) -> np.ndarray:
        """(B, nb, 6, 6) body spatial inertias in b (motion [lin; ang] at b's origin -> momentum)."""
        n = len(p[0])
        Rb = np.stack(np.broadcast_arrays(*R), axis=1)  # (B, nb, 3, 3)
        pb = np.stack(np.broadcast_arrays(*p), axis=1)  # (B, nb, 3)
        m = self._mass[:, None]
        c = pb + (Rb @ self._lever[:, :, None])[..., 0]  # centres of mass in b
        I_c = Rb @ self._inertia_c @ Rb.transpose(0, 1, 3, 2)
        mc = m * c
        Sc = _skew_batch(mc)  # m S(c)
        Y = np.empty((n, self._nb, 6, 6))
        Y[:, :, :3, :3] = self._mass[:, None, None] * np.eye(3)
        Y[:, :, :3, 3:] = -Sc
        Y[:, :, 3:, :3] = Sc
        # I_o = I_c + m (|c|^2 I - c c^T)
        Y[:, :, 3:, 3:] = I_c - mc[..., :, None] * c[..., None, :]
        diag = (mc * c).sum(-1)
        Y[:, :, 3:, 3:] += diag[..., None, None] * np.eye(3)
        return Y

    def _dynamics_pass(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M (B, 8, 8), C (B, 8, 8), g (B, 8)) for checked q, v."""
        n = len(q)
        R, p, S = self._chain(q)
        V = self._velocities(S, v)
        Y = self._inertias(R, p)
        # B_n = 1/2 (F(Y V) - P - P^T), P = Y crm(V)  (crf(V) Y = -P^T)
        P = Y @ _spatial6(V, _CRM_MAP)
        h = (Y @ V[..., None])[..., 0]
        Bn = 0.5 * (_spatial6(h, _FBAR_MAP) - P - P.transpose(0, 1, 3, 2))
        Yc = np.cumsum(Y[:, ::-1], axis=1)[:, ::-1]
        Bc = np.cumsum(Bn[:, ::-1], axis=1)[:, ::-1]
        # K = [S | dS | G6]: dS_j = V_body(j) x S_j, G6 = [R^T g_world; 0]
        nv = self.nv
        K = np.zeros((n, 1, 6, 2 * nv + 1))
        K[:, 0, :, :nv] = S
        K[:, 0, :, nv:nv + 6] = _spatial6(V[:, 0], _CRM_MAP)
        for k in range(1, self._nb):
            K[:, 0, :, nv + 5 + k] = _motion_cross(V[:, k], S[:, :, 5 + k])
        Rw = self._base_rotation(q)
        K[:, 0, :3, 2 * nv] = (Rw * self.gravity_world[:, None]).sum(1)  # R^T g
        X = Yc @ K
        X[..., nv:2 * nv] += Bc @ S[:, None]
        Z = S.transpose(0, 2, 1)[:, None] @ X  # (B, nb, nv, 2 nv + 1)
        out = Z.reshape(n, -1).take(self._idx_all, axis=1)
        M = out[:, :nv * nv].reshape(n, nv, nv)
        C = out[:, nv * nv:2 * nv * nv].reshape(n, nv, nv)
        g = -out[:, 2 * nv * nv:]
        return M, C, g

    @staticmethod
    def _base_rotation(q: np.ndarray) -> np.ndarray:
        """(B, 3, 3) world <- base from q's quaternion (x, y, z, w), Eigen's formula (unnormalised,
        as Pinocchio's free flyer)."""
        quat = q[:, 3:7]
        t = 2.0 * quat[:, :3]
        outer = (t[:, :, None] * quat[:, None, :]).reshape(len(q), 12)
        r = outer.take(_QR_A, axis=1) + _QR_S * outer.take(_QR_B, axis=1)
        r[:, _DIAG9] = 1.0 - r[:, _DIAG9]
        return r.reshape(len(q), 3, 3)

    # ------------------------------------------------------------------ dynamics (Pinocchio q, v)
    def dynamics(self, q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M (B, 8, 8), C (B, 8, 8), g (B, 8)) at q (B, 9), v (B, 8), from one pass: the mass
        matrix, Pinocchio's Coriolis matrix and the generalized gravity (module docstring)."""
        return self._dynamics_pass(*self._check_qv(q, v))

    def mass_matrix(self, q) -> np.ndarray:
        """(B, 8, 8) joint-space inertia matrix M(q) (pin.crba, full symmetric)."""
        q = _rows(q, self.nq, "q")
        return self._dynamics_pass(q, np.zeros((len(q), self.nv)))[0]

    def coriolis_matrix(self, q, v) -> np.ndarray:
        """(B, 8, 8) Pinocchio's Coriolis matrix C(q, v) (computeCoriolisMatrix): dM/dt = C + C^T."""
        return self.dynamics(q, v)[1]

    def gravity(self, q) -> np.ndarray:
        """(B, 8) generalized gravity g(q) (N, N m): the tau that holds each vehicle still."""
        q = _rows(q, self.nq, "q")
        return self._dynamics_pass(q, np.zeros((len(q), self.nv)))[2]

    def nonlinear(self, q, v) -> np.ndarray:
        """(B, 8) bias forces C(q, v) v + g(q) (N, N m), = pin.nonLinearEffects."""
        q, v = self._check_qv(q, v)
        _, C, g = self._dynamics_pass(q, v)
        return (C @ v[:, :, None])[..., 0] + g

    def observer_terms(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """The momentum observers' terms (paper eqs. 21-24): (p = M v (B, 8), N s / N m s;
        beta = C^T v - g (B, 8), N / N m), so that dp/dt = tau + tau_ext + beta."""
        q, v = self._check_qv(q, v)
        M, C, g = self._dynamics_pass(q, v)
        vc = v[:, :, None]
        return (M @ vc)[..., 0], (C.transpose(0, 2, 1) @ vc)[..., 0] - g

    # ------------------------------------------------------------------ gripper kinematics
    def kinematics(self, q, v) -> GripperKinematics:
        """Gripper pose, Jacobians (LOCAL_WORLD_ALIGNED and LOCAL), twist and Jacobian time
        variation at q (B, 9), v (B, 8); see `GripperKinematics`."""
        q, v = self._check_qv(q, v)
        n, nv = len(q), self.nv
        R, p, S = self._chain(q)
        V = self._velocities(S, v)
        kg = self._grip_body
        Rgb = R[kg] @ self._grip_R  # b <- gripper
        pgb = p[kg] + R[kg] @ self._grip_p  # gripper origin in b
        cols = self._grip_cols
        # columns at the gripper point, b axes: [l - p x w; w]
        Jb = np.zeros((n, 6, nv))
        Sg = S[:, :, cols]
        Jb[:, 3:, cols] = Sg[:, 3:]
        Jb[:, :3, cols] = Sg[:, :3] - _cross(pgb[:, None, :], Sg[:, 3:].transpose(0, 2, 1)).transpose(0, 2, 1)
        # time variation: dS_j = V_body(j) x S_j, then [dl - p x dw - v_g x w; dw], v_g the
        # velocity of the gripper point (b axes)
        dS = np.empty((n, 6, nv))
        dS[:, :, :6] = _spatial6(V[:, 0], _CRM_MAP)
        for k in range(1, self._nb):
            dS[:, :, 5 + k] = _motion_cross(V[:, k], S[:, :, 5 + k])
        Vg = V[:, kg]
        vg = Vg[:, :3] + _cross(Vg[:, 3:], pgb)
        dSg = dS[:, :, cols].transpose(0, 2, 1)  # (B, ncols, 6)
        dJb = np.zeros((n, 6, nv))
        dJb[:, 3:, cols] = dS[:, 3:, cols]
        dJb[:, :3, cols] = (dSg[..., :3] - _cross(pgb[:, None, :], dSg[..., 3:])
                            - _cross(vg[:, None, :], Sg[:, 3:].transpose(0, 2, 1))).transpose(0, 2, 1)
        Rw = self._base_rotation(q)
        pos = q[:, :3] + (Rw @ pgb[:, :, None])[..., 0]
        J = (Rw[:, None] @ Jb.reshape(n, 2, 3, nv)).reshape(n, 6, nv)
        dJ = (Rw[:, None] @ dJb.reshape(n, 2, 3, nv)).reshape(n, 6, nv)
        J_local = (Rgb.transpose(0, 2, 1)[:, None] @ Jb.reshape(n, 2, 3, nv)).reshape(n, 6, nv)
        twist = (J_local @ v[:, :, None])[..., 0]
        return GripperKinematics(pos, Rw @ Rgb, Rw, J, J_local, twist, dJ)

    # ------------------------------------------------------------------ paper form
    def from_paper(self, q_paper, qdot_paper) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio (q (B, 9), v (B, 8)) from the paper's form (= RobotModel.from_paper row by row).

        q_paper (B, 8) = [x, y, z (m), phi, theta, psi (ZYX Euler, rad), eta1, eta2 (rad)];
        qdot_paper (B, 8) = [world linear velocity (m/s), Euler rates (rad/s), joint rates (rad/s)].
        """
        qp = _rows(q_paper, 8, "q_paper")
        qdp = _rows(qdot_paper, 8, "qdot_paper", len(qp))
        n = len(qp)
        rpy = qp[:, 3:6]
        cf, ct, cp = np.cos(rpy).T
        sf, st, sp = np.sin(rpy).T
        # R = Rz(psi) Ry(theta) Rx(phi), entries as rotations.euler_to_matrix forms them
        m = np.empty((n, 9))
        cpst, spst = cp * st, sp * st
        m[:, 0], m[:, 3], m[:, 6] = cp * ct, sp * ct, -st
        m[:, 1] = cpst * sf - sp * cf
        m[:, 2] = cpst * cf + sp * sf
        m[:, 4] = spst * sf + cp * cf
        m[:, 5] = spst * cf - cp * sf
        m[:, 7], m[:, 8] = ct * sf, ct * cf
        quat = self._matrix_to_quat(m)
        q = np.empty((n, self.nq))
        q[:, :3], q[:, 3:7], q[:, 7:] = qp[:, :3], quat, qp[:, 6:]
        v = np.empty((n, self.nv))
        qd = qdp[:, :3]
        v[:, :3] = (m.reshape(n, 3, 3) * qd[:, :, None]).sum(1)  # R^T v_world
        # body rates = W(phi, theta) Euler rates (rotations.euler_rate_matrix)
        dphi, dtheta, dpsi = qdp[:, 3], qdp[:, 4], qdp[:, 5]
        v[:, 3] = dphi - st * dpsi
        v[:, 4] = cf * dtheta + sf * ct * dpsi
        v[:, 5] = -sf * dtheta + cf * ct * dpsi
        v[:, 6:] = qdp[:, 6:]
        return q, v

    @staticmethod
    def _matrix_to_quat(m: np.ndarray) -> np.ndarray:
        """(B, 4) unit quaternions (x, y, z, w), w >= 0, of row-major rotations m (B, 9):
        `rotations.matrix_to_quat` row by row (the same branches and float operations)."""
        d = m[:, _DIAG9]
        tr = d[:, 0] + d[:, 1] + d[:, 2]
        case = np.where(tr > 0, 3, np.where((d[:, 0] >= d[:, 1]) & (d[:, 0] >= d[:, 2]), 0,
                                            np.where(d[:, 1] >= d[:, 2], 1, 2)))
        di = np.take_along_axis(d, _SH_RAD[np.minimum(case, 2)], axis=1)
        rad = np.where(case == 3, tr + 1.0, 1.0 + di[:, 0] - di[:, 1] - di[:, 2])
        s = 2.0 * np.sqrt(rad)
        num = (np.take_along_axis(m, _SH_A[case], axis=1)
               + _SH_S[case] * np.take_along_axis(m, _SH_B[case], axis=1))
        quat = np.where(_SH_DIAG[case], 0.25 * s[:, None], num / s[:, None])
        return np.where(~(quat[:, 3:] >= 0), -quat, quat)

    def communicated(self, q_paper, qdot_paper) -> np.ndarray:
        """(B, 8) what each agent sends the others (= RobotModel.communicated): its gripper's linear
        (3, m/s) and angular (3, rad/s) velocity in gripper axes and the gripper's roll and pitch
        (ZYX, rad), from its paper-form state q_paper, qdot_paper (B, 8) (any frame, z vertical)."""
        q, v = self.from_paper(q_paper, qdot_paper)
        n = len(q)
        R, p, S = self._chain(q)
        V = self._velocities(S, v)
        kg = self._grip_body
        Rgb = R[kg] @ self._grip_R
        pgb = p[kg] + R[kg] @ self._grip_p
        Vg = V[:, kg]
        RgbT = Rgb.transpose(0, 2, 1)
        out = np.empty((n, 8))
        out[:, :3] = (RgbT @ (Vg[:, :3] + _cross(Vg[:, 3:], pgb))[:, :, None])[..., 0]
        out[:, 3:6] = (RgbT @ Vg[:, 3:, None])[..., 0]
        bottom = (self._base_rotation(q)[:, 2:3] @ Rgb)[:, 0]  # row 2 of world <- gripper
        out[:, 6] = np.arctan2(bottom[:, 1], bottom[:, 2])
        out[:, 7] = -np.arcsin(np.minimum(np.maximum(bottom[:, 0], -1.0), 1.0))
        return out
