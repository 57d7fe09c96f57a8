"""Momentum observers on PyBullet free flights of one aerial manipulator (no payload).

The flight: our URDF in a DIRECT client, inertia from the file, every damping zeroed, joint motors
disabled; physics at 240 Hz; a simple hover controller with excitation (attitude, yaw, height and
arm sinusoids) at 48 Hz, computed from the true state and held for 5 physics steps. Its body thrust
and torque are applied with applyExternalForce/Torque in LINK_FRAME at the base and the joint torques
with TORQUE_CONTROL, on every physics step (they last one stepSimulation). A known constant force
can be applied at the gripper (applyExternalForce on the gripper link at its position, WORLD_FRAME):
that is the payload pushing on the robot, so the wrench the gripper applies on the "payload" is -F.

Simulator facts checked here: LINK_FRAME torques on the base act in base axes, and PyBullet steps the
world-frame base velocities with the classical acceleration, v_world += h R (a_lin + omega x v_lin).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pybullet as p
import pytest

from coop_aerial_env.dynamics import RobotModel
from coop_aerial_env.estimation import MomentumObserver, SuperTwistingGains, SuperTwistingObserver, grasp_wrench
from coop_aerial_env.sim.rotations import matrix_to_euler, quat_to_matrix, rot_z, wrap_angle
from coop_aerial_env.sim.vehicle import GRAVITY, load_vehicle

PHYSICS_HZ = 240
CONTROL_HZ = 48
SUBSTEPS = PHYSICS_HZ // CONTROL_HZ
DT = 1.0 / CONTROL_HZ
DURATION = 8.0  # s
START = np.array([0.0, 0.0, 2.0])  # m, world; no ground plane is loaded
GRIPPER_FORCE = np.array([0.6, -0.4, -2.5])  # N, world: on the robot's gripper (a payload's pull)

# SPEC "Measurement noise", the paper's levels, per component of the paper's q and qdot:
# [x, y, z (m), phi, theta, psi (rad), eta1, eta2 (rad)]; velocities twice the position noise.
NOISE_Q = np.array([0.2, 0.2, 0.1, 0.01, 0.01, 0.01, 0.1, 0.1])
NOISE_QDOT = 2.0 * NOISE_Q


@dataclasses.dataclass(frozen=True)
class Flight:
    """A flight's samples. Control ticks k: t (K,) s, q (K, 9), v (K, 8) true state (Pinocchio), and
    tau (K, 8) = B u applied over [t_k, t_k+1). Physics steps n: the same per step (q_sub, v_sub,
    tau_sub), plus the world-frame base velocities (lin_world, ang_world) that PyBullet reports."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    q_sub: np.ndarray
    v_sub: np.ndarray
    tau_sub: np.ndarray
    lin_world: np.ndarray
    ang_world: np.ndarray


def _hover_input(model: RobotModel, q: np.ndarray, v: np.ndarray, t: float, f_gripper: np.ndarray) -> np.ndarray:
    """u = [T, Mx, My, Mz, tau1, tau2]: gravity (and known gripper force) compensation from the
    model, a small-angle position/attitude cascade, arm PD, and sinusoidal excitation.
    Arm gains respect the 48 Hz hold: kd dt / I_eff ~ 0.2-0.3 (I_eff ~ 1e-3, 3e-4 kg m^2)."""
    R = quat_to_matrix(q[3:7])
    rpy = matrix_to_euler(R)
    tau_ff = model.gravity(q) - model.gripper_jacobian(q).T @ np.r_[f_gripper, 0.0, 0.0, 0.0]
    position, velocity = q[:3], R @ v[:3]
    a_des = np.r_[-1.0 * (position[:2] - START[:2]) - 1.5 * velocity[:2] - f_gripper[:2] / model.mass, 0.0]
    a_heading = rot_z(rpy[2]).T @ a_des
    phi_d = np.clip(-a_heading[1] / GRAVITY, -0.2, 0.2) + 0.04 * np.sin(2 * np.pi * 0.35 * t + 1.0)
    theta_d = np.clip(a_heading[0] / GRAVITY, -0.2, 0.2) + 0.04 * np.sin(2 * np.pi * 0.4 * t)
    psi_d = 0.3 * np.sin(2 * np.pi * 0.3 * t)
    f_up = model.mass * GRAVITY - f_gripper[2] + 6.0 * (START[2] - position[2]) - 4.0 * velocity[2]
    thrust = (f_up + 0.5 * np.sin(2 * np.pi * 0.5 * t)) / R[2, 2]
    attitude_error = np.r_[rpy[0] - phi_d, rpy[1] - theta_d, wrap_angle(rpy[2] - psi_d)]
    moments = tau_ff[3:6] - 1.2 * attitude_error - 0.25 * v[3:6]
    eta_d = np.r_[-np.pi / 2 + 0.2 * np.sin(2 * np.pi * 0.5 * t), 0.2 * np.sin(2 * np.pi * 0.7 * t)]
    joint_torques = tau_ff[6:8] + np.r_[0.3, 0.08] * (eta_d - q[7:9]) - np.r_[0.012, 0.004] * v[6:8]
    return np.r_[thrust, moments, joint_torques]


def fly(model: RobotModel, f_gripper=None, duration: float = DURATION) -> Flight:
    """Fly one vehicle in PyBullet (see the module docstring); `f_gripper` (3,) N, world, or None."""
    veh = load_vehicle()
    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=client)
        p.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=client)
        body = p.loadURDF(veh.urdf_path, list(START), [0, 0, 0, 1], flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
        infos = [p.getJointInfo(body, j, physicsClientId=client) for j in range(p.getNumJoints(body, physicsClientId=client))]
        joints = {info[1].decode(): info[0] for info in infos}
        links = {info[12].decode(): info[0] for info in infos}
        arm, gripper = [joints[name] for name in veh.arm_joints], links[veh.gripper_link]
        p.changeDynamics(body, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
        for j in range(len(infos)):
            p.changeDynamics(body, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0, physicsClientId=client)
        p.setJointMotorControlArray(body, arm, p.VELOCITY_CONTROL, forces=[0.0, 0.0], physicsClientId=client)
        for j, angle in zip(arm, veh.arm_nominal):
            p.resetJointState(body, j, angle, 0.0, physicsClientId=client)
        force = np.zeros(3) if f_gripper is None else np.asarray(f_gripper, dtype=float)

        def read():
            pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
            lin, ang = p.getBaseVelocity(body, physicsClientId=client)
            js = p.getJointStates(body, arm, physicsClientId=client)
            q, v = model.from_world(pos, quat, lin, ang, [s[0] for s in js], [s[1] for s in js])
            return q, v, np.array(lin), np.array(ang)

        ticks = int(round(duration * CONTROL_HZ))
        rows, sub_rows = [], []
        for k in range(ticks + 1):
            q, v, _, _ = read()
            t = k * DT
            u = _hover_input(model, q, v, t, force)
            rows.append((t, q, v, model.B @ u))
            if k == ticks:
                break
            for _ in range(SUBSTEPS):
                q, v, lin, ang = read()
                sub_rows.append((q, v, model.B @ u, lin, ang))
                p.applyExternalForce(body, -1, [0.0, 0.0, u[0]], [0.0, 0.0, 0.0], p.LINK_FRAME, physicsClientId=client)
                p.applyExternalTorque(body, -1, list(u[1:4]), p.LINK_FRAME, physicsClientId=client)
                p.setJointMotorControlArray(body, arm, p.TORQUE_CONTROL, forces=list(u[4:6]), physicsClientId=client)
                if f_gripper is not None:
                    at = p.getLinkState(body, gripper, computeForwardKinematics=1, physicsClientId=client)[0]
                    p.applyExternalForce(body, gripper, list(force), list(at), p.WORLD_FRAME, physicsClientId=client)
                p.stepSimulation(physicsClientId=client)
    finally:
        p.disconnect(client)
    t, q, v, tau = (np.array(c) for c in zip(*rows))
    q_sub, v_sub, tau_sub, lin, ang = (np.array(c) for c in zip(*sub_rows))
    return Flight(t, q, v, tau, q_sub, v_sub, tau_sub, lin, ang)


def run_observer(observer, flight: Flight, q=None, v=None) -> np.ndarray:
    """(K, 8) estimates over a flight (zeros at the reset tick); q, v default to the true state."""
    q = flight.q if q is None else q
    v = flight.v if v is None else v
    observer.reset(q[0], v[0])
    estimates = [np.zeros(8)]
    for k in range(1, len(flight.t)):
        estimates.append(observer.update(q[k], v[k], flight.tau[k - 1], DT))
    return np.array(estimates)


def wrenches(model: RobotModel, q: np.ndarray, estimates: np.ndarray) -> np.ndarray:
    """(K, 6) grasp wrenches [force, moment] on the payload from (K, 8) estimates."""
    return np.array([np.concatenate(grasp_wrench(model, q[k], estimates[k])) for k in range(len(q))])


def noisy_measurements(model: RobotModel, flight: Flight, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The flight's (q, v) with the paper's Gaussian noise added in the paper's coordinates."""
    rng = np.random.default_rng(seed)
    qs, vs = [], []
    for q, v in zip(flight.q, flight.v):
        q_paper, qdot_paper = model.to_paper(q, v)
        q_n, v_n = model.from_paper(q_paper + rng.normal(size=8) * NOISE_Q, qdot_paper + rng.normal(size=8) * NOISE_QDOT)
        qs.append(q_n)
        vs.append(v_n)
    return np.array(qs), np.array(vs)


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="module")
def free_flight(model) -> Flight:
    return fly(model)


@pytest.fixture(scope="module")
def pushed_flight(model) -> Flight:
    return fly(model, GRIPPER_FORCE)


def after(flight: Flight, seconds: float) -> slice:
    return slice(int(round(seconds * CONTROL_HZ)), None)


def test_flight_is_hover_ish(free_flight, pushed_flight):
    for flight in (free_flight, pushed_flight):
        assert np.abs(flight.q[:, :3] - START).max() < 0.5
        assert np.abs(flight.q[:, 7] + np.pi / 2).max() < 0.8
        assert np.abs(flight.v[:, 6:]).max() < 5.0  # rad/s, far below PyBullet's 100 rad/s clamp


@pytest.mark.parametrize("which", ["free", "pushed"])
def test_model_matches_simulator_accelerations(model, free_flight, pushed_flight, which):
    """M a + C v + g = tau + tau_ext on every physics step, a from PyBullet's velocity updates."""
    flight = free_flight if which == "free" else pushed_flight
    h = 1.0 / PHYSICS_HZ
    worst = 0.0
    for n in range(len(flight.q_sub) - 1):
        q, v = flight.q_sub[n], flight.v_sub[n]
        R = quat_to_matrix(q[3:7])
        a = np.concatenate(
            [
                R.T @ (flight.lin_world[n + 1] - flight.lin_world[n]) / h - np.cross(v[3:6], v[:3]),
                R.T @ (flight.ang_world[n + 1] - flight.ang_world[n]) / h,
                (flight.v_sub[n + 1, 6:] - v[6:]) / h,
            ]
        )
        tau_ext = np.zeros(8) if which == "free" else model.gripper_jacobian(q).T @ np.r_[GRIPPER_FORCE, 0, 0, 0]
        residual = model.mass_matrix(q) @ a + model.nonlinear(q, v) - flight.tau_sub[n] - tau_ext
        worst = max(worst, np.abs(residual).max())
    assert worst < 1e-9  # N, N m (measured ~1e-14)


@pytest.mark.parametrize("observer_class", [MomentumObserver, SuperTwistingObserver])
def test_noise_free_estimate_without_external_force_is_zero(model, free_flight, observer_class):
    estimates = run_observer(observer_class(model), free_flight)
    force = wrenches(model, free_flight.q, estimates)[:, :3]
    weight = model.mass * GRAVITY
    assert np.abs(force[after(free_flight, 1.0)]).max() < 0.01 * weight
    assert np.abs(estimates[after(free_flight, 1.0), :3]).max() < 0.01 * weight


def test_super_twisting_converges_to_gripper_force(model, pushed_flight):
    estimates = run_observer(SuperTwistingObserver(model), pushed_flight)
    wrench = wrenches(model, pushed_flight.q, estimates)[after(pushed_flight, 2.0)]
    np.testing.assert_allclose(wrench[:, :3], np.broadcast_to(-GRIPPER_FORCE, wrench[:, :3].shape), atol=0.05)
    assert np.abs(wrench[:, 3:]).max() < 0.02  # N m: the force acts at the grasp point


def test_first_order_observer_is_the_low_pass_of_the_true_force(model, pushed_flight):
    """Eq. 24: dr/dt = K_o (tau_ext - r). The reference is integrated exactly at the physics rate from
    the true tau_ext = J^T [F; 0] (base axes, so it turns as the vehicle yaws)."""
    observer = MomentumObserver(model)
    estimates = run_observer(observer, pushed_flight)
    decay = np.exp(-observer.gain / PHYSICS_HZ)
    r = np.zeros(8)
    reference = [r]
    for n, q in enumerate(pushed_flight.q_sub):
        r = decay * r + (1.0 - decay) * (model.gripper_jacobian(q).T @ np.r_[GRIPPER_FORCE, 0, 0, 0])
        if (n + 1) % SUBSTEPS == 0:
            reference.append(r)
    assert np.abs(estimates - np.array(reference)).max() < 0.02


def test_first_order_observer_converges_to_gripper_force(model, pushed_flight):
    """With K_o = 1 1/s the estimate lags the yawing vehicle by ~1 s (0.2-0.3 N here); its mean
    over the last 3 s is the applied force."""
    estimates = run_observer(MomentumObserver(model), pushed_flight)
    wrench = wrenches(model, pushed_flight.q, estimates)[after(pushed_flight, 5.0)]
    np.testing.assert_allclose(wrench[:, :3].mean(axis=0), -GRIPPER_FORCE, atol=0.05)
    assert np.abs(wrench[:, 3:].mean(axis=0)).max() < 0.02
    # A faster observer follows the turning force more closely.
    fast = wrenches(model, pushed_flight.q, run_observer(MomentumObserver(model, gain=10.0), pushed_flight))
    fast_force = fast[after(pushed_flight, 2.0), :3]
    np.testing.assert_allclose(fast_force, np.broadcast_to(-GRIPPER_FORCE, fast_force.shape), atol=0.15)


@pytest.mark.parametrize("options", [{"substeps": 4}, {"boundary_width": [1e-3] * 3 + [1e-4] * 5}])
def test_super_twisting_options_converge(model, pushed_flight, options):
    """Sub-steps and a (thin) boundary layer still converge; a layer adds a tracking lag that grows
    like sqrt(width) (0.07 / 0.17 / 0.26 N here for force-row widths of 0.001 / 0.01 / 0.1 N s)."""
    estimates = run_observer(SuperTwistingObserver(model, **options), pushed_flight)
    force = wrenches(model, pushed_flight.q, estimates)[after(pushed_flight, 2.0), :3]
    np.testing.assert_allclose(force, np.broadcast_to(-GRIPPER_FORCE, force.shape), atol=0.1)


def test_paper_noise_estimates_stay_bounded(model, pushed_flight):
    """With the paper's measurement noise both stay finite and bounded; the super-twisting observer
    is the less noisy one (the paper's point: about 60% lower error than the first-order one)."""
    q, v = noisy_measurements(model, pushed_flight, seed=0)
    rms = {}
    for observer in (MomentumObserver(model), SuperTwistingObserver(model)):
        estimates = run_observer(observer, pushed_flight, q, v)
        assert np.all(np.isfinite(estimates))
        error = wrenches(model, pushed_flight.q, estimates)[:, :3] + GRIPPER_FORCE
        assert np.abs(error).max() < 5.0  # N, against a weight of 18.6 N
        rms[type(observer).__name__] = np.sqrt(np.mean(error[after(pushed_flight, 2.0)] ** 2))
    assert rms["SuperTwistingObserver"] < 0.7 * rms["MomentumObserver"]


def test_grasp_wrench_sign_and_frame(model):
    """lambda = -(J^T)^+ tau_ext is minus the wrench the payload applies on the gripper; it rotates
    with a yaw of the frame q is expressed in and ignores a translation of it."""
    rng = np.random.default_rng(0)
    for _ in range(5):
        q_paper = np.concatenate([rng.uniform(-2, 2, 3), rng.uniform(-0.5, 0.5, 3), rng.uniform(-2.5, 0.5, 2)])
        q, _ = model.from_paper(q_paper, np.zeros(8))
        on_robot = rng.normal(size=6)
        tau_ext = model.gripper_jacobian(q).T @ on_robot
        force, moment = grasp_wrench(model, q, tau_ext)
        np.testing.assert_allclose(np.r_[force, moment], -on_robot, atol=1e-10)
        # The same robot seen from an odometry frame O: world = Rz(yaw) O + offset.
        yaw, offset = rng.uniform(-np.pi, np.pi), rng.normal(size=3)
        R_wo = rot_z(yaw)
        q_odom_paper = q_paper.copy()
        q_odom_paper[:3] = R_wo.T @ (q_paper[:3] - offset)
        q_odom_paper[5] = wrap_angle(q_paper[5] - yaw)
        q_odom, _ = model.from_paper(q_odom_paper, np.zeros(8))
        force_o, moment_o = grasp_wrench(model, q_odom, tau_ext)
        np.testing.assert_allclose(force_o, R_wo.T @ force, atol=1e-10)
        np.testing.assert_allclose(moment_o, R_wo.T @ moment, atol=1e-10)
        shifted = q.copy()
        shifted[:3] += offset
        np.testing.assert_allclose(np.r_[grasp_wrench(model, shifted, tau_ext)], np.r_[force, moment], atol=1e-12)


def test_observers_do_not_depend_on_the_odometry_frame(model, pushed_flight):
    """tau_ext is in base axes: a yawed and shifted odometry frame gives the same estimates."""
    yaw, offset = 0.7, np.array([3.0, -1.0, 0.5])
    R_wo = rot_z(yaw)
    q_odom = []
    for q, v in zip(pushed_flight.q, pushed_flight.v):
        q_paper, qdot_paper = model.to_paper(q, v)
        q_paper[:3] = R_wo.T @ (q_paper[:3] - offset)
        q_paper[5] -= yaw
        q_odom.append(model.from_paper(q_paper, np.zeros(8))[0])
    for observer_class in (MomentumObserver, SuperTwistingObserver):
        world = run_observer(observer_class(model), pushed_flight)
        odom = run_observer(observer_class(model), pushed_flight, q=np.array(q_odom))
        np.testing.assert_allclose(odom, world, atol=1e-9)


def test_observer_api_errors(model):
    q, v = model.from_paper(np.zeros(8), np.zeros(8))
    observer = SuperTwistingObserver(model)
    with pytest.raises(RuntimeError, match="before reset"):
        observer.update(q, v, np.zeros(8), DT)
    observer.reset(q, v)
    with pytest.raises(ValueError, match="dt"):
        observer.update(q, v, np.zeros(8), 0.0)
    with pytest.raises(ValueError, match="tau_applied"):
        observer.update(q, v, np.zeros(6), DT)
    with pytest.raises(ValueError, match="gain"):
        MomentumObserver(model, gain=[1.0] * 7)
    with pytest.raises(ValueError, match="s1"):
        SuperTwistingGains(t1=1.0, t2=1.0, s1=0.0, s2=1.0)
    with pytest.raises(ValueError, match="substeps"):
        SuperTwistingObserver(model, substeps=0)
    with pytest.raises(ValueError, match="boundary_width"):
        SuperTwistingObserver(model, boundary_width=-1.0)
    with pytest.raises(TypeError, match="RobotModel"):
        MomentumObserver("not a model")


def test_reset_restarts_the_estimate(model, pushed_flight):
    observer = SuperTwistingObserver(model)
    first = run_observer(observer, pushed_flight)
    np.testing.assert_array_equal(observer.tau_ext_hat, first[-1])
    second = run_observer(observer, pushed_flight)
    np.testing.assert_array_equal(first, second)
