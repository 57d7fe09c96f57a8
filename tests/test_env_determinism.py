"""Determinism: the same seed and actions give bit-identical episodes; different seeds differ."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from coop_aerial_env.control.tracking import TeamTracker

SCENARIOS = ("two_bar", "three_triangle")
ACTION_MODES = ("thrust", "wrench")
N_STEPS = 240  # 2 s at the default 120 Hz


def assert_identical(a, b, path="info"):
    """Exact, recursive equality of observations/infos: arrays bit-equal (NaN == NaN), floats ==,
    dicts key by key, dataclasses (the ground truth) field by field."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            assert_identical(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            assert_identical(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, (np.ndarray, np.generic)):
        assert np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True), f"{path}: {a} != {b}"
    elif isinstance(a, float):
        assert a == b or (np.isnan(a) and np.isnan(b)), f"{path}: {a!r} != {b!r}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def _seeded_run(env, seed: int, n_steps: int):
    """Reset with `seed`, then fly the hover tracker plus seeded uniform(-0.25, 0.25) action noise
    (the tracker keeps the team up so that the 200+ steps are flown, not a crash and resets; if an
    episode does end, the env is reset without a seed and the run goes on). Yields every step's
    (obs, rewards, terms, truncs, infos), the reset's as (obs, None, None, None, infos) first."""
    rng = np.random.default_rng(seed + 1000)
    obs, infos = env.reset(seed=seed)
    yield obs, None, None, None, infos
    tracker = TeamTracker(env, hold=True)
    for _ in range(n_steps):
        base = tracker.act()
        act = {a: np.clip(base[a] + rng.uniform(-0.25, 0.25, base[a].shape), -1, 1).astype(np.float32)
               for a in env.possible_agents}
        out = env.step(act)
        yield out
        if not env.agents:
            obs, infos = env.reset()
            tracker.reset()
            yield obs, None, None, None, infos


@pytest.mark.parametrize("action_mode", ACTION_MODES)
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_same_seed_same_episode(make_env, scenario, action_mode):
    kw = dict(scenario=scenario, action_mode=action_mode, noise="paper", frames="local")
    env_a, env_b = make_env(**kw), make_env(**kw)
    steps = 0
    for out_a, out_b in zip(_seeded_run(env_a, 7, N_STEPS), _seeded_run(env_b, 7, N_STEPS)):
        obs_a, rew_a, term_a, trunc_a, info_a = out_a
        obs_b, rew_b, term_b, trunc_b, info_b = out_b
        assert_identical(obs_a, obs_b, f"obs@{steps}")
        assert_identical(info_a, info_b, f"infos@{steps}")
        if rew_a is not None:
            steps += 1
            assert rew_a == rew_b and term_a == term_b and trunc_a == trunc_b, f"step {steps}"
    assert steps == N_STEPS
    # the runs did exercise the ground truth (not only crash/reset infos)
    assert "ground_truth" in info_a[env_a.possible_agents[0]]


def test_different_seeds_differ(make_env):
    kw = dict(scenario="three_triangle", noise="paper", frames="local")
    env_a, env_b = make_env(**kw), make_env(**kw)
    obs_a, info_a = env_a.reset(seed=1)
    obs_b, info_b = env_b.reset(seed=2)
    for agent in env_a.possible_agents:
        assert not np.array_equal(obs_a[agent], obs_b[agent]), agent
    # the followers' odometry frames are drawn per episode from the seed
    for agent in env_a.possible_agents[1:]:
        assert not np.array_equal(info_a[agent]["frame_offset"]["translation"],
                                  info_b[agent]["frame_offset"]["translation"]), agent
        assert info_a[agent]["frame_offset"]["yaw"] != info_b[agent]["frame_offset"]["yaw"], agent
    # and the noise keeps differing while stepping
    act = {a: np.zeros(env_a.action_space(a).shape, np.float32) for a in env_a.possible_agents}
    oa, *_ = env_a.step(act)
    ob, *_ = env_b.step(act)
    assert not np.array_equal(oa["drone_0"], ob["drone_0"])


def test_reset_with_same_seed_repeats_episode(make_env):
    """A used env reset with a seed starts exactly as a fresh env reset with it."""
    env = make_env(scenario="two_bar", noise="paper")
    first = list(_seeded_run(env, 3, 30))
    again = list(_seeded_run(env, 3, 30))
    assert len(first) == len(again)
    for k, (a, b) in enumerate(zip(first, again)):
        assert_identical(a[0], b[0], f"obs@{k}")
        assert_identical(a[4], b[4], f"infos@{k}")


def test_ground_truth_supports_equality(make_env):
    """`==` on two ground truths must give a bool: gymnasium's data_equivalence (used by its
    check_env's determinism check) compares unknown objects in infos with `==`. A dataclass holding
    numpy arrays with the generated __eq__ raises 'truth value of an array is ambiguous' instead."""
    kw = dict(scenario="two_bar", noise="none")
    env_a, env_b = make_env(**kw), make_env(**kw)
    _, ia = env_a.reset(seed=0)
    _, ib = env_b.reset(seed=0)
    gt_a, gt_b = ia["drone_0"]["ground_truth"], ib["drone_0"]["ground_truth"]
    try:
        same = gt_a == gt_b
    except ValueError as exc:
        pytest.fail(f"GroundTruth.__eq__ raises on equal ground truths: {exc}")
    assert same is True or same == True  # noqa: E712


def test_infos_are_fresh_objects(make_env):
    """No mutable object in infos is shared between calls or with the env (gymnasium's passive
    checker warns: 'The infos returned by `step` and the following `step` share an object')."""
    env = make_env(scenario="two_bar", noise="none")
    _, info0 = env.reset(seed=0)
    act = {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.possible_agents}
    _, _, _, _, info1 = env.step(act)
    for key in info1["drone_0"]:
        if key in info0["drone_0"] and isinstance(info1["drone_0"][key], (dict, list, np.ndarray)):
            assert info1["drone_0"][key] is not info0["drone_0"][key], f"info[{key!r}] is shared between steps"
    info1["drone_0"]["obs_slices"]["q"] = slice(0, 1)
    assert env.obs_slices["q"] == slice(0, 8), "mutating info['obs_slices'] changed the env's own map"
