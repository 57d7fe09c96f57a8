"""Route: PettingZoo -> SuperSuit -> Stable-Baselines3, as in PettingZoo's SB3 tutorial (issue 14).

    vec = ss.pettingzoo_env_to_vec_env_v1(env)          # one vector slot per agent
    vec = ss.concat_vec_envs_v1(vec, 2, num_cpus=0, base_class="stable_baselines3")
    PPO("MlpPolicy", vec).learn(...)

`concat_vec_envs_v1` makes its copies with `cloudpickle.loads(cloudpickle.dumps(vec))`, in this
process (`num_cpus` 0 or 1: `ConcatVecEnv`) or in worker processes (`num_cpus >= 2`: `ProcConcatVec`,
`multiprocessing.Process` under the global start method). Each copy must be an independent world: the
key check drives the vector env with fixed actions and compares each copy's observation and reward
stream with a standalone `coop_aerial_env.parallel_env(...)` given the same seed and actions.

Seeding: `ConcatVecEnv.reset(seed=s)` / `ProcConcatVec.reset(seed=s)` reset copy i with `s + i`.
SuperSuit's SB3 wrapper drops the seed (`SB3VecEnvWrapper.reset(seed)` calls `self.seed(seed)`, which
raises AttributeError on SuperSuit's vector envs, then resets unseeded), so the tests seed the inner
gymnasium vector env `vec.venv` and step through the SB3 wrapper. A copy's episode that ends is reset
by SuperSuit's `MarkovVectorEnv` with `reset()` (no seed): the standalone reference does the same.

Nothing is mocked; the worker-process checks run a real script in a fresh interpreter per start method.
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ss = pytest.importorskip("supersuit")
pytest.importorskip("stable_baselines3")

import coop_aerial_env  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ENV_KWARGS = dict(scenario="two_bar", action_mode="thrust", noise="paper")
N_COPIES = 2
SEED = 7
N_STEPS = 60  # random actions in [-1, 1] tilt the team past 60 deg every ~20 steps: 2-3 auto-resets


def _fixed_actions(n_slots: int, act_dim: int, n_steps: int = N_STEPS) -> np.ndarray:
    """(n_steps, n_slots, act_dim) float32 actions in [-1, 1], the same for every run."""
    return np.random.default_rng(2024).uniform(-1.0, 1.0, (n_steps, n_slots, act_dim)).astype(np.float32)


def _standalone_streams(actions: np.ndarray, seed: int, n_copies: int, env_kwargs=ENV_KWARGS):
    """What each copy should see: for copy c, a standalone env reset with `seed + c`, stepped with that
    copy's slots of `actions`, reset without a seed when its episode ends (as MarkovVectorEnv does).
    Returns observations (n_steps + 1, n_copies * N, obs_dim) - the reset's, then each step's
    (the next episode's first one after an end, as SuperSuit returns) - and rewards (n_steps, n_copies * N)."""
    obs_out, rew_out = [], []
    for c in range(n_copies):
        env = coop_aerial_env.parallel_env(**env_kwargs)
        try:
            agents = env.possible_agents
            n = len(agents)
            obs, _ = env.reset(seed=seed + c)
            o_stream, r_stream = [np.stack([obs[a] for a in agents])], []
            for act in actions[:, c * n:(c + 1) * n]:
                obs, rew, term, trunc, _ = env.step(dict(zip(agents, act)))
                r_stream.append([rew[a] for a in agents])
                if all(term[a] or trunc[a] for a in agents):
                    obs, _ = env.reset()
                o_stream.append(np.stack([obs[a] for a in agents]))
            obs_out.append(np.array(o_stream))
            rew_out.append(np.array(r_stream))
        finally:
            env.close()
    return np.concatenate(obs_out, axis=1), np.concatenate(rew_out, axis=1)


def _drive(vec, actions: np.ndarray, seed: int):
    """Reset the SB3-wrapped vector env's inner vector env with `seed`, then step the SB3 wrapper with
    `actions`. Returns observations (n_steps + 1, slots, obs_dim), rewards and dones (n_steps, slots)."""
    obs, _ = vec.venv.reset(seed=seed)
    o_stream, r_stream, d_stream = [np.array(obs)], [], []
    for act in actions:
        obs, rew, done, _ = vec.step(act)
        o_stream.append(np.array(obs))
        r_stream.append(np.array(rew))
        d_stream.append(np.array(done))
    return np.array(o_stream), np.array(r_stream), np.array(d_stream)


def _assert_streams_equal(got_obs, got_rew, want_obs, want_rew, n_agents: int):
    """Each copy's observations and rewards equal the standalone env's; the message names the first
    copy and step that differ."""
    assert got_obs.shape == want_obs.shape, (got_obs.shape, want_obs.shape)
    for c in range(got_obs.shape[1] // n_agents):
        cols = slice(c * n_agents, (c + 1) * n_agents)
        # the vector env casts to the observation space's dtype; compare in it
        want = want_obs[:, cols].astype(got_obs.dtype)
        bad = np.flatnonzero(np.any(got_obs[:, cols] != want, axis=(1, 2)))
        assert bad.size == 0, (
            f"copy {c}: observations differ from a standalone env (seed {SEED + c}, same actions) from step "
            f"{bad[0]} on (max |diff| {np.abs(got_obs[:, cols] - want).max():.3g}); the copies share a world?")
        np.testing.assert_allclose(got_rew[:, cols], want_rew[:, cols].astype(np.float32), rtol=0, atol=0,
                                   err_msg=f"copy {c}: rewards differ from the standalone env's")


def test_copies_in_process_match_standalone_envs():
    """num_cpus=0 (SuperSuit's ConcatVecEnv): the two copies are two worlds, each as a standalone env."""
    env = coop_aerial_env.parallel_env(**ENV_KWARGS)
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), N_COPIES, num_cpus=0,
                                base_class="stable_baselines3")
    n = len(env.possible_agents)
    try:
        assert vec.num_envs == N_COPIES * n
        actions = _fixed_actions(vec.num_envs, vec.action_space.shape[0])
        got_obs, got_rew, got_done = _drive(vec, actions, SEED)
    finally:
        vec.close()
    assert got_done.any(), "no episode ended: the auto-reset path was not exercised"
    want_obs, want_rew = _standalone_streams(actions, SEED, N_COPIES)
    _assert_streams_equal(got_obs, got_rew, want_obs, want_rew, n)
    # the original env was never stepped by its copies, and closing them left it usable
    obs, _ = env.reset(seed=SEED)
    np.testing.assert_array_equal(np.stack([obs[a] for a in env.possible_agents]).astype(got_obs.dtype),
                                  got_obs[0, :n])
    env.close()


_WORKER_SCRIPT = textwrap.dedent("""
    import multiprocessing, sys
    import numpy as np

    def main(method, actions_path, out_path, seed, grasp):
        multiprocessing.set_start_method(method, force=True)
        import supersuit as ss
        import coop_aerial_env
        sys.path.insert(0, {tests_dir!r})
        from test_route_supersuit import ENV_KWARGS, N_COPIES, _drive

        env = coop_aerial_env.parallel_env(**ENV_KWARGS, grasp=grasp)
        vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), N_COPIES, num_cpus=2,
                                    base_class="stable_baselines3")
        try:
            kind = type(vec.venv).__name__
            obs, rew, done = _drive(vec, np.load(actions_path), seed)
        finally:
            # ProcConcatVec.close() sends "close" and then waits graceful_shutdown_timeout (10 s) for
            # workers that never exit on "close" (SuperSuit 3.11): don't wait, they are killed after
            vec.venv.graceful_shutdown_timeout = 0
            vec.close()
            env.close()
        np.savez(out_path, obs=obs, rew=rew, done=done, kind=kind)

    if __name__ == "__main__":
        main(sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5])
""")


@pytest.mark.slow
@pytest.mark.parametrize("method", ["fork", "forkserver", "spawn"])
def test_copies_in_worker_processes_match_standalone_envs(method, tmp_path):
    """num_cpus=2 (SuperSuit's ProcConcatVec, one worker process per copy) under each start method:
    every copy is rebuilt in its worker and matches a standalone env with its seed and actions."""
    if method not in multiprocessing.get_all_start_methods():
        pytest.skip(f"start method {method!r} is not available on this platform")
    probe = coop_aerial_env.parallel_env(**ENV_KWARGS)
    n, act_dim = len(probe.possible_agents), probe.action_space(probe.possible_agents[0]).shape[0]
    grasp = probe.grasp  # this run's default (`pytest --grasp tree`), passed on to the fresh interpreter
    probe.close()
    actions = _fixed_actions(N_COPIES * n, act_dim)
    script, actions_path, out_path = tmp_path / "drive.py", tmp_path / "actions.npy", tmp_path / "out.npz"
    script.write_text(_WORKER_SCRIPT.format(tests_dir=str(Path(__file__).parent)))
    np.save(actions_path, actions)
    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.run([sys.executable, str(script), method, str(actions_path), str(out_path), str(SEED), grasp],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"the {method} run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    got = np.load(out_path)
    assert str(got["kind"]) == "ProcConcatVec", "num_cpus=2 did not give SuperSuit's worker-process vector env"
    assert got["done"].any(), "no episode ended: the auto-reset path was not exercised"
    want_obs, want_rew = _standalone_streams(actions, SEED, N_COPIES, dict(ENV_KWARGS, grasp=grasp))
    _assert_streams_equal(got["obs"], got["rew"], want_obs, want_rew, n)


@pytest.mark.slow
def test_ppo_trains_on_two_independent_copies():
    """The tutorial's route end to end: PPO learns a few thousand steps on 2 copies; afterwards the
    copies are still two worlds (stepping one leaves the other's state alone)."""
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = coop_aerial_env.parallel_env(**ENV_KWARGS)
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), N_COPIES, num_cpus=0,
                                base_class="stable_baselines3")
    try:
        # PPO(seed=...) cannot be used: SB3 seeds through vec.seed(), which SuperSuit's vector envs lack
        torch.manual_seed(0)
        model = PPO("MlpPolicy", vec, n_steps=256, batch_size=256, n_epochs=2, device="cpu", verbose=0)
        model.learn(total_timesteps=3 * 256 * vec.num_envs)
        assert model.num_timesteps == 3 * 256 * vec.num_envs
        assert all(torch.isfinite(p).all() for p in model.policy.parameters())
        action, _ = model.predict(np.zeros((vec.num_envs,) + vec.observation_space.shape, np.float32),
                                  deterministic=True)
        assert action.shape == (vec.num_envs,) + vec.action_space.shape
        copies = [slot.par_env for slot in vec.venv.vec_envs]
        assert copies[0] is not copies[1] and env not in copies
        before = copies[1].state().copy()
        zero = {a: np.zeros(6, np.float32) for a in copies[0].possible_agents}
        for _ in range(5):
            if not copies[0].agents:
                copies[0].reset()
            copies[0].step(zero)
        np.testing.assert_array_equal(copies[1].state(), before,
                                      err_msg="stepping copy 0 moved copy 1: the copies share one world")
    finally:
        vec.close()
        env.close()
