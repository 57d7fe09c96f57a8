"""Mass steps drawn per episode (training through faults, `sim/faults.py`): `delta` and `start` as
ranges and a `probability`, drawn at each reset from the team's fault generator. A drawn episode is
bit for bit the episode of the fixed fault with the drawn values (or the fault-free one when the
draw gave no step); the draws follow the seed, differ between episodes, stay in their ranges, and the
vector env's team k draws what the single env seeded s + k draws. Bad ranges are refused by name.

Short episodes (60 steps = 0.5 s) flown by the hover tracker, as in tests/test_faults.py."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.sim.faults import FaultError, parse_fault
from tests.test_faults import first_difference, fly, same_obs

DRAWN = {"kind": "payload_mass", "delta": [-0.2, 0.2], "start": [0.05, 0.35], "probability": 0.6}


def drawn_step(run) -> dict | None:
    """The mass step the episode drew, read from the infos' active faults at its last step (None:
    no step happened)."""
    steps = [f for f in run[-1][1]["drone_0"]["faults"] if f["kind"] == "payload_mass"]
    assert len(steps) <= 1
    return steps[0] if steps else None


@pytest.fixture(scope="module")
def runs():
    return {s: fly(seed=s, faults=[DRAWN]) for s in range(6)}


def test_a_drawn_episode_is_the_fixed_fault_with_the_drawn_values(runs):
    happened = 0
    for seed, run in runs.items():
        step = drawn_step(run)
        if step is None:  # the draw gave no step: the fault-free episode
            assert first_difference(run, fly(seed=seed)) is None, seed
            continue
        happened += 1
        assert -0.2 <= step["delta"] <= 0.2 and 0.05 <= step["since"] <= 0.35, step
        fixed = fly(seed=seed, faults=[{"kind": "payload_mass", "delta": step["delta"], "start": step["since"]}])
        assert first_difference(run, fixed) is None, seed
        masses = [info["drone_0"]["ground_truth"].payload_mass for _, info in run]
        assert masses[-1] == pytest.approx(0.5 + step["delta"]) and masses[0] == 0.5
    assert 0 < happened < len(runs), "probability 0.6 over 6 seeds: some episodes with a step, some without"


def test_draws_follow_the_seed_and_differ_between_seeds(runs):
    again = fly(seed=3, faults=[DRAWN])
    assert first_difference(runs[3], again) is None
    values = {(s["delta"], s["since"]) for s in map(drawn_step, runs.values()) if s is not None}
    assert len(values) == sum(drawn_step(r) is not None for r in runs.values()), "every seed draws its own step"


def test_each_episode_draws_again_and_the_vector_env_per_team():
    fault = dict(DRAWN, probability=1.0, start=[0.02, 0.06])
    env = coop_aerial_env.parallel_env("two_bar", faults=[fault])
    try:
        seen = []
        for episode in range(3):
            obs, infos = env.reset(seed=7) if episode == 0 else env.reset()
            for _ in range(10):
                obs, _, _, _, infos = env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
            (step,) = [f for f in infos["drone_0"]["faults"] if f["kind"] == "payload_mass"]
            seen.append((step["delta"], step["since"]))
        assert len(set(seen)) == 3, seen
    finally:
        env.close()
    venv = coop_aerial_env.vector_env("two_bar", num_envs=2, faults=[fault], infos="full", autoreset_mode="disabled")
    try:
        venv.reset(seed=7)
        for _ in range(10):
            _, _, _, _, infos = venv.step(np.zeros(venv.action_space.shape))
        for k in range(2):
            (step,) = [f for f in infos["faults"][k][0] if f["kind"] == "payload_mass"]
            single = fly(seed=7 + k, n_steps=10, faults=[fault])
            assert (step["delta"], step["since"]) == (drawn_step(single)["delta"], drawn_step(single)["since"]), k
    finally:
        venv.close()


def test_probability_zero_is_no_fault_and_fixed_faults_draw_nothing():
    assert first_difference(fly(seed=2, faults=[dict(DRAWN, probability=0.0)]), fly(seed=2)) is None
    f = parse_fault({"kind": "payload_mass", "delta": 0.1, "start": 0.2}, "f")
    assert not f.drawn
    rng = np.random.default_rng(0)
    assert f.draw(rng) is f and rng.uniform() == np.random.default_rng(0).uniform()
    g = parse_fault(DRAWN, "f")
    assert g.drawn and g.delta_range == (-0.2, 0.2) and g.start_range == (0.05, 0.35) and g.probability == 0.6


@pytest.mark.parametrize("fault, message", [
    ({"delta": [0.1]}, "faults[0].delta must be a number or a range [low, high], currently [0.1]"),
    ({"delta": [0.2, -0.2]}, "faults[0].delta must be a range [low, high] with low <= high, currently [0.2, -0.2]"),
    ({"delta": [-0.2, "x"]}, "faults[0].delta[1] must be a number, currently 'x'"),
    ({"start": [-1.0, 2.0]}, "faults[0].start[0] must be >= 0, currently -1.0"),
    ({"start": [1.0, 2.0], "end": 1.5}, "faults[0].end must be after start (2 s), currently 1.5"),
    ({"probability": 1.5}, "faults[0].probability must be <= 1 and >= 0, currently 1.5"),
    ({"delta": [-0.48, 0.1]}, "faults[0].delta -0.48 kg leaves the 0.5 kg payload lighter than 10 % of its mass"),
])
def test_bad_drawn_fault_named(fault, message):
    with pytest.raises(FaultError) as e:
        coop_aerial_env.parallel_env("two_bar", faults=[dict(DRAWN, **fault)])
    assert message in str(e.value)


def test_ranges_are_for_mass_steps_only():
    with pytest.raises(FaultError, match=r"faults\[0\]\.start must be a number, currently \[0.1, 0.2\]"):
        coop_aerial_env.parallel_env("two_bar", faults=[{"kind": "comm", "drop": 0.5, "start": [0.1, 0.2]}])
    with pytest.raises(FaultError, match=r"unknown key\(s\) \['probability'\] for kind 'comm'"):
        coop_aerial_env.parallel_env("two_bar", faults=[{"kind": "comm", "drop": 0.5, "probability": 0.5}])


def test_an_env_spec_carries_drawn_faults_to_the_single_and_the_batched_env():
    """`EnvSpec(faults=...)` (what `coop-aerial train --faults` builds): kept through to_dict /
    from_dict, applied by `make()` and by `make_vector()` (the batched training route)."""
    from agents.train import faults_from_text
    from coop_aerial_env.wrappers import EnvSpec

    fault = dict(DRAWN, probability=1.0, start=[0.02, 0.06])
    spec = EnvSpec(faults=faults_from_text(json.dumps([fault])), agent_index=False)
    assert spec.fault_tables() == [fault] and EnvSpec.from_dict(spec.to_dict()) == spec
    assert "faults" not in EnvSpec().to_dict()  # as the specs saved before the field
    env = spec.make()
    try:
        env.reset(seed=1)
        for _ in range(10):
            _, _, _, _, infos = env.step({a: np.zeros(env.action_space(a).shape) for a in env.agents})
        assert infos["drone_0"]["ground_truth"].payload_mass != 0.5
    finally:
        env.close()
    venv = dataclasses.replace(spec, num_envs=2).make_vector(infos="full")
    try:
        venv.reset(seed=1)
        for _ in range(10):
            _, _, _, _, infos = venv.step(np.zeros(venv.action_space.shape))
        assert all(gt.payload_mass != 0.5 for gt in infos["ground_truth"])
    finally:
        venv.close()
    with pytest.raises(FaultError, match=r"faults\[0\]\.probability must be"):
        EnvSpec(faults=[dict(DRAWN, probability=2)])
    with pytest.raises(ValueError, match="--faults must be a JSON list of fault tables .*currently 'nope'"):
        faults_from_text("nope")
    with pytest.raises(ValueError, match="--faults must be a JSON list of fault tables, currently"):
        faults_from_text(json.dumps(fault))


@pytest.mark.parametrize("fault", [dict(DRAWN, probability=1.0, start=[0.1, 0.15]),
                                   {"kind": "comm", "drop": 0.5}], ids=["drawn_mass_step", "comm_drop"])
def test_a_copy_keeps_the_drawn_step_and_draws_the_next_one_alike(fault):
    """`copy.deepcopy` (the env's copies, envs/lifecycle.py) mid-episode: the twin has the step its
    original drew for this episode, and after an unseeded reset of each both fly the same episode -
    the same next step drawn, the same random message drops (the fault generator follows the episode
    generator's state, not its identity: the copy's is another object)."""
    import copy

    mass = fault["kind"] == "payload_mass"
    env = coop_aerial_env.parallel_env("two_bar", faults=[fault])
    try:
        env.reset(seed=4)
        zero = {a: np.zeros(env.action_space(a).shape) for a in env.possible_agents}
        for _ in range(5):
            env.step(zero)
        twin = copy.deepcopy(env)
        try:
            for e in (env, twin):
                for _ in range(20):
                    obs, _, _, _, infos = e.step(zero)
                e.last = (obs, [f for f in infos["drone_0"]["faults"] if f["kind"] == "payload_mass"])
            assert same_obs(env.last[0], twin.last[0]) and env.last[1] == twin.last[1] and bool(env.last[1]) == mass
            for e in (env, twin):
                e.reset()
                for _ in range(20):
                    obs, _, _, _, infos = e.step(zero)
                e.next = (obs, [f for f in infos["drone_0"]["faults"] if f["kind"] == "payload_mass"])
            assert same_obs(env.next[0], twin.next[0]) and env.next[1] == twin.next[1]
            assert not mass or env.next[1] != env.last[1]
        finally:
            twin.close()
    finally:
        env.close()


@pytest.mark.parametrize("make", ["parallel", "vector"])
def test_family_faults_are_checked_against_its_worst_draw(make):
    """Over the random family a fault must hold for every draw, not only the first one: a mass step
    that would leave the lightest draw (0.2 kg) below 10 % of its mass, or a rotor fault on an agent a
    two-agent draw does not have, is refused when the env is made (the vector env once let a later
    draw's payload mass go negative)."""
    import coop_aerial_env

    def build(faults):
        if make == "parallel":
            return coop_aerial_env.parallel_env("random", faults=faults)
        return coop_aerial_env.vector_env("random", num_envs=2, faults=faults)

    for fault, what in (({"kind": "payload_mass", "delta": -0.25, "start": 1.0}, r"delta -0\.25 kg leaves the 0\.2 kg"),
                        ({"kind": "rotor", "agent": 3, "rotor": 0, "start": 1.0, "efficiency": 0.5},
                         r"agent must be an integer in \[0, 1\], currently 3")):
        with pytest.raises(ValueError, match=what + r".*random family's worst draw: 2 agents"):
            build([fault])
    build([{"kind": "payload_mass", "delta": -0.1, "start": 1.0}]).close()  # 0.1 kg left of 0.2: allowed
