"""Faults (issue 18): each one off by default; a run with it is bit for bit the run without it
before `start` and differs after; reproducible under a seed; its truth in infos; on both grasp
models, the single env and the vector env (per-team seeds); every bad key or value refused by name.

Short episodes (60 steps = 0.5 s, the fault starting at 0.25 s) flown by the hover tracker."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.sim.faults import FaultError, parse_fault

START = 0.25          # s
START_STEP = 30       # START at 120 Hz
N_STEPS = 60

FAULTS = {
    "rotor": {"kind": "rotor", "agent": 1, "rotor": 2, "efficiency": 0.4},
    "comm": {"kind": "comm", "drop": 0.5, "delay": 0.05},
    "sensor_outliers": {"kind": "sensor", "agent": 0, "channel": "position", "mode": "outliers", "rate": 0.3,
                        "scale": 0.5},
    "sensor_dropout": {"kind": "sensor", "agent": 1, "channel": "velocity", "mode": "dropout"},
    "payload_mass": {"kind": "payload_mass", "delta": 0.25, "com": [0.0, 0.1, 0.0]},
    "actuator": {"kind": "actuator", "agent": 0, "lag": 0.05, "thrust_error": -0.1},
}
# the first observation that differs: a measurement fault acts on the measurement at START, an
# actuation fault on the step that starts at START (its result is the next observation)
FIRST_DIFF = {"comm": START_STEP, "sensor_outliers": START_STEP, "sensor_dropout": START_STEP}


def fly(n_steps=N_STEPS, seed=3, scenario="two_bar", **kw):
    """(observations, infos) of the reset and of every step of a hover-tracker episode."""
    env = coop_aerial_env.parallel_env(scenario=scenario, **kw)
    try:
        obs, infos = env.reset(seed=seed)
        tracker = TeamTracker(env, hold=True)
        out = [(obs, infos)]
        for _ in range(n_steps):
            obs, _, _, _, infos = env.step(tracker.act())
            out.append((obs, infos))
            assert env.agents, "the short test episode must not end"
        return out
    finally:
        env.close()


def same_obs(a, b) -> bool:
    return all(np.array_equal(a[k], b[k]) for k in a)


def first_difference(run_a, run_b) -> int | None:
    for i, ((oa, _), (ob, _)) in enumerate(zip(run_a, run_b)):
        if not same_obs(oa, ob):
            return i
    return None


@pytest.fixture(scope="module")
def nominal():
    return {g: fly(grasp=g) for g in ("tree", "constraint")}


def test_off_by_default():
    env = coop_aerial_env.parallel_env("two_bar", infos="full")
    try:
        assert env._core.faults is None
        _, infos = env.reset(seed=0)
        assert all(info["faults"] == [] for info in infos.values())
        t = infos["drone_0"]["ground_truth"]
        assert np.all(t.rotor_efficiency == 1.0) and not np.any(t.wind) and not np.any(t.wind_force)
        assert t.payload_mass == 0.5
    finally:
        env.close()


@pytest.mark.parametrize("grasp", ["tree", "constraint"])
@pytest.mark.parametrize("name", sorted(FAULTS))
def test_identical_before_start_differs_after(nominal, name, grasp):
    fault = dict(FAULTS[name], start=START)
    run = fly(grasp=grasp, faults=[fault])
    first = first_difference(nominal[grasp], run)
    assert first == FIRST_DIFF.get(name, START_STEP + 1), f"{name}: first different observation {first}"
    for (_, ia), (_, ib) in zip(nominal[grasp][:START_STEP], run[:START_STEP]):
        assert ia["drone_0"]["ground_truth"] == ib["drone_0"]["ground_truth"]
        assert all(ib[a]["faults"] == [] for a in ib)


@pytest.mark.parametrize("name", sorted(FAULTS))
def test_reproducible_and_seed_matters(name):
    fault = dict(FAULTS[name], start=START)
    a, b = fly(faults=[fault], n_steps=45), fly(faults=[fault], n_steps=45)
    assert first_difference(a, b) is None
    if name in ("comm", "sensor_outliers"):  # random faults: another seed, other draws
        c = fly(faults=[fault], n_steps=45, seed=4)
        d = fly(n_steps=45, seed=4)
        first = first_difference(c, d)
        assert first is not None and first >= START_STEP


def test_end_restores():
    fault = dict(FAULTS["rotor"], start=0.1, end=0.2)
    run = fly(faults=[fault], n_steps=30)
    eff = [info["drone_1"]["ground_truth"].rotor_efficiency[1, 2] for _, info in run]
    assert eff[12] == 1.0 and eff[13] == pytest.approx(0.4) and eff[24] == pytest.approx(0.4) and eff[26] == 1.0
    active = [bool(info["drone_1"]["faults"]) for _, info in run]
    assert not active[11] and active[12] and active[23] and not active[24]


def test_truth_in_infos():
    faults = [dict(FAULTS["rotor"], start=START), dict(FAULTS["payload_mass"], start=START),
              dict(FAULTS["actuator"], start=START)]
    run = fly(faults=faults, n_steps=40)
    before, after = run[START_STEP - 1][1], run[-1][1]
    assert before["drone_0"]["ground_truth"].payload_mass == 0.5
    t = after["drone_0"]["ground_truth"]
    assert t.payload_mass == 0.75 and np.allclose(t.payload_com_offset, [0.0, 0.1, 0.0])
    assert t.rotor_efficiency[1, 2] == pytest.approx(0.4) and t.rotor_efficiency[0].tolist() == [1.0] * 4
    kinds = {a: sorted(f["kind"] for f in after[a]["faults"]) for a in after}
    assert kinds == {"drone_0": ["actuator", "payload_mass"], "drone_1": ["payload_mass", "rotor"]}
    since = {f["kind"]: f["since"] for f in after["drone_1"]["faults"]}
    assert since == {"payload_mass": START, "rotor": START}
    assert np.all(np.isfinite(t.rotor_thrust)) and t.rotor_thrust.shape == (2, 4)


def test_rotor_thrust_truth_is_the_efficiency_times_the_command():
    env = coop_aerial_env.parallel_env("two_bar", faults=[dict(FAULTS["rotor"], start=0.0)])
    try:
        env.reset(seed=0)
        a = {ag: np.array([0.1, 0.2, 0.3, 0.4, 0.0, 0.0]) for ag in env.possible_agents}
        _, _, _, _, infos = env.step(a)
        cmd = (np.array([0.1, 0.2, 0.3, 0.4]) + 1.0) * 0.5 * env.vehicle.max_thrust
        t = infos["drone_0"]["ground_truth"]
        assert np.allclose(t.rotor_thrust[0], cmd) and np.allclose(t.rotor_thrust[1], cmd * [1, 1, 0.4, 1])
    finally:
        env.close()


def test_comm_receivers_hold_the_last_message():
    """Every message of agent 1 lost from START: agent 0 sees agent 1's last message before it."""
    run = fly(faults=[{"kind": "comm", "agent": 1, "drop": 1.0, "start": START}], n_steps=40)
    s = run[0][1]["drone_0"]["obs_slices"]["others"]
    seen = [o["drone_0"][s] for o, _ in run]
    assert not np.array_equal(seen[START_STEP - 2], seen[START_STEP - 1])
    assert all(np.array_equal(seen[START_STEP - 1], x) for x in seen[START_STEP:])
    # agent 1 still hears agent 0
    heard = [o["drone_1"][s] for o, _ in run]
    assert not np.array_equal(heard[START_STEP], heard[START_STEP + 1])


def test_comm_delay_is_the_message_sent_delay_earlier():
    base = fly(n_steps=40)
    run = fly(faults=[{"kind": "comm", "delay": 0.05, "start": START}], n_steps=40)
    s = base[0][1]["drone_0"]["obs_slices"]["others"]
    d = 6  # 0.05 s at 120 Hz
    # the messages are computed from each agent's own measurements, which the delay does not touch
    # before the controller reacts: the step at START is the message of START - d
    assert np.array_equal(run[START_STEP][0]["drone_0"][s], base[START_STEP - d][0]["drone_0"][s])


def test_sensor_dropout_freezes_the_channel():
    run = fly(faults=[dict(FAULTS["sensor_dropout"], start=START)], n_steps=40)
    sl = run[0][1]["drone_1"]["obs_slices"]["qdot"]
    vel = [o["drone_1"][sl][0:3] for o, _ in run]
    assert all(np.array_equal(vel[START_STEP - 1], v) for v in vel[START_STEP:])
    assert not np.array_equal(vel[START_STEP - 2], vel[START_STEP - 1])


def test_vector_env_team_k_is_the_single_env_seeded_s_plus_k():
    faults = [dict(FAULTS["comm"], start=0.1), dict(FAULTS["payload_mass"], start=0.1)]
    venv = coop_aerial_env.vector_env("two_bar", num_envs=2, faults=faults, infos="full", autoreset_mode="disabled")
    try:
        obs, _ = venv.reset(seed=5)
        singles = [fly(n_steps=20, seed=5 + k, faults=faults) for k in range(2)]
        # the tracker's actions of the single runs, replayed per team
        envs = [coop_aerial_env.parallel_env("two_bar", faults=faults) for _ in range(2)]
        trackers = []
        for k, e in enumerate(envs):
            e.reset(seed=5 + k)
            trackers.append(TeamTracker(e, hold=True))
        for step in range(20):
            acts = [trackers[k].act() for k in range(2)]
            a = np.array([[acts[k][ag] for ag in envs[k].possible_agents] for k in range(2)])
            for k in range(2):
                envs[k].step(acts[k])
            obs, _, _, _, infos = venv.step(a)
            for k in range(2):
                single = singles[k][step + 1][0]
                assert np.array_equal(obs[k], np.array([single[ag] for ag in envs[k].possible_agents])), (step, k)
        assert infos["ground_truth"][0].payload_mass == 0.75
        assert sorted(f["kind"] for f in infos["faults"][1][0]) == ["comm", "payload_mass"]
        for e in envs:
            e.close()
    finally:
        venv.close()


def test_copy_replays_the_faults():
    import copy

    env = coop_aerial_env.parallel_env("two_bar", faults=[dict(FAULTS["comm"], start=0.05)])
    try:
        env.reset(seed=2)
        tracker = TeamTracker(env, hold=True)
        for _ in range(15):
            env.step(tracker.act())
        twin = copy.deepcopy(env)
        a = tracker.act()
        o1 = env.step(a)[0]
        o2 = twin.step(a)[0]
        assert same_obs(o1, o2)
        twin.close()
    finally:
        env.close()


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("fault, message", [
    ({"kind": "motor"}, "faults[0].kind must be one of"),
    ({"kind": "rotor", "agent": 0, "rotor": 1}, "missing key(s) ['efficiency']"),
    ({"kind": "rotor", "agent": 0, "rotor": 1, "efficiency": 1.5}, "faults[0].efficiency must be"),
    ({"kind": "rotor", "agent": 0, "rotor": 4, "efficiency": 0.5}, "faults[0].rotor must be an integer in [0, 3]"),
    ({"kind": "rotor", "agent": 2, "rotor": 0, "efficiency": 0.5}, "faults[0].agent must be an integer in [0, 1]"),
    ({"kind": "rotor", "agent": 0, "rotor": 0, "efficiency": 0.5, "colour": 1}, "unknown key(s) ['colour']"),
    ({"kind": "rotor", "agent": 0, "rotor": 0, "efficiency": 0.5, "start": -1}, "faults[0].start must be >= 0"),
    ({"kind": "rotor", "agent": 0, "rotor": 0, "efficiency": 0.5, "start": 2, "end": 1}, "faults[0].end must be after"),
    ({"kind": "comm"}, "needs 'drop' and/or 'delay'"),
    ({"kind": "comm", "drop": "half"}, "faults[0].drop must be a number, currently 'half'"),
    ({"kind": "comm", "delay": 5.0}, "faults[0].delay must be <= 1"),
    ({"kind": "sensor", "agent": 0, "channel": "gps", "mode": "dropout"}, "faults[0].channel must be one of"),
    ({"kind": "sensor", "agent": 0, "channel": "position", "mode": "stuck"}, "faults[0].mode must be one of"),
    ({"kind": "sensor", "agent": 0, "channel": "position", "mode": "outliers"}, "needs 'scale' and 'rate'"),
    ({"kind": "payload_mass", "delta": -0.49}, "lighter than 10 %"),
    ({"kind": "payload_mass", "delta": 0.1, "com": [0, 0]}, "faults[0].com must be 3 finite numbers"),
    ({"kind": "actuator", "agent": 0}, "needs 'lag' and/or 'thrust_error'"),
    ({"kind": "actuator", "agent": 0, "thrust_error": -1.0}, "faults[0].thrust_error must be >"),
    ({"kind": "rotor", "agent": True, "rotor": 0, "efficiency": 0.5}, "faults[0].agent must be an integer"),
])
def test_bad_fault_named(fault, message):
    with pytest.raises(ValueError) as info:
        coop_aerial_env.parallel_env("two_bar", faults=[fault])
    assert message in str(info.value)


def test_bad_fault_lists_and_modes():
    with pytest.raises(FaultError, match="faults must be a list"):
        coop_aerial_env.parallel_env("two_bar", faults={"kind": "comm", "drop": 0.1})
    with pytest.raises(FaultError, match=r"faults\[1\]"):
        coop_aerial_env.parallel_env("two_bar", faults=[{"kind": "comm", "drop": 0.1}, {"kind": "comm"}])
    with pytest.raises(FaultError, match="action_mode='thrust'"):
        coop_aerial_env.parallel_env("two_bar", action_mode="wrench", faults=[FAULTS["rotor"]])
    assert parse_fault(FAULTS["rotor"], "f").efficiency == 0.4


def test_scenario_file_faults_equal_the_constructor_ones(tmp_path):
    toml = tmp_path / "faulty.toml"
    toml.write_text("""
name = "faulty"
[payload]
grasp_points = [[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]]
mass = 0.5
com = [0.0, -0.2, 0.0]
[mission]
start = [0.0, 0.6, 0.6]
goal = [1.2, 1.6, 0.6]
[disturbances]
wind = [2.0, 0.0, 0.0]
start = 0.1
[[faults]]
kind = "comm"
drop = 0.5
start = 0.1
[[faults]]
kind = "rotor"
agent = 1
rotor = 2
efficiency = 0.5
start = 0.1
""")
    kw = dict(disturbances={"wind": [2.0, 0.0, 0.0], "start": 0.1},
              faults=[{"kind": "comm", "drop": 0.5, "start": 0.1},
                      {"kind": "rotor", "agent": 1, "rotor": 2, "efficiency": 0.5, "start": 0.1}])
    a, b = fly(scenario=str(toml), n_steps=25), fly(scenario="two_bar", n_steps=25, **kw)
    assert first_difference(a, b) is None
    assert first_difference(a, fly(n_steps=25)) == 12
    # the constructor's replace the file's
    c = fly(scenario=str(toml), n_steps=25, faults=[], disturbances={})
    assert first_difference(c, fly(n_steps=25)) is None


def test_scenario_file_bad_fault_names_file_and_key(tmp_path):
    from coop_aerial_env.sim.scenario import ScenarioError, load_scenario

    toml = tmp_path / "bad.toml"
    toml.write_text("""
[payload]
grasp_points = [[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]]
mass = 0.5
com = [0.0, -0.2, 0.0]
[mission]
start = [0.0, 0.6, 0.6]
goal = [1.2, 1.6, 0.6]
[[faults]]
kind = "rotor"
agent = 0
rotor = 1
efficiency = -0.5
""")
    with pytest.raises(ScenarioError, match=r"bad.toml: faults\[0\].efficiency must be >= 0"):
        load_scenario(toml)
    toml.write_text(toml.read_text().replace("[[faults]]", "[disturbances]\ngust = 1\n[[faults]]"))
    with pytest.raises(ScenarioError, match=r"disturbances: unknown key\(s\) \['gust'\]"):
        load_scenario(toml)


def test_actuator_lag_is_first_order():
    lag = 0.1
    env = coop_aerial_env.parallel_env("two_bar", faults=[{"kind": "actuator", "agent": 0, "lag": lag}])
    try:
        env.reset(seed=0)
        scale = 0.5 * env.vehicle.max_thrust
        c1, c2 = np.full(4, 0.1), np.array([0.5, 0.2, -0.1, 0.3])
        env.step({a: np.r_[c1, 0.0, 0.0] for a in env.possible_agents})
        _, _, _, _, infos = env.step({a: np.r_[c2, 0.0, 0.0] for a in env.possible_agents})
        t = infos["drone_0"]["ground_truth"].rotor_thrust
        alpha = 1.0 - np.exp(-env.dt / lag)
        f1, f2 = (c1 + 1.0) * scale, (c2 + 1.0) * scale
        assert np.allclose(t[0], f1 + alpha * (f2 - f1), rtol=1e-12)  # the lagged agent
        assert np.allclose(t[1], f2, rtol=1e-12)                      # the other follows its command
        # the observation's tau_applied is the command, not what the rotors gave
        tau = env.core_observations()["drone_0"][env.obs_slices["tau_applied"]]
        assert tau[2] == pytest.approx(f2.sum())
    finally:
        env.close()


def test_baseline_survives_one_lost_message():
    """Issue 18: the controller must not crash on a single message dropped (every link, one step,
    during the PE swing). Measured: the message reaches the estimators (the leader's heading
    estimates change) but not the flight (the controller plans on the known layout), the payload
    ends where it ends without the fault."""
    from baselines.policy import BaselinePolicy

    ends, headings = [], []
    for faults in (None, [{"kind": "comm", "drop": 1.0, "start": 1.0, "end": 1.0 + 1.0 / 120}]):
        env = coop_aerial_env.parallel_env("two_bar", faults=faults)
        try:
            env.reset(seed=0)
            policy = BaselinePolicy(env, "paper")
            policy.reset()
            for _ in range(150):
                _, _, terms, _, infos = env.step(policy.act(env.core_observations()))
                assert not any(terms.values()), infos["drone_0"].get("crash")
            ends.append(infos["drone_0"]["ground_truth"].payload_position)
            headings.append(np.asarray(policy.estimates.agents[0].heading, dtype=float))
        finally:
            env.close()
    assert np.linalg.norm(ends[0] - ends[1]) < 5e-3
    assert not np.array_equal(headings[0], headings[1])


def test_worker_vector_env_equals_the_in_process_one():
    faults = [dict(FAULTS["comm"], start=0.02), dict(FAULTS["payload_mass"], start=0.02)]
    kw = dict(num_envs=2, faults=faults, disturbances={"gusts": 1.0}, infos="full")
    envs = [coop_aerial_env.vector_env("two_bar", **kw), coop_aerial_env.vector_env("two_bar", num_workers=2, **kw)]
    try:
        outs = [e.reset(seed=3) for e in envs]
        a = np.zeros(envs[0].action_space.shape)
        for _ in range(6):
            outs = [e.step(a) for e in envs]
        assert np.array_equal(outs[0][0], outs[1][0])
        assert [t.payload_mass for t in outs[1][4]["ground_truth"]] == [0.75, 0.75]
        assert np.array_equal(outs[0][4]["ground_truth"][1].wind, outs[1][4]["ground_truth"][1].wind)
        assert list(outs[1][4]["faults"][1][0][0]) == list(outs[0][4]["faults"][1][0][0])
    finally:
        for e in envs:
            e.close()


def test_two_mass_steps_add_up():
    import pybullet as p

    faults = [{"kind": "payload_mass", "delta": 0.2, "start": 0.05}, {"kind": "payload_mass", "delta": -0.1, "start": 0.1,
                                                                      "end": 0.15}]
    run = fly(faults=faults, n_steps=24)
    masses = [info["drone_0"]["ground_truth"].payload_mass for _, info in run]
    assert masses[5] == 0.5 and masses[6] == pytest.approx(0.7) and masses[12] == pytest.approx(0.6)
    assert masses[18] == pytest.approx(0.7)
    env = coop_aerial_env.parallel_env("two_bar", faults=faults)
    try:
        env.reset(seed=0)
        tracker = TeamTracker(env, hold=True)
        for _ in range(14):
            env.step(tracker.act())
        w = env.world
        assert p.getDynamicsInfo(w.payload, -1, physicsClientId=w.client)[0] == pytest.approx(0.6)
        env.reset(seed=0)
        assert p.getDynamicsInfo(w.payload, -1, physicsClientId=w.client)[0] == pytest.approx(0.5)
    finally:
        env.close()
