"""Odometry frames (SPEC "Conventions"): each agent measures position and yaw in its own frame,
p_odom = Rz(yaw)^T (p_world - translation), yaw_odom = yaw - offset; roll and pitch are common;
the leader's frame is the world frame; frames="shared" gives every agent the world frame. And the
ground truth's rho and heading agree with the true gripper poses."""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.control.tracking import TeamTracker

SCENARIOS = ("two_bar", "three_triangle")


def rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def true_rpy(R: np.ndarray) -> np.ndarray:
    """ZYX roll, pitch, yaw of a world <- body rotation (independent of the package's helper)."""
    return np.array([np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(np.clip(R[2, 0], -1, 1)), np.arctan2(R[1, 0], R[0, 0])])


def check_observed_pose(env, obs, infos):
    """Every agent's observed x, y, z, roll, pitch, yaw and linear velocity vs the true ones mapped
    by its frame offset (noise "none")."""
    team = env.world.team_state()
    sl = infos[env.possible_agents[0]]["obs_slices"]
    for i, agent in enumerate(env.possible_agents):
        off = infos[agent]["frame_offset"]
        d, gamma = np.asarray(off["translation"]), float(off["yaw"])
        q = obs[agent][sl["q"]]
        qd = obs[agent][sl["qdot"]]
        np.testing.assert_allclose(q[:3], rz(gamma).T @ (team.position[i] - d), atol=1e-9,
                                   err_msg=f"{agent}: position in its odometry frame")
        rpy = true_rpy(team.rotation[i])
        np.testing.assert_allclose(q[3:5], rpy[:2], atol=1e-9, err_msg=f"{agent}: roll, pitch")
        assert abs(wrap(q[5] - (rpy[2] - gamma))) < 1e-9, f"{agent}: yaw {q[5]} vs {rpy[2]} - {gamma}"
        np.testing.assert_allclose(qd[:3], rz(gamma).T @ team.linear_velocity[i], atol=1e-9,
                                   err_msg=f"{agent}: velocity in its odometry axes")
        np.testing.assert_allclose(q[6:8], team.joint_position[i], atol=1e-9, err_msg=f"{agent}: joints")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_local_frames_map_true_pose(make_env, scenario):
    env = make_env(scenario=scenario, noise="none", frames="local")
    obs, infos = env.reset(seed=5)
    off0 = infos["drone_0"]["frame_offset"]
    assert np.array_equal(off0["translation"], np.zeros(3)) and off0["yaw"] == 0.0, "the leader's frame is the world"
    for agent in env.possible_agents[1:]:
        off = infos[agent]["frame_offset"]
        assert np.linalg.norm(off["translation"]) > 0 and off["yaw"] != 0.0, f"{agent}: no offset drawn"
        assert np.all(np.abs(off["translation"]) <= [1.0, 1.0, 0.2]) and abs(off["yaw"]) <= np.pi
    check_observed_pose(env, obs, infos)
    tracker = TeamTracker(env, hold=True)
    for k in range(60):
        obs, _, _, _, infos = env.step(tracker.act())
        if k % 20 == 19:
            check_observed_pose(env, obs, infos)
    gt = infos["drone_0"]["ground_truth"]
    for i, agent in enumerate(env.possible_agents):
        np.testing.assert_array_equal(gt.frame_translation[i], infos[agent]["frame_offset"]["translation"])
        assert gt.frame_yaw[i] == infos[agent]["frame_offset"]["yaw"]


def test_shared_frames_are_the_world(make_env):
    env = make_env(scenario="three_triangle", noise="none", frames="shared")
    obs, infos = env.reset(seed=5)
    for agent in env.possible_agents:
        assert np.array_equal(infos[agent]["frame_offset"]["translation"], np.zeros(3))
        assert infos[agent]["frame_offset"]["yaw"] == 0.0
    check_observed_pose(env, obs, infos)
    team = env.world.team_state()
    for i, agent in enumerate(env.possible_agents):
        np.testing.assert_allclose(obs[agent][:3], team.position[i], atol=1e-12)


def test_communicated_gripper_data_do_not_depend_on_frames(make_env):
    """The `others` block (gripper twist in its own gripper frame, gripper roll and pitch) is
    invariant to the odometry frames: with noise "none" and the same (thrust-mode, body-frame)
    actions, local and shared frames give the same values."""
    env_l = make_env(scenario="three_triangle", noise="none", frames="local")
    env_s = make_env(scenario="three_triangle", noise="none", frames="shared")
    obs_l, infos = env_l.reset(seed=9)
    obs_s, _ = env_s.reset(seed=9)
    sl = infos["drone_0"]["obs_slices"]["others"]
    tracker = TeamTracker(env_l, hold=True)
    for _ in range(30):
        act = tracker.act()
        act = {a: np.clip(v + 0.05, -1, 1).astype(np.float32) for a, v in act.items()}  # some motion
        obs_l, *_ = env_l.step(act)
        obs_s, *_ = env_s.step(act)
    for agent in env_l.possible_agents:
        np.testing.assert_allclose(obs_l[agent][sl], obs_s[agent][sl], atol=1e-8, err_msg=agent)
        assert np.any(np.abs(obs_l[agent][sl]) > 1e-4), "the check saw no motion at all"


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_ground_truth_rho_and_heading(make_env, scenario):
    """rho[i, j] = R_gi^T (p_gj - p_gi) and R_gi^T R_gj = Rz(heading[i, j]) from the true gripper
    poses, and both agree with the grasp layout on the true payload (rigid grasp)."""
    from coop_aerial_env.sim.scenario import initial_base_layout

    env = make_env(scenario=scenario, noise="none", frames="local")
    env.reset(seed=2)
    tracker = TeamTracker(env, hold=True)
    for _ in range(120):
        _, _, _, _, infos = env.step(tracker.act())
    gt = infos["drone_0"]["ground_truth"]
    team = env.world.team_state()
    gp, gr = team.gripper_position, team.gripper_rotation
    _, grasp_yaw = initial_base_layout(env.scenario.payload)
    g = env.grasp_points
    n = env.n
    assert gt.rho.shape == (n, n, 3) and gt.heading.shape == (n, n)
    for i in range(n):
        for j in range(n):
            np.testing.assert_allclose(gt.rho[i, j], gr[i].T @ (gp[j] - gp[i]), atol=1e-12)
            # rigid grasp: R_gi = R_o Rz(yaw_i), so rho[i, j] = Rz(yaw_i)^T (g_j - g_i), payload frame
            np.testing.assert_allclose(gt.rho[i, j], rz(grasp_yaw[i]).T @ (g[j] - g[i]),
                                       atol=2e-3, err_msg=f"rho[{i},{j}] vs the grasp layout")
            rel = gr[i].T @ gr[j]
            np.testing.assert_allclose(rel, rz(gt.heading[i, j]), atol=1e-3, err_msg=f"heading[{i},{j}]")
            assert abs(wrap(gt.heading[i, j] - (grasp_yaw[j] - grasp_yaw[i]))) < 1e-3, f"heading[{i},{j}]"
    np.testing.assert_allclose(gt.centroid, gt.rho[0].mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(gt.centroid, rz(grasp_yaw[0]).T @ (-g[0]), atol=2e-3)
    assert gt.payload_mass == env.scenario.payload.mass
    np.testing.assert_array_equal(gt.payload_com_offset, env.scenario.payload.com)
