"""Bad input: non-finite actions raise naming the agent, out-of-range actions are clipped (seen in
the `tau_applied` slice of the next observation), wrong shapes raise, invalid constructor
arguments raise ValueError naming the value."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env

# vehicle figures from the env's docstring / sim/assets/aerial_manipulator.toml, written here on purpose
MAX_THRUST, MAX_JOINT_TORQUE = 10.0, 3.0       # N per rotor, N m
WRENCH_FORCE, WRENCH_TORQUE = 40.0, 2.0         # N, N m
ROTOR_XY = np.array([[0.10607, 0.10607], [0.10607, -0.10607], [-0.10607, -0.10607], [-0.10607, 0.10607]])
ROTOR_SPIN = np.array([-1, 1, -1, 1])
DRAG = 0.016                                    # m


def zeros(env):
    return {a: np.zeros(env.action_space(a).shape, np.float32) for a in env.possible_agents}


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("action_mode", ["thrust", "wrench"])
def test_non_finite_action_raises_naming_agent(make_env, action_mode, bad):
    env = make_env(scenario="three_triangle", action_mode=action_mode, noise="none")
    env.reset(seed=0)
    act = zeros(env)
    act["drone_2"] = act["drone_2"].copy()
    act["drone_2"][1] = bad
    with pytest.raises(ValueError, match="drone_2"):
        env.step(act)


def _rotor_wrench(thrusts):
    """[F_z, M_x, M_y, M_z] of four rotor thrusts (X configuration, SPEC's rotor model)."""
    fz = thrusts.sum()
    mx = (ROTOR_XY[:, 1] * thrusts).sum()
    my = (-ROTOR_XY[:, 0] * thrusts).sum()
    mz = (-ROTOR_SPIN * DRAG * thrusts).sum()
    return np.array([fz, mx, my, mz])


def test_out_of_range_thrust_action_is_clipped(make_env):
    env = make_env(scenario="two_bar", action_mode="thrust", noise="paper")
    twin = make_env(scenario="two_bar", action_mode="thrust", noise="paper")
    env.reset(seed=4)
    twin.reset(seed=4)
    raw = np.array([2.0, -3.0, 0.5, 1.5, 10.0, -10.0], np.float32)
    clipped = np.clip(raw, -1, 1)
    obs, *_ = env.step({"drone_0": raw, "drone_1": np.zeros(6, np.float32)})
    obs_twin, *_ = twin.step({"drone_0": clipped, "drone_1": np.zeros(6, np.float32)})
    sl = env.obs_slices["tau_applied"]
    tau = obs["drone_0"][sl]
    thrusts = (clipped[:4] + 1.0) / 2.0 * MAX_THRUST
    fz, mx, my, mz = _rotor_wrench(thrusts)
    np.testing.assert_allclose(tau, [0, 0, fz, mx, my, mz, MAX_JOINT_TORQUE, -MAX_JOINT_TORQUE], atol=1e-4)
    # and the clipped action is what was flown: identical to flying the clipped action itself
    np.testing.assert_array_equal(obs["drone_0"], obs_twin["drone_0"])
    np.testing.assert_array_equal(obs["drone_1"], obs_twin["drone_1"])


def test_out_of_range_wrench_action_is_clipped(make_env):
    env = make_env(scenario="two_bar", action_mode="wrench", noise="none", frames="local")
    _, infos = env.reset(seed=4)
    raw = np.array([3.0, -2.0, 0.5, 7.0, -7.0, 0.2, 4.0, -4.0], np.float32)
    clipped = np.clip(raw, -1, 1).astype(float)
    R = env.world.team_state().rotation[1]             # drone_1's base, world <- base, before the step
    gamma = infos["drone_1"]["frame_offset"]["yaw"]     # its odometry frame's yaw
    obs, *_ = env.step({"drone_0": np.zeros(8, np.float32), "drone_1": raw})
    tau = obs["drone_1"][env.obs_slices["tau_applied"]]
    c, s = np.cos(gamma), np.sin(gamma)
    f_world = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ (clipped[:3] * WRENCH_FORCE)
    np.testing.assert_allclose(tau[:3], R.T @ f_world, atol=1e-4)
    np.testing.assert_allclose(tau[3:6], clipped[3:6] * WRENCH_TORQUE, atol=1e-6)
    np.testing.assert_allclose(tau[6:8], clipped[6:8] * MAX_JOINT_TORQUE, atol=1e-6)


@pytest.mark.parametrize("shape", [(5,), (7,), (2, 6), (0,)])
def test_wrong_action_shape_raises(make_env, shape):
    env = make_env(scenario="two_bar", action_mode="thrust", noise="none")
    env.reset(seed=0)
    act = zeros(env)
    act["drone_1"] = np.zeros(shape, np.float32)
    with pytest.raises(ValueError, match="drone_1"):
        env.step(act)


def test_missing_agent_action_raises(make_env):
    env = make_env(scenario="two_bar", noise="none")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="drone_1"):
        env.step({"drone_0": np.zeros(6, np.float32)})


def test_gym_view_wrong_action_shape_raises():
    import gymnasium

    env = gymnasium.make("CoopAerial-v0", scenario="two_bar", noise="none")
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"\(12,\)"):
            env.unwrapped.step(np.zeros(11, np.float32))
    finally:
        env.close()


@pytest.mark.parametrize("kwargs, needle", [
    ({"action_mode": "torque"}, "torque"),
    ({"noise": "loud"}, "loud"),
    ({"noise": -0.5}, "-0.5"),
    ({"noise": float("nan")}, "nan"),
    ({"frames": "global"}, "global"),
    ({"render_mode": "video"}, "video"),
    ({"physics_hz": 240.0, "control_hz": 100.0}, "100"),
    ({"physics_hz": 250.0, "control_hz": 120.0}, "250"),
    ({"physics_hz": 240.0, "control_hz": 480.0}, "480"),
    ({"physics_hz": -240.0}, "-240"),
    ({"control_hz": 0.0}, "0"),
])
def test_invalid_constructor_args_raise_naming_value(kwargs, needle):
    with pytest.raises(ValueError) as err:
        env = coop_aerial_env.parallel_env(scenario="two_bar", **kwargs)
        env.close()
    assert needle in str(err.value), f"{kwargs}: {needle!r} not in {str(err.value)!r}"


def test_step_after_episode_end_raises(make_env):
    env = make_env(scenario="two_bar", action_mode="thrust", noise="none")
    env.reset(seed=0)
    act = {a: np.full(6, -1.0, np.float32) for a in env.possible_agents}
    for _ in range(600):
        *_, infos = env.step(act)
        if not env.agents:
            break
    assert not env.agents
    with pytest.raises(RuntimeError, match="reset"):
        env.step(act)


# ---------------------------------------------------------------- issue 14, defect 7: unchecked arguments
@pytest.mark.parametrize("size", [(-1, 480), (0, 0), (100_000, 100_000), (640.5, 480), ("640", 480), (640,), None],
                         ids=["negative", "zero", "huge", "float", "str", "one", "None"])
def test_bad_render_size_is_refused_naming_it(size):
    with pytest.raises(ValueError, match="render_size"):
        coop_aerial_env.parallel_env(scenario="two_bar", render_mode="rgb_array", render_size=size)


def test_numpy_int_render_size_is_accepted(make_env):
    env = make_env(scenario="two_bar", render_mode="rgb_array", render_size=(np.int64(32), np.int32(24)))
    env.reset(seed=0)
    assert env.render().shape == (24, 32, 3)


@pytest.mark.parametrize("kwargs", [dict(translation=(np.nan, 1.0, 0.2)), dict(yaw=np.inf), dict(yaw=-0.1),
                                    dict(translation=(1.0, 1.0)), dict(translation=(-1.0, 1.0, 0.2))])
def test_bad_frame_ranges_are_refused(kwargs):
    from coop_aerial_env.sim.noise import FrameRanges

    with pytest.raises(ValueError, match="FrameRanges"):
        FrameRanges(**kwargs)


@pytest.mark.parametrize("actions", [[np.zeros(6)] * 2, None, np.zeros((2, 6))], ids=["list", "None", "ndarray"])
def test_actions_that_are_not_a_dict_raise_a_type_error(make_env, actions):
    env = make_env(scenario="two_bar")
    env.reset(seed=0)
    with pytest.raises(TypeError, match="actions must be a dict"):
        env.step(actions)


def test_action_none_or_text_names_the_agent(make_env):
    env = make_env(scenario="two_bar")
    env.reset(seed=0)
    for bad in (None, "up", [0.0, "x", 0, 0, 0, 0]):
        act = zeros(env)
        act["drone_1"] = bad
        with pytest.raises(ValueError, match="drone_1"):
            env.step(act)


def test_a_list_action_is_accepted_as_numbers(make_env):
    env = make_env(scenario="two_bar", noise="none")
    env.reset(seed=0)
    o1 = env.step({a: [0.1, 0.1, 0.1, 0.1, 0.0, 0.0] for a in env.possible_agents})[0]
    twin = make_env(scenario="two_bar", noise="none")
    twin.reset(seed=0)
    o2 = twin.step({a: np.full(6, 0.1, np.float32) * np.array([1, 1, 1, 1, 0, 0]) for a in twin.possible_agents})[0]
    np.testing.assert_allclose(o1["drone_0"], o2["drone_0"], atol=1e-6)


@pytest.mark.parametrize("scenario", ["two_bar", "random"])
def test_unknown_agent_keys_are_refused(make_env, scenario):
    env = make_env(scenario=scenario)
    env.reset(seed=0)
    act = zeros(env)
    act["drone_9"] = np.zeros(6, np.float32)
    with pytest.raises(ValueError, match="drone_9"):
        env.step(act)


def test_numpy_float_noise_scales_are_accepted_and_equal_python_floats(make_env):
    obs = []
    for scale in (0.5, np.float32(0.5), np.float64(0.5)):
        env = make_env(scenario="two_bar", noise=scale)
        obs.append(env.reset(seed=3)[0]["drone_1"])
    np.testing.assert_array_equal(obs[0], obs[1])
    np.testing.assert_array_equal(obs[0], obs[2])
    with pytest.raises(ValueError, match="noise"):
        make_env(scenario="two_bar", noise=np.float32(np.nan))


@pytest.mark.parametrize("kwargs", [dict(infos="some"), dict(obs_dtype="float16"), dict(max_cycles=0),
                                    dict(max_cycles=2.5), dict(seedless=1)])
def test_bad_new_options_are_refused_naming_them(kwargs):
    with pytest.raises((ValueError, TypeError), match=next(iter(kwargs))):
        coop_aerial_env.parallel_env(scenario="two_bar", **kwargs)


def test_residual_wrapper_names_actions_that_are_not_a_dict():
    from coop_aerial_env.wrappers import ResidualActionWrapper

    env = ResidualActionWrapper(coop_aerial_env.parallel_env(scenario="two_bar"))
    env.reset(seed=0)
    with pytest.raises(TypeError, match="actions must be a dict"):
        env.step([np.zeros(6, np.float32)] * 2)
    env.close()
