"""The batched core (`envs/core.py`, `envs/vector.py`): every team of a batch is the single env with
its seed, bit for bit, over whole episodes with autoreset; the vector API, autoreset modes and
argument errors; the PyBullet facts the shared clients rely on (sim/client.py)."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

import coop_aerial_env
from coop_aerial_env.envs.lifecycle import ClosedEnvError
from coop_aerial_env.envs.random_family import make_random_env
from coop_aerial_env.sim.client import SLOT_COLUMNS, slot_origin, slot_spacing

STEPS = 160


def _actions(k: int, m: int, a: int, steps: int, seed: int = 0) -> np.ndarray:
    """Random actions near hover (thrust mode: rotors at +0.25 on average), so that episodes both
    fly and end."""
    rng = np.random.default_rng(seed)
    acts = rng.uniform(-1, 1, (steps, k, m, a)) * 0.3
    if a == 6:
        acts[..., :4] += 0.25
    return acts


def _fly_single(env, seed: int, acts: np.ndarray, team: int, n_slots: int, obs_dim: int):
    """The single env flown with team `team`'s actions, as the vector env's next_step autoreset
    does: after an episode ends, the next step is a reset. Returns per step (obs (M, D), rewards
    (M,), ended) with zero rows for absent agents."""
    def rows(o):
        out = np.zeros((n_slots, obs_dim))
        for i, ag in enumerate(env.possible_agents):
            if ag in o:
                out[i] = o[ag]
        return out

    o, _ = env.reset(seed=seed)
    out = [(rows(o), np.zeros(n_slots), False)]
    t = 0
    while t < len(acts):
        o, r, te, tr, _ = env.step({ag: acts[t, team, i] for i, ag in enumerate(env.possible_agents)
                                    if ag in env.agents})
        rew = np.zeros(n_slots)
        for i, ag in enumerate(env.possible_agents):
            rew[i] = r.get(ag, 0.0)
        ended = any(te.values()) or any(tr.values())
        out.append((rows(o), rew, ended))
        t += 1
        if ended and t < len(acts):
            o, _ = env.reset()
            out.append((rows(o), np.zeros(n_slots), False))
            t += 1
    return out


def _fly_vector(venv, seed: int, acts: np.ndarray):
    obs, _ = venv.reset(seed=seed)
    out = [obs]
    rewards, ended = [np.zeros(obs.shape[:2])], [np.zeros(len(obs), bool)]
    for a in acts:
        o, r, te, tr, _ = venv.step(a)
        out.append(o)
        rewards.append(r)
        ended.append(te[:, 0] | tr[:, 0])
    return np.array(out), np.array(rewards), np.array(ended)


@pytest.mark.parametrize("action_mode,grasp,teams_per_client", [("thrust", "tree", 16), ("wrench", "tree", 2),
                                                                 ("thrust", "constraint", 3)])
def test_each_team_is_the_single_env_with_its_seed(action_mode, grasp, teams_per_client):
    """Team k of a batch reset with seed s is the single env reset with s + k: observations and
    rewards equal bit for bit over several episodes (next_step autoreset), in clients shared by
    several teams."""
    k, kw = 5, dict(action_mode=action_mode, grasp=grasp, infos="minimal", max_cycles=40)
    venv = coop_aerial_env.vector_env(num_envs=k, teams_per_client=teams_per_client, **kw)
    a = 6 if action_mode == "thrust" else 8
    acts = _actions(k, venv.n_agents, a, STEPS)
    obs, rewards, ended = _fly_vector(venv, 100, acts)
    venv.close()
    assert ended.sum() >= k * 2, "too few episodes ended to test the autoreset"
    for team in (0, 3, 4):
        env = coop_aerial_env.parallel_env(**kw)
        single = _fly_single(env, 100 + team, acts, team, venv.n_agents, obs.shape[-1])
        env.close()
        for t, (o, r, e) in enumerate(single):
            assert np.array_equal(o, obs[t, team]), f"team {team} observation differs at step {t}"
            assert np.array_equal(r, rewards[t, team]), f"team {team} reward differs at step {t}"
            assert e == ended[t, team], f"team {team} episode end differs at step {t}"


def test_random_family_teams_of_different_sizes_are_the_single_family_env():
    """The randomised family in a batch: each team draws its own payloads (team sizes 2-4 mixed in
    one batch, padded to M = 4 with `agent_mask`) and equals the single family env with its seed."""
    k = 4
    venv = coop_aerial_env.vector_env(scenario="random", num_envs=k, infos="minimal", max_cycles=40,
                                      teams_per_client=2)
    acts = _actions(k, venv.n_agents, 6, STEPS, seed=1)
    obs, rewards, ended = _fly_vector(venv, 7, acts)
    sizes = set()
    for team in range(k):
        env = make_random_env(infos="minimal", max_cycles=40)
        single = _fly_single(env, 7 + team, acts, team, venv.n_agents, obs.shape[-1])
        sizes.add(env.n)
        for t, (o, r, _) in enumerate(single):
            assert np.array_equal(o, obs[t, team]), f"team {team} observation differs at step {t}"
            assert np.array_equal(r, rewards[t, team]), f"team {team} reward differs at step {t}"
        env.close()
    mask = venv.core.mask
    assert mask.shape == (k, 4) and len(set(mask.sum(axis=1).tolist()) | sizes) > 1, "every team had one size"
    # absent agents' rows of the global state are zero, whatever the team's slot
    state = venv.state()[:, :16 * 4].reshape(k, 4, 16)
    assert np.all(state[~mask] == 0) and not np.all(state[mask] == 0)
    venv.close()


def test_full_infos_ground_truth_is_the_single_envs():
    k = 3
    venv = coop_aerial_env.vector_env(num_envs=k, infos="full", noise="none")
    _, infos = venv.reset(seed=5)
    a = _actions(k, 2, 6, 3)
    for step in a:
        _, _, _, _, infos = venv.step(step)
    env = coop_aerial_env.parallel_env(noise="none")
    env.reset(seed=6)
    for step in a:
        *_, single = env.step({ag: step[1, i] for i, ag in enumerate(env.possible_agents)})
    assert infos["ground_truth"][1] == single["drone_0"]["ground_truth"]  # every field, exactly
    np.testing.assert_array_equal(venv.state()[1], env.state())
    assert infos["_ground_truth"].all()
    venv.close()


def test_floor_contact_of_one_team_leaves_its_neighbours_bitwise():
    """Team 1 flies into the floor (rotors off); teams 0 and 2 of its client hover as they do
    alone."""
    k = 3
    venv = coop_aerial_env.vector_env(num_envs=k, noise="none", infos="minimal", teams_per_client=k)
    venv.reset(seed=0)
    alone = coop_aerial_env.vector_env(num_envs=k, noise="none", infos="minimal", teams_per_client=1)
    alone.reset(seed=0)
    acts = np.full((k, 2, 6), 0.1)
    acts[1, :, :4] = -1.0
    touched = False
    for _ in range(60):
        o, _, te, _, infos = venv.step(acts)
        o1, *_ = alone.step(acts)
        world = venv.core.batch.worlds[1]
        touched |= bool(p.getContactPoints(bodyA=world.team, physicsClientId=world.client))
        np.testing.assert_array_equal(o[[0, 2]], o1[[0, 2]])
    assert touched, "team 1 never touched the floor"
    venv.close()
    alone.close()


def test_slots_share_one_binade():
    spacing = slot_spacing(12.0)
    assert spacing == 64.0  # 2 (12 + 10) rounded up to a power of two
    origins = np.array([slot_origin(i, spacing) for i in range(SLOT_COLUMNS ** 2)])
    e = SLOT_COLUMNS * spacing
    assert origins[:, :2].min() - spacing / 2 >= e and origins[:, :2].max() + spacing / 2 <= 2 * e
    assert np.all(np.frexp(origins[:, :2])[1] == np.frexp(e)[1])  # one exponent
    with pytest.raises(ValueError, match="slot"):
        slot_origin(SLOT_COLUMNS ** 2, spacing)


# ---------------------------------------------------------------------------------- the vector API
@pytest.fixture
def venv():
    env = coop_aerial_env.vector_env(num_envs=3, max_cycles=4, infos="minimal")
    yield env
    env.close()


def test_shapes_spaces_and_infos(venv):
    obs, infos = venv.reset(seed=0)
    n, d = venv.n_agents, venv.single_observation_space.shape[1]
    assert obs.shape == (3, n, d) == venv.observation_space.shape and obs.dtype == np.float64
    assert venv.single_action_space.shape == (n, 6) and venv.action_space.shape == (3, n, 6)
    assert venv.observation_space.contains(obs)
    obs, rew, term, trunc, infos = venv.step(venv.action_space.sample())
    assert rew.shape == term.shape == trunc.shape == (3, n)
    assert set(infos) == {"time", "crash_code", "reward_terms", "agent_mask"}
    assert infos["reward_terms"].shape == (3, n, 5) and infos["agent_mask"].all()
    np.testing.assert_allclose(infos["reward_terms"].sum(axis=2), rew)
    assert venv.state().shape == (3, 16 * n + 13)


def test_next_step_autoreset(venv):
    venv.reset(seed=0)
    acts = np.zeros(venv.action_space.shape)
    for t in range(4):
        obs, rew, term, trunc, infos = venv.step(acts)
    assert trunc.all() and not term.any()  # max_cycles
    assert np.all(infos["time"] == pytest.approx(4 * venv.dt))
    obs, rew, term, trunc, infos = venv.step(acts)  # the reset step: actions ignored
    assert not (term.any() or trunc.any()) and np.all(rew == 0) and np.all(infos["time"] == 0.0)


def test_same_step_autoreset():
    venv = coop_aerial_env.vector_env(num_envs=2, max_cycles=3, autoreset_mode="same_step")
    first, _ = venv.reset(seed=0)
    acts = np.zeros(venv.action_space.shape)
    for _ in range(3):
        obs, rew, term, trunc, infos = venv.step(acts)
    assert trunc.all() and infos["_final_obs"].all() and np.all(infos["time"] == 0.0)
    assert infos["final_obs"].shape == obs.shape and not np.array_equal(infos["final_obs"], obs)
    assert infos["final_info"]["time"] == pytest.approx(np.full(2, 3 * venv.dt))
    venv.close()


def test_disabled_autoreset_and_masked_reset():
    venv = coop_aerial_env.vector_env(num_envs=2, max_cycles=2, autoreset_mode="disabled")
    venv.reset(seed=0)
    acts = np.zeros(venv.action_space.shape)
    venv.step(acts)
    venv.step(acts)
    with pytest.raises(RuntimeError, match=r"teams \[0, 1\] ended"):
        venv.step(acts)
    obs, infos = venv.reset(options={"reset_mask": np.array([True, False])})
    assert infos["time"][0] == 0.0 and infos["time"][1] == pytest.approx(2 * venv.dt)
    with pytest.raises(RuntimeError, match=r"teams \[1\] ended"):
        venv.step(acts)
    venv.close()


def test_seeds_reproduce_and_lists_are_accepted():
    a = coop_aerial_env.vector_env(num_envs=2)
    b = coop_aerial_env.vector_env(num_envs=2)
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=[3, 4])
    np.testing.assert_array_equal(oa, ob)
    oc, _ = b.reset(seed=[4, 3])
    np.testing.assert_array_equal(oa[0], oc[1])
    with pytest.raises(TypeError, match="seed must be"):
        a.reset(seed=[1])
    a.close()
    b.close()


@pytest.mark.parametrize("kwargs,match", [(dict(num_envs=0), "num_envs"), (dict(autoreset_mode="sometimes"), "autoreset_mode"),
                                          (dict(teams_per_client=0), "teams_per_client"), (dict(grasp="glue"), "grasp"),
                                          (dict(render_mode="human"), "render_mode")])
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        coop_aerial_env.vector_env(**{"num_envs": 2, **kwargs})


def test_bad_actions_are_named(venv):
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3, 2, 6\)"):
        venv.step(np.zeros((3, 6)))
    bad = np.zeros(venv.action_space.shape)
    bad[2, 1, 3] = np.nan
    with pytest.raises(ValueError, match="team 2 agent 1 is not finite"):
        venv.step(bad)


def test_closed_and_not_copied(venv):
    import copy
    import pickle

    venv.reset(seed=0)
    with pytest.raises(TypeError, match="not copied or pickled"):
        pickle.dumps(venv)
    with pytest.raises(TypeError, match="not copied or pickled"):
        copy.deepcopy(venv)
    venv.close()
    venv.close()
    with pytest.raises(ClosedEnvError):
        venv.step(np.zeros(venv.action_space.shape))
