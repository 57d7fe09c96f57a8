"""Lifecycle (issue 14, defects 1, 3 and 4): a closed env refuses every call, a dropped env frees
its PyBullet client and its memory, and the GUI without a display is a Python error."""

from __future__ import annotations

import gc
import subprocess
import sys
import weakref

import numpy as np
import pybullet as p
import pytest

import coop_aerial_env
from coop_aerial_env.envs.lifecycle import ClosedEnvError

ZERO = np.zeros(6, np.float32)


def _connected(upto: int = 512) -> set[int]:
    return {c for c in range(upto) if p.getConnectionInfo(c)["isConnected"]}


def _positions(env) -> np.ndarray:
    return env.world.team_state().position.copy()


@pytest.mark.parametrize("scenario", ["two_bar", "random"])
def test_closed_env_raises_and_leaves_the_next_env_alone(scenario):
    old = coop_aerial_env.parallel_env(scenario=scenario, noise="none")
    old.reset(seed=0)
    old.close()
    new = coop_aerial_env.parallel_env(scenario="two_bar", noise="none")  # PyBullet hands out the freed id
    new.reset(seed=1)
    before = _positions(new)
    for call in (lambda: old.reset(seed=0), lambda: old.step({a: ZERO for a in old.possible_agents}),
                 old.state, old.render):
        with pytest.raises(ClosedEnvError, match="closed"):
            call()
    np.testing.assert_array_equal(_positions(new), before)  # the closed env moved nothing
    old.close()  # a second close is a no-op
    assert old.closed and not new.closed
    new.close()


def test_closed_gym_env_raises():
    import gymnasium

    env = gymnasium.make("CoopAerial-v0", scenario="two_bar", noise="none")
    env.reset(seed=0)
    env.close()
    with pytest.raises(ClosedEnvError):
        env.unwrapped.step(np.zeros(12, np.float32))
    env.close()


def _drop(make) -> weakref.ref:
    env = make()
    env.reset(seed=0)
    par = getattr(env, "unwrapped", env)
    par = getattr(par, "par", par)
    for agent in par.possible_agents:  # what every RL library calls first
        par.observation_space(agent), par.action_space(agent)
    return weakref.ref(env)


@pytest.mark.parametrize("make", [
    lambda: coop_aerial_env.parallel_env(scenario="two_bar", noise="none"),
    lambda: coop_aerial_env.parallel_env(scenario="random", noise="none"),
    lambda: coop_aerial_env.parallel_env(scenario="three_triangle", grasp="tree"),
    lambda: __import__("gymnasium").make("CoopAerial-v0", scenario="two_bar"),
], ids=["parallel", "random", "tree", "gymnasium.make"])
def test_dropped_env_is_collected_and_frees_its_client(make):
    gc.collect()
    clients = _connected()
    refs = [_drop(make) for _ in range(5)]
    gc.collect()
    assert all(r() is None for r in refs), "a dropped env is still referenced (a method cache holding self?)"
    assert _connected() == clients, "a dropped env kept its PyBullet client"


def test_spaces_are_built_once_and_name_unknown_agents():
    env = coop_aerial_env.parallel_env(scenario="two_bar")
    assert env.observation_space("drone_0") is env.observation_space("drone_0")
    assert env.action_space("drone_1") is env.action_spaces["drone_1"]
    with pytest.raises(ValueError, match="drone_7"):
        env.observation_space("drone_7")
    env.close()


def test_world_cannot_be_copied():
    import copy

    env = coop_aerial_env.parallel_env(scenario="two_bar")
    with pytest.raises(TypeError, match="cannot be pickled or copied"):
        copy.deepcopy(env.world)
    env.close()


# ---------------------------------------------------------------- GUI without a display
_HUMAN = ("import coop_aerial_env\n"
          "try:\n"
          "    coop_aerial_env.parallel_env(scenario='two_bar', render_mode='human')\n"
          "except RuntimeError as exc:\n"
          "    print('RuntimeError:', exc)\n")


@pytest.mark.parametrize("display", [None, ":97"], ids=["no DISPLAY", "no X server there"])
def test_human_render_without_display_is_a_python_error(display):
    """In a subprocess: before the fix PyBullet's GUI ended the interpreter with no exception."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    if display is not None:
        env["DISPLAY"] = display
    out = subprocess.run([sys.executable, "-c", _HUMAN], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "RuntimeError: render_mode='human'" in out.stdout, out.stdout + out.stderr
    assert (display or "DISPLAY is not set") in out.stdout
