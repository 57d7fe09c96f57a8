"""Route: the batched env -> TorchRL, through TorchRL's `GymWrapper` over the Gymnasium team
`VectorEnv` (`coop_aerial_env/envs/gym_vector.py`): a TorchRL env of batch size [K], one team per
batch entry (observation (K, N D), action (K, N A), the team's mean reward).

TorchRL takes a Gymnasium `VectorEnv` whose `autoreset_mode` is `DISABLED` (its preference: it resets
the done teams itself with `reset(options={"reset_mask": ...})`) or `SAME_STEP` (it reads `final_obs`
from the infos); `NEXT_STEP`, the vector env's default, raises. `obs_dtype="float32"` for TorchRL's
float32 modules. Install: `pip install -e ".[torchrl]"`; skipped where torchrl is absent.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("tensordict")
pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from torchrl.envs import GymWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import coop_aerial_env  # noqa: E402
from coop_aerial_env.envs.gym_vector import CoopAerialTeamVectorEnv  # noqa: E402

K, SEED, N_STEPS = 3, 5, 60
KW = dict(scenario="two_bar", obs_dtype="float32")


def _wrap(mode: str, **kwargs) -> GymWrapper:
    return GymWrapper(CoopAerialTeamVectorEnv(num_envs=K, autoreset_mode=mode, **KW, **kwargs))


@pytest.mark.parametrize("mode", ["disabled", "same_step"])
def test_check_env_specs(mode):
    """TorchRL's own checker; the specs are the team view's, batched over K teams."""
    env = _wrap(mode, max_cycles=4)
    try:
        check_env_specs(env, seed=SEED)
        assert env.batch_size == torch.Size([K])
        obs = env.observation_spec["observation"]
        assert obs.shape == (K, 2 * 47) and obs.dtype == torch.float32
        assert env.full_action_spec["action"].shape == (K, 2 * 6)
        assert env.full_done_spec["done"].shape == (K, 1)
    finally:
        env.close()


def test_next_step_mode_is_refused():
    venv = CoopAerialTeamVectorEnv(num_envs=K, **KW)  # next_step by default
    try:
        with pytest.raises(RuntimeError, match="SAME_STEP or DISABLED"):
            GymWrapper(venv)
    finally:
        venv.close()


def _standalone(actions: np.ndarray):
    """The vector env in "disabled" mode, seeded SEED, stepped with `actions` (T, K, N A); the teams
    that ended reset with a reset mask before the next step. Returns the observations each action was
    taken on (T, K, N D), the team rewards (T, K), the ends (T, K) and the next observations."""
    venv = coop_aerial_env.vector_env(num_envs=K, autoreset_mode="disabled", **KW)
    try:
        obs, _ = venv.reset(seed=SEED)
        seen, rewards, ends, nxt = [], [], [], []
        for a in actions:
            seen.append(obs.reshape(K, -1))
            obs, rew, term, trunc, _ = venv.step(a.reshape(K, 2, 6))
            ended = term[:, 0] | trunc[:, 0]
            rewards.append(rew.mean(axis=1)), ends.append(ended), nxt.append(obs.reshape(K, -1))
            if ended.any():
                obs, _ = venv.reset(options={"reset_mask": ended})
        return np.array(seen), np.array(rewards), np.array(ends), np.array(nxt)
    finally:
        venv.close()


@pytest.mark.parametrize("mode", ["disabled", "same_step"])
def test_rollout_matches_the_vector_env(mode):
    """A TorchRL rollout with fixed full-range actions (tilt crashes at different steps for different
    teams: TorchRL resets only the done ones) sees exactly what the vector env sees, bit for bit."""
    actions = np.random.default_rng(11).uniform(-1, 1, (N_STEPS, K, 12)).astype(np.float32)
    step = iter(range(N_STEPS))

    def policy(td: TensorDict) -> TensorDict:
        td.set("action", torch.from_numpy(actions[next(step)]))
        return td

    env = _wrap(mode)
    try:
        td0 = env.reset(seed=SEED)
        rollout = env.rollout(N_STEPS, policy=policy, auto_reset=False, tensordict=td0, break_when_any_done=False)
    finally:
        env.close()
    assert rollout.batch_size == torch.Size([K, N_STEPS])
    seen, rewards, ends, nxt = _standalone(actions)
    assert ends.any() and any(e.any() and not e.all() for e in ends), "no partial reset was exercised"
    np.testing.assert_array_equal(rollout["observation"].numpy(), seen.transpose(1, 0, 2))
    np.testing.assert_array_equal(rollout["next", "reward"].numpy()[..., 0], rewards.T.astype(np.float32))
    np.testing.assert_array_equal(rollout["next", "done"].numpy()[..., 0], ends.T)
    # at an episode end "next" holds the last observation, not the reset's
    np.testing.assert_array_equal(rollout["next", "observation"].numpy(), nxt.transpose(1, 0, 2))
