"""The sliding-mode controller's model terms (eqs. 8-10), the rotor allocation and the state filter
of the baseline (issue 5), checked against Pinocchio and the simulator's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.policy import BaselinePolicy
from baselines.sliding_mode import PayloadModel, SlidingModeController, allocate_rotors
from baselines.state_filter import AgentStateFilter
from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.sim.vehicle import GRAVITY, load_vehicle


def test_allocation_reproduces_a_feasible_wrench_and_gives_up_yaw_first():
    veh = load_vehicle()
    w = np.array([20.0, 0.2, -0.3, 0.05])
    rotors, sat = allocate_rotors(veh, w[0], w[1:])
    assert not sat
    np.testing.assert_allclose(veh.allocation @ rotors, w, atol=1e-9)
    # a yaw torque beyond the rotors' authority is reduced, thrust and roll/pitch kept
    rotors, sat = allocate_rotors(veh, 20.0, np.array([0.2, -0.3, 5.0]))
    got = veh.allocation @ rotors
    np.testing.assert_allclose(got[:3], [20.0, 0.2, -0.3], atol=1e-9)
    assert 0.0 < got[3] < 5.0 and not sat
    assert np.all(rotors >= 0.0) and np.all(rotors <= veh.max_thrust)


def test_payload_terms_of_eqs_8_to_10():
    """G = g + J^T [c m g e3; 0] (eq. 10 about the COM); D = M + J^T cE+ H E^-T J adds the payload
    share's mass c m to the base's translational inertia (eq. 9). (D is not symmetric: eq. 6's
    E^+ with Pi is not E^-1 for a single grasp.)"""
    veh = load_vehicle()
    model = RobotModel(veh.urdf_path)
    ctl = SlidingModeController(veh.urdf_path)
    q, v = model.from_paper(np.array([0.1, 0.2, 0.6, 0.02, -0.03, 0.4, -1.5, 0.05]), np.zeros(8))
    r = np.array([[0.0, 0.6, 0.05], [0.0, -0.2, 0.05]])
    c = np.array([0.25, 0.75])  # sum c r = 0 in x, y
    payload = PayloadModel.point_masses(0.5, r, c, 1)
    robot = ctl.model_terms(q, v, None)
    full = ctl.model_terms(q, v, payload)
    np.testing.assert_allclose(robot.G, model.gravity(q), atol=1e-9)
    np.testing.assert_allclose(robot.D, model.mass_matrix(q), atol=1e-9)
    J = model.gripper_jacobian(q, "world_aligned")
    np.testing.assert_allclose(full.G - robot.G, J.T @ np.array([0, 0, 0.75 * 0.5 * GRAVITY, 0, 0, 0]), atol=1e-9)
    np.testing.assert_allclose((full.D - robot.D)[:3, :3], 0.75 * 0.5 * np.eye(3), atol=1e-9)
    # the payload share's mass appears in the base's translational inertia
    assert full.D[2, 2] - robot.D[2, 2] == pytest.approx(0.75 * 0.5, rel=1e-6)


def test_team_hover_force_carries_vehicles_and_payload(make_env):
    """At the start, with the true payload, the agents' commanded vertical forces (eq. 34 in wrench
    mode, world axes) add up to the weight of the vehicles and the payload (ground truth)."""
    env = make_env(scenario="two_bar", action_mode="wrench", noise="none", frames="local")
    obs, infos = env.reset(seed=1)
    gt = infos["drone_0"]["ground_truth"]
    policy = BaselinePolicy(env, "nominal", nominal_mass=gt.payload_mass, smoothing=None)
    policy.reset()
    acts = policy.act(obs)
    fz = sum(acts[a][2] * env.vehicle.wrench_max_force for a in env.possible_agents)  # odometry z = world z
    total = (env.n * env.vehicle.mass + gt.payload_mass) * GRAVITY
    assert fz == pytest.approx(total, rel=0.02)


def test_state_filter_passes_noise_free_data_and_beats_paper_noise(make_env):
    """Noise-free: the filter returns the measurement. Paper noise, hovering with the baseline: the
    filtered position is within a few cm of the truth while the raw measurement is 0.2 m off."""
    env = make_env(scenario="two_bar", noise="none")
    f = AgentStateFilter(env.noise.q_std, env.noise.qdot_std, env.vehicle.mass, env.dt)
    q, qd = np.arange(8.0), np.ones(8)
    f.reset(q, qd)
    s = f.update(q + 0.1, qd, np.zeros(8))
    np.testing.assert_array_equal(s.q, q + 0.1)
    env = make_env(scenario="tests/data/baseline_two_bar_short.toml", noise="paper", frames="shared")
    obs, infos = env.reset(seed=2)
    policy = BaselinePolicy(env, "nominal")
    policy.reset()
    sl = env.obs_slices["q"]
    truth = infos["drone_0"]["ground_truth"].q[0]
    raw, filt = [], []
    for k in range(360):
        actions = policy.act(obs)  # filters obs, whose true state is `truth`
        raw.append(obs["drone_0"][sl][:3] - truth[:3])
        if k >= 120:  # after the filter's start-up
            filt.append(policy.state.q[0, :3] - truth[:3])
        obs, _, terms, _, infos = env.step(actions)
        assert not any(terms.values())
        truth = infos["drone_0"]["ground_truth"].q[0]
    raw_rms = np.sqrt(np.mean(np.square(raw), axis=0))
    filt_rms = np.sqrt(np.mean(np.square(filt), axis=0))
    assert np.all(raw_rms[:2] > 0.15)
    assert np.all(filt_rms < 0.05), filt_rms


def test_roll_projection_keeps_feasible_rolls_and_removes_the_fight():
    """P = X^T (X X^T)^+ X: idempotent, symmetric; a roll pattern of a payload tilt passes unchanged;
    the uniform pattern (every body rolled the same way: a yaw moment the grasp cannot take) is
    removed on a symmetric triangle; on a bar only opposite rolls survive."""
    from baselines.sliding_mode import roll_projection

    tri = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    P = roll_projection(tri)
    np.testing.assert_allclose(P @ P, P, atol=1e-12)
    np.testing.assert_allclose(P, P.T, atol=1e-12)
    X = np.vstack([np.cos(tri), np.sin(tri)])
    feasible = X.T @ np.array([0.03, -0.05])
    np.testing.assert_allclose(P @ feasible, feasible, atol=1e-12)
    np.testing.assert_allclose(P @ np.full(3, 0.1), 0.0, atol=1e-12)
    np.testing.assert_allclose(roll_projection(np.array([0.0, np.pi])) @ np.array([0.1, 0.02]), [0.04, -0.04],
                               atol=1e-12)


def test_body_rolls_follow_the_payload_tilt_in_the_simulator(make_env):
    """Ground truth for the assumption behind the consistent roll: with rigid grasps and pitch-only arm
    joints, each body's joint axis (body y) stays the gripper's y axis, and the measured body rolls
    form a feasible pattern (P phi = phi) while the payload tilts (three_triangle, 0.17 rad
    horizontal-axis manoeuvre, flown by the tracking controller, noise-free)."""
    from baselines.planner import grasp_yaws
    from baselines.sliding_mode import roll_projection
    from coop_aerial_env.control.tracking import TeamTracker
    from coop_aerial_env.sim.rotations import euler_to_matrix, rot_z
    from coop_aerial_env.sim.scenario import load_scenario

    env = make_env(scenario=load_scenario("three_triangle").with_mission(pe_tilt_amplitude=0.17), noise="none")
    env.reset(seed=0)
    tracker = TeamTracker(env)
    yaws = grasp_yaws(env.scenario)
    P = roll_projection(yaws)
    worst_axis, worst_rel, peak = 0.0, 0.0, 0.0
    for _ in range(int(4.0 / env.dt)):
        _, _, term, _, infos = env.step(tracker.act())
        assert not any(term.values())
        gt = infos["drone_0"]["ground_truth"]
        for k in range(env.n):
            R_b = euler_to_matrix(gt.q[k, 3:6])
            y_grip = gt.payload_rotation @ rot_z(yaws[k]) @ np.array([0.0, 1.0, 0.0])
            worst_axis = max(worst_axis, float(np.linalg.norm(R_b[:, 1] - y_grip)))
        phi = gt.q[:, 3]
        if np.linalg.norm(phi) > 0.05:
            worst_rel = max(worst_rel, float(np.linalg.norm(P @ phi - phi) / np.linalg.norm(phi)))
        peak = max(peak, float(np.abs(phi).max()))
    assert peak > 0.1, f"the manoeuvre did not roll the bodies ({peak:.3f} rad)"
    assert worst_axis < 2e-3, f"body y left the gripper's y axis by {worst_axis:.2e}"
    # phi_k = theta . x_k is first order in the tilt: at 0.17 rad the second-order terms are ~0.17 of
    # it; a fighting (uniform) pattern would give 1
    assert worst_rel < 0.1, f"measured rolls are not a payload-tilt pattern: {worst_rel:.3f}"
