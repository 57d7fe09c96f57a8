"""Route: PettingZoo -> RLlib (`ray.rllib.env.wrappers.pettingzoo_env.ParallelPettingZooEnv`), issue 14.

RLlib pins its own gymnasium (ray 2.61: gymnasium==1.2.2, the dev venv has 1.4), so this route runs in
a venv of its own: `pip install -e ".[rllib,test]"` (`.ci/run` builds it; docs/rl_libraries.md).
Skipped where ray[rllib] is absent.

RLlib's env check on its current (new) API stack is `ray.rllib.utils.pre_checks.env.
check_multiagent_environments` - what `MultiAgentEnvRunner` runs on every env it makes unless
`disable_env_checking=True`; the older `ray.rllib.utils.check_env` is gone. The PPO test runs one
training iteration on a local Ray: 1 CPU, no dashboard, no usage reporting, every server on the loopback
address (`RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0` makes Ray take 127.0.0.1 as the node's address).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

# before Ray is imported: its constants are read at import time
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

pytest.importorskip("ray.rllib")

import ray  # noqa: E402
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: E402
from ray.rllib.utils.pre_checks.env import check_multiagent_environments  # noqa: E402

import coop_aerial_env  # noqa: E402

SCENARIOS = ("two_bar", "three_triangle")


@pytest.mark.parametrize("action_mode", ("thrust", "wrench"))
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_pettingzoo_env_passes_rllib_env_check(scenario, action_mode):
    env = ParallelPettingZooEnv(coop_aerial_env.parallel_env(scenario=scenario, action_mode=action_mode))
    try:
        check_multiagent_environments(env)
        agents = env.par_env.possible_agents
        assert set(env.observation_space.keys()) == set(agents) == set(env.action_space.keys())
        # seeded resets through the wrapper are reproducible, observations inside their spaces
        obs_a, _ = env.reset(seed=3)
        obs_b, _ = env.reset(seed=3)
        for agent in agents:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
            assert env.observation_space[agent].contains(obs_a[agent])
        rng = np.random.default_rng(0)
        for _ in range(30):
            act = {a: env.action_space[a].sample() for a in env.agents}
            obs, rew, term, trunc, _ = env.step(act)
            assert set(term) == set(trunc) == set(agents) | {"__all__"}
            assert all(math.isfinite(r) for r in rew.values())
            if term["__all__"] or trunc["__all__"]:
                env.reset(seed=int(rng.integers(1000)))
    finally:
        env.close()


@pytest.fixture
def local_ray():
    """A Ray of this process only: 1 CPU, no dashboard, loopback addresses; shut down after."""
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, configure_logging=False,
             _node_ip_address="127.0.0.1")
    try:
        assert ray.util.get_node_ip_address() == "127.0.0.1", "Ray did not take the loopback address"
        yield
    finally:
        ray.shutdown()


def test_ppo_one_iteration(local_ray):
    """One PPO iteration on RLlib's new API stack, one policy shared by the agents, local env runner:
    RLlib's env check runs on the env it builds, samples 128 steps and the update is finite."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    register_env("coop_aerial_two_bar",
                 lambda cfg: ParallelPettingZooEnv(coop_aerial_env.parallel_env(**cfg)))
    config = (PPOConfig()
              .environment("coop_aerial_two_bar", env_config=dict(scenario="two_bar"), disable_env_checking=False)
              .env_runners(num_env_runners=0, rollout_fragment_length=64)
              .learners(num_learners=0)
              .training(train_batch_size_per_learner=128, minibatch_size=64, num_epochs=1)
              .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *args, **kwargs: "shared")
              .debugging(seed=0))
    algo = config.build_algo()
    try:
        result = algo.train()
    finally:
        algo.stop()
    runners = result["env_runners"]
    assert runners["num_env_steps_sampled_lifetime"] >= 128
    assert set(runners["num_agent_steps_sampled"]) == {"drone_0", "drone_1"}
    assert math.isfinite(runners["episode_return_mean"])
    shared = result["learners"]["shared"]
    assert math.isfinite(shared["total_loss"]) and math.isfinite(shared["policy_loss"])
