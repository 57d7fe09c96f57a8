"""Batched rigid-body model of B aerial manipulators (free-flying base + revolute arm chain).

`BatchRobotModel` evaluates, for B states at once (every array carries a leading batch axis B, no
Python loop over B), the terms that `RobotModel` gets from Pinocchio one agent at a time: the
gripper's forward kinematics, its frame Jacobians and their time variation, the CRBA mass matrix,
Pinocchio's Coriolis matrix (`computeCoriolisMatrix`, the factorisation with dM/dt = C + C^T), the
generalized gravity and the momentum-observer terms. The chain (joint placements and axes, body
inertias, gripper frame placement, gravity) is read once from the Pinocchio model of the URDF that
`RobotModel` builds.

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
    terms                 BatchTerms     all of the above at (q, v) from one pass: mass_matrix,
                                         coriolis, gravity, momentum (p), beta, kinematics
    ====================  =============  ==========================================================

A row's results have the same bits whatever batch it is in (B = 1 or a row of B = 128): the
products over the batch are taken in blocks of at most 16 rows (`_product`).

Method. Pinocchio's algorithms are reimplemented in batched spatial algebra (`_SpatialModel`), with
every spatial quantity expressed in the base frame b at the current instant taken as an inertial
frame (M, C and g do not change under a constant change of inertial frame; the free flyer's
columns are then the identity). Spatial vectors are [linear; angular] at b's origin; a revolute
joint with axis u through p has the column S = [p x u; u]; body velocities V_k = V_parent +
S_k deta_k. Pinocchio's Coriolis matrix (rnea.hxx, CoriolisMatrixForward/BackwardStep) is, for a
chain,

    C[i, j] = S_i^T (Yc_k dS_j + Bc_k S_j),   k = the outer of the bodies of dofs i and j,

with dS_j = V_body(j) x S_j, Yc_k and Bc_k the sums over bodies >= k of the body inertias Y_n and of
B_n = 1/2 (V_n x* Y_n - Y_n V_n x + (Y_n V_n) xbar*) (Pinocchio's `Y.variation(V/2)` plus
`addForceCrossMatrix(Y V / 2)`); M[i, j] = S_i^T Yc_k S_j (CRBA); g_i = -S_i^T Yc_body(i) [gamma; 0]
with gamma = R^T g_world the gravity in base axes.

In these coordinates every term depends on the base pose only through gamma (g) and the base
placement (world-frame kinematics), and on the joint angles as a trigonometric polynomial of
degree <= 2 in each angle (each body rotation enters at most quadratically): with the features
phi(eta) = prod_j [1, cos eta_j, cos 2 eta_j, sin eta_j, sin 2 eta_j] (25 for two joints),

    M, J_b, J_local, R_b, p_b = phi @ A_static,   C, dJ_b, twist = (phi x v) @ A_velocity,
    g = (phi x gamma) @ A_gravity          (x: outer product; _b: base frame, rotated to world),

exactly. The constructor evaluates `_SpatialModel` on the 5 x 5 grid of joint angles (with unit v
and unit gamma), takes the coefficients A (the discrete Fourier transform on that grid: exact for
such polynomials, not a fit), and checks the expansion against `_SpatialModel` at random states
(ValueError if a model broke the assumption). Each call is then a few matrix products over the
whole batch (the tables are sparse: the velocity table keeps the ~115 of 275 features it uses).
The sign of the quaternion from `from_paper` is RobotModel's (w >= 0), its value from the half
angles (equal to RobotModel's Shepperd construction to rounding).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.sim.rotations import cross3

__all__ = ["BatchRobotModel", "BatchTerms", "GripperKinematics"]

_REVOLUTE_AXES = {
    "JointModelRX": (1.0, 0.0, 0.0),
    "JointModelRY": (0.0, 1.0, 0.0),
    "JointModelRZ": (0.0, 0.0, 1.0),
}


def _scatter_map(entries, n_in: int, n_out: int) -> np.ndarray:
    """(n_in, n_out) matrix L with (x @ L)[out] = sign * x[in] for each (out, in, sign): 0/+-1
    entries, at most one non-zero per column, so x @ L is exact (a signed copy of x's entries)."""
    L = np.zeros((n_in, n_out))
    for out, src, sign in entries:
        L[src, out] = sign
    L.setflags(write=False)
    return L


# S(a) (3, 3) row-major from a (3,), S(a) b = a x b: (flat entry, component of a, sign)
_SKEW3 = [(1, 2, -1.0), (2, 1, 1.0), (3, 2, 1.0), (5, 0, -1.0), (6, 1, -1.0), (7, 0, 1.0)]
_SKEW_MAP = _scatter_map(_SKEW3, 3, 9)


def _skew_block(row0: int, col0: int, src0: int, sign: float) -> list:
    """Entries of sign * S(x[src0:src0 + 3]) placed at (row0, col0) of a row-major 6 x 6 matrix."""
    return [((row0 + f // 3) * 6 + col0 + f % 3, src0 + s, sign * g) for f, s, g in _SKEW3]


# crm(V) = [[S(w), S(l)], [0, S(w)]] from V = [l; w]: the motion cross product V x .
_CRM_MAP = _scatter_map(_skew_block(0, 0, 3, 1.0) + _skew_block(0, 3, 0, 1.0) + _skew_block(3, 3, 3, 1.0), 6, 36)
# F(h) = [[0, -S(h_l)], [-S(h_l), -S(h_a)]] from h = [h_l; h_a], F(h) u = u x* h (force cross product)
_FBAR_MAP = _scatter_map(_skew_block(0, 3, 0, -1.0) + _skew_block(3, 0, 0, -1.0) + _skew_block(3, 3, 3, -1.0), 6, 36)

# from_paper's per-angle factors [cos a, cos a/2, sin a, sin a/2, 1] = cos(a * scale - shift)
_PAPER_SCALE = np.array([1.0, 0.5, 1.0, 0.5, 0.0])
_PAPER_SHIFT = np.array([0.0, 0.0, 0.5 * np.pi, 0.5 * np.pi, 0.0])
# the per-joint features [1, cos a, cos 2a, sin a, sin 2a] = cos(a * _PHI_SCALE - _PHI_SHIFT)
_PHI_SCALE = np.array([0.0, 1.0, 2.0, 1.0, 2.0])
_PHI_SHIFT = np.array([0.0, 0.0, 0.0, 0.5 * np.pi, 0.5 * np.pi])
_EXPANSION_TOL = 1e-11  # construction-time check of the expansion, scaled error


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


def _motion_cross(V: np.ndarray, U: np.ndarray) -> np.ndarray:
    """V x U (spatial motion cross product) of 6-vectors [lin; ang] over the last axis."""
    lin = cross3(V[..., 3:], U[..., :3]) + cross3(V[..., :3], U[..., 3:])
    return np.concatenate([lin, cross3(V[..., 3:], U[..., 3:])], axis=-1)


def _skew(a: np.ndarray) -> np.ndarray:
    """S(a) (..., 3, 3) of a (..., 3), exact (a signed copy of the entries)."""
    return (a.reshape(-1, 3) @ _SKEW_MAP).reshape(a.shape[:-1] + (3, 3))


def _spatial6(V: np.ndarray, L: np.ndarray) -> np.ndarray:
    """The 6x6 matrix (..., 6, 6) of the 6-vectors V (..., 6) under the scatter map L (6, 36)."""
    return (V.reshape(-1, 6) @ L).reshape(V.shape[:-1] + (6, 6))


_BLOCK = 16  # rows per matrix product of a batch (see _product)


def _product(F: np.ndarray, A: np.ndarray) -> np.ndarray:
    """F (B, n) @ A (n, m), row by row the same bits whatever B: blocks of at most _BLOCK rows
    (zero-padded), each one small single-threaded matrix-matrix product. (OpenBLAS gives a row
    the same result in any such product, but a large product split over threads, or the
    matrix-vector kernel numpy picks for a single row, may round it differently.)"""
    n = len(F)
    if n == 1:
        return (np.concatenate([F, F]) @ A)[:1]
    if n <= _BLOCK:
        return F @ A
    if n % _BLOCK:
        Fp = np.zeros((-(-n // _BLOCK) * _BLOCK, F.shape[1]))
        Fp[:n] = F
    else:
        Fp = F
    return (Fp.reshape(-1, _BLOCK, F.shape[1]) @ A).reshape(len(Fp), -1)[:n]


class _SpatialModel:
    """Pinocchio's algorithms (CRBA, computeCoriolisMatrix, generalized gravity, frame Jacobian
    and its time variation) for the free flyer + revolute chain, batched, in the base frame b.
    Used by `BatchRobotModel` to build its expansion (module docstring, Method).

    Args:
        model: the Pinocchio model (RobotModel's), free flyer + serial revolute chain.
        gripper_frame: the gripper frame's name.
        nv: size of v.
        urdf_path: the URDF's path, for error messages.
    """

    def __init__(self, model, gripper_frame: str, nv: int, urdf_path: str):
        if model.joints[1].shortname() != "JointModelFreeFlyer" or not model.jointPlacements[1].isIdentity():
            raise ValueError(f"urdf {urdf_path!r}: joint 1 must be a free flyer at the identity placement")
        self.nv = nv
        self.nb = model.njoints - 1  # bodies: the base, then one per revolute joint
        self._rot_c, self._rot_s, self._rot_1, self._offset, self._axis0 = [], [], [], [], []
        for k in range(2, model.njoints):
            joint, name = model.joints[k], model.joints[k].shortname()
            if model.parents[k] != k - 1:
                raise ValueError(f"urdf {urdf_path!r}: joint {model.names[k]!r} does not continue a serial chain")
            if name in _REVOLUTE_AXES:
                axis = np.array(_REVOLUTE_AXES[name])
            elif name == "JointModelRevoluteUnaligned":
                axis = np.array(joint.extract().axis, dtype=float)
            else:
                raise ValueError(f"urdf {urdf_path!r}: joint {model.names[k]!r} is {name}; only revolute joints are supported")
            # placement R0 Rq(t), Rq = cos t (I - a a^T) + sin t S(a) + a a^T (Rodrigues)
            R0, aa = np.array(model.jointPlacements[k].rotation), np.outer(axis, axis)
            self._rot_c.append(R0 @ (np.eye(3) - aa))
            self._rot_s.append(R0 @ _skew(axis))
            self._rot_1.append(R0 @ aa)
            self._offset.append(np.array(model.jointPlacements[k].translation))
            self._axis0.append(R0 @ axis)  # the axis in the parent body's axes
        inertias = [model.inertias[k] for k in range(1, self.nb + 1)]
        self._mass = np.array([I.mass for I in inertias])
        self._lever = np.array([np.array(I.lever) for I in inertias])
        self._inertia_c = np.array([np.array(I.inertia) for I in inertias])
        frame = model.frames[model.getFrameId(gripper_frame)]
        self._grip_body = frame.parentJoint - 1
        self._grip_R = np.array(frame.placement.rotation)
        self._grip_p = np.array(frame.placement.translation)
        body_of = np.array([0] * 6 + list(range(1, self.nb)))  # dof -> body
        self._grip_cols = body_of <= self._grip_body  # dofs that move the gripper
        # flat gather indices into Z (B, nb, nv, 2 nv + 1): M's upper triangle (symmetric), C,
        # g, each from the outer body k = max(body(i), body(j))
        w = 2 * nv + 1
        i, j = np.meshgrid(np.arange(nv), np.arange(nv), indexing="ij")
        k = np.maximum(body_of[i], body_of[j])
        lo, hi = np.minimum(i, j), np.maximum(i, j)
        self._idx_all = np.concatenate([
            (k * nv * w + lo * w + hi).ravel(),
            (k * nv * w + i * w + nv + j).ravel(),
            body_of * nv * w + np.arange(nv) * w + 2 * nv,
        ])

    def _chain(self, eta: np.ndarray) -> tuple[list, list, np.ndarray]:
        """(R: nb arrays (B, 3, 3) b <- body k, p: nb arrays (B, 3) body k's joint origin in b (m),
        S: (B, 6, nv) the dof columns in b, [lin; ang] at b's origin, base columns the identity)."""
        n = len(eta)
        R, p = [np.broadcast_to(np.eye(3), (n, 3, 3))], [np.zeros((n, 3))]
        S = np.zeros((n, 6, self.nv))
        S[:, :, :6] = np.eye(6)
        for k in range(1, self.nb):
            c, s = np.cos(eta[:, k - 1])[:, None, None], np.sin(eta[:, k - 1])[:, None, None]
            R_loc = c * self._rot_c[k - 1] + s * self._rot_s[k - 1] + self._rot_1[k - 1]
            Rp = R[k - 1]
            R.append(Rp @ R_loc)
            p.append(p[k - 1] + Rp @ self._offset[k - 1])
            u = Rp @ self._axis0[k - 1]
            S[:, :3, 5 + k] = cross3(p[k], u)
            S[:, 3:, 5 + k] = u
        return R, p, S

    def _inertias(self, R: list, p: list) -> np.ndarray:
        """(B, nb, 6, 6) body spatial inertias in b (motion [lin; ang] at b's origin -> momentum)."""
        Rb = np.stack(np.broadcast_arrays(*R), axis=1)  # (B, nb, 3, 3)
        pb = np.stack(np.broadcast_arrays(*p), axis=1)  # (B, nb, 3)
        c = pb + (Rb @ self._lever[:, :, None])[..., 0]  # centres of mass in b
        I_c = Rb @ self._inertia_c @ Rb.transpose(0, 1, 3, 2)
        mc = self._mass[:, None] * c
        Sc = _skew(mc)
        Y = np.empty(Rb.shape[:2] + (6, 6))
        Y[:, :, :3, :3] = self._mass[:, None, None] * np.eye(3)
        Y[:, :, :3, 3:] = -Sc
        Y[:, :, 3:, :3] = Sc
        Y[:, :, 3:, 3:] = I_c - mc[..., :, None] * c[..., None, :] + (mc * c).sum(-1)[..., None, None] * np.eye(3)
        return Y

    def terms(self, eta: np.ndarray, v: np.ndarray, gamma: np.ndarray) -> dict:
        """Every term at joint angles eta (B, nj), v (B, nv) and base-axes gravity gamma (B, 3), in
        the base frame b: M, C (B, nv, nv), g (B, nv); gripper position p (B, 3) and rotation R
        (B, 3, 3) in b; J, dJ (B, 6, nv) LOCAL_WORLD_ALIGNED in b axes; J_local (B, 6, nv);
        twist (B, 6) in gripper axes."""
        n, nv, nb = len(eta), self.nv, self.nb
        R, p, S = self._chain(eta)
        V = np.empty((n, nb, 6))  # body velocities
        V[:, 0] = v[:, :6]
        for k in range(1, nb):
            V[:, k] = V[:, k - 1] + S[:, :, 5 + k] * v[:, 5 + k, None]
        Y = self._inertias(R, p)
        # B_n = 1/2 (F(Y V) - P - P^T), P = Y crm(V) (crf(V) Y = -P^T); composites over bodies >= k
        P = Y @ _spatial6(V, _CRM_MAP)
        h = (Y @ V[..., None])[..., 0]
        Bn = 0.5 * (_spatial6(h, _FBAR_MAP) - P - P.transpose(0, 1, 3, 2))
        Yc = np.cumsum(Y[:, ::-1], axis=1)[:, ::-1]
        Bc = np.cumsum(Bn[:, ::-1], axis=1)[:, ::-1]
        # K = [S | dS | G6]: dS_j = V_body(j) x S_j, G6 = [gamma; 0]
        dS = np.empty((n, 6, nv))
        dS[:, :, :6] = _spatial6(V[:, 0], _CRM_MAP)
        for k in range(1, nb):
            dS[:, :, 5 + k] = _motion_cross(V[:, k], S[:, :, 5 + k])
        K = np.zeros((n, 1, 6, 2 * nv + 1))
        K[:, 0, :, :nv], K[:, 0, :, nv:2 * nv], K[:, 0, :3, 2 * nv] = S, dS, gamma
        X = Yc @ K
        X[..., nv:2 * nv] += Bc @ S[:, None]
        Z = S.transpose(0, 2, 1)[:, None] @ X  # (B, nb, nv, 2 nv + 1)
        out = Z.reshape(n, -1).take(self._idx_all, axis=1)
        # gripper: columns at the gripper point p (b axes) [l - p x w; w]; time variation
        # [dl - p x dw - v_g x w; dw], v_g the velocity of the gripper point
        kg, cols = self._grip_body, self._grip_cols
        Rg = R[kg] @ self._grip_R
        pg = p[kg] + R[kg] @ self._grip_p
        Sg, dSg = S[:, :, cols], dS[:, :, cols]
        vg = V[:, kg, :3] + cross3(V[:, kg, 3:], pg)
        J, dJ = np.zeros((n, 6, nv)), np.zeros((n, 6, nv))
        J[:, 3:, cols], dJ[:, 3:, cols] = Sg[:, 3:], dSg[:, 3:]
        wT, dwT = Sg[:, 3:].transpose(0, 2, 1), dSg[:, 3:].transpose(0, 2, 1)
        J[:, :3, cols] = Sg[:, :3] - cross3(pg[:, None, :], wT).transpose(0, 2, 1)
        dJ[:, :3, cols] = dSg[:, :3] - (cross3(pg[:, None, :], dwT) + cross3(vg[:, None, :], wT)).transpose(0, 2, 1)
        J_local = (Rg.transpose(0, 2, 1)[:, None] @ J.reshape(n, 2, 3, nv)).reshape(n, 6, nv)
        return {
            "M": out[:, :nv * nv].reshape(n, nv, nv),
            "C": out[:, nv * nv:2 * nv * nv].reshape(n, nv, nv),
            "g": -out[:, 2 * nv * nv:],
            "p": pg, "R": Rg, "J": J, "dJ": dJ, "J_local": J_local,
            "twist": (J_local @ v[:, :, None])[..., 0],
        }


@dataclasses.dataclass(frozen=True)
class BatchTerms:
    """Every term of B states from one pass (`BatchRobotModel.terms`); shapes and frames as the
    module docstring table.

    Attributes:
        mass_matrix: (B, 8, 8) M.  coriolis: (B, 8, 8) Pinocchio's C.  gravity: (B, 8) g.
        momentum: (B, 8) p = M v.  beta: (B, 8) C^T v - g.  kinematics: `GripperKinematics`.
    """

    mass_matrix: np.ndarray
    coriolis: np.ndarray
    gravity: np.ndarray
    momentum: np.ndarray
    beta: np.ndarray
    kinematics: GripperKinematics


# The tables' column blocks (row-major), see BatchRobotModel._expand
_NV = 8
_STATIC_BLOCKS = {"M": slice(0, 64), "PRJ": slice(64, 124), "JL": slice(124, 172), "PR": slice(172, 184)}
_U_BLOCKS = {"C": slice(0, 64), "DJ": slice(64, 112), "TW": slice(112, 118), "G": slice(118, 126), "P": slice(126, 134)}


@dataclasses.dataclass(frozen=True)
class _Plan:
    """The two table products that give some of the blocks: phi @ A_static (blocks `static`:
    name -> columns of the product) and (phi[:, phi_idx] * u[:, u_idx]) @ A_u (blocks `u`), u =
    [v, gamma]; `gamma`: whether the base rotation is needed for gamma."""

    A_static: np.ndarray | None
    static: dict
    phi_idx: np.ndarray
    u_idx: np.ndarray
    A_u: np.ndarray | None
    u: dict
    gamma: bool


class BatchRobotModel:
    """Pinocchio's model terms of B aerial manipulators at once (module docstring).

    Args:
        urdf_path: URDF to load; default the simulated vehicle (as `RobotModel`).
        gripper_frame: name of the URDF frame of the grasp point Sigma_e.

    Attributes:
        nq: 9, nv: 8 (sizes of one row of q and v).
        mass: total mass of one vehicle, kg.
        B: (8, 6) constant input map tau = B @ u (as `RobotModel.B`).
        gravity_world: (3,) gravity acceleration in the world frame, m/s^2 (the Pinocchio model's,
            (0, 0, -9.81) as `RobotModel` sets it).

    The URDF must give a free-flying base (identity joint placement) followed by a serial chain of
    revolute joints (RX, RY, RZ or unaligned), each the child of the previous one (for our vehicle:
    nq = 9, nv = 8, checked by `RobotModel`). Every method takes arrays with a leading batch axis B
    (B >= 1), keeps no state between calls, and gives a row the same bits whatever batch it is in.
    Each method evaluates only its own terms; `terms` gives everything from one pass (cheaper
    than `dynamics` and `kinematics` apart).
    """

    nq = 9
    nv = _NV

    def __init__(self, urdf_path: str | None = None, gripper_frame: str = "gripper"):
        ref = RobotModel(urdf_path, gripper_frame)  # loads and checks the model, sets gravity
        model = ref._model
        self.urdf_path, self.mass, self.B = ref.urdf_path, ref.mass, ref.B
        gravity = model.gravity
        if np.any(np.asarray(gravity.angular) != 0.0):
            raise ValueError(f"model gravity must be a pure linear acceleration, currently {gravity}")
        self.gravity_world = np.array(gravity.linear, dtype=float)
        spatial = _SpatialModel(model, gripper_frame, self.nv, self.urdf_path)
        self._nj = spatial.nb - 1
        self._quaternion_table()
        self._paper_tables()
        self._expand(spatial)
        self._check_expansion(spatial)

    # ------------------------------------------------------------------ constant tables
    def _quaternion_table(self) -> None:
        """[R (9, row-major) | gamma = R^T g_world (3)] = (q q^T).flat @ _A_quat + _c_quat for a
        quaternion q = (x, y, z, w) (R = world <- base: Eigen's formula, as Pinocchio)."""
        A = np.zeros((16, 12))
        x, y, z, w = range(4)
        terms = {  # R entry: [(coefficient, a, b)] on the products q_a q_b
            0: [(-2, y, y), (-2, z, z)], 1: [(2, x, y), (-2, z, w)], 2: [(2, x, z), (2, y, w)],
            3: [(2, x, y), (2, z, w)], 4: [(-2, x, x), (-2, z, z)], 5: [(2, y, z), (-2, x, w)],
            6: [(2, x, z), (-2, y, w)], 7: [(2, y, z), (2, x, w)], 8: [(-2, x, x), (-2, y, y)],
        }
        for e, lst in terms.items():
            for coef, a, b in lst:
                A[4 * a + b, e] += coef
        A[:, 9:] = A[:, :9].reshape(16, 3, 3).transpose(0, 2, 1) @ self.gravity_world  # gamma_j = g_i R_ij
        self._A_quat = A
        self._c_quat = np.concatenate([np.eye(3).ravel(), self.gravity_world])

    def _paper_tables(self) -> None:
        """Tables of `from_paper`: with the per-angle factors [cos a, cos a/2, sin a, sin a/2, 1]
        of (psi, theta, phi) and their products P (125, index 25 f_psi + 5 f_theta + f_phi),
        P @ _A_paper = [R^T (9) | W (9) | quaternion (4)]: R = Rz(psi) Ry(theta) Rx(phi) entries
        as rotations.euler_to_matrix forms them (one product or one difference of products),
        W the Euler-rate matrix (body rates = W d(phi, theta, psi)/dt), the quaternion of R from
        the half angles (sign not yet fixed)."""
        C, HC, S, HS, ONE = range(5)

        def at(psi, theta, phi):
            return 25 * psi + 5 * theta + phi

        A = np.zeros((125, 22))
        R = {  # (row, col): [(coefficient, psi, theta, phi factor)]
            (0, 0): [(1, C, C, ONE)], (0, 1): [(1, C, S, S), (-1, S, ONE, C)],
            (0, 2): [(1, C, S, C), (1, S, ONE, S)], (1, 0): [(1, S, C, ONE)],
            (1, 1): [(1, S, S, S), (1, C, ONE, C)], (1, 2): [(1, S, S, C), (-1, C, ONE, S)],
            (2, 0): [(-1, ONE, S, ONE)], (2, 1): [(1, ONE, C, S)], (2, 2): [(1, ONE, C, C)],
        }
        for (r, c), lst in R.items():
            for coef, a, b, d in lst:
                A[at(a, b, d), 3 * c + r] += coef  # R^T, row-major
        W = {(0, 0): [(1, ONE, ONE, ONE)], (0, 2): [(-1, ONE, S, ONE)], (1, 1): [(1, ONE, ONE, C)],
             (1, 2): [(1, ONE, C, S)], (2, 1): [(-1, ONE, ONE, S)], (2, 2): [(1, ONE, C, C)]}
        for (r, c), lst in W.items():
            for coef, a, b, d in lst:
                A[at(a, b, d), 9 + 3 * r + c] += coef
        quat = {  # q = qz(psi) qy(theta) qx(phi), half angles
            0: [(1, HC, HC, HS), (-1, HS, HS, HC)], 1: [(1, HC, HS, HC), (1, HS, HC, HS)],
            2: [(1, HS, HC, HC), (-1, HC, HS, HS)], 3: [(1, HC, HC, HC), (1, HS, HS, HS)],
        }
        for e, lst in quat.items():
            for coef, a, b, d in lst:
                A[at(a, b, d), 18 + e] += coef
        self._A_paper = A

    def _phi(self, eta: np.ndarray) -> np.ndarray:
        """(B, 5^nj) features prod_j [1, cos eta_j, cos 2 eta_j, sin eta_j, sin 2 eta_j] of the
        joint angles eta (B, nj), row-major over the joints (sin x as cos(x - pi/2))."""
        n = len(eta)
        f = np.cos(eta[:, :, None] * _PHI_SCALE - _PHI_SHIFT)
        phi = f[:, 0]
        for j in range(1, self._nj):
            phi = (phi[:, :, None] * f[:, j, None, :]).reshape(n, -1)
        return phi

    def _expand(self, spatial: _SpatialModel) -> None:
        """The coefficient tables (module docstring, Method) from `spatial` on the 5^nj grid of
        joint angles: one evaluation per grid point and unit v / unit gamma, then the grid's
        Fourier coefficients.

        Blocks (_STATIC_BLOCKS, _U_BLOCKS): phi (nf) @ A_static (nf, 184) = [M (64) | PRJ (3 x 20:
        per row i p_i, R[i, :], J[i, :], J[3 + i, :]) | J_local (48) | PR (3 x 4)];
        (phi x u) @ A_u (nf * 11, 134) = [C (64) | dJ (3 x 16, as J in PRJ) | twist (6) | g (8) |
        p (8)], u = [v (8), gamma (3)] (index 11 a + k); p, R, J, dJ in the base frame (J, dJ
        LOCAL_WORLD_ALIGNED in base axes). Each plan (`_plans`, one per method) keeps the blocks
        it needs and the features they use."""
        nj, nv = self._nj, self.nv
        grid = np.stack(np.meshgrid(*[2.0 * np.pi * np.arange(5) / 5] * nj, indexing="ij"), -1).reshape(-1, nj)
        G = len(grid)
        P = self._phi(grid)  # (G, nf), nf = G: the grid's Fourier matrix
        nf, nu = P.shape[1], nv + 3
        per = 1 + nu  # rows per grid point: v = gamma = 0, then unit v_k, then unit gamma_i
        units = np.concatenate([np.zeros((1, nu)), np.eye(nu)])
        t = spatial.terms(np.repeat(grid, per, axis=0), np.tile(units[:, :nv], (G, 1)), np.tile(units[:, nv:], (G, 1)))
        t = {k: x.reshape((G, per) + x.shape[1:]) for k, x in t.items()}
        s0, sv, sg = (slice(None), 0), (slice(None), slice(1, 1 + nv)), (slice(None), slice(1 + nv, None))
        # blocks rotated to world axes: per row i [p_i, R[i, :], J[i, :], J[3 + i, :]] and
        # [dJ[i, :], dJ[3 + i, :]]
        PR = np.concatenate([t["p"][s0][:, :, None], t["R"][s0]], axis=2)
        PRJ = np.concatenate([PR, t["J"][s0][:, :3], t["J"][s0][:, 3:]], axis=2)
        static = np.concatenate([t["M"][s0].reshape(G, -1), PRJ.reshape(G, -1), t["J_local"][s0].reshape(G, -1),
                                 PR.reshape(G, -1)], axis=1)
        dJ = np.concatenate([t["dJ"][sv][:, :, :3], t["dJ"][sv][:, :, 3:]], axis=3)
        velocity = np.concatenate([t["C"][sv].reshape(G, nv, -1), dJ.reshape(G, nv, -1), t["twist"][sv]], axis=2)

        def solve(values):  # the coefficients of values (G, ...); rounding noise below 1e-15 dropped
            A = np.linalg.solve(P, values.reshape(G, -1)).reshape((nf,) + values.shape[1:])
            A[np.abs(A) < 1e-15] = 0.0
            return A

        A_static = solve(static)
        sM, sG, sP = _STATIC_BLOCKS["M"], _U_BLOCKS["G"], _U_BLOCKS["P"]
        A_M = A_static[:, sM].reshape(nf, nv, nv)
        A_M = 0.5 * (A_M + A_M.transpose(0, 2, 1))  # M exactly symmetric
        A_static[:, sM] = A_M.reshape(nf, -1)
        A_u = np.zeros((nf, nu, sP.stop))
        A_u[:, :nv, :_U_BLOCKS["TW"].stop] = solve(velocity)
        A_u[:, nv:, sG] = solve(t["g"][sg])
        A_u[:, :nv, sP] = A_M.transpose(0, 2, 1)  # p_i = M_ij v_j
        A_u = A_u.reshape(nf * nu, -1)

        def plan(static_names, u_names) -> _Plan:  # the products for these blocks only
            cols_s = [np.arange(0)] + [np.arange(_STATIC_BLOCKS[b].start, _STATIC_BLOCKS[b].stop) for b in static_names]
            cols_u = [np.arange(0)] + [np.arange(_U_BLOCKS[b].start, _U_BLOCKS[b].stop) for b in u_names]
            cols_s, cols_u = np.concatenate(cols_s).astype(np.intp), np.concatenate(cols_u).astype(np.intp)
            Au = A_u[:, cols_u]
            used = np.flatnonzero(np.any(Au != 0.0, axis=1))
            offsets = np.cumsum([0] + [_STATIC_BLOCKS[b].stop - _STATIC_BLOCKS[b].start for b in static_names])
            offsets_u = np.cumsum([0] + [_U_BLOCKS[b].stop - _U_BLOCKS[b].start for b in u_names])
            return _Plan(
                A_static=np.ascontiguousarray(A_static[:, cols_s]) if static_names else None,
                static={b: slice(a, z) for b, a, z in zip(static_names, offsets, offsets[1:])},
                phi_idx=used // nu, u_idx=used % nu,
                A_u=np.ascontiguousarray(Au[used]) if u_names else None,
                u={b: slice(a, z) for b, a, z in zip(u_names, offsets_u, offsets_u[1:])},
                gamma=bool(np.any(used % nu >= nv)),
            )

        kin_static, kin_u = ("PRJ", "JL"), ("DJ", "TW")
        self._plans = {
            "terms": plan(("M",) + kin_static, ("C", "G", "P") + kin_u),
            "dynamics": plan(("M",), ("C", "G")),
            "observer": plan((), ("C", "G", "P")),
            "mass": plan(("M",), ()),
            "coriolis": plan((), ("C",)),
            "gravity": plan((), ("G",)),
            "kinematics": plan(kin_static, kin_u),
            "communicated": plan(("PR",), ("TW",)),
        }

    def _check_expansion(self, spatial: _SpatialModel) -> None:
        """Raise ValueError unless the expansion equals `spatial` at random states (scaled error
        below _EXPANSION_TOL): the model is not a degree-2 trigonometric polynomial otherwise."""
        rng = np.random.default_rng(0)
        n = 16
        eta = rng.uniform(-np.pi, np.pi, (n, self._nj))
        v = rng.uniform(-3.0, 3.0, (n, self.nv))
        ref = spatial.terms(eta, v, np.zeros((n, 3)))
        q = np.zeros((n, self.nq))
        q[:, 3:7] = rng.normal(size=(n, 4))
        q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
        q[:, 7:] = eta
        terms = self.terms(q, v)
        Rw = terms.kinematics.base_rotation
        ref["g"] = spatial.terms(eta, v, np.dot(self.gravity_world, Rw))["g"]
        kin = terms.kinematics
        RwT = Rw.transpose(0, 2, 1)
        mine = {"M": terms.mass_matrix, "C": terms.coriolis, "g": terms.gravity,
                "p": (RwT @ kin.position[:, :, None])[..., 0], "R": RwT @ kin.rotation,
                "J": (RwT[:, None] @ kin.jacobian.reshape(n, 2, 3, -1)).reshape(n, 6, -1),
                "dJ": (RwT[:, None] @ kin.jacobian_dot.reshape(n, 2, 3, -1)).reshape(n, 6, -1),
                "J_local": kin.jacobian_local, "twist": kin.twist_local}
        for key, value in mine.items():
            err = np.max(np.abs(value - ref[key]) / np.maximum(1.0, np.abs(ref[key])))
            if not err <= _EXPANSION_TOL:
                raise ValueError(
                    f"urdf {self.urdf_path!r}: {key} is not a trigonometric polynomial of degree <= 2 in the "
                    f"joint angles (expansion error {err:.3g}); BatchRobotModel does not support this model")

    # ------------------------------------------------------------------ terms
    def _check_qv(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        q = _rows(q, self.nq, "q")
        return q, _rows(v, self.nv, "v", len(q))

    def _evaluate(self, name: str, q: np.ndarray, v: np.ndarray | None) -> tuple[dict, np.ndarray | None]:
        """The blocks of plan `name` at checked q (B, 9), v (B, 8) (None: zeros): ({block name:
        (B, size) columns}, base rotation (B, 3, 3) world <- base or None if the plan needs none)."""
        plan, n = self._plans[name], len(q)
        phi = self._phi(q[:, 7:])
        out, Rw = {}, None
        if plan.gamma or plan.static.keys() & {"PR", "PRJ"} or "DJ" in plan.u:
            quat = q[:, 3:7]
            Rg = _product((quat[:, :, None] * quat[:, None, :]).reshape(n, 16), self._A_quat) + self._c_quat
            Rw = Rg[:, :9].reshape(n, 3, 3)
        if plan.A_static is not None:
            static = _product(phi, plan.A_static)
            out.update({b: static[:, sl] for b, sl in plan.static.items()})
        if plan.A_u is not None:
            if v is None:
                v = np.zeros((n, self.nv))
            u = np.concatenate([v, Rg[:, 9:]], axis=1) if plan.gamma else v  # [v, gamma (base axes)]
            U = _product(phi[:, plan.phi_idx] * u[:, plan.u_idx], plan.A_u)
            out.update({b: U[:, sl] for b, sl in plan.u.items()})
        return out, Rw

    def _kinematics(self, q: np.ndarray, blocks: dict, Rw: np.ndarray) -> GripperKinematics:
        """`GripperKinematics` from the kinematic blocks (base frame) and the base rotation."""
        n, nv = len(q), self.nv
        W = Rw @ blocks["PRJ"].reshape(n, 3, 20)  # [p | R_gb | J_lin | J_ang] to world axes
        dW = Rw @ blocks["DJ"].reshape(n, 3, 16)  # [dJ_lin | dJ_ang]
        return GripperKinematics(
            position=q[:, :3] + W[:, :, 0],
            rotation=W[:, :, 1:4],
            base_rotation=Rw,
            jacobian=W[:, :, 4:].reshape(n, 3, 2, nv).transpose(0, 2, 1, 3).reshape(n, 6, nv),
            jacobian_local=blocks["JL"].reshape(n, 6, nv),
            twist_local=blocks["TW"],
            jacobian_dot=dW.reshape(n, 3, 2, nv).transpose(0, 2, 1, 3).reshape(n, 6, nv),
        )

    def _beta(self, v: np.ndarray, blocks: dict) -> np.ndarray:
        return (v[:, None, :] @ blocks["C"].reshape(len(v), self.nv, self.nv))[:, 0] - blocks["G"]

    def terms(self, q, v) -> BatchTerms:
        """Every term at q (B, 9), v (B, 8) from one pass (see `BatchTerms`)."""
        q, v = self._check_qv(q, v)
        n, nv = len(q), self.nv
        blocks, Rw = self._evaluate("terms", q, v)
        return BatchTerms(blocks["M"].reshape(n, nv, nv), blocks["C"].reshape(n, nv, nv), blocks["G"],
                          blocks["P"], self._beta(v, blocks), self._kinematics(q, blocks, Rw))

    def dynamics(self, q, v) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M (B, 8, 8), C (B, 8, 8), g (B, 8)) at q (B, 9), v (B, 8): the mass matrix (pin.crba),
        Pinocchio's Coriolis matrix (computeCoriolisMatrix) and the generalized gravity
        (computeGeneralizedGravity), from one pass."""
        q, v = self._check_qv(q, v)
        n, nv = len(q), self.nv
        blocks, _ = self._evaluate("dynamics", q, v)
        return blocks["M"].reshape(n, nv, nv), blocks["C"].reshape(n, nv, nv), blocks["G"]

    def mass_matrix(self, q) -> np.ndarray:
        """(B, 8, 8) joint-space inertia matrix M(q) (pin.crba, full symmetric)."""
        q = _rows(q, self.nq, "q")
        return self._evaluate("mass", q, None)[0]["M"].reshape(len(q), self.nv, self.nv)

    def coriolis_matrix(self, q, v) -> np.ndarray:
        """(B, 8, 8) Pinocchio's Coriolis matrix C(q, v) (computeCoriolisMatrix): dM/dt = C + C^T."""
        q, v = self._check_qv(q, v)
        return self._evaluate("coriolis", q, v)[0]["C"].reshape(len(q), self.nv, self.nv)

    def gravity(self, q) -> np.ndarray:
        """(B, 8) generalized gravity g(q) (N, N m): the tau that holds each vehicle still."""
        q = _rows(q, self.nq, "q")
        return self._evaluate("gravity", q, None)[0]["G"]

    def nonlinear(self, q, v) -> np.ndarray:
        """(B, 8) bias forces C(q, v) v + g(q) (N, N m), = pin.nonLinearEffects."""
        q, v = self._check_qv(q, v)
        blocks, _ = self._evaluate("dynamics", q, v)
        return (blocks["C"].reshape(len(q), self.nv, self.nv) @ v[:, :, None])[..., 0] + blocks["G"]

    def observer_terms(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """The momentum observers' terms (paper eqs. 21-24): (p = M v (B, 8), N s / N m s;
        beta = C^T v - g (B, 8), N / N m), so that dp/dt = tau + tau_ext + beta."""
        q, v = self._check_qv(q, v)
        blocks, _ = self._evaluate("observer", q, v)
        return blocks["P"], self._beta(v, blocks)

    def kinematics(self, q, v) -> GripperKinematics:
        """Gripper pose, Jacobians (LOCAL_WORLD_ALIGNED and LOCAL), twist and Jacobian time
        variation at q (B, 9), v (B, 8); see `GripperKinematics`."""
        q, v = self._check_qv(q, v)
        blocks, Rw = self._evaluate("kinematics", q, v)
        return self._kinematics(q, blocks, Rw)

    # ------------------------------------------------------------------ paper form
    def from_paper(self, q_paper, qdot_paper) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio (q (B, 9), v (B, 8)) from the paper's form (= RobotModel.from_paper row by row,
        to rounding; the quaternion from the half angles, w >= 0).

        q_paper (B, 8) = [x, y, z (m), phi, theta, psi (ZYX Euler, rad), eta1, eta2 (rad)];
        qdot_paper (B, 8) = [world linear velocity (m/s), Euler rates (rad/s), joint rates (rad/s)].
        """
        qp = _rows(q_paper, 8, "q_paper")
        qdp = _rows(qdot_paper, 8, "qdot_paper", len(qp))
        n = len(qp)
        # factors [cos a, cos a/2, sin a, sin a/2, 1] of (psi, theta, phi), then their products
        f = np.cos(qp[:, 5:2:-1, None] * _PAPER_SCALE - _PAPER_SHIFT)
        P = ((f[:, 0, :, None] * f[:, 1, None, :]).reshape(n, 25, 1) * f[:, 2, None, :]).reshape(n, 125)
        T = _product(P, self._A_paper)  # [R^T | W | quaternion]
        q = np.empty((n, self.nq))
        q[:, :3], q[:, 7:] = qp[:, :3], qp[:, 6:]
        np.multiply(T[:, 18:], np.where(T[:, 21:22] >= 0, 1.0, -1.0), out=q[:, 3:7])  # w >= 0, as RobotModel
        v = np.empty((n, self.nv))
        v[:, :6] = (T[:, :18].reshape(n, 2, 3, 3) * qdp[:, :6].reshape(n, 2, 1, 3)).sum(3).reshape(n, 6)  # R^T v_w, W rates
        v[:, 6:] = qdp[:, 6:]
        return q, v

    def communicated(self, q_paper, qdot_paper) -> np.ndarray:
        """(B, 8) what each agent sends the others (= RobotModel.communicated): its gripper's linear
        (3, m/s) and angular (3, rad/s) velocity in gripper axes and the gripper's roll and pitch
        (ZYX, rad), from its paper-form state q_paper, qdot_paper (B, 8) (any frame, z vertical);
        the numbers `kinematics(*from_paper(q_paper, qdot_paper))` gives."""
        q, v = self.from_paper(q_paper, qdot_paper)
        n = len(q)
        blocks, Rw = self._evaluate("communicated", q, v)
        bottom = (Rw[:, 2:3] @ blocks["PR"].reshape(n, 3, 4))[:, 0, 1:]  # row 2 of world <- gripper
        out = np.empty((n, 8))
        out[:, :6] = blocks["TW"]
        out[:, 6] = np.arctan2(bottom[:, 1], bottom[:, 2])
        out[:, 7] = -np.arcsin(np.minimum(np.maximum(bottom[:, 0], -1.0), 1.0))
        return out
