"""Copies are independent envs (issue 14, defect 2): pickle, cloudpickle and copy.deepcopy rebuild
the env in its own PyBullet client and replay its episode, so a copy continues bitwise as the
original would and never touches the original's world - in this process and in child processes
started by fork, forkserver and spawn."""

from __future__ import annotations

import copy
import gc
import multiprocessing as mp
import pickle

import numpy as np
import pybullet as p
import pytest

import coop_aerial_env
from coop_aerial_env.envs.lifecycle import ClosedEnvError

cloudpickle = pytest.importorskip("cloudpickle")

COPIERS = {
    "deepcopy": copy.deepcopy,
    "pickle": lambda e: pickle.loads(pickle.dumps(e)),
    "cloudpickle": lambda e: cloudpickle.loads(cloudpickle.dumps(e)),
}


def _actions(env, k: int, seed: int = 0) -> list[dict]:
    rng = np.random.default_rng(seed)
    dim = env.action_space(env.possible_agents[0]).shape[0]
    return [{a: rng.uniform(-0.3, 0.3, dim).astype(np.float32) for a in env.possible_agents} for _ in range(k)]


def _stack(obs: dict) -> np.ndarray:
    return np.concatenate([obs[a] for a in sorted(obs)])


@pytest.mark.parametrize("how", sorted(COPIERS))
@pytest.mark.parametrize("kwargs", [dict(scenario="two_bar"), dict(scenario="three_triangle", grasp="tree",
                                                                    action_mode="wrench"),
                                    dict(scenario="random")], ids=["two_bar", "tree-wrench", "random"])
def test_copy_mid_episode_is_independent_and_continues_bitwise(how, kwargs):
    env = coop_aerial_env.parallel_env(noise="paper", **kwargs)
    env.reset(seed=5)
    acts = _actions(env, 12)
    for a in acts[:6]:
        env.step(a)
    twin = COPIERS[how](env)
    core, twin_core = getattr(env, "core", env), getattr(twin, "core", twin)
    assert twin_core.world.client != core.world.client
    np.testing.assert_array_equal(twin.state(), env.state())
    before = core.world.team_state().position.copy()
    twin.step(acts[6])  # stepping the copy does not move the original
    np.testing.assert_array_equal(core.world.team_state().position, before)
    env.step(acts[6])
    for a in acts[7:]:
        o1, r1, *_ = env.step(a)
        o2, r2, *_ = twin.step(a)
        np.testing.assert_array_equal(_stack(o1), _stack(o2))
        assert r1 == r2
    client = core.world.client
    del twin, twin_core
    gc.collect()  # collecting the copy does not disconnect the original
    assert p.getConnectionInfo(client)["isConnected"]
    env.step(acts[0])
    env.close()


def test_copy_before_reset_is_a_fresh_env_and_copies_of_closed_envs_refuse():
    env = coop_aerial_env.parallel_env(scenario="two_bar")
    twin = copy.deepcopy(env)
    o1, _ = env.reset(seed=2)
    o2, _ = twin.reset(seed=2)
    np.testing.assert_array_equal(_stack(o1), _stack(o2))
    twin.close()
    with pytest.raises(ClosedEnvError):
        copy.deepcopy(twin)
    env.close()


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_copy_of_the_research_chain_keeps_the_estimator_state_in_step(how):
    """The whole wrapper chain (residual over the baseline, estimates, privileged truth, agent index)
    copies with its estimator and controller state; the env beneath replays to the same step."""
    from coop_aerial_env.wrappers import EnvSpec

    env = EnvSpec(scenario="two_bar", observation="estimates+privileged", residual=True).make()
    env.reset(seed=1)
    acts = _actions(env, 10, seed=3)
    for a in acts[:5]:
        env.step(a)
    twin = COPIERS[how](env)
    for a in acts[5:]:
        np.testing.assert_array_equal(_stack(env.step(a)[0]), _stack(twin.step(a)[0]))
    env.close()
    twin.close()


def _fly_in_child(blob: bytes, actions: list, queue) -> None:
    env = cloudpickle.loads(blob)
    out = [_stack(env.step(a)[0]) for a in actions]
    queue.put((env.world.client, np.array(out)))
    env.close()


@pytest.mark.parametrize("method", [m for m in ("fork", "forkserver", "spawn") if m in mp.get_all_start_methods()])
def test_copies_fly_in_child_processes(method):
    env = coop_aerial_env.parallel_env(scenario="two_bar", noise="paper")
    env.reset(seed=9)
    acts = _actions(env, 8, seed=4)
    env.step(acts[0])
    blob = cloudpickle.dumps(env)
    ctx = mp.get_context(method)
    queue = ctx.Queue()
    proc = ctx.Process(target=_fly_in_child, args=(blob, acts[1:], queue))
    proc.start()
    _, child_obs = queue.get(timeout=120)
    proc.join(timeout=60)
    assert proc.exitcode == 0
    mine = np.array([_stack(env.step(a)[0]) for a in acts[1:]])  # the original still flies, unchanged
    np.testing.assert_array_equal(child_obs, mine)
    env.close()


@pytest.mark.parametrize("scenario", ["two_bar", "random"])
def test_copy_replays_actions_given_from_a_reused_buffer(scenario):
    """Vector envs refill one action buffer in place every step: the copy must replay the values
    each step had, not the buffer's last contents."""
    env = coop_aerial_env.parallel_env(scenario=scenario, noise="paper")
    env.reset(seed=4)
    buffers = {a: np.zeros(6, np.float32) for a in env.agents}
    rng = np.random.default_rng(1)
    for _ in range(5):
        for b in buffers.values():
            b[:] = rng.uniform(-0.3, 0.3, 6)
        env.step(buffers)
    twin = copy.deepcopy(env)
    np.testing.assert_array_equal(twin.state(), env.state())
    env.close()
    twin.close()
