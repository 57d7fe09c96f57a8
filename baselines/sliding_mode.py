"""The paper's sliding-mode controller (eqs. 34-36) with the payload terms of eqs. 8-10, and its
realisation on an underactuated quadrotor (thrust-vector / geometric-attitude cascade + rotor
allocation with saturation).

Coordinates: Pinocchio's free-flyer coordinates of one vehicle (`dynamics/robot_model.py`), in the
agent's own odometry frame: q (9,) [position m, quaternion (x, y, z, w), joints rad], v (8,)
[base linear velocity, base angular velocity (both BASE axes), joint rates]; the generalized
force tau (8,) = [body-axes force at the base COM (N), body torque (N m), joint torques (N m)].
Pinocchio computes M, C (dM/dt = C + C^T), g, the gripper Jacobian J (LOCAL_WORLD_ALIGNED: the
gripper's twist in odometry axes) and its time variation.

Control law (eq. 34), for agent i:

    tau = D_hat a_r + C_hat v_r + G_hat - (K + delta) s
    D = M + J^T (c E^+) H_o E^-T J,            G = g + J^T (c E^+) G_o
    C = C_robot + J^T (c E^+) mu_o E^-T J + J^T (c E^+) H_o E^-T Jdot          (eqs. 8-10)
    delta = c/2 J^T E^+ (dH_o/dt - 2 mu_o) E^-T J                              (eq. 35)

with c E^+ of eq. 6 (Pi = I + sum_k c_k S(r_k) S(r_k)^T over all grasp points), E^-T = [[I, S(r)],
[0, I]] (so E^-T J v is the payload COM's twist), r_k the vector from the payload COM to gripper k
(odometry axes), H_o = diag(m I, J_o), G_o = [0, 0, m g, 0, 0, 0] about the COM, mu_o =
diag(0, S(omega) J_o). The payload's inertia J_o is not estimated by the paper; `PayloadModel`
takes it from the estimated mass spread over the grasp points (documented approximation).
Eq. 9's D is not symmetric (eq. 6's E^+ with Pi is not E^-1 for one grasp); it is used as printed.

Sliding variables (eq. 36), written per block so that the attitude error is geometric:

    translation (odometry axes): e_p = p - p_d,  s_p = (pdot - pdot_d) + Lambda_p e_p
    attitude (body axes): e_R = vee(R_d^T R - R^T R_d) / 2, e_w = w - R^T R_d w_d, s_R = e_w + Lambda_R e_R
    joints: e_eta = eta - eta_d, s_eta = (etadot - etadot_d) + Lambda_eta e_eta

v_r = v - s (in v's coordinates: the translational block rotated into base axes), and the
reference acceleration a_r = [R^T (p_dd - Lambda_p (pdot - pdot_d)) - w x R^T v_r,lin,
R^T R_d alpha_d - Lambda_R e_w, eta_dd - Lambda_eta (etadot - etadot_d)].
K = diag(k_pos D_ii (3), k_att D_ii (3), k_joint D_ii (2)): gains per unit of the diagonal of D.

Realisation (`ThrustCascade`, ALGORITHM-NOTES section 3): only tau in range(B) can be applied.
1. The translational rows of eq. 34, with the attitude block of eq. 36 taken at the present
   attitude and rate (no attitude feedback into the force), give the desired force
   F_d = R tau[:3] (odometry axes), including the arm coupling and the payload share.
2. Thrust T = F_d . R e3; desired body z axis b3_d = F_d / |F_d|; with the planned yaw this fixes
   R_d (Lee, Leok, McClamroch, CDC 2010).
3. The attitude rows of eq. 34 are evaluated again with R_d as the attitude target: the geometric
   attitude loop with the model's feed-forward (arm reaction, payload moment). The joint torques
   are those of step 1 (the arm is not asked to help turn the body: through D's coupling, the
   attitude references would saturate the joints, whose reaction exceeds the rotors' authority).
   With the team-consistent roll (below), R_d takes the force's pitch but the team's roll.
4. Yaw torque capped at `yaw_torque_limit` (a welded team yaws as one body and shares its yaw
   authority), rotor allocation A^-1 [T, M], then the yaw torque is reduced until the rotors fit in
   [0, max_thrust] if possible, then clipped (roll/pitch authority first).

Consistent roll (`roll_projection`). The grasp is rigid and the arm's joints turn about the body y
axis only, so a body cannot roll (about its arm axis x_k) without rolling the payload: body k's
roll is phi_k = theta . x_k, theta the payload's tilt (checked against the simulator in
tests/test_baseline_controller.py). Rolls the agents ask for independently - to make a tangential
force for a yaw swing, or from independent measurement noise - are in general not of that form;
the vehicles then fight through the payload with roll torques that cancel. Measured on
three_triangle, seed 3, paper noise: rotors at a limit on 75 % of the ticks, a growing roll/pitch
oscillation and a crash at 17 s; noise-free the PE swing saturated them too. Each agent therefore
sends the roll its force demand asks for (one scalar per step) and takes its row of the least-
squares feasible pattern phi = X^T (X X^T)^+ X phi_d (the grasp yaws are the known layout); the
pitch, free through the shoulder joint, stays its own. What the projection removes (a uniform
roll pattern) is a yaw moment the rolls cannot produce anyway; the team yaws on its rotors' yaw
torques.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin

from coop_aerial_env.sim.vehicle import GRAVITY, VehicleParams

try:  # the gufunc behind np.linalg.inv, without its per-call wrapper (the same LAPACK call and bits)
    from numpy.linalg import _umath_linalg as _umath_linalg
except ImportError:  # pragma: no cover - a numpy without it
    _umath_linalg = None

__all__ = ["SlidingModeGains", "PayloadModel", "ControlTarget", "SlidingModeController", "ThrustCascade",
           "allocate_rotors", "roll_projection"]


def _cross_list(a, b) -> list:
    """a x b for two 3-sequences of floats, as a list (np.cross is ~20x slower on single vectors;
    numpy's element-wise arithmetic on (3,) arrays gives the same floats)."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _clip(x, lo, hi):
    """np.clip of one float (NaN stays NaN), without numpy's per-call overhead."""
    return lo if x < lo else (hi if x > hi else x)


_EYE3 = np.eye(3)
_EYE3.flags.writeable = False
_EYE6 = np.eye(6)
_EYE6.flags.writeable = False
_UPPER8 = np.triu(np.ones((8, 8), dtype=bool))  # the upper triangle (with the diagonal) of an (8, 8) matrix
_UPPER8.flags.writeable = False


def _skew(a) -> np.ndarray:
    """`rotations.skew` of a 3-sequence of floats (the same entries)."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _inv(A: np.ndarray) -> np.ndarray:
    """np.linalg.inv of a float matrix that is never singular here (I + a positive semi-definite
    sum): the same LAPACK call (bit-identical), without np.linalg.inv's error-state wrapper, which
    costs more than the 3x3 inverse itself."""
    if _umath_linalg is None:
        return np.linalg.inv(A)
    return _umath_linalg.inv(A, signature="d->d")


@dataclasses.dataclass(frozen=True)
class SlidingModeGains:
    """Gains of eqs. 34-36 (SI units).

    lam_pos (1/s), k_pos (1/s per unit mass): translation; closed loop m s^2 + K s + K Lambda ->
    natural frequency sqrt(k_pos lam_pos) = 2.8 rad/s, damping 0.7.
    lam_att (1/s), k_att (1/s per unit inertia): attitude, ~12 rad/s (the inner loop of the
    cascade must be faster than the translation).
    lam_joint (1/s), k_joint (1/s per unit joint inertia): arm joints. The joints' total damping is
    (k_joint + lam_joint) D_jj (K s plus the D Lambda e_dot inside D a_r); with the grasp welded the
    arm's internal mode (shoulder against elbow) is far lighter than D_jj, and at 120 Hz a damping
    of (5 + 10) D_jj already limit-cycles noise-free on two_bar (measured); (2 + 8) D_jj does not.
    yaw_torque_limit: N m. max_tilt: rad, limit of the cascade's thrust direction.
    """

    lam_pos: float = 2.0
    k_pos: float = 4.0
    lam_att: float = 6.0
    k_att: float = 25.0
    lam_joint: float = 8.0
    k_joint: float = 2.0
    yaw_torque_limit: float = 0.1
    max_tilt: float = 0.5


@dataclasses.dataclass
class PayloadModel:
    """The estimated payload as agent i's controller uses it (odometry axes, SI units).

    mass: kg. r: (N, 3) vectors from the payload COM to every gripper, m. shares: (N,) c_k, sum 1.
    inertia: (3, 3) kg m^2 about the COM. index: i."""

    mass: float
    r: np.ndarray
    shares: np.ndarray
    inertia: np.ndarray
    index: int

    @classmethod
    def point_masses(cls, mass: float, r: np.ndarray, shares: np.ndarray, index: int) -> "PayloadModel":
        """J_o of the mass split equally over the grasp points about the COM (a documented
        approximation: the paper does not estimate J_o), plus a small floor for two points."""
        r = np.asarray(r, float)
        n = len(r)
        # = sum((mass / n) * (np.dot(rk, rk) * I - np.outer(rk, rk)) for rk in r) + 1e-4 I, the same
        # float operations (the sum from 0, term by term)
        dots = np.matmul(r[:, None, :], r[:, :, None])  # (N, 1, 1) np.dot(rk, rk), one BLAS dot each
        terms = (mass / n) * (dots * _EYE3 - r[:, :, None] * r[:, None, :])
        J = 0
        for term in terms:
            J = J + term
        J = J + 1e-4 * _EYE3
        return cls(float(mass), r, np.asarray(shares, float), J, int(index))


@dataclasses.dataclass
class ControlTarget:
    """Desired state for eq. 36, own odometry frame: position (3,) m, velocity (3,) m/s,
    acceleration (3,) m/s^2; rotation (3, 3) odometry <- desired base, angular_velocity (3,) and
    angular_acceleration (3,) rad/s, rad/s^2 in the desired body axes; joints, joint_rates,
    joint_accelerations (2,) rad, rad/s, rad/s^2."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    rotation: np.ndarray
    angular_velocity: np.ndarray
    angular_acceleration: np.ndarray
    joints: np.ndarray
    joint_rates: np.ndarray
    joint_accelerations: np.ndarray


@dataclasses.dataclass
class ModelTerms:
    """D (8, 8), C (8, 8), G (8,), delta (8, 8) of eqs. 8-10 and 35 at one state (Pinocchio
    coordinates), and the base rotation R (3, 3) odometry <- base."""

    D: np.ndarray
    C: np.ndarray
    G: np.ndarray
    delta: np.ndarray
    R: np.ndarray


def allocate_rotors(vehicle: VehicleParams, thrust: float, torque: np.ndarray,
                    allocation_inverse: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
    """Rotor thrusts (4,) N in [0, max_thrust] for [T, Mx, My, Mz] (N, N m, base axes), and
    whether the command saturated. The yaw torque is reduced first (toward 0) to fit the limits;
    what still does not fit is clipped. allocation_inverse: `vehicle.allocation_inverse` if the
    caller keeps it (the property inverts the (4, 4) allocation at every access)."""
    Ainv = vehicle.allocation_inverse if allocation_inverse is None else allocation_inverse
    base = Ainv @ np.array([thrust, torque[0], torque[1], 0.0])
    mz = float(torque[2])
    lo, hi = 0.0, vehicle.max_thrust
    if mz != 0.0:
        # largest scale s in [0, 1] with lo <= base + s mz col <= hi
        s = 1.0
        step = (mz * Ainv[:, 3]).tolist()
        rotors = base.tolist()
        for b, c in zip(rotors, step):
            if c > 0 and b + c > hi:
                s = min(s, max(0.0, (hi - b) / c))
            elif c < 0 and b + c < lo:
                s = min(s, max(0.0, (lo - b) / c))
        rotors = [b + s * c for b, c in zip(rotors, step)]
    else:
        rotors = base.tolist()
    saturated = any(r < lo - 1e-9 or r > hi + 1e-9 for r in rotors)
    return np.array([_clip(r, lo, hi) for r in rotors]), saturated


class SlidingModeController:
    """Eqs. 34-36 for one agent (module docstring).

    Args: urdf_path (the vehicle URDF), gains (`SlidingModeGains`).
    """

    def __init__(self, urdf_path: str, gains: SlidingModeGains | None = None):
        self._model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer())
        self._model.gravity = pin.Motion(np.array([0.0, 0.0, -GRAVITY]), np.zeros(3))
        self._data = self._model.createData()
        self._gid = self._model.getFrameId("gripper")
        self.gains = gains or SlidingModeGains()
        self._gain_of: tuple = (None, None)  # (ModelTerms, its gain_matrix) of the last call

    def model_terms(self, q: np.ndarray, v: np.ndarray, payload: PayloadModel | None) -> ModelTerms:
        """D, C, G, delta of eqs. 8-10/35 at (q, v); payload None = robot alone."""
        m, d = self._model, self._data
        pin.computeAllTerms(m, d, q, v)
        # M = np.triu(d.M) + np.triu(d.M, 1).T (Pinocchio fills the upper triangle), C-ordered, with
        # the same +0.0 added to every entry
        M = d.M.T + 0.0
        np.copyto(M, M.T, where=_UPPER8)
        C = pin.computeCoriolisMatrix(m, d, q, v).copy()
        G = np.array(d.g)
        quat4 = q[3:7]
        quat = quat4 / math.sqrt(quat4.dot(quat4))  # = q[3:7] / np.linalg.norm(q[3:7])
        R = pin.Quaternion(quat[3], quat[0], quat[1], quat[2]).toRotationMatrix()
        if payload is None or payload.mass <= 0.0:
            return ModelTerms(M, C, G, np.zeros((8, 8)), R)
        pin.updateFramePlacements(m, d)
        J = pin.getFrameJacobian(m, d, self._gid, pin.LOCAL_WORLD_ALIGNED)
        dJ = pin.getFrameJacobianTimeVariation(m, d, self._gid, pin.LOCAL_WORLD_ALIGNED)
        i, c = payload.index, payload.shares[payload.index]
        shares, inertia, mass = payload.shares, payload.inertia, payload.mass
        S = np.array([[[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]
                      for a in np.asarray(payload.r, float).tolist()])  # (N, 3, 3) S(r_k)
        # I + sum_k c_k S(r_k) S(r_k)^T: the products (c_k S_k) S_k^T stacked (one BLAS product
        # per k, as one by one), summed from 0 in order
        Pi = 0
        for P_k in (np.asarray(shares, float)[:, None, None] * S) @ S.transpose(0, 2, 1):
            Pi = Pi + P_k
        Pi = _EYE3 + Pi
        Pi_inv = _inv(Pi)
        cEp = np.zeros((6, 6))  # eq. 6
        cEp[:3, :3] = c * _EYE3
        cEp[:3, 3:] = -c * S[i] @ Pi_inv
        cEp[3:, 3:] = c * Pi_inv
        EmT = _EYE6.copy()
        EmT[:3, 3:] = S[i]
        H = np.zeros((6, 6))
        H[:3, :3] = mass * _EYE3
        H[3:, 3:] = inertia
        w = (J @ v)[3:]  # payload angular velocity = gripper's (rigid grasp), odometry axes
        Sw = _skew(w.tolist())
        SwJ = Sw @ inertia
        mu = np.zeros((6, 6))
        mu[3:, 3:] = SwJ
        Hdot = np.zeros((6, 6))
        Hdot[3:, 3:] = SwJ - inertia @ Sw
        Go = np.array([0.0, 0.0, mass * GRAVITY, 0.0, 0.0, 0.0])
        JEm = EmT @ J
        JTc = J.T @ cEp  # J^T (c E^+), shared by all four terms (the same products as written out)
        JTcH = JTc @ H
        D = M + JTcH @ JEm
        Cc = C + JTc @ mu @ JEm + JTcH @ EmT @ dJ
        Gg = G + JTc @ Go
        # (0.5 J^T) cE^+ as written = 0.5 (J^T cE^+) bit for bit: a power-of-two scaling commutes
        # with rounding (no subnormals here)
        delta = 0.5 * JTc @ (Hdot - 2.0 * mu) @ JEm
        return ModelTerms(D, Cc, Gg, delta, R)

    def reference(self, terms: ModelTerms, v: np.ndarray, p: np.ndarray, target: ControlTarget,
                  blocks: slice = slice(0, 8)) -> tuple[np.ndarray, np.ndarray]:
        """(v_r (8,), a_r (8,)) of eq. 36 in v's coordinates (module docstring)."""
        g = self.gains
        lam_pos, lam_att, lam_joint = g.lam_pos, g.lam_att, g.lam_joint
        R = terms.R
        pdot = (R @ v[:3]).tolist()
        # the element-wise parts in Python floats (the same IEEE operations as numpy's), the matrix
        # products with numpy (BLAS) as before
        px, py, pz, eta1, eta2 = p.tolist()
        vel = target.velocity.tolist()
        acc = target.acceleration.tolist()
        pos = target.position.tolist()
        e_p = (px - pos[0], py - pos[1], pz - pos[2])
        vr_lin_w = [vel[k] - lam_pos * e_p[k] for k in range(3)]
        ar_lin_w = [acc[k] - lam_pos * (pdot[k] - vel[k]) for k in range(3)]
        Rd = target.rotation
        RtRd = R.T @ Rd
        E = (Rd.T @ R - RtRd).tolist()
        e_R = (0.5 * E[2][1], 0.5 * E[0][2], 0.5 * E[1][0])  # vee(0.5 (Rd^T R - R^T Rd))
        w_d = (RtRd @ target.angular_velocity).tolist()
        w = v[3:6].tolist()
        al_d = (RtRd @ target.angular_acceleration).tolist()
        vr_ang = [w_d[k] - lam_att * e_R[k] for k in range(3)]
        ar_ang = [al_d[k] - lam_att * (w[k] - w_d[k]) for k in range(3)]
        eta_d, etad = target.joints.tolist(), target.joint_rates.tolist()
        etadd = target.joint_accelerations.tolist()
        v6, v7 = v[6:8].tolist()
        vr_j = [etad[0] - lam_joint * (eta1 - eta_d[0]), etad[1] - lam_joint * (eta2 - eta_d[1])]
        ar_j = [etadd[0] - lam_joint * (v6 - etad[0]), etadd[1] - lam_joint * (v7 - etad[1])]
        RT = R.T
        vr_lin = (RT @ np.array(vr_lin_w)).tolist()
        ar_lin_b = (RT @ np.array(ar_lin_w)).tolist()
        wxv = _cross_list(w, vr_lin)
        ar_lin = [ar_lin_b[k] - wxv[k] for k in range(3)]
        return np.array(vr_lin + vr_ang + vr_j), np.array(ar_lin + ar_ang + ar_j)

    def gain_matrix(self, terms: ModelTerms) -> np.ndarray:
        """K (8,) diagonal, per unit of D's diagonal (module docstring)."""
        g = self.gains
        k = np.array([g.k_pos] * 3 + [g.k_att] * 3 + [g.k_joint] * 2)
        return k * np.abs(np.diag(terms.D))

    def generalized_force(self, terms: ModelTerms, q: np.ndarray, v: np.ndarray, target: ControlTarget) -> np.ndarray:
        """Eq. 34: tau (8,) in Pinocchio coordinates. q (9,) Pinocchio (position, quaternion,
        joints), v (8,)."""
        p = np.concatenate([q[:3], q[7:9]])
        v_r, a_r = self.reference(terms, v, p, target)
        s = v - v_r
        if self._gain_of[0] is not terms:  # K depends on D only: once per ModelTerms (the same bits)
            self._gain_of = (terms, self.gain_matrix(terms))
        K = self._gain_of[1]
        return terms.D @ a_r + terms.C @ v_r + terms.G - K * s - terms.delta @ s


@dataclasses.dataclass
class CascadeOutput:
    """Result of one `ThrustCascade` step: rotors (4,) N, joint_torques (2,) N m, saturated (bool:
    the rotor command did not fit the limits), tau_desired (8,) the eq.-34 vector of step 1
    (Pinocchio coordinates), desired_rotation (3, 3) R_d, odometry <- desired base."""

    rotors: np.ndarray
    joint_torques: np.ndarray
    saturated: bool
    tau_desired: np.ndarray
    desired_rotation: np.ndarray


class ThrustCascade:
    """Eq. 34 realised by rotor thrusts and joint torques (module docstring, "Realisation")."""

    def __init__(self, controller: SlidingModeController, vehicle: VehicleParams):
        self.ctl, self.vehicle = controller, vehicle
        self._allocation_inverse = vehicle.allocation_inverse  # (4, 4), constant per vehicle

    def desired_rotation(self, force: np.ndarray, yaw: float, roll: float | None = None) -> np.ndarray:
        """R_d (3, 3) with body z along `force` (odometry axes, tilt limited to max_tilt) and the
        heading `yaw` (rad). With `roll` (rad) the body z axis keeps the force's pitch in the
        heading frame but takes this roll about the heading x axis (the team-consistent roll,
        module docstring "Consistent roll")."""
        f = np.asarray(force, float)
        if f[2] <= 1e-6:
            f = np.array([f[0], f[1], 1e-6])
        tilt = np.arctan2(np.hypot(f[0], f[1]), f[2])
        if tilt > self.ctl.gains.max_tilt:
            h = np.hypot(f[0], f[1])
            sin_t, cos_t = np.sin(self.ctl.gains.max_tilt), np.cos(self.ctl.gains.max_tilt)
            f = np.array([f[0] / h * sin_t, f[1] / h * sin_t, cos_t])
        c = (np.cos(yaw), np.sin(yaw), 0.0)
        if roll is None:
            b3 = (f / np.linalg.norm(f)).tolist()
        else:
            f0, f1, f2 = f.tolist()
            fx, fz = c[0] * f0 + c[1] * f1, f2  # the force in the heading frame's x-z plane
            pitch = np.arctan2(fx, fz)
            cr, sr = np.cos(roll), np.sin(roll)
            h = (np.sin(pitch) * cr, -sr, np.cos(pitch) * cr)  # heading frame
            b3 = [float(c[0] * h[0] - c[1] * h[1]), float(c[1] * h[0] + c[0] * h[1]), float(h[2])]
        b2 = np.array(_cross_list(b3, c))
        b2 = (b2 / np.linalg.norm(b2)).tolist()
        b1 = _cross_list(b2, b3)
        return np.array([[b1[0], b2[0], b3[0]], [b1[1], b2[1], b3[1]], [b1[2], b2[2], b3[2]]])

    @staticmethod
    def roll_of(force: np.ndarray, yaw: float) -> float:
        """The roll (rad) about the heading x axis that puts body z along `force` (odometry axes)."""
        f0, f1, f2 = np.asarray(force, float).tolist()
        s, c = np.sin(yaw), np.cos(yaw)
        fy = -s * f0 + c * f1
        fx = c * f0 + s * f1
        return float(np.arctan2(-fy, np.hypot(fx, max(f2, 1e-6))))

    def force_demand(self, terms: ModelTerms, q: np.ndarray, v: np.ndarray,
                     target: ControlTarget) -> tuple[np.ndarray, np.ndarray]:
        """Stage 1: (F_d (3,) N odometry axes, tau_lvl (8,)), the translational rows of eq. 34 with
        the attitude block of eq. 36 taken at the present attitude and rate (no attitude feedback
        into the force: the attitude loop is the inner one)."""
        tgt1 = ControlTarget(target.position, target.velocity, target.acceleration, terms.R,
                             np.array(v[3:6], float), np.zeros(3), target.joints, target.joint_rates,
                             target.joint_accelerations)
        tau_lvl = self.ctl.generalized_force(terms, q, v, tgt1)
        return terms.R @ tau_lvl[:3], tau_lvl

    def command(self, terms: ModelTerms, q: np.ndarray, v: np.ndarray, target: ControlTarget,
                yaw: float, roll: float | None = None,
                demand: tuple[np.ndarray, np.ndarray] | None = None) -> CascadeOutput:
        """One cascade step for the planned heading `yaw` (rad); `target` as for eq. 36 (its
        rotation is replaced by the present attitude in stage 1 and by R_d in stage 3). `roll`
        (rad): the team-consistent roll, or None for the roll of the force itself. `demand`: stage
        1's result (`force_demand`) if already computed for this step."""
        ctl = self.ctl
        R = terms.R
        F_d, tau_lvl = demand if demand is not None else self.force_demand(terms, q, v, target)
        Rd = self.desired_rotation(F_d, yaw, roll)
        tau = ctl.generalized_force(terms, q, v, ControlTarget(
            target.position, target.velocity, target.acceleration, Rd, target.angular_velocity,
            target.angular_acceleration, target.joints, target.joint_rates, target.joint_accelerations))
        thrust = float(F_d @ R[:, 2])
        torque = tau[3:6].copy()
        lim = ctl.gains.yaw_torque_limit
        torque[2] = _clip(torque[2], -lim, lim)
        rotors, sat = allocate_rotors(self.vehicle, thrust, torque, self._allocation_inverse)
        # joint torques from stage 1: through D's arm-body coupling, stage 2's attitude references
        # (-Lambda_R e_w, large while the body turns to R_d) would drive the arm, and the arm's
        # reaction on the base (up to 3 N m) exceeds the rotors' pitch authority (~2.1 N m)
        tj = self.vehicle.max_joint_torque
        joints = np.array([_clip(tau_lvl[6], -tj, tj), _clip(tau_lvl[7], -tj, tj)])
        return CascadeOutput(rotors, joints, sat, tau_lvl, Rd)


def roll_projection(grasp_yaws: np.ndarray) -> np.ndarray:
    """(N, N) P: the team's feasible body rolls closest (least squares) to the desired ones, phi = P phi_d.

    With a rigid grasp and pitch-only arm joints, vehicle k's body roll about its arm axis x_k is
    the payload's tilt theta (a small rotation vector, horizontal) projected on x_k: phi_k =
    theta . x_k. Feasible rolls are therefore phi = X^T theta with X = [x_1 ... x_N] (2, N) from the
    known grasp yaws (payload frame), and the closest to phi_d is X^T (X X^T)^+ X phi_d."""
    y = np.asarray(grasp_yaws, float)
    X = np.vstack([np.cos(y), np.sin(y)])
    return X.T @ np.linalg.pinv(X @ X.T) @ X
