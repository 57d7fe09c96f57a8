"""`TreeWorld` (sim/tree_world.py): the team as one multibody tree, against `World` and physics.

Each check has its control case: the constraint `World` for the grasp compliance, PyBullet's own
joint force/torque sensor for the wrench, a world without the kinematics refresh for the force
direction.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from coop_aerial_env.bench import polygon_scenario
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.envs.transport import CoopAerialParallelEnv
from coop_aerial_env.sim.scenario import load_scenario
from coop_aerial_env.sim.tree_world import TreeWorld
from coop_aerial_env.sim.world import Actuation, World

SCENARIOS = ("two_bar", "three_triangle")


def _scenario(name):
    return polygon_scenario(int(name.split("_")[1])) if name.startswith("polygon_") else load_scenario(name)


def _grasp_errors(env) -> tuple[float, float]:
    """Largest gripper distance from its grasp point (m) and ||R_expected^T R_gripper - I|| now."""
    team, payload = env.world.team_state(), env.world.payload_state()
    d = team.gripper_position - (payload.position + env.grasp_points @ payload.rotation.T)
    yaw = env.world._initial["yaw"]
    angle = 0.0
    for i in range(env.n):
        c, s = np.cos(yaw[i]), np.sin(yaw[i])
        expected = payload.rotation @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        rel = expected.T @ team.gripper_rotation[i]
        angle = max(angle, float(np.linalg.norm(rel - np.eye(3))))  # ~ sqrt(2) x the angle; no arccos at 1
    return float(np.linalg.norm(d, axis=1).max()), angle


def _fly(env, steps: int, record=None):
    env.reset(seed=0)
    tracker = TeamTracker(env)
    for k in range(steps):
        before = record(env) if record else None
        _, _, terms, _, infos = env.step(tracker.act())
        assert not any(terms.values()), f"step {k}: crash {infos['drone_0'].get('crash')!r}"
        yield k, before, infos


@pytest.mark.parametrize("name", [*SCENARIOS, "polygon_6"])
def test_initial_state_is_worlds(name):
    """Same bodies, same places: the tree starts in World's initial configuration."""
    scen = _scenario(name)
    tree, world = TreeWorld(scen, control_hz=120.0), World(scen, control_hz=120.0)
    try:
        a, b = tree.team_state(), world.team_state()
        for field in ("position", "rotation", "joint_position", "gripper_position", "gripper_rotation"):
            np.testing.assert_allclose(getattr(a, field), getattr(b, field), atol=1e-8, err_msg=field)
        pa, pb = tree.payload_state(), world.payload_state()
        np.testing.assert_allclose(pa.position, pb.position, atol=1e-12)
        np.testing.assert_allclose(pa.rotation, pb.rotation, atol=1e-12)
        da = p.getDynamicsInfo(tree.team, -1, physicsClientId=tree.client)
        db = p.getDynamicsInfo(world.payload, -1, physicsClientId=world.client)
        assert da[0] == db[0]  # payload mass
        np.testing.assert_allclose(da[2], db[2], rtol=1e-12)  # principal moments
        np.testing.assert_allclose(da[3], db[3], atol=1e-12)  # inertial frame position
        mass = sum(p.getDynamicsInfo(tree.team, j, physicsClientId=tree.client)[0]
                   for j in range(p.getNumJoints(tree.team, physicsClientId=tree.client)))
        assert mass == pytest.approx(scen.n_agents * world.vehicle.mass, rel=1e-12)
    finally:
        tree.close()
        world.close()


def test_grasp_is_rigid_where_the_constraint_yields():
    """Flying the mission's PE swing (2 s, three_triangle, thrust), the tree's grippers stay on
    their grasp points to rounding; the constraint world's drift by micrometres."""
    worst = {}
    for grasp in ("tree", "constraint"):
        env = CoopAerialParallelEnv("three_triangle", noise="none", grasp=grasp)
        errs = [_grasp_errors(env) for _ in _fly(env, 240)]
        worst[grasp] = np.max(errs, axis=0)
        env.close()
    assert worst["tree"][0] < 1e-12 and worst["tree"][1] < 1e-12, worst["tree"]
    assert worst["constraint"][0] > 1e-7, worst["constraint"]


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("action_mode", ["thrust", "wrench"])
def test_grasp_wrench_closes_the_payloads_momentum_balance(scenario, action_mode):
    """Over each control step the payload's momentum changes by the grasp forces and its weight:
    m (v_end - v_start) / dt = sum_i f_i + m g, to rounding; and RNEA's root residual (the force
    the unactuated floating payload would need beyond what the tree gives it) is zero - Pinocchio's
    dynamics of the tree are PyBullet's."""
    env = CoopAerialParallelEnv(scenario, action_mode=action_mode, noise="none", grasp="tree")
    w, m, g = env.world, env.world.payload_body.mass, np.array([0.0, 0.0, -9.81])
    worst, root, load = 0.0, 0.0, 0.0
    for _, v0, infos in _fly(env, 240, record=lambda e: e.world.payload_state().linear_velocity.copy()):
        f = infos["drone_0"]["ground_truth"].grasp_wrench[:, :3]
        v1 = w.payload_state().linear_velocity
        worst = max(worst, float(np.abs(m * (v1 - v0) / w.dt - (f.sum(axis=0) + m * g)).max()))
        root = max(root, float(np.abs(w._wrenches.residual).max()))
        load = max(load, float(np.abs(f).max()))
    env.close()
    assert load > 2.0
    assert worst < 1e-9, f"payload momentum balance off by {worst:.2e} N"
    assert root < 1e-9, f"RNEA root residual {root:.2e}"


def test_pybullet_joint_sensor_misses_the_balance(monkeypatch):
    """The control case for the RNEA wrench (why TreeWorld does not read PyBullet's joint
    force/torque sensor): with the sensors on the grasp joints, their forces miss the payload's
    momentum balance by far more than rounding (btMultiBody adds the velocity-product forces twice)."""
    env = CoopAerialParallelEnv("three_triangle", noise="none", grasp="tree")
    w, m, g = env.world, env.world.payload_body.mass, np.array([0.0, 0.0, -9.81])
    for j in w.grasp_joints:
        p.enableJointForceTorqueSensor(w.team, j, 1, physicsClientId=w.client)
    states, read = [], w._tree_state  # the substep states the world reads, recorded
    monkeypatch.setattr(w, "_tree_state", lambda: states.append(read()) or states[-1])
    worst = 0.0
    env.reset(seed=0)
    tracker = TeamTracker(env)
    for _ in range(240):
        act = tracker.act()
        v0 = w.payload_state().linear_velocity.copy()
        env.step(act)
        # the sensor of the last substep: the gripper-frame wrench on the vehicle; its opposite in world axes
        rot = w.team_state().gripper_rotation
        sensed = np.array([s[2][:3] for s in p.getJointStates(w.team, w.grasp_joints, physicsClientId=w.client)])
        f = -(rot @ sensed[:, :, None])[:, :, 0]
        # the last substep alone: its acceleration from the recorded substep states
        dv = (np.array(states[-1][7:10]) - np.array(states[-2][7:10])) / w.physics_dt
        worst = max(worst, float(np.abs(m * dv - (f.sum(axis=0) + m * g)).max()))
    env.close()
    assert worst > 5e-3, f"the sensor closed the balance to {worst:.1e} N: PyBullet may have fixed it"


def test_link_forces_need_fresh_kinematics(monkeypatch):
    """The control case for TreeWorld's kinematics refresh before applying link forces: without it
    PyBullet applies the thrust along a base attitude one substep old, and the payload's momentum
    balance (computed with the current attitude) opens."""
    env = CoopAerialParallelEnv("two_bar", noise="none", grasp="tree")
    w, m, g = env.world, env.world.payload_body.mass, np.array([0.0, 0.0, -9.81])

    def stale_apply(first=False):  # TreeWorld.apply_substep without the forward-kinematics call
        for link, force, torque in zip(w.base_links, w._forces, w._torques):
            p.applyExternalForce(w.team, link, force, (0.0, 0.0, 0.0), p.LINK_FRAME, physicsClientId=w.client)
            p.applyExternalTorque(w.team, link, torque, p.LINK_FRAME, physicsClientId=w.client)
        p.setJointMotorControlArray(w.team, w._all_arm_joints, p.TORQUE_CONTROL, forces=w._joint_cmd,
                                    physicsClientId=w.client)

    monkeypatch.setattr(w, "apply_substep", stale_apply)
    worst = 0.0
    for _, v0, infos in _fly(env, 120, record=lambda e: e.world.payload_state().linear_velocity.copy()):
        f = infos["drone_0"]["ground_truth"].grasp_wrench[:, :3]
        v1 = w.payload_state().linear_velocity
        worst = max(worst, float(np.abs(m * (v1 - v0) / w.dt - (f.sum(axis=0) + m * g)).max()))
    env.close()
    assert worst > 1e-4, f"stale kinematics closed the balance to {worst:.1e} N"


@pytest.mark.slow
def test_tree_flies_the_constraint_worlds_mission():
    """The same closed-loop mission (TeamTracker, two_bar, thrust, 3 s) in both worlds: the payload
    paths agree to a millimetre and the grasp wrenches to a few per cent of their size - the
    physics differ only by the constraint's compliance."""
    paths, wrenches = {}, {}
    for grasp in ("tree", "constraint"):
        env = CoopAerialParallelEnv("two_bar", noise="none", grasp=grasp)
        rec = [(infos["drone_0"]["ground_truth"].payload_position.copy(),
                infos["drone_0"]["ground_truth"].grasp_wrench.copy()) for _, _, infos in _fly(env, 360)]
        paths[grasp] = np.array([r[0] for r in rec])
        wrenches[grasp] = np.array([r[1] for r in rec])
        env.close()
    assert np.abs(paths["tree"] - paths["constraint"]).max() < 1e-3
    diff = np.sqrt(((wrenches["tree"] - wrenches["constraint"]) ** 2).mean(axis=0))
    size = np.sqrt((wrenches["constraint"] ** 2).mean(axis=0))
    assert np.all(diff < 0.05 * size + 0.02), f"rms difference {diff.round(3)} against rms {size.round(3)}"


def test_custom_polygon_payload_hovers():
    """A 4-point payload (the footprint mesh path) builds, hovers 1 s and holds its grasps."""
    env = CoopAerialParallelEnv(polygon_scenario(4), noise="none", grasp="tree")
    env.reset(seed=0)
    tracker = TeamTracker(env, hold=True)
    for _ in range(120):
        _, _, terms, _, _ = env.step(tracker.act())
        assert not any(terms.values())
    assert _grasp_errors(env)[0] < 1e-12
    # the hover's grasp forces carry the payload's weight
    fz = env.world.grasp_wrench[:, 2].sum()
    assert fz == pytest.approx(env.scenario.payload.mass * 9.81, rel=0.05)
    env.close()


def test_reset_restores_and_lazy_wrench_is_the_step_value():
    env = CoopAerialParallelEnv("two_bar", noise="none", grasp="tree")
    w = env.world
    first = w.team_state()
    record = []
    for _, _, infos in _fly(env, 30):
        record.append((w.grasp_wrench_deferred(), infos["drone_0"]["ground_truth"].grasp_wrench.copy()))
    for deferred, value in record:  # read after later steps: still that step's wrench
        np.testing.assert_array_equal(deferred(), value)
    env.reset(seed=0)
    again = w.team_state()
    np.testing.assert_array_equal(first.position, again.position)
    np.testing.assert_array_equal(first.joint_position, again.joint_position)
    np.testing.assert_array_equal(w.grasp_wrench, np.zeros((2, 6)))
    env.close()


def test_non_finite_state_ends_the_episode_and_reset_rebuilds():
    env = CoopAerialParallelEnv("two_bar", noise="paper", grasp="tree")
    env.reset(seed=0)
    tracker = TeamTracker(env, hold=True)
    env.step(tracker.act())
    act = tracker.act()
    p.resetBaseVelocity(env.world.payload, [np.nan] * 3, [0.0] * 3, physicsClientId=env.world.client)
    obs, _, terms, _, infos = env.step(act)
    assert infos["drone_0"]["crash"] == "non_finite" and all(terms.values())
    assert all(np.all(np.isfinite(o)) for o in obs.values())
    env.reset(seed=0)
    tracker.reset()
    for _ in range(30):
        _, _, terms, _, infos = env.step(tracker.act())
        assert not any(terms.values())
    assert np.all(np.isfinite(infos["drone_0"]["ground_truth"].grasp_wrench))
    env.close()


def test_render_shows_the_team():
    """The tree carries the vehicles' and the payload's visuals: a rendered frame is not empty."""
    from coop_aerial_env.envs.rendering import render_rgb

    world = TreeWorld(load_scenario("three_triangle"), control_hz=120.0)
    try:
        frame = render_rgb(world, 160, 120)
        # the payload's brown (0.55, 0.35, 0.2) and the vehicles' dark body appear
        brown = np.all(np.abs(frame.astype(int) - [140, 89, 51]) < 40, axis=2).sum()
        assert frame.shape == (120, 160, 3) and brown > 50, brown
    finally:
        world.close()


def test_bad_grasp_model_is_refused():
    with pytest.raises(ValueError, match="grasp must be"):
        CoopAerialParallelEnv("two_bar", grasp="weld")
