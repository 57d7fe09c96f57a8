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
K = diag(k_pos I_ii (3), k_att I_ii (3), k_joint I_ii (2)): gains per unit of an inertia's diagonal,
`SlidingModeGains.gain_inertia`: "model" (the default, as published in Table 2, the leaderboard and
the mission check) I = D, the decentralised model with the estimated payload share of eq. 9;
"uniform_shares" I = D with every c_k = 1/N (the estimated mass and COM kept): the gains no longer
follow the estimated force shares; "robot" I = M, the robot alone (no payload terms). In every
setting the estimated payload enters the feed-forward D a_r + C v_r + G unchanged; only the
feedback gain K differs. Why the options exist (docs/saturation.md): with "model", the agent that
carries most of the payload (two_bar's follower, c = 0.75) gets the stiffest base-pitch loop (D_44
0.116 kg m^2 against 0.062 for the leader; 0.083 each with equal shares) exactly where its static
pitch load leaves the least rotor headroom; and D_44 counts the arm and the payload share as if
welded to the base, while the shoulder joint lets the base pitch under them (the base block's
articulated inertia, `articulated_diagonal`, is 0.0144): (k_att + lam_att) D_44 dt / 0.0144 = 2.1
at 120 Hz, past the discrete-time limit 2, the follower's pitch torque alternates tick to tick
(lag-1 autocorrelation -0.56) and its front rotors hit their 10 N limit on 24 % of its ticks.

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

Batches (issue 16). Every class takes `batch: int | None = None`: with `batch=B` each method
takes and returns arrays with a leading axis of B rows (B agents, of any teams), with None the
single-agent shapes written above; the single-agent form is batch 1 (one implementation of the
arithmetic). `allocate_rotors` and `ThrustCascade.roll_of` take either form. The model terms (M, C,
g, the gripper Jacobian J and dJ/dt, the base rotation R) come from
`coop_aerial_env.dynamics.batch_model.BatchRobotModel`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.batching import check_batch as _check_batch
from coop_aerial_env.dynamics.batch_model import BatchRobotModel
from coop_aerial_env.sim.rotations import cross3
from coop_aerial_env.sim.vehicle import GRAVITY, VehicleParams

__all__ = ["SlidingModeGains", "PayloadModel", "ControlTarget", "ModelTerms", "CascadeOutput", "SlidingModeController",
           "ThrustCascade", "allocate_rotors", "roll_projection"]

_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def _skew(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) S(a) with S(a) b = a x b, of (..., 3) vectors."""
    S = np.zeros(a.shape + (3,))
    S[..., 0, 1], S[..., 0, 2] = -a[..., 2], a[..., 1]
    S[..., 1, 0], S[..., 1, 2] = a[..., 2], -a[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -a[..., 1], a[..., 0]
    return S


_DIAG3 = np.arange(3)
GAIN_INERTIA = ("model", "uniform_shares", "robot")  # SlidingModeGains.gain_inertia (module docstring)


def _diag(A: np.ndarray) -> np.ndarray:
    """(B, n) diagonals of (B, n, n) matrices (a copy)."""
    return np.diagonal(A, axis1=1, axis2=2).copy()


def _share_pseudo_inverse(shares: np.ndarray, r: np.ndarray, index: np.ndarray, S_i: np.ndarray) -> np.ndarray:
    """(B, 6, 6) c_i E_i^+ of eq. 6 for shares (B, N), r (B, N, 3) m (payload COM -> gripper k,
    odometry axes), index (B,) the row's own grasp i and S_i = S(r_i) (B, 3, 3):
    [[c_i I, -c_i S(r_i) Pi^-1], [0, c_i Pi^-1]] with Pi = I + sum_k c_k S(r_k) S(r_k)^T."""
    B = len(shares)
    c = shares[np.arange(B), index]                       # (B,) own share c_i
    # Pi = I + sum_k c_k S(r_k) S(r_k)^T (eq. 6), with S(r) S(r)^T = |r|^2 I - r r^T
    cr = shares[:, :, None] * r
    Pi = -(cr.transpose(0, 2, 1) @ r)
    Pi[:, _DIAG3, _DIAG3] += (1.0 + np.sum(cr * r, axis=(1, 2)))[:, None]
    Pi_inv = _inv3(Pi)
    cc = c[:, None, None]
    cEp = np.zeros((B, 6, 6))
    cEp[:, :3, :3] = cc * _EYE3
    cEp[:, :3, 3:] = -cc * (S_i @ Pi_inv)
    cEp[:, 3:, 3:] = cc * Pi_inv
    return cEp


def _inv3(A: np.ndarray) -> np.ndarray:
    """(B, 3, 3) inverses of (B, 3, 3) non-singular matrices (here I + a positive semi-definite
    sum): the adjugate over the determinant, its columns the cross products of A's rows."""
    r0, r1, r2 = A[:, 0], A[:, 1], A[:, 2]
    c0, c1, c2 = cross3(r1, r2), cross3(r2, r0), cross3(r0, r1)
    det = np.sum(r0 * c0, axis=1)
    return np.stack([c0, c1, c2], axis=2) / det[:, None, None]


def _mv(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Stacked matrix-vector products: (..., m, n) @ (..., n) -> (..., m)."""
    return np.matmul(A, x[..., None])[..., 0]


def _with_axis(obj):
    """A dataclass of values with every field given a leading axis of one row (None stays None)."""
    return type(obj)(**{f.name: None if getattr(obj, f.name) is None else np.asarray(getattr(obj, f.name))[None]
                        for f in dataclasses.fields(obj)})


def _row(obj, b: int = 0):
    """Row b of a dataclass of batched arrays (None stays None)."""
    return type(obj)(**{f.name: None if getattr(obj, f.name) is None else getattr(obj, f.name)[b]
                        for f in dataclasses.fields(obj)})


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
    gain_inertia: the inertia K is per unit of (module docstring): "model" (D's diagonal with the
    estimated shares; the default, the published results' setting), "uniform_shares" (D's diagonal
    with c_k = 1/N) or "robot" (the robot-only M's diagonal); docs/saturation.md.
    """

    lam_pos: float = 2.0
    k_pos: float = 4.0
    lam_att: float = 6.0
    k_att: float = 25.0
    lam_joint: float = 8.0
    k_joint: float = 2.0
    yaw_torque_limit: float = 0.1
    max_tilt: float = 0.5
    gain_inertia: str = "model"

    def __post_init__(self):
        if self.gain_inertia not in GAIN_INERTIA:
            raise ValueError(f"gain_inertia must be one of {GAIN_INERTIA}, currently {self.gain_inertia!r}")


@dataclasses.dataclass
class PayloadModel:
    """The estimated payload as agent i's controller uses it (odometry axes, SI units), one agent
    or B rows (leading axis B on every field).

    mass: kg, float or (B,). r: (N, 3) or (B, N, 3) vectors from the payload COM to every
    gripper, m. shares: (N,) or (B, N) c_k, sum 1. inertia: (3, 3) or (B, 3, 3) kg m^2 about the
    COM. index: i, int or (B,) int."""

    mass: float | np.ndarray
    r: np.ndarray
    shares: np.ndarray
    inertia: np.ndarray
    index: int | np.ndarray

    @classmethod
    def point_masses(cls, mass, r, shares, index) -> "PayloadModel":
        """J_o of the mass split equally over the grasp points about the COM (a documented
        approximation: the paper does not estimate J_o), plus a small floor for two points:
        J_o = sum_k (m / N) (|r_k|^2 I - r_k r_k^T) + 1e-4 I. r (N, 3) for one agent (mass a
        float, index an int) or (B, N, 3) for B rows (mass (B,), index (B,))."""
        r = np.asarray(r, float)
        if r.ndim == 2:
            return _row(cls.point_masses(np.array([float(mass)]), r[None], np.asarray(shares, float)[None],
                                         np.array([int(index)])))
        if r.ndim != 3 or r.shape[2] != 3:
            raise ValueError(f"r must be shape (N, 3) or (B, N, 3), currently {r.shape}")
        mass = np.asarray(mass, float)
        n = r.shape[1]
        dots = np.sum(r * r, axis=2)  # (B, N) |r_k|^2
        terms = (dots[:, :, None, None] * _EYE3 - r[:, :, :, None] * r[:, :, None, :])
        J = (mass / n)[:, None, None] * terms.sum(axis=1) + 1e-4 * _EYE3
        return cls(mass, r, np.asarray(shares, float), J, np.asarray(index, dtype=np.intp))


@dataclasses.dataclass
class ControlTarget:
    """Desired state for eq. 36, own odometry frame (one agent; with a leading axis B on every
    field for B rows): position (3,) m, velocity (3,) m/s, acceleration (3,) m/s^2; rotation
    (3, 3) odometry <- desired base, angular_velocity (3,) and angular_acceleration (3,) rad/s,
    rad/s^2 in the desired body axes; joints, joint_rates, joint_accelerations (2,) rad, rad/s,
    rad/s^2."""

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
    coordinates), and the base rotation R (3, 3) odometry <- base; with a leading axis B for B rows.
    gain_inertia (8,): the inertias (kg, kg m^2) the gains K are per unit of, when they are not
    D's diagonal (`SlidingModeGains.gain_inertia` other than "model"); None: D's diagonal."""

    D: np.ndarray
    C: np.ndarray
    G: np.ndarray
    delta: np.ndarray
    R: np.ndarray
    gain_inertia: np.ndarray | None = None


def allocate_rotors(vehicle: VehicleParams, thrust, torque, allocation_inverse: np.ndarray | None = None):
    """Rotor thrusts (4,) N in [0, max_thrust] for [T, Mx, My, Mz] (N, N m, base axes), and
    whether the command saturated; thrust (B,) and torque (B, 3) give (rotors (B, 4), saturated
    (B,) bool). The yaw torque is reduced first (toward 0) to fit the limits: the largest s in
    [0, 1] with 0 <= A^-1 [T, Mx, My, 0] + s Mz A^-1 e4 <= max_thrust per rotor; what still does
    not fit is clipped. allocation_inverse: `vehicle.allocation_inverse` if the caller keeps it (the
    property inverts the (4, 4) allocation at every access)."""
    Ainv = vehicle.allocation_inverse if allocation_inverse is None else allocation_inverse
    if np.ndim(thrust) == 0:
        rotors, sat = allocate_rotors(vehicle, np.array([float(thrust)]), np.asarray(torque, float)[None], Ainv)
        return rotors[0], bool(sat[0])
    thrust, torque = np.asarray(thrust, float), np.asarray(torque, float)
    wrench = np.zeros((len(thrust), 4))
    wrench[:, 0], wrench[:, 1:3] = thrust, torque[:, :2]
    base = wrench @ Ainv.T
    step = torque[:, 2:3] * Ainv[:, 3]  # (B, 4): Mz's column
    lo, hi = 0.0, vehicle.max_thrust
    over, under = (step > 0) & (base + step > hi), (step < 0) & (base + step < lo)
    scale = np.ones_like(base)
    np.divide(hi - base, step, out=scale, where=over)
    np.divide(lo - base, step, out=scale, where=under)
    s = np.minimum(np.maximum(scale, 0.0).min(axis=1), 1.0)
    rotors = base + s[:, None] * step
    saturated = np.any((rotors < lo - 1e-9) | (rotors > hi + 1e-9), axis=1)
    return np.minimum(np.maximum(rotors, lo), hi), saturated  # = np.clip (NaN kept)


class SlidingModeController:
    """Eqs. 34-36 (module docstring) for one agent (`batch=None`) or B rows (`batch=B`).

    Args: urdf_path (the vehicle URDF), gains (`SlidingModeGains`), batch.
    Attribute `model`: the `BatchRobotModel` of the URDF (its terms feed `model_terms`).
    """

    def __init__(self, urdf_path: str, gains: SlidingModeGains | None = None, batch: int | None = None):
        self.batch = _check_batch(batch)
        self.gains = gains or SlidingModeGains()
        self.model = BatchRobotModel(str(urdf_path))
        g = self.gains
        self._k_unit = np.array([g.k_pos] * 3 + [g.k_att] * 3 + [g.k_joint] * 2)

    # ------------------------------------------------------------ public (single agent or B rows)
    def model_terms(self, q: np.ndarray, v: np.ndarray, payload: PayloadModel | None, kinematics=None) -> ModelTerms:
        """D, C, G, delta of eqs. 8-10/35 at (q (9,), v (8,)), or (B, 9), (B, 8); payload None =
        robot alone (a row with mass <= 0 too). kinematics: `BatchRobotModel.kinematics(q, v)` if
        the caller has it (batched only)."""
        if self.batch is None:
            q, v = np.asarray(q, float)[None], np.asarray(v, float)[None]
            return _row(self._model_terms(q, v, None if payload is None else _with_axis(payload), None))
        return self._model_terms(*self._rows(q, v), payload, kinematics)

    def reference(self, terms: ModelTerms, v: np.ndarray, p: np.ndarray,
                  target: ControlTarget) -> tuple[np.ndarray, np.ndarray]:
        """(v_r, a_r) of eq. 36 in v's coordinates (module docstring): (8,) each, or (B, 8); p the
        position and joints [x, y, z, eta1, eta2] (5,) or (B, 5)."""
        if self.batch is None:
            v_r, a_r = self._reference(_with_axis(terms), np.asarray(v, float)[None], np.asarray(p, float)[None],
                                       _with_axis(target))
            return v_r[0], a_r[0]
        return self._reference(terms, v, p, target)

    def gain_matrix(self, terms: ModelTerms) -> np.ndarray:
        """K (8,) or (B, 8) diagonal, per unit of D's diagonal (`gains.gain_inertia` "model") or of
        `terms.gain_inertia` (the other settings, computed by `model_terms`; module docstring)."""
        if self.gains.gain_inertia != "model":
            if terms.gain_inertia is None:
                raise ValueError(f"gain_inertia={self.gains.gain_inertia!r} needs ModelTerms.gain_inertia (from "
                                 "this controller's model_terms), currently None")
            return self._k_unit * np.abs(terms.gain_inertia)
        return self._k_unit * np.abs(np.diagonal(terms.D, axis1=-2, axis2=-1))

    def generalized_force(self, terms: ModelTerms, q: np.ndarray, v: np.ndarray, target: ControlTarget) -> np.ndarray:
        """Eq. 34: tau (8,) or (B, 8) in Pinocchio coordinates. q (9,) Pinocchio (position,
        quaternion, joints), v (8,); or (B, 9), (B, 8)."""
        if self.batch is None:
            q, v = np.asarray(q, float)[None], np.asarray(v, float)[None]
            return self._generalized_force(_with_axis(terms), q, v, _with_axis(target))[0]
        return self._generalized_force(terms, q, v, target)

    # ------------------------------------------------------------ the arithmetic, (B, ...) arrays
    def _rows(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        q, v = np.asarray(q, float), np.asarray(v, float)
        if q.ndim != 2 or q.shape[1] != 9 or v.shape != (len(q), 8):
            raise ValueError(f"q, v must be shapes (B, 9), (B, 8), currently {q.shape}, {v.shape}")
        return q, v

    def _model_terms(self, q, v, payload, kin) -> ModelTerms:
        M, C, G = self.model.dynamics(q, v)
        if kin is None:
            kin = self.model.kinematics(q, v)
        R = kin.base_rotation
        B = len(q)
        mode = self.gains.gain_inertia
        if payload is None:
            return ModelTerms(M, C, G, np.zeros((B, 8, 8)), R, None if mode == "model" else _diag(M))
        mass = np.asarray(payload.mass, float)
        r, shares, inertia = payload.r, payload.shares, payload.inertia
        rows = np.arange(B)
        S_i = _skew(r[rows, payload.index])                   # (B, 3, 3) S(r_i)
        cEp = _share_pseudo_inverse(shares, r, payload.index, S_i)  # c E^+ of eq. 6
        EmT = np.zeros((B, 6, 6))                             # E^-T = [[I, S(r_i)], [0, I]]
        EmT[:, :3, :3] = EmT[:, 3:, 3:] = _EYE3
        EmT[:, :3, 3:] = S_i
        H = np.zeros((B, 6, 6))                               # H_o = diag(m I, J_o)
        H[:, :3, :3] = mass[:, None, None] * _EYE3
        H[:, 3:, 3:] = inertia
        J, dJ = kin.jacobian, kin.jacobian_dot               # LOCAL_WORLD_ALIGNED (B, 6, 8)
        Ja = J[:, 3:]
        w = _mv(Ja, v)                                        # payload angular velocity = gripper's (rigid grasp)
        Sw = _skew(w)
        SwJ = Sw @ inertia
        # mu_o = diag(0, S(w) J_o), dH_o/dt = diag(0, S(w) J_o - J_o S(w)), G_o = [0, 0, m g, 0, 0, 0]:
        # only their lower-right blocks (and G_o's z entry) enter the products below, and the
        # lower rows of E^-T J are J's angular rows
        JEm = EmT @ J
        JTc = J.transpose(0, 2, 1) @ cEp                      # J^T (c E^+), shared by the four terms
        JTc_ang = JTc[:, :, 3:]                               # its columns that meet mu_o, dH_o/dt
        JTcH = JTc @ H
        D = M + JTcH @ JEm                                    # eq. 9
        Cc = C + (JTc_ang @ SwJ) @ Ja + JTcH @ EmT @ dJ       # eq. 8: J^T cE+ mu_o E^-T J + J^T cE+ H_o E^-T dJ
        Gg = G + JTc[:, :, 2] * (mass * GRAVITY)[:, None]     # eq. 10: J^T cE+ G_o
        delta = 0.5 * (JTc_ang @ ((SwJ - inertia @ Sw) - 2.0 * SwJ)) @ Ja  # eq. 35
        active = mass > 0.0
        a3 = active[:, None, None]
        if not active.all():                                  # rows without a payload: the robot alone
            D, Cc, Gg = np.where(a3, D, M), np.where(a3, Cc, C), np.where(active[:, None], Gg, G)
            delta = np.where(a3, delta, 0.0)
        gain_inertia = None
        if mode == "robot":
            gain_inertia = _diag(M)
        elif mode == "uniform_shares":  # D of eq. 9 with c_k = 1/N: the gains do not follow the estimated shares
            n = shares.shape[1]
            cEp_u = _share_pseudo_inverse(np.full_like(shares, 1.0 / n), r, payload.index, S_i)
            D_u = M + (J.transpose(0, 2, 1) @ cEp_u @ H) @ JEm
            gain_inertia = _diag(np.where(a3, D_u, M))
        return ModelTerms(D, Cc, Gg, delta, R, gain_inertia)

    def _reference(self, terms: ModelTerms, v, p, target: ControlTarget) -> tuple[np.ndarray, np.ndarray]:
        g = self.gains
        R = terms.R
        RT = R.transpose(0, 2, 1)
        pdot = _mv(R, v[:, :3])                               # odometry-axes base velocity
        e_p = p[:, :3] - target.position
        vr_lin_w = target.velocity - g.lam_pos * e_p
        ar_lin_w = target.acceleration - g.lam_pos * (pdot - target.velocity)
        RtRd = RT @ target.rotation
        E = RtRd.transpose(0, 2, 1) - RtRd                    # R_d^T R - R^T R_d
        e_R = 0.5 * np.stack([E[:, 2, 1], E[:, 0, 2], E[:, 1, 0]], axis=1)
        w_d = _mv(RtRd, target.angular_velocity)
        al_d = _mv(RtRd, target.angular_acceleration)
        w = v[:, 3:6]
        vr_ang = w_d - g.lam_att * e_R
        ar_ang = al_d - g.lam_att * (w - w_d)
        vr_j = target.joint_rates - g.lam_joint * (p[:, 3:5] - target.joints)
        ar_j = target.joint_accelerations - g.lam_joint * (v[:, 6:8] - target.joint_rates)
        vr_lin = _mv(RT, vr_lin_w)
        ar_lin = _mv(RT, ar_lin_w) - cross3(w, vr_lin)
        return np.concatenate([vr_lin, vr_ang, vr_j], axis=1), np.concatenate([ar_lin, ar_ang, ar_j], axis=1)

    def _generalized_force(self, terms: ModelTerms, q, v, target: ControlTarget) -> np.ndarray:
        p = np.concatenate([q[:, :3], q[:, 7:9]], axis=1)
        v_r, a_r = self._reference(terms, v, p, target)
        s = v - v_r
        K = self.gain_matrix(terms)
        return _mv(terms.D, a_r) + _mv(terms.C, v_r) + terms.G - K * s - _mv(terms.delta, s)


@dataclasses.dataclass
class CascadeOutput:
    """Result of one `ThrustCascade` step (one agent; a leading axis B on every field for B rows):
    rotors (4,) N, joint_torques (2,) N m, saturated (bool: the rotor command did not fit the
    limits), tau_desired (8,) the eq.-34 vector of step 1 (Pinocchio coordinates),
    desired_rotation (3, 3) R_d, odometry <- desired base."""

    rotors: np.ndarray
    joint_torques: np.ndarray
    saturated: bool | np.ndarray
    tau_desired: np.ndarray
    desired_rotation: np.ndarray


class ThrustCascade:
    """Eq. 34 realised by rotor thrusts and joint torques (module docstring, "Realisation"), for
    the controller's rows (its `batch`)."""

    def __init__(self, controller: SlidingModeController, vehicle: VehicleParams):
        self.ctl, self.vehicle = controller, vehicle
        self.batch = controller.batch
        self._allocation_inverse = vehicle.allocation_inverse  # (4, 4), constant per vehicle

    def desired_rotation(self, force: np.ndarray, yaw, roll=None) -> np.ndarray:
        """R_d (3, 3) with body z along `force` (odometry axes, tilt limited to max_tilt) and the
        heading `yaw` (rad). With `roll` (rad) the body z axis keeps the force's pitch in the
        heading frame but takes this roll about the heading x axis (the team-consistent roll,
        module docstring "Consistent roll"). Batched: force (B, 3), yaw (B,), roll (B,) or None ->
        (B, 3, 3)."""
        if self.batch is None:
            return self._desired_rotation(np.asarray(force, float)[None], np.array([float(yaw)]),
                                          None if roll is None else np.array([float(roll)]))[0]
        return self._desired_rotation(np.asarray(force, float), np.asarray(yaw, float),
                                      None if roll is None else np.asarray(roll, float))

    @staticmethod
    def roll_of(force: np.ndarray, yaw):
        """The roll (rad) about the heading x axis that puts body z along `force` (odometry axes):
        force (3,) and yaw float -> float, or (B, 3), (B,) -> (B,)."""
        f = np.asarray(force, float)
        s, c = np.sin(yaw), np.cos(yaw)
        f0, f1, f2 = f[..., 0], f[..., 1], f[..., 2]
        fy = -s * f0 + c * f1
        fx = c * f0 + s * f1
        roll = np.arctan2(-fy, np.hypot(fx, np.maximum(f2, 1e-6)))
        return float(roll) if f.ndim == 1 else roll

    def force_demand(self, terms: ModelTerms, q: np.ndarray, v: np.ndarray,
                     target: ControlTarget) -> tuple[np.ndarray, np.ndarray]:
        """Stage 1: (F_d (3,) N odometry axes, tau_lvl (8,)), or (B, 3), (B, 8): the translational
        rows of eq. 34 with the attitude block of eq. 36 taken at the present attitude and rate (no
        attitude feedback into the force: the attitude loop is the inner one)."""
        if self.batch is None:
            F, tau = self._force_demand(_with_axis(terms), np.asarray(q, float)[None], np.asarray(v, float)[None],
                                        _with_axis(target))
            return F[0], tau[0]
        return self._force_demand(terms, q, v, target)

    def command(self, terms: ModelTerms, q: np.ndarray, v: np.ndarray, target: ControlTarget, yaw,
                roll=None, demand: tuple[np.ndarray, np.ndarray] | None = None) -> CascadeOutput:
        """One cascade step for the planned heading `yaw` (rad); `target` as for eq. 36 (its
        rotation is replaced by the present attitude in stage 1 and by R_d in stage 3). `roll`
        (rad): the team-consistent roll, or None for the roll of the force itself. `demand`: stage
        1's result (`force_demand`) if already computed for this step. Batched: yaw (B,), roll (B,)
        or None."""
        if self.batch is None:
            demand = None if demand is None else (np.asarray(demand[0])[None], np.asarray(demand[1])[None])
            out = self._command(_with_axis(terms), np.asarray(q, float)[None], np.asarray(v, float)[None],
                                _with_axis(target), np.array([float(yaw)]),
                                None if roll is None else np.array([float(roll)]), demand)
            out = _row(out)
            out.saturated = bool(out.saturated)
            return out
        return self._command(terms, q, v, target, np.asarray(yaw, float),
                             None if roll is None else np.asarray(roll, float), demand)

    # ------------------------------------------------------------ the arithmetic, (B, ...) arrays
    def _desired_rotation(self, force, yaw, roll) -> np.ndarray:
        max_tilt = self.ctl.gains.max_tilt
        f = force.copy()
        f[:, 2] = np.where(f[:, 2] <= 1e-6, 1e-6, f[:, 2])
        h = np.hypot(f[:, 0], f[:, 1])
        over = np.arctan2(h, f[:, 2]) > max_tilt
        if over.any():  # the tilt limit: keep the force's horizontal direction
            sin_t, cos_t = np.sin(max_tilt), np.cos(max_tilt)
            ho = h[over]
            f[over] = np.stack([f[over, 0] / ho * sin_t, f[over, 1] / ho * sin_t, np.full(len(ho), cos_t)], axis=1)
        c = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)  # the heading's x axis
        if roll is None:
            b3 = f / np.linalg.norm(f, axis=1)[:, None]
        else:
            fx, fz = c[:, 0] * f[:, 0] + c[:, 1] * f[:, 1], f[:, 2]  # the force in the heading frame's x-z plane
            pitch = np.arctan2(fx, fz)
            cr, sr = np.cos(roll), np.sin(roll)
            h0, h1, h2 = np.sin(pitch) * cr, -sr, np.cos(pitch) * cr  # heading frame
            b3 = np.stack([c[:, 0] * h0 - c[:, 1] * h1, c[:, 1] * h0 + c[:, 0] * h1, h2], axis=1)
        b2 = cross3(b3, c)
        b2 = b2 / np.linalg.norm(b2, axis=1)[:, None]
        b1 = cross3(b2, b3)
        return np.stack([b1, b2, b3], axis=2)

    def _force_demand(self, terms, q, v, target):
        B = len(q)
        tgt1 = dataclasses.replace(target, rotation=terms.R, angular_velocity=v[:, 3:6],
                                   angular_acceleration=np.zeros((B, 3)))
        tau_lvl = self.ctl._generalized_force(terms, q, v, tgt1)
        return _mv(terms.R, tau_lvl[:, :3]), tau_lvl

    def _command(self, terms, q, v, target, yaw, roll, demand) -> CascadeOutput:
        ctl, veh = self.ctl, self.vehicle
        F_d, tau_lvl = demand if demand is not None else self._force_demand(terms, q, v, target)
        Rd = self._desired_rotation(F_d, yaw, roll)
        tau = ctl._generalized_force(terms, q, v, dataclasses.replace(target, rotation=Rd))
        thrust = np.sum(F_d * terms.R[:, :, 2], axis=1)  # F_d . R e3
        torque = tau[:, 3:6].copy()
        lim = ctl.gains.yaw_torque_limit
        torque[:, 2] = np.minimum(np.maximum(torque[:, 2], -lim), lim)
        rotors, sat = allocate_rotors(veh, thrust, torque, self._allocation_inverse)
        # joint torques from stage 1: through D's arm-body coupling, stage 2's attitude references
        # (-Lambda_R e_w, large while the body turns to R_d) would drive the arm, and the arm's
        # reaction on the base (up to 3 N m) exceeds the rotors' pitch authority (~2.1 N m)
        tj = veh.max_joint_torque
        joints = np.minimum(np.maximum(tau_lvl[:, 6:8], -tj), tj)
        return CascadeOutput(rotors, joints, sat, tau_lvl, Rd)


def articulated_diagonal(D: np.ndarray) -> np.ndarray:
    """The diagonal (8,) or (B, 8) of D (8, 8) or (B, 8, 8) with its base block (rows 0-5) replaced
    by the articulated inertia, the Schur complement of the joint block, D_bb - D_bj D_jj^-1 D_jb:
    each base coordinate's inertia when the arm's joints are free (they have their own actuators),
    so what the rotors move. The joint entries stay D_jj. Units as D's (kg, kg m^2). For the base
    pitch (the joints' axis) it removes the arm and the payload share, which the shoulder decouples
    from the base; for x, y, roll and yaw it removes nearly nothing. A diagnostic (docs/saturation.md):
    no gain setting uses it."""
    D = np.asarray(D, float)
    if D.ndim == 2:
        return articulated_diagonal(D[None])[0]
    if D.ndim != 3 or D.shape[1:] != (8, 8):
        raise ValueError(f"D must be shape (8, 8) or (B, 8, 8), currently {D.shape}")
    a, b, c, d = (D[:, 6, 6, None], D[:, 6, 7, None], D[:, 7, 6, None], D[:, 7, 7, None])
    det = a * d - b * c
    # diag(D_bj D_jj^-1 D_jb)_r with D_jj^-1 = [[d, -b], [-c, a]] / det, elementwise (so that a row's
    # value does not depend on the batch it is computed in)
    u0, u1 = D[:, 6, :6], D[:, 7, :6]                       # D_jb rows, (B, 6)
    reduction = (D[:, :6, 6] * (d * u0 - b * u1) + D[:, :6, 7] * (-c * u0 + a * u1)) / det
    diag = np.diagonal(D, axis1=1, axis2=2).copy()
    diag[:, :6] -= reduction
    return diag


def roll_projection(grasp_yaws: np.ndarray) -> np.ndarray:
    """(N, N) P: the team's feasible body rolls closest (least squares) to the desired ones, phi = P phi_d.

    With a rigid grasp and pitch-only arm joints, vehicle k's body roll about its arm axis x_k is
    the payload's tilt theta (a small rotation vector, horizontal) projected on x_k: phi_k =
    theta . x_k. Feasible rolls are therefore phi = X^T theta with X = [x_1 ... x_N] (2, N) from the
    known grasp yaws (payload frame), and the closest to phi_d is X^T (X X^T)^+ X phi_d. A team of
    B = K N rows in order b = k N + i applies it as rolls (K, N) @ P^T."""
    y = np.asarray(grasp_yaws, float)
    X = np.vstack([np.cos(y), np.sin(y)])
    return X.T @ np.linalg.pinv(X @ X.T) @ X
