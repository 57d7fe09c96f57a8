"""Route: PettingZoo -> TorchRL (`torchrl.envs.libs.pettingzoo.PettingZooWrapper`), issue 14.

TorchRL builds the env's specs from one `reset()`: every info key and shape it will ever see must be in
the reset's infos, and every value must convert to a tensor. Hence the env's `infos="minimal"` (numeric
arrays only, the same keys at reset and at every step) and `obs_dtype="float32"` (TorchRL's float32
modules). Install: `pip install -e ".[torchrl]"`; skipped where torchrl is absent.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("tensordict")
pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import coop_aerial_env  # noqa: E402

# TorchRL 0.15 warns that it was tested with PettingZoo 1.24.3 (we have 1.28): nothing to act on
pytestmark = pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested:UserWarning")

TORCHRL_KWARGS = dict(infos="minimal", obs_dtype="float32")
SEED = 5
N_STEPS = 100


def _wrap(scenario: str, **kwargs) -> PettingZooWrapper:
    pz = coop_aerial_env.parallel_env(scenario=scenario, **TORCHRL_KWARGS, **kwargs)
    return PettingZooWrapper(env=pz, use_mask=False)


@pytest.mark.parametrize("action_mode", ("thrust", "wrench"))
@pytest.mark.parametrize("scenario", ("two_bar", "three_triangle"))
def test_check_env_specs(scenario, action_mode):
    """TorchRL's own checker: a short rollout's data match the specs built from reset."""
    env = _wrap(scenario, action_mode=action_mode)
    try:
        check_env_specs(env, seed=SEED)
        n = 2 if scenario == "two_bar" else 3
        group = env.group_map["drone"]
        assert group == [f"drone_{i}" for i in range(n)]
        obs_spec = env.observation_spec["drone", "observation"]
        assert obs_spec.dtype == torch.float32 and obs_spec.shape[0] == n
        assert env.full_action_spec["drone", "action"].dtype == torch.float32
        # the info keys TorchRL took from reset: those of infos="minimal"
        assert set(env.observation_spec["drone", "info"].keys()) == {"time", "crash_code", "reward_terms"}
        assert env.observation_spec["drone", "info", "reward_terms"].shape == (n, 5)
    finally:
        env.close()


def _standalone(actions: np.ndarray, scenario: str = "two_bar"):
    """A standalone env reset with SEED and stepped with `actions` (n_steps, N, act_dim), reset without a
    seed when its episode ends (as TorchRL's rollout does). Returns the observations each action was
    taken on (n_steps, N, obs_dim), the rewards (n_steps, N) and the crash codes (n_steps, N)."""
    env = coop_aerial_env.parallel_env(scenario=scenario, **TORCHRL_KWARGS)
    try:
        agents = env.possible_agents
        obs, info = env.reset(seed=SEED)
        seen, rewards, codes = [], [], []
        for act in actions:
            seen.append(np.stack([obs[a] for a in agents]))
            obs, rew, term, trunc, info = env.step(dict(zip(agents, act)))
            rewards.append([rew[a] for a in agents])
            codes.append([int(info[a]["crash_code"]) for a in agents])
            if all(term[a] or trunc[a] for a in agents):
                obs, info = env.reset()
        return np.array(seen), np.array(rewards), np.array(codes)
    finally:
        env.close()


def test_rollout_100_steps_matches_standalone_env():
    """A 100-step TorchRL rollout with fixed actions (through episode ends: TorchRL resets the env)
    sees exactly what a standalone env sees with the same seed and actions."""
    env = _wrap("two_bar")
    n, act_dim = env.full_action_spec["drone", "action"].shape
    actions = np.random.default_rng(11).uniform(-1, 1, (N_STEPS, n, act_dim)).astype(np.float32)
    step = iter(range(N_STEPS))

    def policy(td: TensorDict) -> TensorDict:
        td.set(("drone", "action"), torch.from_numpy(actions[next(step)]))
        return td

    try:
        td0 = env.reset(seed=SEED)
        rollout = env.rollout(N_STEPS, policy=policy, auto_reset=False, tensordict=td0, break_when_any_done=False)
    finally:
        env.close()
    assert rollout.batch_size == torch.Size([N_STEPS])
    obs = rollout["drone", "observation"]
    assert obs.dtype == torch.float32 and obs.shape == (N_STEPS, n, 24 + 8 * (n - 1) + 15)
    assert torch.isfinite(obs).all() and torch.isfinite(rollout["next", "drone", "reward"]).all()

    want_obs, want_rew, want_codes = _standalone(actions)
    np.testing.assert_array_equal(obs.numpy(), want_obs)
    np.testing.assert_array_equal(rollout["next", "drone", "reward"].numpy()[..., 0], want_rew.astype(np.float32))
    done = rollout["next", "drone", "done"].numpy()[..., 0]
    assert done.any(), "no episode ended in 100 random steps: the reset path was not exercised"
    codes = rollout["next", "drone", "info", "crash_code"].numpy()
    np.testing.assert_array_equal(codes, want_codes)  # TorchRL holds the int64 code as float32
    assert (codes[done] > 0).all() and (codes[~done] == 0).all()
    # the reward is the sum of the reward terms the info reports
    terms = rollout["next", "drone", "info", "reward_terms"].numpy()
    np.testing.assert_allclose(terms.sum(axis=-1), want_rew, rtol=1e-5, atol=1e-5)
