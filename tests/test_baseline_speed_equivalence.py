"""The scripted baseline's per-step arithmetic against its written-out formulas (the code before
issue 5's speed rewrite, kept literally: numpy operations in the same order and shapes).

Issue 5 made the rewrite bit-identical to these formulas; issue 16 replaced that rewrite (Python
floats, the LAPACK gufunc) by the batched form over a leading axis of B rows, which reorders some
sums and products: the baseline's results must now equal the formulas within 1e-12 relative
(`_close`; measured: at most 2e-15 of the largest entry). The state filter's Kalman gains
are still replayed bit for bit (`_same`)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from baselines.inverse_kinematics import ArmInverseKinematics
from baselines.planner import ReferenceSmoother, plan_gripper
from baselines.sliding_mode import (ControlTarget, PayloadModel, SlidingModeController, ThrustCascade,
                                    allocate_rotors)
from baselines.state_filter import AgentStateFilter
from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.sim.mission import PayloadReference
from coop_aerial_env.sim.noise import NoiseModel
from coop_aerial_env.sim.rotations import euler_to_matrix, rot_z, skew, wrap_angle, yaw_of
from coop_aerial_env.sim.vehicle import GRAVITY, load_vehicle


def _same(a, b) -> bool:
    return np.array_equal(np.asarray(a), np.asarray(b))


def _close(a, b, rel: float = 1e-12) -> bool:
    """Equal within `rel` of the larger array's largest magnitude (and the same shape)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = max(float(np.max(np.abs(a), initial=0.0)), float(np.max(np.abs(b), initial=0.0)), 1e-300)
    return a.shape == b.shape and bool(np.all(np.abs(a - b) <= rel * scale))


_PIN = {}


def _pin_model(urdf):
    """(model, data, gripper frame id) of the vehicle for the written-out formulas."""
    if urdf not in _PIN:
        m = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
        m.gravity = pin.Motion(np.array([0.0, 0.0, -GRAVITY]), np.zeros(3))
        _PIN[urdf] = (m, m.createData(), m.getFrameId("gripper"))
    return _PIN[urdf]


def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


# ------------------------------------------------------------------ the formulas as written before
def _ref_point_masses_inertia(mass, r):
    n = len(r)
    J = sum((mass / n) * (np.dot(rk, rk) * np.eye(3) - np.outer(rk, rk)) for rk in r)
    return J + 1e-4 * np.eye(3)


def _ref_model_terms(urdf, q, v, payload):
    m, d, gid = _pin_model(urdf)
    pin.computeAllTerms(m, d, q, v)
    M = np.triu(d.M) + np.triu(d.M, 1).T
    C = pin.computeCoriolisMatrix(m, d, q, v).copy()
    G = np.array(d.g)
    quat = q[3:7] / np.linalg.norm(q[3:7])
    R = pin.Quaternion(quat[3], quat[0], quat[1], quat[2]).toRotationMatrix()
    pin.updateFramePlacements(m, d)
    J = pin.getFrameJacobian(m, d, gid, pin.LOCAL_WORLD_ALIGNED)
    dJ = pin.getFrameJacobianTimeVariation(m, d, gid, pin.LOCAL_WORLD_ALIGNED)
    i, c = payload.index, payload.shares[payload.index]
    S = [skew(rk) for rk in payload.r]
    Pi = np.eye(3) + sum(ck * Sk @ Sk.T for ck, Sk in zip(payload.shares, S))
    Pi_inv = np.linalg.inv(Pi)
    cEp = np.zeros((6, 6))
    cEp[:3, :3] = c * np.eye(3)
    cEp[:3, 3:] = -c * S[i] @ Pi_inv
    cEp[3:, 3:] = c * Pi_inv
    EmT = np.eye(6)
    EmT[:3, 3:] = S[i]
    H = np.zeros((6, 6))
    H[:3, :3] = payload.mass * np.eye(3)
    H[3:, 3:] = payload.inertia
    w = (J @ v)[3:]
    Sw = skew(w)
    mu = np.zeros((6, 6))
    mu[3:, 3:] = Sw @ payload.inertia
    Hdot = np.zeros((6, 6))
    Hdot[3:, 3:] = Sw @ payload.inertia - payload.inertia @ Sw
    Go = np.array([0.0, 0.0, payload.mass * GRAVITY, 0.0, 0.0, 0.0])
    JEm = EmT @ J
    D = M + J.T @ cEp @ H @ JEm
    Cc = C + J.T @ cEp @ mu @ JEm + J.T @ cEp @ H @ EmT @ dJ
    Gg = G + J.T @ cEp @ Go
    delta = 0.5 * J.T @ cEp @ (Hdot - 2.0 * mu) @ JEm
    return D, Cc, Gg, delta, R


def _ref_generalized_force(ctl, terms, q, v, target):
    g = ctl.gains
    p = np.concatenate([q[:3], q[7:9]])
    R = terms.R
    pdot = R @ v[:3]
    w = v[3:6]
    e_p = p[:3] - target.position
    ed_p = pdot - target.velocity
    vr_lin_w = target.velocity - g.lam_pos * e_p
    ar_lin_w = target.acceleration - g.lam_pos * ed_p
    Rd = target.rotation
    E = 0.5 * (Rd.T @ R - R.T @ Rd)
    e_R = np.array([E[2, 1], E[0, 2], E[1, 0]])
    w_d = R.T @ Rd @ target.angular_velocity
    e_w = w - w_d
    vr_ang = w_d - g.lam_att * e_R
    ar_ang = R.T @ Rd @ target.angular_acceleration - g.lam_att * e_w
    e_eta = p[3:5] - target.joints
    ed_eta = v[6:8] - target.joint_rates
    vr_j = target.joint_rates - g.lam_joint * e_eta
    ar_j = target.joint_accelerations - g.lam_joint * ed_eta
    vr_lin = R.T @ vr_lin_w
    ar_lin = R.T @ ar_lin_w - _cross(w, vr_lin)
    v_r, a_r = np.concatenate([vr_lin, vr_ang, vr_j]), np.concatenate([ar_lin, ar_ang, ar_j])
    s = v - v_r
    K = np.array([g.k_pos] * 3 + [g.k_att] * 3 + [g.k_joint] * 2) * np.abs(np.diag(terms.D))
    return terms.D @ a_r + terms.C @ v_r + terms.G - K * s - terms.delta @ s


def _ref_desired_rotation(max_tilt, force, yaw, roll):
    f = np.asarray(force, float)
    if f[2] <= 1e-6:
        f = np.array([f[0], f[1], 1e-6])
    tilt = np.arctan2(np.hypot(f[0], f[1]), f[2])
    if tilt > max_tilt:
        h = np.hypot(f[0], f[1])
        f = np.array([f[0] / h * np.sin(max_tilt), f[1] / h * np.sin(max_tilt), np.cos(max_tilt)])
    c = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    if roll is None:
        b3 = f / np.linalg.norm(f)
    else:
        fx, fz = c[0] * f[0] + c[1] * f[1], f[2]
        pitch = np.arctan2(fx, fz)
        cr, sr = np.cos(roll), np.sin(roll)
        h = np.array([np.sin(pitch) * cr, -sr, np.cos(pitch) * cr])
        b3 = np.array([c[0] * h[0] - c[1] * h[1], c[1] * h[0] + c[0] * h[1], h[2]])
    b2 = _cross(b3, c)
    b2 /= np.linalg.norm(b2)
    return np.column_stack([_cross(b2, b3), b2, b3])


def _ref_allocate_rotors(vehicle, thrust, torque):
    Ainv = vehicle.allocation_inverse
    base = Ainv @ np.array([thrust, torque[0], torque[1], 0.0])
    col = Ainv[:, 3]
    mz = float(torque[2])
    lo, hi = 0.0, vehicle.max_thrust
    if mz != 0.0:
        s = 1.0
        step = mz * col
        for b, c in zip(base, step):
            if c > 0 and b + c > hi:
                s = min(s, max(0.0, (hi - b) / c))
            elif c < 0 and b + c < lo:
                s = min(s, max(0.0, (lo - b) / c))
        rotors = base + s * step
    else:
        rotors = base
    saturated = bool(np.any(rotors < lo - 1e-9) or np.any(rotors > hi + 1e-9))
    return np.clip(rotors, lo, hi), saturated


def _ref_kalman(kf_params, steps):
    """The plain recursion: (F, G, Q, H, R, x0, P0) and a list of (u, z) -> every step's x."""
    F, G, Q, H, R, x0, P0 = kf_params
    x, P, out = x0.copy(), np.repeat(P0[None], len(x0), axis=0), []
    for u, z in steps:
        x = x @ F.T + u[:, None] * G[None]
        P = F @ P @ F.T + Q
        S = H @ P @ H.T + np.einsum("cm,mk->cmk", R, np.eye(H.shape[0]))
        K = P @ H.T @ np.linalg.inv(S)
        innov = z - x @ H.T
        x = x + np.einsum("cnm,cm->cn", K, innov)
        P = P - K @ H @ P
        out.append(x)
    return out


# ------------------------------------------------------------------ the tests
@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle()


def _random_state(model, rng):
    qp = np.concatenate([rng.normal(0, 1, 3), rng.normal(0, 0.3, 3), [-1.5, 0.05] + rng.normal(0, 0.2, 2)])
    return model.from_paper(qp, rng.normal(0, 0.5, 8))


def test_model_terms_and_eq_34_equal_the_written_out_formulas(vehicle):
    rng = np.random.default_rng(7)
    model = RobotModel(vehicle.urdf_path)
    ctl = SlidingModeController(vehicle.urdf_path)
    for trial in range(60):
        q, v = _random_state(model, rng)
        n = 2 + trial % 3
        r = rng.normal(0, 0.5, (n, 3))
        if trial % 4 == 0:
            r[:, 2] = 0.0  # exact zeros (a level payload): the signs of zero must match too
        shares = rng.random(n)
        shares /= shares.sum()
        mass = 0.2 + rng.random()
        payload = PayloadModel.point_masses(mass, r, shares, trial % n)
        assert _close(payload.inertia, _ref_point_masses_inertia(mass, r))
        terms = ctl.model_terms(q, v, payload)
        for got, want in zip((terms.D, terms.C, terms.G, terms.delta, terms.R), _ref_model_terms(vehicle.urdf_path, q, v, payload)):
            assert _close(got, want)
        target = ControlTarget(rng.normal(0, 1, 3), rng.normal(0, 1, 3), rng.normal(0, 1, 3),
                               rot_z(rng.normal()) @ euler_to_matrix(rng.normal(0, 0.2, 3)), rng.normal(0, 1, 3),
                               rng.normal(0, 1, 3), rng.normal(0, 0.5, 2), rng.normal(0, 0.5, 2), rng.normal(0, 0.5, 2))
        assert _close(ctl.generalized_force(terms, q, v, target), _ref_generalized_force(ctl, terms, q, v, target))


def test_cascade_rotation_and_allocation_equal_the_formulas(vehicle):
    rng = np.random.default_rng(8)
    cascade = ThrustCascade(SlidingModeController(vehicle.urdf_path), vehicle)
    max_tilt = cascade.ctl.gains.max_tilt
    for trial in range(400):
        f = rng.normal(0, 3, 3) + np.array([0, 0, 10.0 if trial % 5 else -1.0])  # some beyond max_tilt / below 0
        yaw, roll = rng.uniform(-4, 4), (None if trial % 2 else rng.normal(0, 0.3))
        assert _close(cascade.desired_rotation(f, yaw, roll), _ref_desired_rotation(max_tilt, f, yaw, roll))
        thrust = rng.uniform(0, 1.2 * 4 * vehicle.max_thrust)
        torque = rng.normal(0, 0.5, 3) * (0.0 if trial % 7 == 0 else 1.0)
        got, want = allocate_rotors(vehicle, thrust, torque), _ref_allocate_rotors(vehicle, thrust, torque)
        assert _close(got[0], want[0]) and got[1] == want[1]


def test_kalman_filter_replays_its_gains_bit_identically():
    """Past the covariance recursion's floating-point fixed point (~1000 steps) and in a second
    episode from the stored gains, the filtered state equals the plain recursion's."""
    noise = NoiseModel.from_option("paper")
    f = AgentStateFilter(noise.q_std, noise.qdot_std, 1.5, 1 / 120)
    rng = np.random.default_rng(9)
    for episode, steps in enumerate((1300, 200)):
        q0, qd0 = rng.normal(0, 0.5, 8), rng.normal(0, 0.5, 8)
        f.reset(q0, qd0)
        kb, kj = f._base, f._joints
        base = (kb.F, kb.G, kb.Q, kb.H, kb.R, kb.x, kb.P[0])
        joints = (kj.F, kj.G, kj.Q, kj.H, kj.R, kj.x, kj.P[0])
        meas = [(q0 + rng.normal(0, 0.2, 8), qd0 + rng.normal(0, 0.4, 8), rng.normal(0, 5, 8)) for _ in range(steps)]
        got = [f.update(qm, qdm, tau) for qm, qdm, tau in meas]
        u = [euler_to_matrix(qm[3:6]) @ tau[:3] / f.mass - np.array([0.0, 0.0, GRAVITY]) for qm, _, tau in meas]
        xb = _ref_kalman(base, [(uk, np.column_stack([qm[:3], qdm[:3]])) for uk, (qm, qdm, _) in zip(u, meas)])
        xj = _ref_kalman(joints, [(np.zeros(2), np.column_stack([qm[6:], qdm[6:]])) for qm, qdm, _ in meas])
        for s, b, j in zip(got, xb, xj):
            assert _same(s.q[:3], b[:, 0]) and _same(s.qdot[:3], b[:, 1]) and _same(s.disturbance, b[:, 2])
            assert _same(s.q[6:], j[:, 0]) and _same(s.qdot[6:], j[:, 1])
        if episode == 0:
            assert kb._steady and kj._steady  # the fixed point was reached within the first episode


def test_planner_smoother_and_ik_equal_the_formulas(vehicle):
    rng = np.random.default_rng(10)
    ik = ArmInverseKinematics(vehicle.urdf_path, vehicle.arm_nominal)
    smoother = ReferenceSmoother(1 / 120, 2.0)
    xf = vf = None
    for k in range(300):
        ref = PayloadReference(position=rng.normal(0, 1, 3), rotation=rot_z(rng.normal()) @ euler_to_matrix(rng.normal(0, 0.1, 3)),
                               linear_velocity=rng.normal(0, 0.3, 3), angular_velocity=rng.normal(0, 0.5, 3),
                               linear_acceleration=rng.normal(0, 0.3, 3), phase=0)
        alpha, centroid, yaw = rng.normal(0, 0.5, 3), rng.normal(0, 0.4, 3), rng.uniform(-4, 4)
        traj = plan_gripper(ref, alpha, centroid, yaw)
        R_e = ref.rotation @ rot_z(yaw)
        r = -R_e @ centroid
        w = ref.angular_velocity
        assert _close(traj.position, ref.position + r) and _close(traj.velocity, ref.linear_velocity + _cross(w, r))
        assert _close(traj.acceleration, ref.linear_acceleration + _cross(alpha, r) + _cross(w, _cross(w, r)))
        assert traj.yaw == yaw_of(R_e) and traj.pitch == float(-np.arcsin(np.clip(R_e[2, 0], -1.0, 1.0)))
        # the smoother against its numpy form
        out = smoother(traj)
        x = np.concatenate([traj.position, [traj.yaw]])
        v = np.concatenate([traj.velocity, [traj.yaw_rate]])
        a = np.concatenate([traj.acceleration, [traj.yaw_acceleration]])
        if xf is None:
            xf, vf = x.copy(), np.zeros(4)
        else:
            x[3] = xf[3] + wrap_angle(x[3] - xf[3])
        acc = a + 2.0 * 2.0 * (x - xf) + 2.0 * 2.0 * (v - vf)
        assert _close(out.position, xf[:3]) and _close(out.velocity, vf[:3]) and _close(out.acceleration, acc[:3])
        assert out.yaw == float(wrap_angle(xf[3])) and out.yaw_rate == vf[3] and out.yaw_acceleration == acc[3]
        vf = vf + acc * (1 / 120)
        xf = xf + vf * (1 / 120)
        # IK against its numpy form
        gp = float(rng.normal(0, 0.1)) if k % 3 else 0.0
        st = ik.solve(traj.position, traj.yaw, traj.velocity, traj.yaw_rate, traj.acceleration,
                      traj.yaw_acceleration, gripper_pitch=gp)
        eta = np.array([gp - np.pi / 2 - 0.0 - ik.arm_nominal[1], ik.arm_nominal[1]])
        rpy = np.array([0.0, 0.0, traj.yaw])
        r = euler_to_matrix(rpy) @ ik.arm_offset(eta)
        wz, az = np.array([0.0, 0.0, traj.yaw_rate]), np.array([0.0, 0.0, traj.yaw_acceleration])
        assert _close(st.q, np.concatenate([traj.position - r, rpy, eta]))
        assert _close(st.qdot, np.concatenate([traj.velocity - _cross(wz, r), [0.0, 0.0, traj.yaw_rate], [-0.0, 0.0]]))
        assert _close(st.qddot, np.concatenate([traj.acceleration - _cross(az, r) - _cross(wz, _cross(wz, r)),
                                               [0.0, 0.0, traj.yaw_acceleration], [0.0, 0.0]]))
