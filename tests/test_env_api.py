"""API conformance: PettingZoo (parallel and AEC), Gymnasium and Stable-Baselines3 checkers."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

import coop_aerial_env

SCENARIOS = ("two_bar", "three_triangle")
ACTION_MODES = ("thrust", "wrench")


@pytest.mark.parametrize("action_mode", ACTION_MODES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_api(make_env, scenario, action_mode):
    env = make_env(scenario=scenario, action_mode=action_mode)
    parallel_api_test(env, num_cycles=300)
    n = 2 if scenario == "two_bar" else 3
    assert env.possible_agents == [f"drone_{i}" for i in range(n)]
    for agent in env.possible_agents:
        assert env.action_space(agent).shape == ((6,) if action_mode == "thrust" else (8,))
        assert env.observation_space(agent).shape == (24 + 8 * (n - 1) + 15,)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_aec_api(scenario):
    env = coop_aerial_env.env(scenario=scenario)
    try:
        api_test(env, num_cycles=200)
    finally:
        env.close()


def _gym_env(**kwargs):
    return gymnasium.make("CoopAerial-v0", **kwargs)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_gymnasium_check_env(scenario):
    """gymnasium's checker, which also compares two seeded steps' infos for equality
    (check_step_determinism)."""
    from gymnasium.utils.env_checker import check_env

    env = _gym_env(scenario=scenario)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the unbounded observation Box warnings are expected
            check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("action_mode", ACTION_MODES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_sb3_check_env(scenario, action_mode):
    from stable_baselines3.common.env_checker import check_env

    env = _gym_env(scenario=scenario, action_mode=action_mode)
    try:
        check_env(env.unwrapped, warn=False)
    finally:
        env.close()


def test_gym_view_matches_parallel_env(make_env):
    """The Gymnasium view is the ParallelEnv: same seed and actions give the concatenated
    observations and the team's mean reward."""
    par = make_env(scenario="three_triangle", noise="paper")
    gym_env = _gym_env(scenario="three_triangle", noise="paper")
    try:
        obs_p, _ = par.reset(seed=11)
        obs_g, info_g = gym_env.reset(seed=11)
        np.testing.assert_array_equal(obs_g, np.concatenate([obs_p[a] for a in par.possible_agents]))
        assert set(info_g["agents"]) == set(par.possible_agents)
        rng = np.random.default_rng(0)
        for _ in range(5):
            act = rng.uniform(-0.1, 0.1, gym_env.action_space.shape).astype(np.float32)
            parts = np.split(act, len(par.possible_agents))
            obs_p, rew_p, *_ = par.step(dict(zip(par.possible_agents, parts)))
            obs_g, rew_g, *_ = gym_env.step(act)
            np.testing.assert_array_equal(obs_g, np.concatenate([obs_p[a] for a in par.possible_agents]))
            assert rew_g == pytest.approx(np.mean(list(rew_p.values())), abs=1e-12)
    finally:
        gym_env.close()
