"""Measurement noise and odometry frames (`sim/noise.py`, SPEC "Measurement noise"): the paper's
standard deviations, presets and scale, seeded draws, and the noise actually seen in observations."""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.sim.noise import FrameRanges, NoiseModel, OdometryFrames

# SPEC: position 0.2 m in x, y, 0.1 m in z; attitude 0.01 rad; joints 0.1 rad; rates twice those
PAPER_Q = np.array([0.2, 0.2, 0.1, 0.01, 0.01, 0.01, 0.1, 0.1])
PAPER_QDOT = 2 * PAPER_Q


def test_presets_and_scale():
    none, paper = NoiseModel.from_option("none"), NoiseModel.from_option("paper")
    assert none.is_zero and not paper.is_zero
    np.testing.assert_array_equal(none.q_std, 0.0)
    np.testing.assert_array_equal(none.qdot_std, 0.0)
    np.testing.assert_allclose(paper.q_std, PAPER_Q)
    np.testing.assert_allclose(paper.qdot_std, PAPER_QDOT)
    half = NoiseModel.from_option(0.5)
    np.testing.assert_allclose(half.q_std, 0.5 * PAPER_Q)
    np.testing.assert_allclose(half.qdot_std, 0.5 * PAPER_QDOT)
    assert NoiseModel.from_option(0).is_zero


@pytest.mark.parametrize("bad", ["loud", -1.0, float("inf"), float("nan"), True, None, [0.1]])
def test_invalid_noise_option_raises(bad):
    with pytest.raises(ValueError, match="noise"):
        NoiseModel.from_option(bad)


def test_samples_have_the_stds_and_are_seeded():
    model = NoiseModel.from_option("paper")
    nq, nqd = model.sample(np.random.default_rng(0), 20000)
    assert nq.shape == nqd.shape == (20000, 8)
    np.testing.assert_allclose(nq.std(axis=0), PAPER_Q, rtol=0.03)
    np.testing.assert_allclose(nqd.std(axis=0), PAPER_QDOT, rtol=0.03)
    np.testing.assert_allclose(nq.mean(axis=0) / PAPER_Q, 0.0, atol=0.03)
    a = model.sample(np.random.default_rng(5), 3)
    b = model.sample(np.random.default_rng(5), 3)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_odometry_frames():
    ranges = FrameRanges(translation=(1.0, 0.5, 0.2), yaw=0.7)
    f = OdometryFrames.sample(np.random.default_rng(1), 200, ranges)
    np.testing.assert_array_equal(f.translation[0], 0.0)
    assert f.yaw[0] == 0.0
    assert np.all(np.abs(f.translation) <= [1.0, 0.5, 0.2]) and np.all(np.abs(f.yaw) <= 0.7)
    # uniform over the ranges: the draws fill them
    assert np.all(np.abs(f.translation[1:]).max(axis=0) > 0.9 * np.array([1.0, 0.5, 0.2]))
    assert np.abs(f.yaw[1:]).max() > 0.9 * 0.7
    s = OdometryFrames.shared(4)
    np.testing.assert_array_equal(s.translation, np.zeros((4, 3)))
    np.testing.assert_array_equal(s.yaw, np.zeros(4))


def test_observation_noise_in_the_env(make_env):
    """Observed minus true (mapped to each agent's odometry frame) over many resets has the paper's
    q and qdot stds (the true rest state is known exactly at reset); noise=0.5 halves them."""
    for option, factor in (("paper", 1.0), (0.5, 0.5)):
        env = make_env(scenario="two_bar", noise=option, frames="local")
        res_q, res_qd = [], []
        for k in range(300):
            obs, infos = env.reset(seed=k)
            team = env.world.team_state()
            for i, agent in enumerate(env.possible_agents):
                gt = infos[agent]["ground_truth"]
                off = infos[agent]["frame_offset"]
                c, s = np.cos(off["yaw"]), np.sin(off["yaw"])
                rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
                q_true = gt.q[i].copy()
                q_true[:3] = rz.T @ (team.position[i] - off["translation"])
                q_true[5] = q_true[5] - off["yaw"]
                d = obs[agent][:8] - q_true
                d[5] = (d[5] + np.pi) % (2 * np.pi) - np.pi
                res_q.append(d)
                res_qd.append(obs[agent][8:16])  # the team is at rest at reset
        res_q, res_qd = np.array(res_q), np.array(res_qd)
        np.testing.assert_allclose(res_q.std(axis=0), factor * PAPER_Q, rtol=0.12, err_msg=f"q noise ({option})")
        np.testing.assert_allclose(res_qd.std(axis=0), factor * PAPER_QDOT, rtol=0.12,
                                   err_msg=f"qdot noise ({option})")
