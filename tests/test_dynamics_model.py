"""RobotModel (Pinocchio) against PyBullet, on the same URDF, and its own identities.

PyBullet conventions for a floating base, found here and checked by these tests (pybullet 3.2.7):

- `calculateMassMatrix(body, joint_positions)` takes the n joint positions only and returns the
  (6 + n) x (6 + n) matrix ordered [base angular (3), base linear (3), joints], in base axes at the
  base inertial (COM) frame - Pinocchio's body-frame M with the two base blocks swapped. It does not
  depend on the base pose (neither does Pinocchio's M). Given 7 + n values it does not read a base
  pose: it takes the first n as the joint positions.
- `calculateInverseDynamics(body, q, qdot, qddot)` takes q = [base position (3), quaternion (x, y, z,
  w), joints] and qdot, qddot ordered [base angular (3, base axes), base linear (3), joints]. The
  base linear acceleration is the classical one, R^T d(v_world)/dt, i.e. Pinocchio's a_lin +
  omega x v_lin; the base linear velocity itself does not enter. The result is ordered [base force
  (3), base torque (3), joints] (the force/torque order is the reverse of the inputs'), base axes.
- Orientation quirk: it converts the quaternion to ZYX Euler angles (phi, theta, psi) and then uses
  R = Rx(phi) Ry(theta) Rz(psi). Single-axis rotations are right, combined ones are not. To evaluate
  at a true R, pass the quaternion of Rz(c) Ry(b) Rx(a), where R = Rx(a) Ry(b) Rz(c).
- `getLinkState(..., computeLinkVelocity=1)` gives the world-frame linear velocity of the link's COM
  (our gripper's COM is its frame origin) and its world angular velocity; `resetBaseVelocity` and
  `getBaseVelocity` use world-frame velocities of the base COM.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest

from coop_aerial_env.dynamics import RobotModel
from coop_aerial_env.sim.rotations import euler_rate_matrix, euler_to_matrix, matrix_to_quat, quat_to_matrix, rot_y, rot_z, skew
from coop_aerial_env.sim.vehicle import GRAVITY, load_vehicle

# Pinocchio's v = [lin, ang, joints] from PyBullet's [ang, lin, joints] (and the reverse, P is its own inverse).
PB_ORDER = np.r_[3, 4, 5, 0, 1, 2, 6, 7]
N_CONFIGS = 12


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def pybullet_id_quaternion(R: np.ndarray) -> np.ndarray:
    """Quaternion to give calculateInverseDynamics so that it evaluates at the base rotation R."""
    b = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
    a = np.arctan2(-R[1, 2], R[2, 2])
    c = np.arctan2(-R[0, 1], R[0, 0])
    return matrix_to_quat(euler_to_matrix(np.array([a, b, c])))


@pytest.fixture(scope="module")
def model() -> RobotModel:
    return RobotModel()


@pytest.fixture(scope="module")
def bullet():
    """(client, body, arm joint indices, gripper link index) of the vehicle in a DIRECT client."""
    veh = load_vehicle()
    client = p.connect(p.DIRECT)
    p.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=client)
    body = p.loadURDF(veh.urdf_path, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
    infos = [p.getJointInfo(body, j, physicsClientId=client) for j in range(p.getNumJoints(body, physicsClientId=client))]
    joints = {info[1].decode(): info[0] for info in infos}
    links = {info[12].decode(): info[0] for info in infos}
    yield client, body, [joints[name] for name in veh.arm_joints], links[veh.gripper_link]
    p.disconnect(client)


def random_states(n: int, seed: int = 0):
    """n random (q (9,), v (8,), a (8,)) in Pinocchio coordinates; joints within the URDF limits."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        q = np.concatenate([rng.uniform(-2.0, 2.0, 3), quat, rng.uniform(-2.8, 2.8, 2)])
        yield q, rng.normal(size=8), rng.normal(size=8)


def relative_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12))


def test_mass_matrix_matches_pybullet(model, bullet):
    client, body, _, _ = bullet
    for q, _, _ in random_states(N_CONFIGS):
        M_pb = np.array(p.calculateMassMatrix(body, list(q[7:]), physicsClientId=client))
        M = model.mass_matrix(q)
        assert M_pb.shape == (8, 8)
        assert relative_error(M[np.ix_(PB_ORDER, PB_ORDER)], M_pb) < 1e-6
        np.testing.assert_array_equal(M, M.T)


def test_gravity_matches_pybullet_inverse_dynamics(model, bullet):
    client, body, _, _ = bullet
    for q, _, _ in random_states(N_CONFIGS, seed=1):
        q_pb = np.concatenate([q[:3], pybullet_id_quaternion(quat_to_matrix(q[3:7])), q[7:]])
        g_pb = np.array(p.calculateInverseDynamics(body, list(q_pb), [0.0] * 8, [0.0] * 8, physicsClientId=client))
        assert relative_error(model.gravity(q), g_pb) < 1e-6


def test_inverse_dynamics_matches_pybullet(model, bullet):
    """M a + C v + g in Pinocchio coordinates = PyBullet's inverse dynamics, converted as documented."""
    client, body, _, _ = bullet
    for q, v, a in random_states(N_CONFIGS, seed=2):
        q_pb = np.concatenate([q[:3], pybullet_id_quaternion(quat_to_matrix(q[3:7])), q[7:]])
        a_classical = a.copy()
        a_classical[:3] += np.cross(v[3:6], v[:3])
        tau_pb = p.calculateInverseDynamics(
            body, list(q_pb), list(v[PB_ORDER]), list(a_classical[PB_ORDER]), physicsClientId=client
        )
        tau = model.mass_matrix(q) @ a + model.nonlinear(q, v)
        assert relative_error(tau, np.array(tau_pb)) < 1e-6


def test_pybullet_inverse_dynamics_orientation_quirk(model, bullet):
    """Documents why the tests above convert the quaternion: PyBullet's floating-base inverse dynamics
    uses Rx Ry Rz of the ZYX Euler angles. If a PyBullet upgrade fixes it, drop the conversion."""
    client, body, _, _ = bullet
    rpy = np.array([0.3, 0.2, 0.5])
    q = np.concatenate([[0.0, 0.0, 1.0], matrix_to_quat(euler_to_matrix(rpy)), [-1.2, 0.4]])
    g_pb = np.array(p.calculateInverseDynamics(body, list(q), [0.0] * 8, [0.0] * 8, physicsClientId=client))
    q_quirk = q.copy()
    q_quirk[3:7] = matrix_to_quat(_rot_x(rpy[0]) @ rot_y(rpy[1]) @ rot_z(rpy[2]))
    assert relative_error(model.gravity(q_quirk), g_pb) < 1e-6
    assert relative_error(model.gravity(q), g_pb) > 1e-2


def test_mass_matrix_derivative_is_c_plus_c_transpose(model):
    eps = 1e-6
    pin_model = pin.buildModelFromUrdf(model.urdf_path, pin.JointModelFreeFlyer())
    for q, v, _ in random_states(N_CONFIGS, seed=3):
        M_plus = model.mass_matrix(pin.integrate(pin_model, q, v * eps))
        M_minus = model.mass_matrix(pin.integrate(pin_model, q, -v * eps))
        M_dot = (M_plus - M_minus) / (2.0 * eps)
        C = model.coriolis(q, v)
        assert relative_error(C + C.T, M_dot) < 1e-6


def test_bias_terms_and_momentum(model):
    for q, v, _ in random_states(N_CONFIGS, seed=4):
        np.testing.assert_allclose(model.nonlinear(q, v), model.coriolis(q, v) @ v + model.gravity(q), atol=1e-12)
        np.testing.assert_allclose(model.momentum(q, v), model.mass_matrix(q) @ v, atol=1e-12)
        # g is the weight of the whole vehicle, expressed in base axes, at the base origin.
        R = quat_to_matrix(q[3:7])
        np.testing.assert_allclose(model.gravity(q)[:3], R.T @ np.array([0.0, 0.0, model.mass * GRAVITY]), atol=1e-9)
    assert model.mass == pytest.approx(load_vehicle().mass)


def test_input_map(model):
    assert model.B.shape == (8, 6)
    assert np.linalg.matrix_rank(model.B) == 6
    u = np.array([18.0, 0.1, -0.2, 0.3, 0.4, -0.5])
    np.testing.assert_array_equal(model.B @ u, [0.0, 0.0, 18.0, 0.1, -0.2, 0.3, 0.4, -0.5])
    with pytest.raises(ValueError):
        model.B[0, 0] = 1.0


def test_paper_round_trip(model):
    rng = np.random.default_rng(5)
    for _ in range(N_CONFIGS):
        q_paper = np.concatenate([rng.uniform(-2, 2, 3), rng.uniform(-1.2, 1.2, 3), rng.uniform(-2.8, 2.8, 2)])
        qdot_paper = rng.normal(size=8)
        q, v = model.from_paper(q_paper, qdot_paper)
        assert np.linalg.norm(q[3:7]) == pytest.approx(1.0)
        back_q, back_qdot = model.to_paper(q, v)
        np.testing.assert_allclose(back_q, q_paper, atol=1e-12)
        np.testing.assert_allclose(back_qdot, qdot_paper, atol=1e-12)
        q2, v2 = model.from_paper(back_q, back_qdot)
        np.testing.assert_allclose(q2, q, atol=1e-12)
        np.testing.assert_allclose(v2, v, atol=1e-12)


def test_from_paper_velocity_meaning(model):
    """qdot_paper is the time derivative of q_paper: world velocity and Euler rates (finite differences)."""
    rng = np.random.default_rng(6)
    q_paper = np.concatenate([[0.1, 0.2, 0.3], rng.uniform(-0.8, 0.8, 3), [-1.5, 0.2]])
    qdot_paper = rng.normal(size=8)
    q, v = model.from_paper(q_paper, qdot_paper)
    R = quat_to_matrix(q[3:7])
    np.testing.assert_allclose(R @ v[:3], qdot_paper[:3], atol=1e-12)
    eps = 1e-6
    R_dot = (euler_to_matrix(q_paper[3:6] + eps * qdot_paper[3:6]) - euler_to_matrix(q_paper[3:6] - eps * qdot_paper[3:6])) / (2 * eps)
    np.testing.assert_allclose(R.T @ R_dot, skew(v[3:6]), atol=1e-8)
    np.testing.assert_allclose(v[3:6], euler_rate_matrix(q_paper[3:6]) @ qdot_paper[3:6], atol=1e-12)


def test_nominal_arm_gripper_frame(model):
    """Arm at (-pi/2, 0): straight out along base x, gripper axes = base axes (URDF header)."""
    q, _ = model.from_paper(np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.4, -np.pi / 2, 0.0]), np.zeros(8))
    position, R_g = model.gripper_pose(q)
    R_b = quat_to_matrix(q[3:7])
    np.testing.assert_allclose(R_g, R_b, atol=1e-12)
    np.testing.assert_allclose(R_b.T @ (position - q[:3]), [0.2, 0.0, -0.05], atol=1e-12)


def test_gripper_pose_and_twist_match_pybullet(model, bullet):
    client, body, arm, gripper = bullet
    for q, v, _ in random_states(N_CONFIGS, seed=7):
        R = quat_to_matrix(q[3:7])
        p.resetBasePositionAndOrientation(body, list(q[:3]), list(q[3:7]), physicsClientId=client)
        p.resetBaseVelocity(body, list(R @ v[:3]), list(R @ v[3:6]), physicsClientId=client)
        for j, (angle, rate) in enumerate(zip(q[7:], v[6:])):
            p.resetJointState(body, arm[j], angle, rate, physicsClientId=client)
        state = p.getLinkState(body, gripper, computeLinkVelocity=1, computeForwardKinematics=1, physicsClientId=client)
        # The simulator's state, read back, gives the same (q, v).
        pos, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
        lin, ang = p.getBaseVelocity(body, physicsClientId=client)
        joint_states = p.getJointStates(body, arm, physicsClientId=client)
        q_sim, v_sim = model.from_world(pos, quat, lin, ang, [s[0] for s in joint_states], [s[1] for s in joint_states])
        assert np.abs(q_sim[3:7] @ q[3:7]) == pytest.approx(1.0)
        np.testing.assert_allclose(v_sim, v, atol=1e-9)

        position, R_g = model.gripper_pose(q)
        np.testing.assert_allclose(position, state[0], atol=1e-9)
        np.testing.assert_allclose(R_g, quat_to_matrix(np.array(state[1])), atol=1e-9)
        linear, angular = model.gripper_twist(q, v)
        np.testing.assert_allclose(R_g @ linear, state[6], atol=1e-9)
        np.testing.assert_allclose(R_g @ angular, state[7], atol=1e-9)
        # The Jacobians give the same twist: local axes, and world axes at the gripper point.
        np.testing.assert_allclose(model.gripper_jacobian(q, "local") @ v, np.r_[linear, angular], atol=1e-12)
        np.testing.assert_allclose(model.gripper_jacobian(q) @ v, np.r_[state[6], state[7]], atol=1e-9)


def test_bad_inputs_are_refused_with_their_name(model):
    q, v = model.from_paper(np.zeros(8), np.zeros(8))
    with pytest.raises(ValueError, match="q must be shape"):
        model.mass_matrix(q[:8])
    with pytest.raises(ValueError, match="v must be shape"):
        model.coriolis(q, v[:7])
    with pytest.raises(ValueError, match="frame must be one of"):
        model.gripper_jacobian(q, "world")
    with pytest.raises(ValueError, match="quat_xyzw"):
        model.from_world(np.zeros(3), np.zeros(4), np.zeros(3), np.zeros(3), np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="singularity"):
        model.to_paper(*model.from_paper(np.array([0, 0, 0, 0, np.pi / 2, 0, 0, 0.0]), np.zeros(8)))
    with pytest.raises(ValueError, match="gripper_frame"):
        RobotModel(gripper_frame="no_such_frame")
