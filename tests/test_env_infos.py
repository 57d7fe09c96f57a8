"""The options for RL libraries (issue 14): `infos="minimal"` (numeric arrays, one fixed key set at
reset and at every step), `obs_dtype="float32"` and `max_cycles`."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.envs.transport import CRASH_CODES

ROTORS_OFF = np.array([-1, -1, -1, -1, 0, 0], np.float32)


def _fly(env, action, steps):
    seen = [env.reset(seed=0)[1]]
    for _ in range(steps):
        if not env.agents:
            break
        seen.append(env.step({a: action for a in env.agents})[4])
    return seen


@pytest.mark.parametrize("scenario", ["two_bar", "random"])
def test_minimal_infos_are_numeric_with_one_key_set_through_a_crash(make_env, scenario):
    env = make_env(scenario=scenario, infos="minimal", noise="none")
    seen = _fly(env, ROTORS_OFF, 400)  # the team falls: the last step is a floor crash
    assert not env.agents
    keys = {"time", "crash_code", "reward_terms"}
    for infos in seen:
        for info in infos.values():
            assert set(info) == keys
            assert all(isinstance(v, np.ndarray) and v.dtype.kind in "fi" for v in info.values())
            assert info["time"].shape == () and info["crash_code"].shape == () and info["reward_terms"].shape == (5,)
    assert int(seen[-1]["drone_0"]["crash_code"]) == CRASH_CODES["floor"]
    assert int(seen[-2]["drone_0"]["crash_code"]) == 0
    assert seen[-1]["drone_0"]["reward_terms"][4] == -10.0


def test_minimal_infos_carry_the_full_infos_reward_terms(make_env):
    full, mini = make_env(scenario="two_bar"), make_env(scenario="two_bar", infos="minimal")
    act = np.full(6, 0.2, np.float32)
    f, m = _fly(full, act, 5), _fly(mini, act, 5)
    for fi, mi in zip(f[1:], m[1:]):
        terms = fi["drone_1"]["reward_terms"]
        np.testing.assert_array_equal(mi["drone_1"]["reward_terms"],
                                      [terms[k] for k in ("healthy", "position", "attitude", "control", "crash")])
        assert float(mi["drone_1"]["time"]) == fi["drone_1"]["time"]


@pytest.mark.parametrize("scenario", ["three_triangle", "random"])
def test_float32_observations_are_the_float64_ones_rounded(make_env, scenario):
    e64, e32 = make_env(scenario=scenario), make_env(scenario=scenario, obs_dtype="float32")
    o64, o32 = e64.reset(seed=4)[0], e32.reset(seed=4)[0]
    act = {a: np.full(6, 0.1, np.float32) for a in e64.agents}
    for _ in range(3):
        o64, o32 = e64.step(act)[0], e32.step(act)[0]
    for a in o64:
        assert o32[a].dtype == np.float32 and e32.observation_space(a).dtype == np.float32
        assert e32.observation_space(a).contains(o32[a])
        np.testing.assert_array_equal(o32[a], o64[a].astype(np.float32))
    # the estimators read float64 whatever the observation dtype
    assert next(iter(e32.core_observations().values())).dtype == np.float64


def test_float32_through_the_wrappers_and_the_gym_view():
    import gymnasium

    from coop_aerial_env.wrappers import EstimatesWrapper

    env = EstimatesWrapper(coop_aerial_env.parallel_env(scenario="two_bar", obs_dtype="float32"))
    obs, _ = env.reset(seed=0)
    assert obs["drone_0"].dtype == np.float32 and env.observation_space("drone_0").contains(obs["drone_0"])
    env.close()
    g = gymnasium.make("CoopAerial-v0", scenario="two_bar", obs_dtype="float32")
    o, _ = g.reset(seed=0)
    assert o.dtype == np.float32 and g.observation_space.contains(o)
    g.close()


def test_max_cycles_truncates_the_episode(make_env):
    env = make_env(scenario="two_bar", max_cycles=7)
    env.reset(seed=0)
    act = {a: np.zeros(6, np.float32) for a in env.possible_agents}
    for k in range(7):
        _, _, term, trunc, _ = env.step(act)
        assert not any(term.values())
        assert all(trunc.values()) == (k == 6)
    assert env.agents == []


def test_wrappers_keep_minimal_infos_numeric_and_privileged_refuses_them():
    from coop_aerial_env.wrappers import EstimatesWrapper, PrivilegedTruthWrapper

    env = EstimatesWrapper(coop_aerial_env.parallel_env(scenario="two_bar", infos="minimal"))
    _, infos0 = env.reset(seed=0)
    *_, infos1 = env.step({a: np.zeros(6, np.float32) for a in env.agents})
    assert set(infos0["drone_0"]) == set(infos1["drone_0"]) == {"time", "crash_code", "reward_terms"}
    with pytest.raises(ValueError, match="infos='minimal'"):
        PrivilegedTruthWrapper(env)
    env.close()
