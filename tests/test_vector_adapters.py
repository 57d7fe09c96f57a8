"""Adapters of the batched env (issue part 5): the Gymnasium team `VectorEnv`
(`coop_aerial_env/envs/gym_vector.py`) and the SB3 `VecEnv` of K x N agent slots
(`agents/sb3_vector.py`), against the vector env they wrap, the single envs and the per-team SB3
adaptor (`agents/sb3_adaptor.py`); SB3 PPO trains through the batched VecEnv; `coop-aerial train`
takes the batched route for the raw observation. Episodes are shortened with `max_cycles` or ended by
large random thrusts (tilt crashes) to pass through resets quickly."""

from __future__ import annotations

import dataclasses
import json

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import (check_reset_options, check_reset_seed_determinism,
                                         check_returned_data_not_reused, data_equivalence)
from gymnasium.vector import AutoresetMode

import coop_aerial_env
from coop_aerial_env.envs.gym_vector import VECTOR_ENTRY_POINT, CoopAerialTeamVectorEnv

K, SEED = 2, 7


def _actions(shape, seed=0, scale=1.0, steps=40):
    return np.random.default_rng(seed).uniform(-scale, scale, (steps, *shape)).astype(np.float32)


@pytest.fixture
def closing():
    envs = []
    yield envs.append
    for e in envs:
        e.close()


class _MaskedVectorEnv:
    """A numpy stand-in of the vector env's API ("same_step") whose teams have absent agents: team k's
    episode lasts 3 + k steps, the team size alternates between 3 and 2 of M = 3 slots at each reset."""

    autoreset_mode, render_mode, num_envs, m = "same_step", None, 2, 3

    def __init__(self):
        from gymnasium import spaces

        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self.m, 4))
        self.single_action_space = spaces.Box(-1, 1, (self.m, 2), dtype=np.float32)
        self.mask = np.array([[True, True, True], [True, True, False]])
        self.steps = np.zeros(self.num_envs, int)

    def _obs(self):
        o = np.arange(self.num_envs * self.m * 4, dtype=float).reshape(self.num_envs, self.m, 4)
        return np.where(self.mask[..., None], o + self.steps[:, None, None], 0.0)

    def _infos(self):
        return {"agent_mask": self.mask.copy(), "crash_code": np.array([3, 0])}

    def reset(self, seed=None, options=None):
        self.steps[:] = 0
        return self._obs(), self._infos()

    def step(self, actions):
        self.steps += 1
        rew = np.where(self.mask, np.arange(1.0, self.m + 1.0), 0.0) * self.steps[:, None]
        ended = self.steps >= 3 + np.arange(self.num_envs)
        term = np.repeat((ended & (np.arange(self.num_envs) == 0))[:, None], self.m, axis=1)
        trunc = np.repeat((ended & (np.arange(self.num_envs) == 1))[:, None], self.m, axis=1)
        obs, infos = self._obs(), self._infos()
        if ended.any():
            final_obs, final_info = np.where(ended[:, None, None], obs, 0.0), infos
            self.mask[ended, 2] = ~self.mask[ended, 2]
            self.steps[ended] = 0
            obs, infos = self._obs(), self._infos()
            infos.update(final_obs=final_obs, _final_obs=ended, final_info=final_info, _final_info=ended)
        return obs, rew, term, trunc, infos

    def close(self):
        pass


# ------------------------------------------------------------------ Gymnasium team view
@pytest.mark.parametrize("mode", ["next_step", "same_step", "disabled"])
def test_team_view_spaces_and_metadata(mode, closing):
    env = CoopAerialTeamVectorEnv(num_envs=3, scenario="two_bar", autoreset_mode=mode)
    closing(env)
    assert env.num_envs == 3 and env.autoreset_mode == env.metadata["autoreset_mode"]
    want = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP,
            "disabled": AutoresetMode.DISABLED}[mode]
    assert env.metadata["autoreset_mode"] == want
    assert env.single_observation_space.shape == (2 * 47,) and env.single_action_space.shape == (2 * 6,)
    assert env.observation_space.shape == (3, 94) and env.action_space.shape == (3, 12)
    assert env.single_action_space.dtype == np.float32
    obs, infos = env.reset(seed=SEED)
    assert obs in env.observation_space and set(infos) >= {"time", "crash_code", "reward_terms", "agent_mask"}
    obs, rew, term, trunc, infos = env.step(env.action_space.sample())
    assert obs in env.observation_space and rew.shape == term.shape == trunc.shape == (3,)
    assert term.dtype == trunc.dtype == bool
    with pytest.raises(ValueError, match=r"\(3, 12\)"):
        env.step(np.zeros((3, 2, 6)))
    env.close()
    assert env.closed and env.vector_env.closed


def test_team_view_wraps_a_vector_env(closing):
    venv = coop_aerial_env.vector_env(scenario="two_bar", num_envs=2, autoreset_mode="same_step")
    closing(venv)
    env = CoopAerialTeamVectorEnv(vector_env=venv)
    assert env.vector_env is venv and env.num_envs == 2 and env.autoreset_mode == AutoresetMode.SAME_STEP
    with pytest.raises(TypeError, match="scenario"):
        CoopAerialTeamVectorEnv(vector_env=venv, scenario="two_bar")
    with pytest.raises(ValueError, match="3"):
        CoopAerialTeamVectorEnv(num_envs=3, vector_env=venv)


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_team_view_equals_the_vector_env(mode, closing):
    """Observations concatenated, the team's mean reward, one end per team, the infos passed through
    (final_obs concatenated too): through several episode ends."""
    kw = dict(scenario="two_bar", num_envs=K, autoreset_mode=mode, max_cycles=9)
    env, venv = CoopAerialTeamVectorEnv(**kw), coop_aerial_env.vector_env(**kw)
    closing(env), closing(venv)
    obs, infos = env.reset(seed=SEED)
    vobs, vinfos = venv.reset(seed=SEED)
    assert np.array_equal(obs, vobs.reshape(K, -1)) and data_equivalence(infos, vinfos, exact=True)
    ends = 0
    for a in _actions((K, 2, 6), steps=25, scale=0.5):
        obs, rew, term, trunc, infos = env.step(a.reshape(K, -1))
        vobs, vrew, vterm, vtrunc, vinfos = venv.step(a)
        assert np.array_equal(obs, vobs.reshape(K, -1))
        assert np.array_equal(rew, vrew.mean(axis=1)) and rew.dtype == np.float64
        assert np.array_equal(term, vterm[:, 0]) and np.array_equal(trunc, vtrunc[:, 0])
        if "final_obs" in vinfos:
            assert np.array_equal(infos.pop("final_obs"), vinfos.pop("final_obs").reshape(K, -1))
        assert data_equivalence(infos, vinfos, exact=True)
        ends += int((term | trunc).sum())
    assert ends >= 4  # max_cycles=9: every team through two ends at least


def test_team_view_equals_gymnasium_sync_vector_env_of_the_single_env(closing):
    """Gymnasium's own vectoriser of `CoopAerial-v0` (SyncVectorEnv, NEXT_STEP) gives the same first
    episodes bit for bit, and the same reset step (reward 0, not done) after them."""
    kw = dict(scenario="two_bar", max_cycles=6)
    sync = gymnasium.make_vec("CoopAerial-v0", num_envs=K, vectorization_mode="sync", **kw)
    env = CoopAerialTeamVectorEnv(num_envs=K, **kw)
    closing(sync), closing(env)
    assert sync.metadata["autoreset_mode"] == env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert sync.single_observation_space == env.single_observation_space
    assert sync.single_action_space == env.single_action_space
    assert np.array_equal(sync.reset(seed=SEED)[0], env.reset(seed=SEED)[0])
    for t, a in enumerate(_actions((K, 12), steps=7, scale=0.5)):
        so, sr, ste, str_, _ = sync.step(a)
        eo, er, ete, etr, _ = env.step(a)
        assert np.array_equal(sr, er) and np.array_equal(ste, ete) and np.array_equal(str_, etr)
        if t < 6:  # the 7th is the reset step, whose first observation comes from another seed here
            assert np.array_equal(so, eo)
    assert not (ete | etr).any() and (er == 0).all()


def test_gymnasium_env_checker_functions(closing):
    """Gymnasium's env_checker checks that apply to a vector env: seeded resets (its np_random and
    the observations), reset options, no data shared between calls (one team: its checks branch on
    one done flag)."""
    env = CoopAerialTeamVectorEnv(num_envs=1, scenario="two_bar", autoreset_mode="same_step")
    closing(env)
    env.spec = dataclasses.replace(gymnasium.spec("CoopAerial-v0"), vector_entry_point=VECTOR_ENTRY_POINT)
    check_reset_seed_determinism(env)
    check_reset_options(env)
    check_returned_data_not_reused(env)


@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_gymnasium_record_episode_statistics_reads_the_autoreset_mode(mode, closing):
    """Gymnasium's vector RecordEpisodeStatistics (which follows metadata["autoreset_mode"]) reports
    each team's episodes: their returns are the sums of the team rewards."""
    env = gymnasium.wrappers.vector.RecordEpisodeStatistics(
        CoopAerialTeamVectorEnv(num_envs=K, scenario="two_bar", autoreset_mode=mode, max_cycles=5))
    closing(env)
    env.reset(seed=SEED)
    ret, seen = np.zeros(K), []
    for a in _actions((K, 12), steps=12, scale=0.3):
        _, rew, term, trunc, infos = env.step(a)
        ret += rew
        ended = term | trunc
        if ended.any():
            assert np.array_equal(infos["_episode"], ended)
            np.testing.assert_allclose(infos["episode"]["r"][ended], ret[ended])
            assert (infos["episode"]["l"][ended] == 5).all()
            seen.append(ended.copy())
            ret[ended] = 0.0
    assert len(seen) == 2


def test_disabled_mode_resets_the_masked_teams(closing):
    env = CoopAerialTeamVectorEnv(num_envs=3, scenario="two_bar", autoreset_mode="disabled", max_cycles=3)
    closing(env)
    obs0, _ = env.reset(seed=SEED)
    for _ in range(3):
        obs, _, term, trunc, _ = env.step(np.zeros((3, 12), np.float32))
    assert trunc.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        env.step(np.zeros((3, 12), np.float32))
    mask = np.array([True, False, True])
    again, _ = env.reset(options={"reset_mask": mask})
    assert np.array_equal(again[1], obs[1])  # the team not reset stands still


def test_team_view_reward_is_the_mean_of_the_present_agents():
    """With absent agents (the random family's padding: agent_mask False) the team reward averages the
    agents that acted in the step, also in the step whose same-step reset changes the team."""
    env = CoopAerialTeamVectorEnv(vector_env=_MaskedVectorEnv())
    assert env.single_observation_space.shape == (12,) and env.autoreset_mode == AutoresetMode.SAME_STEP
    env.reset()
    for t in range(1, 5):
        _, rew, term, trunc, infos = env.step(np.zeros((2, 6), np.float32))
        # team 0: 3 agents for t <= 3, then 2; team 1: 2 agents (rewards 1 t, 2 t, 3 t for slots 0, 1, 2)
        assert rew.tolist() == [2.0 * t if t <= 3 else 1.5 * (t - 3), 1.5 * t]
    assert term.tolist() == [False, False] and trunc.tolist() == [False, True]
    assert infos["final_obs"].shape == (2, 12)


def test_make_vec_vector_entry_point(closing):
    """`gymnasium.make_vec(..., vectorization_mode="vector_entry_point")` builds the team view (here
    with a copy of the registered spec that names the entry point)."""
    spec = dataclasses.replace(gymnasium.spec("CoopAerial-v0"), vector_entry_point=VECTOR_ENTRY_POINT)
    env = gymnasium.make_vec(spec, num_envs=3, vectorization_mode="vector_entry_point", scenario="two_bar",
                             autoreset_mode="same_step")
    closing(env)
    assert isinstance(env, CoopAerialTeamVectorEnv) and env.num_envs == 3
    assert env.spec.kwargs["scenario"] == "two_bar" and env.autoreset_mode == AutoresetMode.SAME_STEP
    assert env.reset(seed=0)[0].shape == (3, 94)


def test_registered_vector_entry_point(closing):
    env = gymnasium.make_vec("CoopAerial-v0", num_envs=2, vectorization_mode="vector_entry_point")
    closing(env)
    assert isinstance(env, CoopAerialTeamVectorEnv) and env.num_envs == 2


# ------------------------------------------------------------------ SB3 VecEnv of K x N slots
sb3 = pytest.importorskip("stable_baselines3")
from agents.sb3_adaptor import SharedPolicyVecEnv  # noqa: E402
from agents.sb3_vector import BatchedSharedPolicyVecEnv, batched_unsupported  # noqa: E402
from coop_aerial_env.envs.core import CRASH_NAMES  # noqa: E402
from coop_aerial_env.wrappers import EnvSpec  # noqa: E402


@pytest.mark.parametrize("agent_index", [False, True])
def test_slot_i_of_team_k_is_team_k_agent_i(agent_index, closing):
    """Slot k N + j: agent j of team k's observation (+ its one-hot), reward and end; the
    terminal observation at a team's end; SB3's same-step reset; `episode` on slot 0 of the team."""
    kw = dict(scenario="two_bar", num_envs=K, autoreset_mode="same_step", max_cycles=15)
    vec = BatchedSharedPolicyVecEnv(n_teams=K, agent_index=agent_index, seed=SEED, scenario="two_bar", max_cycles=15)
    venv = coop_aerial_env.vector_env(**kw)
    closing(vec), closing(venv)
    n, d = 2, 47
    assert vec.num_envs == K * n and vec.n_teams == K and vec.m == n
    assert vec.observation_space.shape == (d + (n if agent_index else 0),) and vec.action_space.shape == (6,)

    def slots(o):
        if agent_index:
            o = np.concatenate([o, np.broadcast_to(np.eye(n), (K, n, n))], axis=2)
        return o.astype(np.float32).reshape(K * n, -1)

    obs = vec.reset()
    vobs, _ = venv.reset(seed=SEED)
    assert obs.dtype == np.float32 and np.array_equal(obs, slots(vobs))
    ret, length, ends = np.zeros(K), np.zeros(K, int), 0
    for a in _actions((K * n, 6), steps=40):  # full thrust range: tilt crashes and time limits
        obs, rew, done, infos = vec.step(a)
        vobs, vrew, vterm, vtrunc, vinfos = venv.step(a.reshape(K, n, 6))
        assert np.array_equal(obs, slots(vobs)) and np.array_equal(rew, vrew.astype(np.float32).ravel())
        ended = vterm[:, 0] | vtrunc[:, 0]
        assert np.array_equal(done, np.repeat(ended, n)) and len(infos) == K * n
        ret += vrew.mean(axis=1)
        length += 1
        for k in range(K):
            for j in range(n):
                info = infos[k * n + j]
                assert info["present"] is True
                assert info["TimeLimit.truncated"] == bool(vtrunc[k, 0] and not vterm[k, 0])
                assert ("terminal_observation" in info) == ended[k]
                assert ("episode" in info) == (ended[k] and j == 0)
            if ended[k]:
                final = slots(vinfos["final_obs"])
                for j in range(n):
                    assert np.array_equal(infos[k * n + j]["terminal_observation"], final[k * n + j])
                ep = infos[k * n]["episode"]
                assert ep["r"] == ret[k] and ep["l"] == length[k] and ep["t"] >= 0
                assert infos[k * n]["crash"] == CRASH_NAMES[int(vinfos["final_info"]["crash_code"][k])]
                ret[k], length[k], ends = 0.0, 0, ends + 1
    assert ends >= 3


def test_equals_the_per_team_adaptor_first_episodes(closing):
    """From an `EnvSpec`, the batched VecEnv gives what `SharedPolicyVecEnv` gives (the same seeds, slots
    and infos), bit for bit, until each team's first episode ends (the per-team envs draw the next
    episode's seed elsewhere)."""
    spec = EnvSpec(scenario="two_bar", grasp="tree")
    vec, ref = BatchedSharedPolicyVecEnv.from_spec(spec, n_teams=K, seed=3), SharedPolicyVecEnv(spec, n_envs=K, seed=3)
    closing(vec), closing(ref)
    assert vec.observation_space == ref.observation_space and vec.action_space == ref.action_space
    assert np.array_equal(vec.reset(), ref.reset())
    _compare_until_first_ends(vec, ref, _actions((vec.num_envs, 6), steps=60, scale=0.6))


def _compare_until_first_ends(vec, ref, actions, require_end=True):
    live = np.ones(vec.n_teams, dtype=bool)
    for a in actions:
        o1, r1, d1, i1 = vec.step(a)
        o2, r2, d2, i2 = ref.step(a)
        slot_live = np.repeat(live, vec.m)
        first = slot_live & ~d1  # the ended teams' next first observations differ
        assert np.array_equal(o1[first], o2[first]) and np.array_equal(r1[slot_live], r2[slot_live])
        assert np.array_equal(d1[slot_live], d2[slot_live])
        for x, y in zip(np.array(i1)[slot_live], np.array(i2)[slot_live]):
            assert x.keys() == y.keys() and x["present"] == y["present"]
            assert x["TimeLimit.truncated"] == y["TimeLimit.truncated"]
            if "terminal_observation" in x:
                assert np.array_equal(x["terminal_observation"], y["terminal_observation"])
            if "episode" in x:
                assert (x["episode"]["r"], x["episode"]["l"], x["crash"]) == (y["episode"]["r"], y["episode"]["l"],
                                                                             y["crash"])
        live &= ~d1.reshape(vec.n_teams, vec.m).any(axis=1)
        if not live.any():
            return
    if require_end:
        raise AssertionError("not every team ended its first episode")


@pytest.mark.parametrize("observation, residual", [("estimates", True), ("privileged", False)])
def test_research_configurations_equal_the_per_team_adaptor(observation, residual, closing):
    """The research configurations (the estimates or privileged-truth observation, residual actions
    over the scripted baseline) through the batched wrappers give what the per-team ParallelEnv
    wrappers give, bit for bit: the privileged teams until their first episodes end (tilt crashes of
    random actions), the residual teams (flown by the baseline) over their first 150 steps."""
    spec = EnvSpec(scenario="two_bar", observation=observation, residual=residual)
    vec, ref = BatchedSharedPolicyVecEnv.from_spec(spec, n_teams=K, seed=2), SharedPolicyVecEnv(spec, n_envs=K, seed=2)
    closing(vec), closing(ref)
    assert vec.observation_space == ref.observation_space and vec.action_space == ref.action_space
    assert np.array_equal(vec.reset(), ref.reset())
    actions = _actions((vec.num_envs, 6), steps=150 if residual else 400, scale=0.6)
    _compare_until_first_ends(vec, ref, actions, require_end=not residual)


def test_random_family_slots_equal_the_per_team_adaptor(closing):
    """The random family (2-4 agents padded to 4 slots): absent slots zero with `present` False, as the
    per-team adaptor, with the teams sharing one client."""
    spec = EnvSpec(scenario="random")
    vec = BatchedSharedPolicyVecEnv.from_spec(spec, n_teams=3, seed=1)
    ref = SharedPolicyVecEnv(spec, n_envs=3, seed=1)
    closing(vec), closing(ref)
    assert np.array_equal(vec.reset(), ref.reset())
    assert not all(i["present"] for i in vec.reset_infos)  # seed 1: a team of 3
    _compare_until_first_ends(vec, ref, _actions((vec.num_envs, 6), steps=80, scale=0.3))


def test_absent_agents_as_the_per_team_adaptor():
    """Absent slots (agent_mask False): zero observation (one-hot included) and reward, `present` False
    for the step they did not act in; the team return is the sum of the present agents' mean rewards;
    a same-step reset that changes the team size takes effect from the next step."""
    vec = BatchedSharedPolicyVecEnv(_MaskedVectorEnv())
    obs = vec.reset()
    assert [i["present"] for i in vec.reset_infos] == [True, True, True, True, True, False]
    assert (obs[5] == 0).all() and obs[3, -3:].tolist() == [1, 0, 0]
    zero = np.zeros((6, 2), np.float32)
    for t in range(1, 4):
        obs, rew, done, infos = vec.step(zero)
        assert rew[5] == 0 and rew[3] == t and (obs[5] == 0).all() == (t < 4)
        assert [i["present"] for i in infos[3:]] == [True, True, False]
    # t = 3: team 0 (3 agents) terminated, next episode 2 agents; its return sum_t mean(1, 2, 3) t
    assert done.tolist() == [True, True, True, False, False, False]
    assert infos[0]["episode"]["r"] == 2.0 * (1 + 2 + 3) and infos[0]["episode"]["l"] == 3
    assert infos[0]["crash"] == "tilt" and not infos[0]["TimeLimit.truncated"]
    assert infos[2]["present"] is True and (obs[2] == 0).all() and infos[2]["terminal_observation"].any()
    obs, rew, done, infos = vec.step(zero)  # t = 4: team 0 now has 2 agents, team 1 truncates (3 next)
    assert infos[2]["present"] is False and rew[2] == 0
    assert done.tolist() == [False, False, False, True, True, True]
    assert infos[3]["TimeLimit.truncated"] and infos[3]["crash"] is None
    assert infos[3]["episode"]["r"] == 1.5 * (1 + 2 + 3 + 4) and infos[5]["present"] is False
    assert (infos[5]["terminal_observation"] == 0).all() and not (obs[5] == 0).all()  # 3 agents from now


def test_seeding_is_reproducible(closing):
    def run(seed):
        vec = BatchedSharedPolicyVecEnv(n_teams=K, scenario="two_bar", max_cycles=4)
        closing(vec)
        seeds = vec.seed(seed)
        assert seeds == [seed, seed, seed + 1, seed + 1]  # team k: seed + k, for each of its slots
        out = [vec.reset()]
        for a in _actions((4, 6), steps=10, scale=0.3):
            out.append(vec.step(a)[0])
        out.append(vec.reset())  # a second reset continues each team's generator
        return np.array(out)

    a, b, c = run(5), run(5), run(6)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert not np.array_equal(a[0], a[-1])
    # team k seeded s + k is the single env seeded s + k: team 1 of seed 5 starts as team 0 of seed 6
    assert np.array_equal(a[0, 2:], c[0, :2])


def test_vec_env_methods_and_refusals(closing):
    vec = BatchedSharedPolicyVecEnv(n_teams=K, scenario="two_bar")
    closing(vec)
    assert vec.get_attr("render_mode") == [None] * 4 and vec.get_attr("dt", indices=[1, 2]) == [vec.vector_env.dt] * 2
    assert vec.has_attr("n_agents") and not vec.has_attr("no_such_attribute")
    assert vec.env_is_wrapped(gymnasium.Wrapper) == [False] * 4
    with pytest.raises(NotImplementedError, match="set_attr"):
        vec.set_attr("x", 1)
    with pytest.raises(NotImplementedError, match="env_method"):
        vec.env_method("render")
    vec.reset()
    with pytest.raises(ValueError, match=r"\(4, 6\)"):
        vec.step(np.zeros((2, 2, 6)))
    with pytest.raises(ValueError, match="same_step"):
        BatchedSharedPolicyVecEnv(n_teams=K, autoreset_mode="next_step")
    venv = coop_aerial_env.vector_env(num_envs=K)  # next_step by default
    closing(venv)
    with pytest.raises(ValueError, match="same_step"):
        BatchedSharedPolicyVecEnv(venv)
    for spec, word in ((EnvSpec(scenario="random", observation="estimates", uncertainty=True), "uncertainty"),
                       (EnvSpec(residual=True, residual_base="tracker"), "tracker")):
        assert word in batched_unsupported(spec)
        with pytest.raises(ValueError, match=word):
            BatchedSharedPolicyVecEnv.from_spec(spec, n_teams=1)


def test_sb3_ppo_trains_through_the_batched_vec_env(closing):
    """SB3 PPO learns through the batched VecEnv: 2 teams x 2 agents, 3 rollouts of 64 steps with
    updates; episodes end (tilt crashes of the untrained policy) and reach SB3's episode buffer."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    vec = VecNormalize(BatchedSharedPolicyVecEnv(n_teams=K, scenario="two_bar", max_cycles=60))
    closing(vec)
    model = PPO("MlpPolicy", vec, n_steps=64, batch_size=128, n_epochs=2, seed=0, device="cpu",
                policy_kwargs=dict(net_arch=[32, 32]))
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=3 * 64 * vec.num_envs)
    assert model.num_timesteps == 3 * 64 * 4
    assert len(model.ep_info_buffer) > 0 and all(np.isfinite(e["r"]) and e["l"] <= 60 for e in model.ep_info_buffer)
    assert any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    action, _ = model.predict(vec.reset(), deterministic=True)
    assert action.shape == (4, 6)


def test_coop_aerial_train_takes_the_batched_route(tmp_path, capsys):
    """`coop-aerial train` with the raw observation trains through the batched VecEnv (and says so);
    the checkpoint evaluates on the per-team env as before (the 2 s short_hover scenario)."""
    from pathlib import Path

    from agents.train import train_main

    out = tmp_path / "run"
    short = str(Path(__file__).parent / "data" / "short_hover.toml")
    rc = train_main(["--algo", "ppo", "--scenario", short, "--wrapper", "plain", "--timesteps", "512",
                     "--n-envs", "2", "--n-steps", "64", "--batch-size", "128", "--eval-freq", "512",
                     "--eval-episodes", "1", "--checkpoint-freq", "0", "--seed", "1", "--out", str(out),
                     "--no-progress"])
    assert rc == 0
    assert "batched VecEnv" in capsys.readouterr().err
    meta = json.loads((out / "coop_aerial.json").read_text())
    thr = json.loads((out / "throughput.json").read_text())
    assert meta["batched"] and thr["batched"] and not meta["subproc"] and meta["slots_per_team"] == 2
    assert thr["timesteps"] == 512 and (out / "model.zip").is_file() and (out / "eval.csv").is_file()


def test_coop_aerial_train_route_choice(tmp_path):
    from agents.train import build_parser, check_args, choose_route, spec_from_args

    def route(*argv):
        args = build_parser().parse_args(["--out", str(tmp_path), *argv])
        return choose_route(args, spec_from_args(args))

    assert route()[0] and route("--n-envs", "4")[0]
    assert route("--wrapper", "estimates", "--residual")[0] and route("--wrapper", "privileged")[0]
    # the family's estimates and residual are batched (one pipeline and baseline per team), not its uncertainty
    assert route("--scenario", "random", "--wrapper", "estimates", "--residual")[0]
    assert not route("--residual", "--residual-base", "tracker")[0] and "tracker" in route("--residual", "--residual-base",
                                                                                             "tracker")[1]
    assert "uncertainty" in route("--scenario", "random", "--wrapper", "estimates", "--uncertainty")[1]
    assert not route("--batched", "no")[0] and not route("--subproc", "yes")[0]
    for argv, word in ((["--batched", "yes", "--scenario", "random", "--wrapper", "estimates", "--uncertainty"],
                        "uncertainty"),
                       (["--batched", "yes", "--subproc", "yes"], "--subproc")):
        with pytest.raises(ValueError, match=word):
            check_args(build_parser().parse_args(["--out", str(tmp_path), *argv]))
