"""Wind, Dryden gusts and domain randomisation (issue 18): off by default, identical to the run
without before `start` and different after, reproducible under a seed, their truth in infos; the
Dryden filters' spectra and variances; every bad key or value refused by name."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.sim import faults as F
from coop_aerial_env.control.tracking import TeamTracker
from test_faults import START, START_STEP, first_difference, fly

WIND = {"wind": [3.0, -1.0, 0.0], "gusts": 1.0, "start": START}


@pytest.mark.parametrize("grasp", ["tree", "constraint"])
def test_wind_identical_before_start_differs_after(grasp):
    base, run = fly(grasp=grasp, n_steps=40), fly(grasp=grasp, n_steps=40, disturbances=WIND)
    assert first_difference(base, run) == START_STEP + 1
    for (_, ia), (_, ib) in zip(base[:START_STEP + 1], run[:START_STEP + 1]):
        assert ia["drone_0"]["ground_truth"] == ib["drone_0"]["ground_truth"]
    kinds = [f["kind"] for f in run[-1][1]["drone_1"]["faults"]]
    assert kinds == ["wind"]


def test_gusts_reproducible_and_seeded():
    a, b = fly(n_steps=40, disturbances=WIND), fly(n_steps=40, disturbances=WIND)
    assert first_difference(a, b) is None
    c, d = fly(n_steps=40, seed=9, disturbances=WIND), fly(n_steps=40, seed=9, disturbances=dict(WIND, gusts=0.0))
    assert first_difference(c, d) == START_STEP + 1  # the gusts' draws: another seed, other gusts
    wa = a[-1][1]["drone_0"]["ground_truth"].wind
    wc = c[-1][1]["drone_0"]["ground_truth"].wind
    assert not np.array_equal(wa, wc)


def test_wind_truth_is_the_drag_of_the_relative_wind():
    run = fly(n_steps=35, disturbances={"wind": [4.0, 0.0, 0.0], "start": START})
    before, after = run[START_STEP][1]["drone_0"]["ground_truth"], run[START_STEP + 1][1]["drone_0"]["ground_truth"]
    assert not np.any(before.wind_force)
    assert after.wind.tolist() == [4.0, 0.0, 0.0]
    rel = after.wind - before.qdot[:, 0:3]  # the force of a step: from the state at its start
    speed = np.linalg.norm(rel, axis=1, keepdims=True)
    assert np.allclose(after.wind_force, 0.5 * F.AIR_DENSITY * F.VEHICLE_DRAG_AREA * speed * rel, rtol=1e-12)
    assert after.payload_wind_force[0] > 0 and abs(after.payload_wind_force[1]) < 1e-2 * after.payload_wind_force[0]
    # a steady wind pushes the team downwind
    end = run[-1][1]["drone_0"]["ground_truth"].payload_position
    nominal = fly(n_steps=35)[-1][1]["drone_0"]["ground_truth"].payload_position
    assert end[0] > nominal[0]


def test_vector_env_gusts_per_team_seed():
    dist = {"wind": [2.0, 0.0, 0.0], "gusts": 1.5}
    venv = coop_aerial_env.vector_env("two_bar", num_envs=2, disturbances=dist, infos="full", autoreset_mode="disabled")
    try:
        venv.reset(seed=11)
        zero = np.zeros((2, 2, 6))
        for _ in range(10):
            _, _, _, _, infos = venv.step(zero)
        w = [infos["ground_truth"][k].wind for k in range(2)]
    finally:
        venv.close()
    for k in range(2):
        env = coop_aerial_env.parallel_env("two_bar", disturbances=dist)
        try:
            env.reset(seed=11 + k)
            for _ in range(10):
                _, _, _, _, info = env.step({a: np.zeros(6) for a in env.possible_agents})
            assert np.array_equal(info["drone_0"]["ground_truth"].wind, w[k])
        finally:
            env.close()
    assert not np.array_equal(w[0], w[1])


# ------------------------------------------------------------------ domain randomisation
RANDOMIZE = {"randomize": {"mass": 0.2, "inertia": 0.2, "thrust": 0.1, "arm_mass": 0.3}}


@pytest.mark.parametrize("grasp", ["tree", "constraint"])
def test_randomisation_per_reset_in_pybullet_and_truth(grasp):
    import pybullet as p

    env = coop_aerial_env.parallel_env("two_bar", grasp=grasp, disturbances=RANDOMIZE)
    try:
        _, infos = env.reset(seed=1)
        f = infos["drone_0"]["ground_truth"].vehicle_factors
        r = np.array([0.2, 0.2, 0.1, 0.3])
        assert f.shape == (2, 4) and np.all(np.abs(f - 1.0) <= r) and not np.array_equal(f[0], f[1])
        assert infos["drone_1"]["faults"][0]["kind"] == "randomize"
        assert infos["drone_1"]["faults"][0]["arm_mass"] == f[1, 3]
        w = env.world
        for i in range(2):
            links = w.vehicle_links(i)
            base = p.getDynamicsInfo(links[0][0], links[0][1], physicsClientId=w.client)[0]
            assert base == pytest.approx(1.5 * f[i, 0], rel=1e-12)
            arm = sum(p.getDynamicsInfo(b, k, physicsClientId=w.client)[0] for b, k, is_base in links[1:])
            assert arm == pytest.approx(0.4 * f[i, 3], rel=1e-12)  # link1, link2, gripper: 0.15 + 0.15 + 0.1 kg
        tracker = TeamTracker(env, hold=True)
        for _ in range(5):
            _, _, _, _, infos = env.step(tracker.act())
        truth = infos["drone_0"]["ground_truth"]
        assert np.array_equal(truth.vehicle_factors, f)
        if grasp == "tree":  # Pinocchio's copy of the tree follows: its momentum balance still closes
            truth.grasp_wrench  # computed now
            assert np.abs(w._wrenches.residual).max() < 1e-8
        _, infos = env.reset()  # the next episode: new vehicles
        assert not np.array_equal(infos["drone_0"]["ground_truth"].vehicle_factors, f)
        _, infos = env.reset(seed=1)
        assert np.array_equal(infos["drone_0"]["ground_truth"].vehicle_factors, f)
    finally:
        env.close()


def test_randomisation_changes_the_flight_and_thrust_needs_thrust_mode():
    a, b = fly(n_steps=20), fly(n_steps=20, disturbances=RANDOMIZE)
    assert first_difference(a, b) == 1
    assert first_difference(b, fly(n_steps=20, disturbances=RANDOMIZE)) is None
    with pytest.raises(ValueError, match="randomize.thrust .*action_mode='thrust'"):
        coop_aerial_env.parallel_env("two_bar", action_mode="wrench", disturbances=RANDOMIZE)


# ------------------------------------------------------------------ the Dryden model
def _dryden_psd(omega, sigma, length, airspeed, second_order):
    t = length / airspeed
    x = (t * omega) ** 2
    if second_order:
        return sigma ** 2 * t / np.pi * (1 + 3 * x) / (1 + x) ** 2
    return sigma ** 2 * 2 * t / np.pi / (1 + x)


@pytest.mark.parametrize("second_order", [False, True])
def test_dryden_filter_has_the_dryden_spectrum_and_unit_variance(second_order):
    length, airspeed, dt = 23.0, 5.0, 1 / 120
    a, b, c, p = F._shaping_filter(length, airspeed, second_order)
    assert float((c @ p @ c.T)[0, 0]) == pytest.approx(1.0, rel=1e-12)
    omega = np.logspace(-3, 2, 40)
    gain = np.array([abs((c @ np.linalg.solve(1j * w * np.eye(len(a)) - a, b))[0, 0]) ** 2 for w in omega])
    ratio = gain / _dryden_psd(omega, 1.0, length, airspeed, second_order)
    assert np.allclose(ratio, ratio[0], rtol=1e-9)  # the same shape (the scale is the variance, above)
    # exact discretisation: the stationary covariance is kept from step to step
    ad, lq, _, chol = F.dryden_discrete(length, airspeed, dt, second_order)
    assert np.allclose(ad @ p @ ad.T + lq @ lq.T, p, rtol=1e-9, atol=1e-12 * np.abs(p).max())
    assert np.allclose(chol @ chol.T, p)


def test_dryden_samples_variance_and_correlation():
    gusts = F.DrydenGusts(2.0, np.array([0.0, 30.0, 0.0]), 1 / 120)  # fast: short correlation times
    rng = np.random.default_rng(0)
    state = gusts.initial(rng)
    x = np.array([gusts.advance(state, rng) for _ in range(20000)])
    # u is along the wind (world y here), v across it (world -x), w vertical
    (_, _, l_w), (su, _, sw) = F.dryden_parameters(2.0)
    assert x[:, 1].std() == pytest.approx(su, rel=0.25) and x[:, 0].std() == pytest.approx(su, rel=0.25)
    assert x[:, 2].std() == pytest.approx(sw, rel=0.15)
    assert sw == pytest.approx(0.51 * su, rel=0.01)
    l_u = F.dryden_parameters(1.0)[0][0]
    assert l_u == pytest.approx(23.0, rel=0.01) and l_w == pytest.approx(3.048)
    u = x[:, 1]
    lag1 = np.corrcoef(u[:-1], u[1:])[0, 1]
    assert lag1 == pytest.approx(np.exp(-30.0 / 120 / l_u), abs=0.01)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("dist, message", [
    ({"wnd": [1, 0, 0]}, "disturbances: unknown key(s) ['wnd']"),
    ({"wind": [1, 0]}, "disturbances.wind must be 3 finite numbers"),
    ({"wind": [100, 0, 0]}, "disturbances.wind must be 3 finite numbers within +-30"),
    ({"gusts": -1}, "disturbances.gusts must be >= 0"),
    ({"gusts": "strong"}, "disturbances.gusts must be a number, currently 'strong'"),
    ({"start": float("nan")}, "disturbances.start must be finite"),
    ({"randomize": {"mass": 0.9}}, "disturbances.randomize.mass must be <= 0.5"),
    ({"randomize": {"colour": 0.1}}, "disturbances.randomize: unknown key(s) ['colour']"),
    ({"randomize": 0.1}, "disturbances.randomize must be a table"),
    ([1, 2], "disturbances must be a table"),
])
def test_bad_disturbance_named(dist, message):
    with pytest.raises(ValueError) as info:
        coop_aerial_env.parallel_env("two_bar", disturbances=dist)
    assert message in str(info.value)
