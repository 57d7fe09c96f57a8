"""close(): create/close cycles do not leak PyBullet clients or file descriptors."""

from __future__ import annotations

import gc
import os

import numpy as np
import pybullet as p
import pytest

import coop_aerial_env

CYCLES = 100  # a leak of one client or descriptor a cycle shows 20x over FD_SLACK; tests/test_soak.py runs longer
FD_SLACK = 5


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def _connected_clients(upto: int = 2 * CYCLES + 50) -> int:
    return sum(bool(p.getConnectionInfo(c)["isConnected"]) for c in range(upto))


@pytest.mark.slow
def test_create_close_cycles_do_not_leak():
    warm = coop_aerial_env.parallel_env(scenario="two_bar")  # warm-up: imports, caches, URDF parsing
    warm.reset(seed=0)
    warm.close()
    # the envs earlier tests of this worker dropped, freed now (their finalizers disconnect them) and
    # not during the cycles below, where they would count as clients closed by these cycles
    gc.collect()
    fds0, clients0 = _open_fds(), _connected_clients()
    for k in range(CYCLES):
        env = coop_aerial_env.parallel_env(scenario="two_bar" if k % 2 else "three_triangle")
        if k % 10 == 0:
            env.reset(seed=k)
            env.step({a: np.zeros(6, np.float32) for a in env.possible_agents})
        client = env.world.client
        assert p.getConnectionInfo(client)["isConnected"], "the env's client is not connected"
        env.close()
        assert not p.getConnectionInfo(client)["isConnected"], f"cycle {k}: client {client} still connected"
    assert _connected_clients() == clients0, "PyBullet clients leaked"
    grown = _open_fds() - fds0
    assert grown <= FD_SLACK, f"{grown} file descriptors leaked over {CYCLES} cycles"


def test_close_is_idempotent_and_gym_close_disconnects():
    import gymnasium

    env = coop_aerial_env.parallel_env(scenario="two_bar")
    env.close()
    env.close()
    g = gymnasium.make("CoopAerial-v0", scenario="two_bar")
    client = g.unwrapped.par.world.client
    g.reset(seed=0)
    g.close()
    assert not p.getConnectionInfo(client)["isConnected"]
