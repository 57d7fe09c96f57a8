"""The PyBullet facts of SPEC "PyBullet facts", each checked on our own scene (`sim/world.py`).

Every behavioural check runs a control case with PyBullet's defaults next to ours, so that the test
shows it can see the effect it rules out. Free-flight checks remove the grasp constraints and turn
gravity off in a throwaway World.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.sim.scenario import load_scenario
from coop_aerial_env.sim.world import GRASP_MAX_FORCE, Actuation, World

PYBULLET_DEFAULT_MAX_FORCE = 500.0  # N


@pytest.fixture
def world():
    w = World(load_scenario("two_bar"), physics_hz=240.0, control_hz=120.0)
    yield w
    w.close()


@pytest.fixture
def free_world(world):
    """`world` with the grasps removed and gravity off: every body flies free."""
    for cid in world.constraints:
        p.removeConstraint(cid, physicsClientId=world.client)
    p.setGravity(0, 0, 0, physicsClientId=world.client)
    return world


def _load_default_vehicle(w: World, position, disable_motors: bool = True, inertia_from_file: bool = True) -> int:
    """A control copy of the vehicle with PyBullet's default dynamics (damping, and the default
    joint motors unless `disable_motors`)."""
    flags = p.URDF_USE_INERTIA_FROM_FILE if inertia_from_file else 0
    uid = p.loadURDF(w.vehicle.urdf_path, position, flags=flags, physicsClientId=w.client)
    if disable_motors:
        p.setJointMotorControlArray(uid, w.arm_joint_ids, p.VELOCITY_CONTROL, forces=[0.0, 0.0],
                                    physicsClientId=w.client)
    return uid


class _Energy:
    """Kinetic energy 0.5 v^T M(q) v of a vehicle from PyBullet's state (Pinocchio's M, same URDF)."""

    def __init__(self, w: World):
        self.w, self.model = w, RobotModel(w.vehicle.urdf_path)

    def state(self, uid):
        c = self.w.client
        pos, quat = p.getBasePositionAndOrientation(uid, physicsClientId=c)
        lin, ang = p.getBaseVelocity(uid, physicsClientId=c)
        js = p.getJointStates(uid, self.w.arm_joint_ids, physicsClientId=c)
        return self.model.from_world(pos, quat, lin, ang, [s[0] for s in js], [s[1] for s in js])

    def __call__(self, uid) -> float:
        q, v = self.state(uid)
        return 0.5 * float(v @ self.model.mass_matrix(q) @ v)

    def linear_momentum(self, uid) -> np.ndarray:
        """Total linear momentum, world axes (the base-force rows of M v are it in base axes)."""
        q, v = self.state(uid)
        R = p.getMatrixFromQuaternion(q[3:7].tolist())
        return np.reshape(R, (3, 3)) @ self.model.momentum(q, v)[:3]


def _set_motion(w: World, uid: int, lin, ang, joint_rates):
    c = w.client
    p.resetBaseVelocity(uid, lin, ang, physicsClientId=c)
    for j, rate in zip(w.arm_joint_ids, joint_rates):
        p.resetJointState(uid, j, p.getJointState(uid, j, physicsClientId=c)[0], rate, physicsClientId=c)


def _run(w: World, n: int):
    for _ in range(n):
        p.stepSimulation(physicsClientId=w.client)


# ---------------------------------------------------------------------------------------- damping
def test_joint_damping_is_zero(world):
    for uid in world.robots:
        for j in range(p.getNumJoints(uid, physicsClientId=world.client)):
            assert p.getJointInfo(uid, j, physicsClientId=world.client)[6] == 0.0


def test_no_damping_in_free_flight(free_world):
    """getDynamicsInfo does not report linear/angular damping (PyBullet 3.2.7), so it is measured:
    without forces, a vehicle's kinetic energy (base twist and arm motion) and the payload's
    velocity are conserved over 1 s; a control vehicle and box with PyBullet's default damping lose
    several per cent."""
    w, c = free_world, free_world.client
    energy = _Energy(w)
    control = _load_default_vehicle(w, [5, 5, 2])
    vehicles = w.robots + [control]
    for uid in vehicles:
        _set_motion(w, uid, [0.3, -0.2, 0.1], [0.5, -0.4, 0.8], [1.0, -1.5])
    axes, moments = w.payload_body.principal_axes, w.payload_body.principal_moments
    spin_axis = axes[:, int(np.argmax(moments))]  # steady rotation about a principal axis
    p.resetBaseVelocity(w.payload, [0.3, -0.2, 0.1], list(2.0 * spin_axis), physicsClientId=c)
    box = p.createMultiBody(0.5, p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.2, 0.1, 0.02], physicsClientId=c),
                            -1, [-5, -5, 2], physicsClientId=c)
    p.resetBaseVelocity(box, [0.3, -0.2, 0.1], [0, 0, 2.0], physicsClientId=c)
    e0 = [energy(u) for u in vehicles]
    _run(w, 240)
    change = [energy(u) / e - 1 for u, e in zip(vehicles, e0)]
    for i, ch in enumerate(change[:-1]):
        assert abs(ch) < 1e-3, f"vehicle {i}: kinetic energy changed by {ch:.2%} in 1 s of free flight"
    assert change[-1] < -0.01, f"control vehicle with default damping lost only {-change[-1]:.3%}"
    lin, ang = p.getBaseVelocity(w.payload, physicsClientId=c)
    np.testing.assert_allclose(lin, [0.3, -0.2, 0.1], rtol=1e-6, err_msg="payload linear damping")
    np.testing.assert_allclose(ang, 2.0 * spin_axis, atol=1e-6, err_msg="payload angular damping")
    blin, bang = p.getBaseVelocity(box, physicsClientId=c)
    assert np.linalg.norm(blin) < 0.99 * np.linalg.norm([0.3, -0.2, 0.1]) and bang[2] < 0.99 * 2.0


# ---------------------------------------------------------------------------------------- inertia
@pytest.mark.parametrize("scenario", ["two_bar", "three_triangle", "six_hexagon.toml"])
def test_payload_inertia_is_the_payload_body(scenario):
    if scenario.endswith(".toml"):
        scenario = str(Path(__file__).parent / "data" / scenario)
    w = World(load_scenario(scenario), 240.0, 120.0)
    try:
        info = p.getDynamicsInfo(w.payload, -1, physicsClientId=w.client)
        body = w.payload_body
        assert info[0] == pytest.approx(body.mass)
        np.testing.assert_allclose(info[2], body.principal_moments, rtol=1e-9)
        np.testing.assert_allclose(info[3], body.com, atol=1e-12)  # the inertial frame sits at the COM
        R_in = np.reshape(p.getMatrixFromQuaternion(info[4]), (3, 3))
        np.testing.assert_allclose(R_in, body.principal_axes, atol=1e-9)
        # and the moments are the inertia's: R diag(moments) R^T = I about the COM (payload axes)
        np.testing.assert_allclose(R_in @ np.diag(info[2]) @ R_in.T, body.inertia, atol=1e-12)
    finally:
        w.close()


def _urdf_inertias(path):
    out = {}
    for link in ET.parse(path).getroot().iter("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        i = inertial.find("inertia").attrib
        out[link.get("name")] = (float(inertial.find("mass").get("value")),
                                 [float(i["ixx"]), float(i["iyy"]), float(i["izz"])])
    return out


def test_vehicle_inertias_come_from_the_urdf(world):
    """With URDF_USE_INERTIA_FROM_FILE the links' inertias are the URDF's; without it PyBullet
    derives them from the collision shapes (the fact: the control load differs)."""
    c = world.client
    expected = _urdf_inertias(world.vehicle.urdf_path)
    control = _load_default_vehicle(world, [5, 5, 2], inertia_from_file=False)
    differs = False
    for uid in world.robots:
        names = {-1: p.getBodyInfo(uid, physicsClientId=c)[0].decode()}
        names.update({j: p.getJointInfo(uid, j, physicsClientId=c)[12].decode()
                      for j in range(p.getNumJoints(uid, physicsClientId=c))})
        for link, name in names.items():
            mass, diag = expected[name]
            info = p.getDynamicsInfo(uid, link, physicsClientId=c)
            assert info[0] == pytest.approx(mass), name
            np.testing.assert_allclose(info[2], diag, rtol=1e-9, err_msg=name)
            ctrl = p.getDynamicsInfo(control, link, physicsClientId=c)
            differs |= not np.allclose(ctrl[2], diag, rtol=1e-3)
    assert differs, "without the flag PyBullet used the URDF inertias too: the fact did not reproduce"


# ------------------------------------------------------------------------------ inertial frames
def test_base_pose_is_the_inertial_frame(world):
    """getBasePositionAndOrientation gives the payload's COM, not its geometric frame: the bar's
    collision box (centred on the geometric centroid) has its AABB centre at the mission start,
    0.2 m from the reported base position, which is start + com."""
    c = world.client
    start = np.asarray(world.scenario.mission.start)
    com = np.asarray(world.scenario.payload.com)
    base_pos, _ = p.getBasePositionAndOrientation(world.payload, physicsClientId=c)
    # PyBullet's coordinates are the team's, plus its slot origin (sim/client.py)
    np.testing.assert_allclose(np.array(base_pos) - world.origin, start + com, atol=1e-9)
    lo, hi = p.getAABB(world.payload, physicsClientId=c)
    np.testing.assert_allclose((np.array(lo) + np.array(hi)) / 2 - world.origin, start, atol=1e-6)
    ps = world.payload_state()
    np.testing.assert_allclose(ps.position, start, atol=1e-9)
    np.testing.assert_allclose(ps.com_position, start + com, atol=1e-9)
    # the vehicles' inertial frames coincide with their URDF frames (so no shift is needed there)
    for uid in world.robots:
        for link in [-1, world.gripper_link]:
            np.testing.assert_allclose(p.getDynamicsInfo(uid, link, physicsClientId=c)[3], 0.0, atol=1e-12)
        ls = p.getLinkState(uid, world.gripper_link, computeForwardKinematics=1, physicsClientId=c)
        # the link frame's position (ls[4]) comes back in float32 precision (6e-5 m steps at the
        # slot's 528 m): equal to the COM (ls[0], double) to that precision
        np.testing.assert_allclose(ls[0], ls[4], atol=1e-4)
        assert np.float32(ls[4][0]) == ls[4][0], "ls[4] is no longer float32: World may read it again"


def test_grippers_start_on_their_grasp_points(world):
    ps, team = world.payload_state(), world.team_state()
    target = ps.position + world.scenario.payload.grasp_points @ ps.rotation.T
    np.testing.assert_allclose(team.gripper_position, target, atol=1e-9)


# ----------------------------------------------------------------- forces last one stepSimulation
def test_external_force_and_torque_last_one_step(free_world):
    w, c = free_world, free_world.client
    m = w.payload_body.mass
    dt = w.physics_dt
    moments = w.payload_body.principal_moments
    k = int(np.argmax(moments))
    com, quat = p.getBasePositionAndOrientation(w.payload, physicsClientId=c)
    R_in = np.reshape(p.getMatrixFromQuaternion(quat), (3, 3))
    spin_world = R_in[:, k]  # a principal axis in world axes
    force = np.array([2.0, -1.0, 3.0])
    torque = 0.01 * spin_world
    p.applyExternalForce(w.payload, -1, force.tolist(), list(com), p.WORLD_FRAME, physicsClientId=c)
    p.applyExternalTorque(w.payload, -1, torque.tolist(), p.WORLD_FRAME, physicsClientId=c)
    _run(w, 1)
    lin1, ang1 = (np.array(v) for v in p.getBaseVelocity(w.payload, physicsClientId=c))
    np.testing.assert_allclose(lin1, force / m * dt, rtol=1e-9)
    np.testing.assert_allclose(ang1, torque / moments[k] * dt, rtol=1e-6, atol=1e-12)
    _run(w, 20)
    lin2, ang2 = (np.array(v) for v in p.getBaseVelocity(w.payload, physicsClientId=c))
    np.testing.assert_allclose(lin2, lin1, rtol=1e-9, err_msg="the external force acted again")
    np.testing.assert_allclose(ang2, ang1, rtol=1e-6, atol=1e-12, err_msg="the external torque acted again")


def test_torque_control_lasts_one_step(free_world):
    """A TORQUE_CONTROL joint torque set once acts for one stepSimulation: afterwards the free
    vehicle's kinetic energy stays put; re-applied every step (the control), it keeps growing."""
    w, c = free_world, free_world.client
    energy = _Energy(w)
    once, every = w.robots
    for uid in (once, every):
        p.setJointMotorControlArray(uid, w.arm_joint_ids, p.TORQUE_CONTROL, forces=[0.05, -0.03], physicsClientId=c)
    _run(w, 1)
    e1 = energy(once)
    assert e1 > 0
    for _ in range(30):
        p.setJointMotorControlArray(every, w.arm_joint_ids, p.TORQUE_CONTROL, forces=[0.05, -0.03], physicsClientId=c)
        p.stepSimulation(physicsClientId=c)
    # (semi-implicit integration of the fast arm drifts the energy by ~0.1% in 30 steps; a torque
    # that kept acting would multiply it by ~30^2)
    assert energy(once) == pytest.approx(e1, rel=5e-3)
    assert energy(every) > 100 * e1


def test_world_step_reapplies_actuation_every_substep():
    """World.step holds its Actuation over all substeps: with 4 substeps and gravity off, the team's
    total linear momentum (vehicles + payload; the grasps are internal) grows by F * (4 physics_dt)
    = F * dt, not by F * physics_dt (1% tolerance: the grasp solver moves momentum by ~0.1%)."""
    w = World(load_scenario("two_bar"), physics_hz=240.0, control_hz=60.0)
    try:
        assert w.substeps == 4
        p.setGravity(0, 0, 0, physicsClientId=w.client)
        energy = _Energy(w)
        n = w.n_agents

        def momentum():
            lin = np.array(p.getBaseVelocity(w.payload, physicsClientId=w.client)[0])
            return w.payload_body.mass * lin + sum(energy.linear_momentum(uid) for uid in w.robots)

        force = np.zeros((n, 3))
        force[0] = [1.0, -2.0, 5.0]  # world axes
        p0 = momentum()
        w.step(Actuation(force, np.zeros((n, 3)), np.zeros((n, 2)), force_in_world=True))
        np.testing.assert_allclose(momentum() - p0, force[0] * w.dt, rtol=1e-2, atol=1e-4)
        body = np.zeros((n, 3))
        body[1, 2] = 4.0  # thrust along the base z (a level base: world z)
        p1 = momentum()
        w.step(Actuation(body, np.zeros((n, 3)), np.zeros((n, 2))))
        np.testing.assert_allclose(momentum() - p1, [0, 0, 4.0 * w.dt], rtol=1e-2, atol=1e-4)
    finally:
        w.close()


# ------------------------------------------------------------------------------ joint motors
def test_default_joint_motors_are_disabled(free_world):
    """PyBullet drives every revolute joint with a velocity motor towards 0 rad/s unless disabled:
    our arm joints spin freely (kinetic energy kept, no motor torque applied); the control vehicle
    with its default motors is braked."""
    w, c = free_world, free_world.client
    energy = _Energy(w)
    control = _load_default_vehicle(w, [5, 5, 2], disable_motors=False)
    for uid in w.robots + [control]:
        _set_motion(w, uid, [0, 0, 0], [0, 0, 0], [2.0, -2.0])
    e0 = {uid: energy(uid) for uid in w.robots + [control]}
    _run(w, 120)
    for uid in w.robots:
        assert energy(uid) == pytest.approx(e0[uid], rel=1e-3)
        for j in w.arm_joint_ids:
            assert p.getJointState(uid, j, physicsClientId=c)[3] == 0.0, "a joint motor applied torque"
    assert energy(control) < 0.9 * e0[control], "the control's default motors did not brake: fact not reproduced"


# ------------------------------------------------------------------------------ grasp constraints
def test_grasp_constraint_max_force_raised(world):
    c = world.client
    assert GRASP_MAX_FORCE > PYBULLET_DEFAULT_MAX_FORCE
    for cid in world.constraints:
        info = p.getConstraintInfo(cid, physicsClientId=c)
        assert info[4] == p.JOINT_FIXED
        assert info[10] == pytest.approx(GRASP_MAX_FORCE)
    fresh = p.createConstraint(world.robots[0], -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 1],
                               physicsClientId=c)
    assert p.getConstraintInfo(fresh, physicsClientId=c)[10] == pytest.approx(PYBULLET_DEFAULT_MAX_FORCE)


@pytest.mark.parametrize("scenario", ["two_bar", "three_triangle"])
def test_grasp_wrench_obeys_newton_euler(scenario):
    """World.grasp_wrench (force and moment about the grasp point that each gripper applies on the
    payload, world axes) against the payload's own motion: sum f + m g = m dv/dt exactly, and
    sum (r_i - r_com) x f_i + m_i = d(I omega)/dt (within 1e-3 N m over the first two steps from
    rest, while omega x I omega is negligible). A push on drone_0 makes every component non-zero."""
    w = World(load_scenario(scenario), 240.0, 120.0)
    try:
        n, body = w.n_agents, w.payload_body
        m = body.mass
        force = np.zeros((n, 3))
        force[:, 2] = w.vehicle.mass * 9.81 + m * 9.81 / n
        force[0] += [3.0, -2.0, 1.0]
        act = Actuation(force, np.zeros((n, 3)), np.zeros((n, 2)), force_in_world=True)
        for k in range(2):
            ps0 = w.payload_state()
            L0 = ps0.rotation @ body.inertia @ ps0.rotation.T @ ps0.angular_velocity
            w.step(act)
            ps1 = w.payload_state()
            L1 = ps1.rotation @ body.inertia @ ps1.rotation.T @ ps1.angular_velocity
            f, mom = w.grasp_wrench[:, :3], w.grasp_wrench[:, 3:]
            np.testing.assert_allclose(f.sum(axis=0) + m * np.array([0, 0, -9.81]),
                                       m * (ps1.linear_velocity - ps0.linear_velocity) / w.dt, atol=1e-6,
                                       err_msg=f"step {k}: Newton")
            grasp = ps1.position + w.scenario.payload.grasp_points @ ps1.rotation.T
            total = (np.cross(grasp - ps1.com_position, f) + mom).sum(axis=0)
            dL = (L1 - L0) / w.dt
            assert np.linalg.norm(total - dL) < 1e-3, (
                f"step {k}: grasp moments about the COM {total} N m but d(I omega)/dt = {dL} N m")
    finally:
        w.close()


def test_reset_restores_the_initial_configuration(world):
    start_team, start_payload = world.team_state(), world.payload_state()
    n = world.n_agents
    world.step(Actuation(np.tile([1.0, 0, 30.0], (n, 1)), np.full((n, 3), 0.05), np.full((n, 2), 0.2),
                         force_in_world=True))
    for _ in range(30):
        world.step(Actuation(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 2))))
    assert not np.allclose(world.team_state().position, start_team.position, atol=1e-3)
    world.reset()
    assert world.time == 0.0
    team, ps = world.team_state(), world.payload_state()
    np.testing.assert_allclose(team.position, start_team.position, atol=1e-12)
    np.testing.assert_allclose(team.joint_position, start_team.joint_position, atol=1e-12)
    np.testing.assert_allclose(ps.position, start_payload.position, atol=1e-12)
    for v in (team.linear_velocity, team.angular_velocity, team.joint_velocity, ps.linear_velocity,
              ps.angular_velocity):
        np.testing.assert_array_equal(v, 0.0)
