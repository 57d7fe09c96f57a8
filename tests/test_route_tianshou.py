"""Route: PettingZoo -> Tianshou (`tianshou.env.PettingZooEnv`, its vector envs), issue 14 (optional).

Tianshou takes PettingZoo's AEC view (`coop_aerial_env.env(...)`): one agent acts per `step`, the
observation is `{"agent_id": ..., "obs": ...}` and the rewards a list in agent order. Its vector envs
build each env in its worker from a function (no copies). Install: `pip install -e ".[tianshou]"`;
skipped where tianshou is absent.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("tianshou")

from tianshou.env import DummyVectorEnv, PettingZooEnv, SubprocVectorEnv  # noqa: E402

import coop_aerial_env  # noqa: E402

N_TURNS = 80  # agent turns: 40 team steps of random thrusts, through 1-2 episode ends


def _actions(n_turns: int, act_dim: int = 6, seed: int = 8) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (n_turns, act_dim)).astype(np.float32)


def _reference(seed: int, actions: np.ndarray):
    """A standalone AEC env reset with `seed`, driven by `actions` one agent turn at a time, reset without
    a seed at an episode's end. Returns per turn: the agent to act, its observation, the rewards after
    the turn (agent order) and whether the episode ended."""
    env = coop_aerial_env.env(scenario="two_bar")
    try:
        env.reset(seed=seed)
        out = []
        for act in actions:
            agent = env.agent_selection
            obs = env.observe(agent)
            env.step(act)
            _, _, term, trunc, _ = env.last()
            out.append((agent, obs, [env.rewards[a] for a in env.possible_agents], term or trunc))
            if term or trunc:
                env.reset()
        return out
    finally:
        env.close()


def test_pettingzoo_env_turns_match_the_aec_view():
    env = PettingZooEnv(coop_aerial_env.env(scenario="two_bar"))
    actions = _actions(N_TURNS)
    try:
        assert env.observation_space.shape == (47,) and env.action_space.shape == (6,)
        obs, _ = env.reset(seed=3)
        ended = 0
        for k, (agent, want_obs, want_rew, want_end) in enumerate(_reference(3, actions)):
            assert obs["agent_id"] == agent, (k, obs["agent_id"], agent)
            np.testing.assert_array_equal(obs["obs"], want_obs, err_msg=f"turn {k}")
            obs, rew, term, trunc, _ = env.step(actions[k])
            assert rew == want_rew, (k, rew, want_rew)
            assert bool(term or trunc) == want_end, k
            if term or trunc:
                ended += 1
                obs, _ = env.reset()
        assert ended >= 1, "no episode ended: the reset path was not exercised"
    finally:
        env.close()


@pytest.mark.slow
@pytest.mark.parametrize("vector_env", [DummyVectorEnv, SubprocVectorEnv], ids=["dummy", "subproc"])
def test_vector_env_workers_match_standalone_envs(vector_env):
    """Two envs built in Tianshou's workers, reset with seeds 3 and 4 and stepped with fixed actions,
    see what two standalone envs see."""
    venv = vector_env([lambda: PettingZooEnv(coop_aerial_env.env(scenario="two_bar"))] * 2)
    actions = np.stack([_actions(N_TURNS, seed=20), _actions(N_TURNS, seed=21)], axis=1)  # (turns, 2, 6)
    refs = [_reference(3, actions[:, 0]), _reference(4, actions[:, 1])]
    try:
        for i, seed in enumerate((3, 4)):
            venv.reset(env_id=i, seed=seed)
        obs = None
        for k in range(N_TURNS):
            obs, rew, term, trunc, _ = venv.step(actions[k])
            for i in range(2):
                want_rew, want_end = refs[i][k][2], refs[i][k][3]
                np.testing.assert_array_equal(rew[i], want_rew, err_msg=f"env {i}, turn {k}")
                assert bool(term[i] or trunc[i]) == want_end, (i, k)
                if want_end:
                    obs_i, _ = venv.reset(env_id=i)
                    obs[i] = obs_i[0]
                if k + 1 < N_TURNS:
                    assert obs[i]["agent_id"] == refs[i][k + 1][0]
                    np.testing.assert_array_equal(obs[i]["obs"], refs[i][k + 1][1], err_msg=f"env {i}, turn {k}")
        assert any(r[3] for ref in refs for r in ref), "no episode ended"
    finally:
        venv.close()
