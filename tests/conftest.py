"""Shared fixtures of the environment tests (issue 2, "What it must show").

Nothing here is mocked: every fixture builds the real PyBullet-backed environment. Envs made through
`make_env` are closed at teardown, so a failing test does not leak PyBullet clients.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

# Let `pytest tests/...` run from a checkout without `pip install -e .` (or PYTHONPATH).
_REPO = Path(__file__).resolve().parents[1]
if str(_REPO) not in sys.path:
    sys.path.insert(0, str(_REPO))

import coop_aerial_env  # noqa: E402
from coop_aerial_env.control.tracking import TeamTracker  # noqa: E402

DATA = Path(__file__).parent / "data"


def pytest_addoption(parser):
    parser.addoption("--grasp", default="tree", choices=("constraint", "tree"),
                     help="the envs' default grasp model for this run (the env's own default: tree): "
                          "`pytest --grasp constraint` runs the suite on the PyBullet constraints (in this "
                          "process and its workers; explicit grasp= arguments are kept)")


def pytest_configure(config):
    """`--grasp constraint`: make it the default of `CoopAerialParallelEnv(grasp=...)` for the run;
    under -n, the module-fixture grouping (below)."""
    _switch_to_loadgroup(config)
    grasp = config.getoption("--grasp")
    if grasp == "tree":
        return
    from coop_aerial_env.envs.transport import CoopAerialParallelEnv

    init = CoopAerialParallelEnv.__init__
    code = init.__code__
    names = code.co_varnames[1:code.co_argcount]  # positional-or-keyword parameters after self
    defaults = list(init.__defaults__)
    defaults[names.index("grasp") - (len(names) - len(defaults))] = grasp
    init.__defaults__ = tuple(defaults)


def pytest_report_header(config):
    return f"coop-aerial grasp model (default of the envs): {config.getoption('--grasp')}"


# -n N with xdist's default `--dist load` splits a module's tests between the workers, and every
# worker that runs one of them builds the module's fixtures again: the flown missions of
# tests/test_estimators_flown.py were flown twice with -n 2 (10 flights for 5 episodes, measured).
# So the tests that use a module- or class-scoped fixture of their own module are grouped per module
# (`xdist_group`) and the run uses `loadgroup`: each group on one worker, every other test handed out
# one by one as with `load`. An explicit other `--dist` is kept.
_GROUP_KEY = "coop_aerial_group_fixtures"  # in the workers' workerinput when the controller switched


def _grouping(config) -> bool:
    """On a worker: whether the controller switched this run to the grouping."""
    return bool(getattr(config, "workerinput", {}).get(_GROUP_KEY))


@pytest.hookimpl(optionalhook=True)  # xdist's hook: unknown (and unused) without xdist
def pytest_configure_node(node):
    node.workerinput[_GROUP_KEY] = getattr(node.config, "_coop_grouped", False)


def _switch_to_loadgroup(config) -> None:
    if _grouping(config):  # a worker: xdist sends the group names only with this option set
        config.option.loadgroup = True
    elif (config.pluginmanager.hasplugin("xdist") and not hasattr(config, "workerinput")
          and config.getoption("numprocesses", None) and config.getoption("dist", "no") == "load"):
        config.option.dist = "loadgroup"
        config._coop_grouped = True


def pytest_collection_modifyitems(config, items):
    if not _grouping(config):
        return
    for item in items:
        defs = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
        module = item.nodeid.split("::")[0]
        if any(d.scope in ("module", "class") and str(getattr(d, "baseid", "")).startswith(module)
               for fds in defs.values() for d in fds):
            item.add_marker(pytest.mark.xdist_group(module))


@pytest.fixture
def make_env():
    """Factory `make_env(**kwargs)` -> a CoopAerialParallelEnv that is closed at teardown."""
    made = []

    def _make(**kwargs):
        env = coop_aerial_env.parallel_env(**kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


@pytest.fixture
def data_dir() -> Path:
    return DATA


@pytest.fixture
def write_toml(tmp_path):
    """`write_toml(text, name="scenario.toml")` -> Path of a TOML file holding `text`."""

    def _write(text: str, name: str = "scenario.toml") -> Path:
        path = tmp_path / name
        path.write_text(text)
        return path

    return _write


def _grasp_errors(env) -> np.ndarray:
    """(N,) distance (m) between each true gripper position and its grasp point on the true payload
    (payload pose from `env.world.payload_state()`, grasp points `env.grasp_points` in the payload
    frame)."""
    ps = env.world.payload_state()
    target = ps.position + env.grasp_points @ ps.rotation.T
    return np.linalg.norm(env.world.team_state().gripper_position - target, axis=1)


@pytest.fixture
def grasp_errors():
    """The function `grasp_errors(env)` -> (N,) gripper-to-grasp-point distances, m."""
    return _grasp_errors


@pytest.fixture
def hover():
    """`hover(env, seconds, on_step=None, seed=0)`: reset `env` and fly TeamTracker(hold=True) for
    `seconds`; `on_step(k, obs, rewards, terms, truncs, infos)` is called after every step. Returns
    the number of steps flown; fails the test if the episode ends early."""

    def _hover(env, seconds: float, on_step=None, seed: int = 0) -> int:
        env.reset(seed=seed)
        tracker = TeamTracker(env, hold=True)
        n = int(round(seconds / env.dt))
        for k in range(n):
            out = env.step(tracker.act())
            if on_step is not None:
                on_step(k, *out)
            terms, truncs, infos = out[2], out[3], out[4]
            if any(terms.values()) or (any(truncs.values()) and k < n - 1):
                crash = infos[env.possible_agents[0]].get("crash")
                pytest.fail(f"hover ended early at step {k} (t = {k * env.dt:.3f} s): crash={crash!r}")
        return n

    return _hover


@pytest.fixture(scope="session")
def xvfb_display():
    """A virtual X display (Debian's `xvfb`) for the GUI path: its DISPLAY string, e.g. ":1". Xvfb
    picks a free display number itself (`-displayfd`), so parallel test workers each get their own.
    Skips where Xvfb is not installed (`.ci/run` installs it)."""
    import os
    import select
    import shutil
    import subprocess

    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (Debian: apt-get install xvfb)")
    read, write = os.pipe()
    proc = subprocess.Popen([exe, "-displayfd", str(write), "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                            pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    number = b""
    while not number.endswith(b"\n") and select.select([read], [], [], 20)[0]:
        chunk = os.read(read, 16)
        if not chunk:
            break
        number += chunk
    os.close(read)
    if not number.strip().isdigit():
        proc.kill()
        pytest.skip("Xvfb did not start")
    try:
        yield f":{int(number)}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)
