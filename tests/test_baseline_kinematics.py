"""Inverse kinematics and planner of the baseline (issue 5), against Pinocchio's forward kinematics
and the simulator's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.inverse_kinematics import ArmInverseKinematics, ReachError
from baselines.planner import (FrameEstimator, PayloadPlanner, ReferenceSmoother, GripperTrajectory,
                               geometric_centroid, grasp_yaws, nominal_heading, nominal_rho, plan_gripper)
from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.sim.rotations import rot_z, yaw_of
from coop_aerial_env.sim.vehicle import load_vehicle


@pytest.fixture(scope="module")
def ik():
    v = load_vehicle()
    return ArmInverseKinematics(v.urdf_path, v.arm_nominal), RobotModel(v.urdf_path)


@pytest.mark.parametrize("pitch, gripper_pitch, yaw", [(0.0, 0.0, 0.3), (0.15, 0.0, -2.0), (-0.2, 0.1, 3.0)])
def test_ik_puts_the_gripper_on_target(ik, pitch, gripper_pitch, yaw):
    """Pinocchio's FK of the IK solution gives the requested gripper position, yaw and pitch."""
    solver, model = ik
    target = np.array([0.4, -1.2, 0.7])
    st = solver.solve(target, yaw, np.zeros(3), 0.0, np.zeros(3), roll=0.0, pitch=pitch, gripper_pitch=gripper_pitch)
    q, _ = model.from_paper(st.q, np.zeros(8))
    p, R = model.gripper_pose(q)
    np.testing.assert_allclose(p, target, atol=1e-9)
    assert abs(yaw_of(R) - yaw) < 1e-9 or abs(abs(yaw_of(R) - yaw) - 2 * np.pi) < 1e-9
    assert -np.arcsin(R[2, 0]) == pytest.approx(gripper_pitch, abs=1e-9)
    assert st.q[7] == pytest.approx(solver.arm_nominal[1])  # the elbow holds its nominal angle


def test_ik_feed_forward_is_the_rigid_motion_of_the_arm_offset(ik):
    """The base velocity of the plan is the time derivative of the IK's base position (finite difference)."""
    solver, _ = ik
    yaw0, rate, h = 0.4, 0.7, 1e-6
    v_g = np.array([0.1, -0.05, 0.02])
    a = solver.solve(np.zeros(3), yaw0, v_g, rate, np.zeros(3))
    b = solver.solve(v_g * h, yaw0 + rate * h, v_g, rate, np.zeros(3))
    np.testing.assert_allclose((b.q[:3] - a.q[:3]) / h, a.qdot[:3], atol=1e-5)


def test_arm_angles_round_trip_and_reach_errors(ik):
    solver, model = ik
    rpy = np.array([0.0, 0.1, 0.5])
    base = np.array([1.0, 2.0, 0.6])
    for eta in ([-1.2, -0.4], [-1.57, -0.01], [-0.3, -1.0]):
        q, _ = model.from_paper(np.concatenate([base, rpy, eta]), np.zeros(8))
        p, _ = model.gripper_pose(q)
        np.testing.assert_allclose(solver.arm_angles(base, rpy, p), eta, atol=1e-9)
    with pytest.raises(ReachError, match="reaches"):
        solver.arm_angles(base, rpy, base + rot_z(0.5) @ np.array([0.5, 0.0, 0.0]))
    with pytest.raises(ReachError, match="plane"):
        solver.arm_angles(base, np.zeros(3), base + np.array([0.1, 0.1, -0.05]))
    with pytest.raises(ReachError, match="limit"):
        solver.solve(np.zeros(3), 0.0, np.zeros(3), 0.0, np.zeros(3), pitch=2.0)


def test_layout_kinematics_and_plan_match_ground_truth(make_env):
    """nominal rho/heading and eq. 19-20 from the true centroid reproduce the simulator's truth."""
    env = make_env(scenario="three_triangle", noise="none", frames="local")
    _, infos = env.reset(seed=3)
    gt = infos["drone_0"]["ground_truth"]
    yaws = grasp_yaws(env.scenario)
    planner = PayloadPlanner(env.scenario)
    ref, alpha = planner.at(0.0)
    team = env.world.team_state()
    for i in range(env.n):
        np.testing.assert_allclose(nominal_rho(env.grasp_points, yaws, i), gt.rho[i], atol=2e-3)
        np.testing.assert_allclose(np.cos(nominal_heading(yaws, i) - gt.heading[i]), 1.0, atol=1e-5)
        traj = plan_gripper(ref, alpha, geometric_centroid(gt.rho[i]), yaws[i])
        np.testing.assert_allclose(traj.position, team.gripper_position[i], atol=2e-3)
        assert np.cos(traj.yaw - yaw_of(team.gripper_rotation[i])) == pytest.approx(1.0, abs=1e-5)
    # the follower's frame relation from true rho/heading and the leader's true gripper pose
    for j in range(1, env.n):
        raw = FrameEstimator.raw(_odom(team.gripper_position[j], gt, j),
                                 yaw_of(team.gripper_rotation[j]) - gt.frame_yaw[j], gt.rho[j, 0], gt.heading[j, 0],
                                 rot_z(-gt.frame_yaw[j]) @ team.gripper_rotation[j], team.gripper_position[0],
                                 yaw_of(team.gripper_rotation[0]))
        np.testing.assert_allclose(raw.translation, gt.frame_translation[j], atol=2e-3)
        assert np.cos(raw.yaw - gt.frame_yaw[j]) == pytest.approx(1.0, abs=1e-6)


def _odom(p_world, gt, j):
    return rot_z(gt.frame_yaw[j]).T @ (p_world - gt.frame_translation[j])


def test_reference_smoother_follows_a_velocity_step_smoothly():
    dt = 1 / 120
    sm = ReferenceSmoother(dt, 2.0)
    acc, pos_err = [], []
    for k in range(1200):
        t = k * dt
        raw = GripperTrajectory(np.array([0.5 * t, 0.0, 0.0]), np.array([0.5, 0.0, 0.0]), np.zeros(3), 0.0, 0.0, 0.0)
        out = sm(raw)
        acc.append(out.acceleration[0])
        pos_err.append(out.position[0] - raw.position[0])
    assert max(np.abs(acc)) <= 2 * 2.0 * 0.5 + 1e-9  # 2 omega dv at the step, then decaying
    assert abs(acc[120]) < 0.5 * acc[0]
    assert abs(pos_err[-1]) < 1e-3  # converged onto the raw plan after 10 s
