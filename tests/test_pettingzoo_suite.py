"""PettingZoo's own test suite beyond `parallel_api_test` / `api_test` (those run in test_env_api.py),
issue 14: `max_cycles_test`, `render_test`, `seed_test` / `parallel_seed_test`, `state_test` and
`performance_benchmark`, each called as PettingZoo ships it.

Not run: `test_save_obs` (PettingZoo's `save_obs_test`): it saves image observations only, and for a
vector observation like ours it prints "did not save the observations" and returns - a test that
cannot fail.

`render_test` starts with `env_fn(render_mode="human")` whatever the modes, so it needs an X display:
it runs under Xvfb (conftest's `xvfb_display`, skipped where Xvfb is not installed) in a child process
(PyBullet allows one GUI per process). Headless, its rgb_array half runs here through PettingZoo's own
`collect_render_results` with the same checks.
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import max_cycles_test, parallel_seed_test, performance_benchmark, seed_test
from pettingzoo.test.state_test import state_test
from pettingzoo.test.render_test import collect_render_results

import coop_aerial_env

REPO = Path(__file__).resolve().parents[1]
CASES = [("two_bar", "thrust"), ("three_triangle", "wrench")]
IDS = [f"{s}-{a}" for s, a in CASES]


def _module(**kwargs) -> types.SimpleNamespace:
    """A stand-in for an env module (`parallel_env`, `env`) with fixed constructor arguments, as
    PettingZoo's tests take one; `coop_aerial_env` itself is such a module with the defaults."""
    return types.SimpleNamespace(parallel_env=functools.partial(coop_aerial_env.parallel_env, **kwargs),
                                 env=functools.partial(coop_aerial_env.env, **kwargs))


# ------------------------------------------------------------ max_cycles
def test_max_cycles_test_on_the_package():
    """PettingZoo's test takes the module and calls parallel_env(max_cycles=4) and env(max_cycles=4)."""
    max_cycles_test(coop_aerial_env)


@pytest.mark.parametrize(("scenario", "action_mode"), CASES, ids=IDS)
def test_max_cycles_test(scenario, action_mode):
    max_cycles_test(_module(scenario=scenario, action_mode=action_mode))


def test_max_cycles_truncates_not_terminates():
    """max_cycles=N ends the episode at step N with truncation (a time limit), every agent at once, and
    counts again from each reset; the tracker keeps the team up, so no crash ends it first."""
    from coop_aerial_env.control.tracking import TeamTracker

    env = coop_aerial_env.parallel_env(scenario="two_bar", noise="none", max_cycles=7)
    try:
        for seed in (0, 1):
            env.reset(seed=seed)
            tracker = TeamTracker(env, hold=True)
            for k in range(1, 8):
                _, _, terms, truncs, _ = env.step(tracker.act())
                assert not any(terms.values()), f"terminated at step {k}"
                assert all(truncs.values()) == (k == 7) and any(truncs.values()) == (k == 7), (k, truncs)
            assert env.agents == []
    finally:
        env.close()


def test_max_cycles_is_checked():
    for bad in (0, -3, 2.5, "10", True):
        with pytest.raises(ValueError, match="max_cycles"):
            coop_aerial_env.parallel_env(max_cycles=bad)


# ------------------------------------------------------------ seeding
@pytest.mark.parametrize("infos", ["full", "minimal"])
@pytest.mark.parametrize(("scenario", "action_mode"), CASES, ids=IDS)
def test_seed_test(scenario, action_mode, infos):
    """Two envs reset with seed 42 and driven by seeded action samples give equal observations,
    rewards, terminations and infos (gymnasium's data_equivalence), AEC view."""
    seed_test(functools.partial(coop_aerial_env.env, scenario=scenario, action_mode=action_mode, infos=infos),
              num_cycles=50)


@pytest.mark.parametrize("infos", ["full", "minimal"])
@pytest.mark.parametrize(("scenario", "action_mode"), CASES, ids=IDS)
def test_parallel_seed_test(scenario, action_mode, infos):
    parallel_seed_test(functools.partial(coop_aerial_env.parallel_env, scenario=scenario, action_mode=action_mode,
                                         infos=infos, noise="paper"), num_cycles=50)


# ------------------------------------------------------------ state
@pytest.mark.parametrize(("scenario", "action_mode"), CASES, ids=IDS)
def test_state_test(scenario, action_mode):
    """PettingZoo's state_test: state_space is a Box of the state's shape, and state() stays inside it
    over the AEC view's steps and after a parallel reset."""
    env = coop_aerial_env.env(scenario=scenario, action_mode=action_mode)
    par = coop_aerial_env.parallel_env(scenario=scenario, action_mode=action_mode)
    try:
        state_test(env, par, num_cycles=30)
    finally:
        env.close()
        par.close()


# ------------------------------------------------------------ rendering
@pytest.mark.parametrize("scenario", ["two_bar", "three_triangle"])
def test_render_test_rgb_array_half(scenario):
    """render_test's rgb_array checks, headless: five frames over AEC steps, each an (H, W, 3) uint8
    image of render_size."""
    env = coop_aerial_env.env(scenario=scenario, render_mode="rgb_array", render_size=(160, 120))
    try:
        frames = collect_render_results(env)
    finally:
        env.close()
    assert len(frames) == 5
    for res in frames:
        assert isinstance(res, np.ndarray) and res.shape == (120, 160, 3) and res.dtype == np.uint8, res
    assert any(not np.array_equal(frames[0], f) for f in frames[1:]), "the frames never changed"
    assert frames[0].std() > 1.0, "a blank frame"


_RENDER_TEST_SCRIPT = r"""
import functools, sys
import numpy as np
from pettingzoo.test import render_test
import coop_aerial_env

frames = []
def rgb_ok(res):
    frames.append(res)
    return res.shape == (120, 160, 3)

render_test(functools.partial(coop_aerial_env.env, scenario=sys.argv[1], render_size=(160, 120)),
            custom_tests={"rgb_array": rgb_ok, "human": lambda res: res is None})
assert len(frames) == 5, len(frames)
print("RENDER_TEST_OK")
"""


@pytest.mark.slow
def test_render_test_under_xvfb(xvfb_display, scenario="two_bar"):
    """PettingZoo's render_test as shipped, both modes (human: the PyBullet GUI on Xvfb), in a child.
    One scenario: the GUI under Xvfb's software OpenGL takes ~15 s to open and ~0.5 s a step."""
    env = dict(os.environ, DISPLAY=xvfb_display,
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", _RENDER_TEST_SCRIPT, scenario], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0 and "RENDER_TEST_OK" in out.stdout, out.stdout[-3000:] + out.stderr[-3000:]


def test_human_render_without_display_is_a_python_error():
    """Where render_test cannot run (no X display), it ends in a Python exception naming the display,
    not in PyBullet ending the interpreter."""
    script = ("import functools, coop_aerial_env\n"
              "from pettingzoo.test import render_test\n"
              "try:\n"
              "    render_test(functools.partial(coop_aerial_env.env, scenario='two_bar'))\n"
              "except RuntimeError as exc:\n"
              "    print('RAISED', exc)\n")
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "RAISED" in out.stdout and "display" in out.stdout, out.stdout[-2000:]


# ------------------------------------------------------------ performance
@pytest.mark.slow
def test_performance_benchmark(capsys):
    """PettingZoo's benchmark (5 s of random AEC steps, resets included) runs and reports a rate; the
    floor is far below the measured rate (docs/rl_libraries.md), only there to catch a hang or a stall."""
    env = coop_aerial_env.env(scenario="two_bar")
    try:
        performance_benchmark(env)
    finally:
        env.close()
    out = capsys.readouterr().out
    turns = float(re.search(r"([0-9.e+]+) turns per second", out).group(1))
    cycles = float(re.search(r"([0-9.e+]+) cycles per second", out).group(1))
    print(out)
    assert turns > 20 and cycles > 10, out
