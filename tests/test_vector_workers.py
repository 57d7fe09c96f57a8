"""`vector_env(..., num_workers=W)`: K teams in W worker processes (`envs/vector_workers.py`).

What it must show: the same results as the in-process env (`num_workers=1`), bit for bit, over
episodes with autoreset, for both grasp models and both action modes (teams are independent, so
splitting them over processes changes nothing); seeds split as the in-process env seeds its
teams; the in-process env's errors with their messages (a bad action, a bad seed, an error raised
in a worker); a killed or hung worker gives a clear error, not a hang; `close()` (and garbage
collection) stop the workers and unlink the shared memory; a closed env raises `ClosedEnvError`.
"""

from __future__ import annotations

import gc
import os
import signal
import time
from multiprocessing import shared_memory

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.envs.lifecycle import ClosedEnvError
from coop_aerial_env.envs.vector import CoopAerialVectorEnv
from coop_aerial_env.envs.vector_workers import WorkerDied, WorkerVectorEnv, split_teams

FAST = dict(max_cycles=50)


@pytest.fixture
def make():
    """make(num_workers=W, **kwargs) -> a vector env closed at teardown."""
    made = []

    def _make(**kwargs):
        env = coop_aerial_env.vector_env(**kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


def assert_same(x, y, where="") -> None:
    """Bitwise equality of nested outputs: tuples, dicts (same keys in the same order), arrays (same dtype,
    shape and bytes; object arrays element by element), other values by ==."""
    if isinstance(y, tuple):
        assert isinstance(x, tuple) and len(x) == len(y), f"{where}: {type(x)} of {len(x)} != tuple of {len(y)}"
        for i, (a, b) in enumerate(zip(x, y)):
            assert_same(a, b, f"{where}[{i}]")
    elif isinstance(y, dict):
        assert isinstance(x, dict) and list(x) == list(y), f"{where}: keys {list(x)} != {list(y)}"
        for key in y:
            assert_same(x[key], y[key], f"{where}[{key!r}]")
    elif isinstance(y, np.ndarray):
        assert isinstance(x, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape, \
            f"{where}: {getattr(x, 'dtype', type(x))} {getattr(x, 'shape', '')} != {y.dtype} {y.shape}"
        if y.dtype == object:
            for i, (a, b) in enumerate(zip(x.ravel(), y.ravel())):
                assert a == b, f"{where}[{i}] differs"
        else:
            assert x.tobytes() == y.tobytes(), f"{where}: values differ"
    else:
        assert x == y, f"{where}: {x!r} != {y!r}"


def fly_both(env, ref, steps: int, seed: int = 0, act_seed: int = 1, state: bool = True) -> int:
    """Reset both with `seed`, step both with the same uniform random actions; compare every output
    (and state() at the end). Returns the number of episode ends seen."""
    assert_same(env.reset(seed=seed), ref.reset(seed=seed), "reset")
    rng = np.random.default_rng(act_seed)
    ends = 0
    for t in range(steps):
        a = rng.uniform(-1.0, 1.0, ref.action_space.shape)
        out, want = env.step(a), ref.step(a)
        assert_same(out, want, f"step {t}")
        ends += int((want[2] | want[3])[:, 0].sum())
    if state:
        assert_same(env.state(), ref.state(), "state")
    return ends


def test_split_teams_is_contiguous_and_even():
    assert split_teams(5, 2) == [range(0, 3), range(3, 5)]
    assert split_teams(64, 2) == [range(0, 32), range(32, 64)]
    assert split_teams(7, 3) == [range(0, 3), range(3, 5), range(5, 7)]
    assert split_teams(3, 3) == [range(0, 1), range(1, 2), range(2, 3)]


@pytest.mark.parametrize("kwargs", [
    dict(autoreset_mode="next_step", grasp="tree", action_mode="thrust"),
    dict(autoreset_mode="same_step", grasp="constraint", action_mode="wrench"),
], ids=["next_step-tree-thrust", "same_step-constraint-wrench"])
def test_bitwise_equal_to_one_process(make, kwargs):
    """K = 3 over 2 workers (2 + 1 teams), 200 steps of random actions: crashes and time limits end
    teams at different steps, each worker autoresets its own."""
    env = make(num_envs=3, num_workers=2, **FAST, **kwargs)
    ref = make(num_envs=3, **FAST, **kwargs)
    assert isinstance(env, WorkerVectorEnv) and isinstance(ref, CoopAerialVectorEnv)
    ends = fly_both(env, ref, 200, seed=11)
    assert ends >= 10  # several episodes per team went through the autoreset
    for k in range(3):
        assert env.ground_truth(k) == ref.ground_truth(k)
    # a reset without a seed continues each team's generator, in its worker as in process
    assert_same(env.reset(), ref.reset(), "unseeded reset")


def test_same_step_with_full_infos(make):
    """infos="full": ground truth objects (pickled from the workers) and final_info, also for the
    blocks where no team ended on a step where another block's team did."""
    kwargs = dict(num_envs=3, autoreset_mode="same_step", infos="full", grasp="tree", **FAST)
    env, ref = make(num_workers=2, **kwargs), make(**kwargs)
    assert_same(env.reset(seed=5), ref.reset(seed=5), "reset")
    rng = np.random.default_rng(2)
    one_block_only = 0  # steps where a team of one worker ended and none of the other's
    for t in range(80):
        a = rng.uniform(-1.0, 1.0, ref.action_space.shape)
        out, want = env.step(a), ref.step(a)
        assert_same(out, want, f"step {t}")
        if "final_info" in want[4]:
            ended = want[4]["_final_obs"]
            one_block_only += ended[:2].any() != ended[2:].any()
    assert one_block_only >= 1


def test_disabled_autoreset_reset_mask_and_seeds(make):
    kwargs = dict(num_envs=4, autoreset_mode="disabled", **FAST)
    env, ref = make(num_workers=3, **kwargs), make(**kwargs)
    seeds = [40, 3, 17, 8]
    assert_same(env.reset(seed=seeds), ref.reset(seed=seeds), "reset with a list of seeds")
    rng = np.random.default_rng(0)
    for t in range(60):
        a = rng.uniform(-1.0, 1.0, ref.action_space.shape)
        try:
            want = ref.step(a)
        except RuntimeError as exc:  # some team ended: the same error, before any worker steps
            with pytest.raises(RuntimeError) as got:
                env.step(a)
            assert str(got.value) == str(exc)
            ended = np.zeros(4, dtype=bool)
            ended[[int(k) for k in str(exc).split("[")[1].split("]")[0].split(",")]] = True
            opts = {"reset_mask": ended}
            assert_same(env.reset(seed=100, options=opts), ref.reset(seed=100, options=opts), f"masked reset {t}")
            continue
        assert_same(env.step(a), want, f"step {t}")
    assert_same(env.state(), ref.state(), "state")


def test_seed_split_matches_each_team_seeded_alone(make):
    """Worker 1's first team (global team 2) seeded s + 2, as a 1-team env seeded s + 2."""
    env = make(num_envs=4, num_workers=2)
    one = make(num_envs=1)
    obs, infos = env.reset(seed=20)
    obs1, infos1 = one.reset(seed=22)
    assert obs[2].tobytes() == obs1[0].tobytes()
    a = np.random.default_rng(3).uniform(-1, 1, env.action_space.shape)
    out, out1 = env.step(a), one.step(a[2:3])
    for x, y in zip(out[:4], out1[:4]):
        assert x[2].tobytes() == y[0].tobytes()


def test_errors_checked_before_the_workers_are_those_of_the_in_process_env(make):
    env, ref = make(num_envs=4, num_workers=2), make(num_envs=4)
    for f in (lambda v: v.step(np.zeros(v.action_space.shape)), lambda v: v.state()):
        with pytest.raises(RuntimeError) as want:
            f(ref)
        with pytest.raises(RuntimeError) as got:
            f(env)
        assert str(got.value) == str(want.value)
    bad_seeds = ("3", [1, 2, 3], 1.5, [1, 2, 3, True])
    bad_options = ({"reset_mask": np.array([True, False, True, True])}, {"mask": 1}, {"reset_mask": [1, 0, 1, 1]}, 3)
    for kw in [dict(seed=s) for s in bad_seeds] + [dict(options=o) for o in bad_options]:
        with pytest.raises((TypeError, ValueError)) as want:
            ref.reset(**kw)
        with pytest.raises(want.type) as got:
            env.reset(**kw)
        assert str(got.value) == str(want.value), kw
    env.reset(seed=0)
    ref.reset(seed=0)
    good = np.random.default_rng(0).uniform(-1, 1, ref.action_space.shape)
    bad_actions = []
    for k, i in ((3, 1), (0, 0)):  # a team of worker 1 (global index in the message) and one of worker 0
        a = good.copy()
        a[k, i, 2] = np.nan
        bad_actions.append(a)
    bad_actions += [good[:3], "x", good[..., :5]]
    for a in bad_actions:
        with pytest.raises(ValueError) as want:
            ref.step(a)
        with pytest.raises(ValueError) as got:
            env.step(a)
        assert str(got.value) == str(want.value)
    with pytest.raises(IndexError):
        env.ground_truth(4)
    assert_same(env.step(good), ref.step(good), "step after the errors")  # nothing moved


def test_errors_raised_in_a_worker_come_back_with_type_and_message(make):
    env, ref = make(num_envs=3, num_workers=2), make(num_envs=3)
    with pytest.raises(Exception) as want:
        ref.ground_truth(2)  # before any reset
    with pytest.raises(want.type) as got:
        env.ground_truth(2)
    assert str(got.value) == str(want.value)
    assert "raised in worker 1" in str(got.value.__cause__)
    assert_same(env.reset(seed=1), ref.reset(seed=1), "the env is usable after a worker's error")


@pytest.mark.parametrize("kwargs", [dict(action_mode="x"), dict(grasp="glue"), dict(scenario="no_such_scenario"),
                                    dict(autoreset_mode="sometimes"), dict(unknown_option=1)])
def test_construction_errors_are_those_of_the_in_process_env(kwargs):
    with pytest.raises(Exception) as want:
        coop_aerial_env.vector_env(num_envs=2, **kwargs)
    with pytest.raises(want.type) as got:
        coop_aerial_env.vector_env(num_envs=2, num_workers=2, **kwargs)
    assert str(got.value) == str(want.value)


def test_random_family_as_in_process(make):
    """scenario="random": whatever the in-process env does (raise, or fly the family), the same."""
    kwargs = dict(scenario="random", num_envs=3, **FAST)
    try:
        ref = make(**kwargs)
    except Exception as exc:
        with pytest.raises(type(exc)) as got:
            make(num_workers=2, **kwargs)
        assert str(got.value) == str(exc)
        return
    env = make(num_workers=2, **kwargs)
    fly_both(env, ref, 60, seed=4, state=False)
    # state(): an absent agent's rows hold its parked body, whose place depends on the team's slot
    # (noted, not ours to change); the present agents' and the payload's are the same
    present = np.repeat(ref.reset(seed=4)[1]["agent_mask"], 16, axis=1)
    env.reset(seed=4)
    n = present.shape[1]
    got, want = env.state(), ref.state()
    assert got[:, :n][present].tobytes() == want[:, :n][present].tobytes()
    assert got[:, n:].tobytes() == want[:, n:].tobytes()


def test_attributes_are_those_of_the_in_process_env(make):
    kwargs = dict(num_envs=5, obs_dtype="float32", autoreset_mode="same_step")
    env, ref = make(num_workers=2, **kwargs), make(**kwargs)
    for name in ("num_envs", "n_agents", "possible_agents", "dt", "obs_slices", "single_observation_space",
                 "single_action_space", "observation_space", "action_space", "autoreset_mode", "infos_mode",
                 "obs_dtype", "render_mode", "render_size", "metadata", "closed"):
        assert getattr(env, name) == getattr(ref, name), name
    assert repr(env.scenario) == repr(ref.scenario)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    with pytest.raises(TypeError, match="not copied or pickled"):
        import pickle

        pickle.dumps(env)


def test_render_is_team_0(make):
    env = make(num_envs=2, num_workers=2, render_mode="rgb_array", render_size=(64, 48))
    ref = make(num_envs=2, render_mode="rgb_array", render_size=(64, 48))
    env.reset(seed=0)
    ref.reset(seed=0)
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
    assert np.array_equal(frame, ref.render())
    assert make(num_envs=2, num_workers=2).render() is None


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None])
def test_num_workers_is_validated(bad):
    with pytest.raises(ValueError, match="num_workers must be an integer >= 1, currently " + repr(bad).replace(".", r"\.")):
        coop_aerial_env.vector_env(num_envs=2, num_workers=bad)


def test_more_workers_than_teams_and_bad_start_options():
    with pytest.raises(ValueError, match="num_workers=3 is more than num_envs=2"):
        coop_aerial_env.vector_env(num_envs=2, num_workers=3)
    with pytest.raises(ValueError, match="start_method='fork' is not supported"):
        coop_aerial_env.vector_env(num_envs=2, num_workers=2, start_method="fork")
    with pytest.raises(ValueError, match="start_method must be one of"):
        coop_aerial_env.vector_env(num_envs=2, num_workers=2, start_method="thread")
    with pytest.raises(ValueError, match="worker_timeout must be a positive number"):
        coop_aerial_env.vector_env(num_envs=2, num_workers=1, worker_timeout=0)


def test_one_worker_is_the_in_process_env(make):
    env = make(num_envs=2, num_workers=1, start_method="spawn")
    assert type(env) is CoopAerialVectorEnv


def test_spawn_start_method(make):
    env = make(num_envs=2, num_workers=2, start_method="spawn", **FAST)
    assert env.start_method == "spawn"
    fly_both(env, make(num_envs=2, **FAST), 20, seed=9)


def _gone(name: str) -> bool:
    try:
        shm = shared_memory.SharedMemory(name=name)
    except FileNotFoundError:
        return True
    shm.close()
    return False


def _exited(pids, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        alive = []
        for pid in pids:
            try:
                os.kill(pid, 0)
                with open(f"/proc/{pid}/stat") as f:  # a zombie (not yet reaped) counts as exited
                    if f.read().split(")")[-1].split()[0] != "Z":
                        alive.append(pid)
            except (ProcessLookupError, FileNotFoundError):
                pass
        if not alive:
            return True
        time.sleep(0.05)
    return False


def test_killed_worker_raises_a_clear_error_and_closes(make):
    env = make(num_envs=4, num_workers=2)
    env.reset(seed=0)
    name, pids = env.shm_name, env.worker_pids
    os.kill(pids[1], signal.SIGKILL)
    t0 = time.monotonic()
    with pytest.raises(WorkerDied, match=r"worker 1 .*teams 2\.\.3.*killed by signal 9 \(SIGKILL\)") as got:
        env.step(np.zeros(env.action_space.shape))
    assert time.monotonic() - t0 < 10
    assert got.value.worker == 1 and got.value.exitcode == -signal.SIGKILL and got.value.teams == range(2, 4)
    assert _gone(name) and _exited(pids)
    with pytest.raises(ClosedEnvError, match="worker 1 died"):
        env.reset()
    env.close()


def test_hung_worker_times_out(make):
    env = make(num_envs=2, num_workers=2, worker_timeout=1.0)
    env.reset(seed=0)
    name, pids = env.shm_name, env.worker_pids
    os.kill(pids[0], signal.SIGSTOP)
    try:
        t0 = time.monotonic()
        with pytest.raises(TimeoutError, match="worker 0 .*did not answer within worker_timeout=1.0 s"):
            env.step(np.zeros(env.action_space.shape))
        assert time.monotonic() - t0 < 10
    finally:
        if not _exited([pids[0]], timeout=0.1):
            os.kill(pids[0], signal.SIGKILL)
    assert _gone(name) and _exited(pids)
    with pytest.raises(ClosedEnvError):
        env.step(np.zeros(env.action_space.shape))


def test_close_stops_workers_unlinks_memory_and_closed_calls_raise():
    env = coop_aerial_env.vector_env(num_envs=2, num_workers=2)
    env.reset(seed=0)
    name, pids = env.shm_name, env.worker_pids
    assert os.path.exists(f"/dev/shm/{name}")
    env.close()
    assert env.closed and _gone(name) and _exited(pids)
    env.close()  # idempotent
    for call in (lambda: env.reset(), lambda: env.step(np.zeros(env.action_space.shape)), env.state, env.render,
                 lambda: env.ground_truth(0)):
        with pytest.raises(ClosedEnvError, match="closed WorkerVectorEnv"):
            call()
    assert env.single_action_space.shape == (env.n_agents, 6)  # attributes stay readable


def test_garbage_collection_closes():
    env = coop_aerial_env.vector_env(num_envs=2, num_workers=2)
    name, pids = env.shm_name, env.worker_pids
    del env
    gc.collect()
    assert _gone(name) and _exited(pids)
