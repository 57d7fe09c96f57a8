"""The env step's arithmetic (`envs/core.py`, written over the batch axis) against the task's formulas
written out per agent (the tables of `envs/transport.py`): observations, applied input, rewards,
on a flown episode in local odometry frames, both action modes, noise-free (so that every number
has a closed-form value from the ground truth)."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.envs.transport import RewardWeights as W
from coop_aerial_env.sim.rotations import euler_rate_matrix, euler_to_matrix, matrix_to_euler, rot_z, wrap_angle


def _expected_obs(env, truth, tau, t):
    """Each agent's observation from the ground truth, agent by agent."""
    offsets, model = env.offsets, env.model
    q_meas, qd_meas = [], []
    for i in range(env.n):
        r = rot_z(offsets.yaw[i])
        q, qd = truth.q[i], truth.qdot[i]
        qm = np.concatenate([r.T @ (q[:3] - offsets.translation[i]), q[3:5], [wrap_angle(q[5] - offsets.yaw[i])], q[6:]])
        qdm = np.concatenate([r.T @ qd[:3], qd[3:]])
        q_meas.append(qm)
        qd_meas.append(qdm)
    comm = []
    for i in range(env.n):
        qp, v = model.from_paper(q_meas[i], qd_meas[i])
        _, rot, lin, ang = model.gripper_pose_twist(qp, v)
        comm.append(np.concatenate([lin, ang, matrix_to_euler(rot)[:2]]))
    ref = env.mission.at(t)
    tail = np.concatenate([ref.position, matrix_to_euler(ref.rotation), ref.linear_velocity, ref.angular_velocity,
                           [ref.phase == 0, ref.phase == 1, t / env.scenario.mission.duration]])
    return [np.concatenate([q_meas[i], qd_meas[i], tau[i]] + [comm[j] for j in range(env.n) if j != i] + [tail])
            for i in range(env.n)]


def _expected_tau(env, a, base_rotation):
    veh = env.vehicle
    out = []
    for i in range(env.n):
        if env.action_mode == "thrust":
            rotors = (a[i, :4] + 1.0) / 2.0 * veh.max_thrust
            w = veh.allocation @ rotors
            out.append(np.concatenate([[0.0, 0.0], w, a[i, 4:6] * veh.max_joint_torque]))
        else:
            f_world = rot_z(env.offsets.yaw[i]) @ (a[i, :3] * veh.wrench_max_force)
            out.append(np.concatenate([base_rotation[i].T @ f_world, a[i, 3:6] * veh.wrench_max_torque,
                                       a[i, 6:8] * veh.max_joint_torque]))
    return out


@pytest.mark.parametrize("scenario,action_mode", [("three_triangle", "thrust"), ("two_bar", "wrench")])
def test_observations_and_rewards_follow_the_formulas(scenario, action_mode):
    env = coop_aerial_env.parallel_env(scenario=scenario, action_mode=action_mode, noise="none", frames="local")
    obs, infos = env.reset(seed=4)
    tracker = TeamTracker(env)
    truth = infos["drone_0"]["ground_truth"]
    zeros = [np.zeros(8)] * env.n
    for i, exp in enumerate(_expected_obs(env, truth, zeros, 0.0)):
        np.testing.assert_allclose(obs[f"drone_{i}"], exp, rtol=0, atol=1e-12)
    for step in range(80):
        act = tracker.act() if action_mode == "thrust" else {a: np.random.default_rng(step).uniform(-0.3, 0.3, 8)
                                                             for a in env.possible_agents}
        a = np.clip(np.array([act[ag] for ag in env.possible_agents], dtype=float), -1, 1)
        base_rotation = [euler_to_matrix(q[3:6]) for q in truth.q]  # the attitude before the step
        obs, rew, term, trunc, infos = env.step(act)
        truth = infos["drone_0"]["ground_truth"]
        t = infos["drone_0"]["time"]
        tau = _expected_tau(env, a, base_rotation)
        for i, exp in enumerate(_expected_obs(env, truth, tau, t)):
            np.testing.assert_allclose(obs[f"drone_{i}"], exp, rtol=0, atol=1e-9, err_msg=f"step {step} agent {i}")
        ref = env.mission.at(t)
        pos_err = np.linalg.norm(truth.payload_position - ref.position)
        c = (np.trace(ref.rotation.T @ truth.payload_rotation) - 1) / 2
        att_err = np.arccos(np.clip(c, -1, 1))
        for i, ag in enumerate(env.possible_agents):
            want = (W.healthy_reward - W.position * pos_err - W.attitude * att_err - W.control * np.mean(a[i] ** 2)
                    - W.crash_penalty * ("crash" in infos[ag]))
            assert rew[ag] == pytest.approx(want, abs=1e-12), f"step {step} agent {ag}"
        if any(term.values()) or any(trunc.values()):
            break
    env.close()


def test_euler_rates_of_the_truth_are_the_inverse_of_the_rate_matrix():
    """qdot's Euler rates (sim/truth.py, closed form) satisfy omega_body = W(phi, theta) d(angles)/dt."""
    env = coop_aerial_env.parallel_env(scenario="two_bar", noise="none")
    env.reset(seed=0)
    tracker = TeamTracker(env)
    for _ in range(30):
        *_, infos = env.step(tracker.act())
    team = env.world.team_state()
    truth = infos["drone_0"]["ground_truth"]
    for i in range(env.n):
        omega_body = team.rotation[i].T @ team.angular_velocity[i]
        np.testing.assert_allclose(euler_rate_matrix(truth.q[i, 3:6]) @ truth.qdot[i, 3:6], omega_body, atol=1e-13)
    env.close()
