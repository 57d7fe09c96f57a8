"""The `non_finite` crash path (issue 14, "Invariants"), forced for real: after a few steps the
payload's PyBullet state is overwritten with NaN or an enormous velocity
(`resetBaseVelocity` / `resetBasePositionAndOrientation` on the env's own client), so that the next
physics step reads a non-finite state. Checked: the env ends the episode for every agent with
`infos[agent]["crash"] == "non_finite"`, zero (finite) observations inside the observation space,
finite rewards and no ground truth; the next `reset()` flies again; the estimates and privileged
wrappers (built by `wrappers/factory.py`, also over the random family and a residual policy) and
the scripted baseline (`baselines/policy.py`) take that step without raising, warning or NaN."""

from __future__ import annotations

import warnings

import numpy as np
import pybullet as p
import pytest

from baselines.policy import make_policy
from coop_aerial_env.envs.transport import CRASH_CODES, RewardWeights
from coop_aerial_env.wrappers._base import core_env
from coop_aerial_env.wrappers.factory import EnvSpec

WARMUP = 3  # steps flown before the corruption


def corrupt(env, how: str) -> None:
    """Overwrite the payload's state in the env's PyBullet client (the team's root with grasp="tree")."""
    world = core_env(env).world
    c, uid = world.client, world.payload
    if how == "nan_velocity":
        p.resetBaseVelocity(uid, [float("nan")] * 3, [0.0, 0.0, 0.0], physicsClientId=c)
    elif how == "nan_position":
        p.resetBasePositionAndOrientation(uid, [float("nan")] * 3, [0.0, 0.0, 0.0, 1.0], physicsClientId=c)
    elif how == "huge_velocity":
        p.resetBaseVelocity(uid, [1e300] * 3, [1e300] * 3, physicsClientId=c)
    elif how == "huge_position":  # finite but diverged: its squares overflowed the reward to -inf
        p.resetBasePositionAndOrientation(uid, [1e300] * 3, [0.0, 0.0, 0.0, 1.0], physicsClientId=c)
    else:  # pragma: no cover
        raise ValueError(how)


def _fly(env, policy, steps: int):
    """`steps` steps of the baseline from a reset with seed 0 (a transport env: its observations are
    the baseline's); returns the last step's output."""
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    out = None
    for _ in range(steps):
        out = env.step(policy.act(obs))
        obs = out[0]
    return out


@pytest.mark.parametrize("grasp", ["constraint", "tree"])
@pytest.mark.parametrize("how", ["nan_velocity", "nan_position", "huge_velocity", "huge_position"])
def test_env_terminates_every_agent_with_zero_observations(make_env, grasp, how):
    env = make_env(scenario="two_bar", noise="paper", grasp=grasp)
    policy = make_policy("paper", env)
    obs = _fly(env, policy, WARMUP)[0]
    corrupt(env, how)
    actions = policy.act(obs)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        obs, rewards, terms, truncs, infos = env.step(actions)
    agents = env.possible_agents
    assert env.agents == []
    assert set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos) == set(agents)
    assert all(terms.values()) and not any(truncs.values())
    for a in agents:
        assert infos[a]["crash"] == "non_finite"
        assert "ground_truth" not in infos[a] and "state_true" not in infos[a], sorted(infos[a])
        space = env.observation_space(a)
        assert obs[a].shape == space.shape and obs[a].dtype == space.dtype
        assert np.all(obs[a] == 0.0) and space.contains(obs[a])
        assert np.isfinite(rewards[a])
        terms_a = infos[a]["reward_terms"]
        assert all(np.isfinite(v) for v in terms_a.values()), terms_a
        assert terms_a["crash"] == -RewardWeights.crash_penalty
        assert terms_a["position"] == 0.0 and terms_a["attitude"] == 0.0
    with pytest.raises(RuntimeError):
        env.step(actions)
    # the next episode flies: the world is rebuilt, nothing of the broken state is left
    for a, o in _fly(env, policy, 5)[0].items():
        assert np.all(np.isfinite(o)), a
    assert env.agents == agents


def test_minimal_infos_and_float32_observations(make_env):
    env = make_env(scenario="three_triangle", noise="none", infos="minimal", obs_dtype="float32")
    _, reset_infos = env.reset(seed=1)
    env.step({a: np.zeros(6, np.float32) for a in env.agents})
    corrupt(env, "nan_velocity")
    obs, rewards, terms, _, infos = env.step({a: np.zeros(6, np.float32) for a in env.agents})
    for a in env.possible_agents:
        assert obs[a].dtype == np.float32 and np.all(obs[a] == 0) and env.observation_space(a).contains(obs[a])
        assert set(infos[a]) == set(reset_infos[a])
        assert int(infos[a]["crash_code"]) == CRASH_CODES["non_finite"]
        assert np.all(np.isfinite(infos[a]["reward_terms"])) and np.isfinite(rewards[a])
    assert all(terms.values()) and env.agents == []


CHAINS = [
    pytest.param(dict(scenario="two_bar", grasp="constraint"), id="two_bar-constraint"),
    pytest.param(dict(scenario="two_bar", grasp="tree", action_mode="wrench"), id="two_bar-tree-wrench"),
    pytest.param(dict(scenario="random", grasp="tree"), id="random-tree"),
    pytest.param(dict(scenario="random", grasp="constraint", residual=True), id="random-constraint-residual"),
]


@pytest.mark.parametrize("kwargs", CHAINS)
def test_wrappers_and_baseline_take_the_crash(kwargs):
    """estimates + privileged (+ agent index, + residual) over the transport env or the random
    family; the baseline acts on the crash step's observations too (as a loop that computes the
    next action before checking `agents` does)."""
    env = EnvSpec(observation="estimates+privileged", noise="paper", **kwargs).make()
    try:
        core = core_env(env)
        policy = make_policy("paper", core)
        obs, _ = env.reset(seed=3)
        policy.reset(seed=3)
        for _ in range(WARMUP):
            obs, *_ = env.step(policy.act(env.core_observations()))
        corrupt(env, "nan_velocity")
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            obs, rewards, terms, truncs, infos = env.step(policy.act(env.core_observations()))
            actions = policy.act(env.core_observations())
        assert env.agents == [] and all(terms.values()) and terms
        for a, o in obs.items():
            assert infos[a]["crash"] == "non_finite" and "ground_truth" not in infos[a]
            assert np.all(np.isfinite(o)) and env.observation_space(a).contains(o), a
            assert np.isfinite(rewards[a])
            sl = infos[a]["obs_slices"]
            assert np.all(o[sl["true_valid"]] == 0.0)  # no truth on this step
            for name in ("true_mass", "true_com", "true_share", "true_centroid", "true_rho", "true_heading"):
                assert np.all(o[sl[name]] == 0.0), name
            assert np.all(o[sl["est_valid"]] == 0.0)  # the estimators saw zeros: nothing valid
            assert np.all(o[sl["est_mass"]] == 0.0) and np.all(o[sl["est_com"]] == 0.0)
            est = infos[a]["estimates"]
            assert not any(est["valid"].values()), est["valid"]
        core_obs = env.core_observations()
        assert all(np.all(o == 0.0) for o in core_obs.values())
        for a, act in actions.items():
            assert act.shape == core.action_space(a).shape and np.all(np.isfinite(act)), (a, act)
            assert np.all(np.abs(act) <= 1.0)
        # and the chain starts again
        obs, _ = env.reset(seed=4)
        policy = make_policy("paper", core_env(env))
        policy.reset(seed=4)
        for _ in range(3):
            obs, rewards, *_ = env.step(policy.act(env.core_observations()))
        assert all(np.all(np.isfinite(o)) for o in obs.values()) and all(map(np.isfinite, rewards.values()))
    finally:
        env.close()
