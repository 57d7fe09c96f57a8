"""The `paper` variant's rotor saturation on two_bar (issue 17 item 7, docs/saturation.md).

Cause: the sliding-mode gains K are per unit of the diagonal of the decentralised model D (eq. 9),
which grows with the agent's estimated payload share c_i; the agent carrying 75 % of two_bar's
payload gets the stiffest base-pitch loop exactly where its static pitch load leaves the least
rotor headroom. `SlidingModeGains(gain_inertia="uniform_shares")` takes K from D with c_k = 1/N
(the feed-forward keeps the estimated shares). The default ("model") is unchanged: it is the
setting of the published results.
"""

import time

import numpy as np
import pytest

from baselines.sliding_mode import (GAIN_INERTIA, PayloadModel, SlidingModeController, SlidingModeGains,
                                    articulated_diagonal)

LAYOUT = np.array([[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]])  # two_bar's grasp points, payload frame, m
COM = np.array([0.0, -0.2, 0.0])                       # its COM offset, m


def _follower_terms(gain_inertia: str, shares):
    """Model terms of two_bar's follower (agent 1) at a hover-like state, arm straight out,
    base yawed to face its grasp (+y): r_k from the payload COM to each gripper, odometry axes."""
    from coop_aerial_env.sim.vehicle import load_vehicle

    veh = load_vehicle()
    ctl = SlidingModeController(veh.urdf_path, SlidingModeGains(gain_inertia=gain_inertia))
    q = np.zeros(9)
    q[2] = 0.6
    q[3:7] = [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]  # yaw +90 deg (x, y, z, w)
    q[7:9] = veh.arm_nominal
    v = np.zeros(8)
    payload = PayloadModel.point_masses(0.5, LAYOUT - COM, np.asarray(shares, float), 1)
    return ctl, ctl.model_terms(q, v, payload)


def test_gain_inertia_setting_is_checked():
    assert GAIN_INERTIA[0] == "model" and SlidingModeGains().gain_inertia == "model"
    with pytest.raises(ValueError, match="'stiff'"):
        SlidingModeGains(gain_inertia="stiff")


def test_default_gain_follows_the_share_and_uniform_shares_does_not():
    """The cause: with the default, the follower's base-pitch gain grows with its own share (0.75 of
    two_bar's payload: ~1.4x the equal-share gain); with "uniform_shares" K is the same whatever
    the shares, and equals the default's at equal shares. D, C, G, delta (the feed-forward and
    eq. 35) do not depend on the setting."""
    ctl_m, t_m = _follower_terms("model", [0.25, 0.75])
    _, t_eq = _follower_terms("model", [0.5, 0.5])
    ctl_u, t_u = _follower_terms("uniform_shares", [0.25, 0.75])
    _, t_u2 = _follower_terms("uniform_shares", [0.6, 0.4])
    K_m, K_eq, K_u, K_u2 = (c.gain_matrix(t) for c, t in ((ctl_m, t_m), (ctl_m, t_eq), (ctl_u, t_u), (ctl_u, t_u2)))
    pitch = 4
    assert K_m[pitch] > 1.3 * K_eq[pitch]
    np.testing.assert_allclose(K_u, K_eq, rtol=1e-12)
    np.testing.assert_allclose(K_u2, K_eq, rtol=1e-12)
    for name in ("D", "C", "G", "delta"):
        np.testing.assert_array_equal(getattr(t_u, name), getattr(t_m, name))


def test_pitch_gain_of_the_default_passes_the_discrete_limit_for_the_loaded_agent():
    """The mechanism in numbers (docs/saturation.md): D_44 counts the arm and payload share as if
    welded to the base; what the rotors pitch is the base's articulated inertia (the joints free).
    The default's pitch damping per unit of it, (k_att + lam_att) D_44 dt / I_art, passes the
    discrete-time limit 2 at 120 Hz for the follower carrying 75 %, and stays under it with
    equal-share gains."""
    dt = 1.0 / 120.0
    g = SlidingModeGains()
    _, t_m = _follower_terms("model", [0.25, 0.75])
    _, t_eq = _follower_terms("model", [0.5, 0.5])
    i_art = articulated_diagonal(t_m.D)[4]
    assert 0.010 < i_art < 0.02                       # kg m^2: the base alone is 0.0125
    ratio = (g.k_att + g.lam_att) * t_m.D[4, 4] * dt / i_art
    ratio_eq = (g.k_att + g.lam_att) * t_eq.D[4, 4] * dt / articulated_diagonal(t_eq.D)[4]
    assert ratio > 2.0 > ratio_eq


def _fly(gain_inertia: str, steps: int) -> np.ndarray:
    import coop_aerial_env
    from baselines.policy import make_policy

    env = coop_aerial_env.parallel_env("two_bar", noise="paper")
    try:
        policy = make_policy("paper", env, gains=SlidingModeGains(gain_inertia=gain_inertia))
        obs, _ = env.reset(seed=0)
        policy.reset(seed=0)
        sat = []
        for _ in range(steps):
            obs, *_ = env.step(policy.act(obs))
            sat.append(policy.stats["saturated"])
        return np.mean(sat, axis=0)
    finally:
        env.close()


def test_short_flight_follower_saturates_less_with_uniform_share_gains():
    """Seed 0, paper noise, the first 4 s (PE phase: 480 steps): measured (docs/saturation.md) the
    follower's rotors hit a limit on 0.221 of its ticks with the default gains and 0.1375 with
    "uniform_shares"; bounds with margin. Two flights of 6-7 s CPU each."""
    t0 = time.process_time()
    default = _fly("model", 480)
    uniform = _fly("uniform_shares", 480)
    assert default[1] > 0.18
    assert uniform[1] < 0.17 and uniform[1] < 0.8 * default[1]
    assert time.process_time() - t0 < 60.0


def test_uniform_share_gains_are_the_same_in_a_batch_and_alone():
    """The option keeps the batched controller bitwise equal to the single-agent one (row by row)."""
    from coop_aerial_env.sim.vehicle import load_vehicle

    veh = load_vehicle()
    gains = SlidingModeGains(gain_inertia="uniform_shares")
    single = SlidingModeController(veh.urdf_path, gains)
    batch = SlidingModeController(veh.urdf_path, gains, batch=2)
    rng = np.random.default_rng(3)
    q = np.zeros((2, 9))
    q[:, :3] = rng.normal(size=(2, 3))
    quat = rng.normal(size=(2, 4))
    q[:, 3:7] = quat / np.linalg.norm(quat, axis=1)[:, None]
    q[:, 7:9] = veh.arm_nominal + 0.1 * rng.normal(size=(2, 2))
    v = rng.normal(size=(2, 8))
    r = np.stack([LAYOUT - COM, LAYOUT - COM + 0.05])
    shares = np.array([[0.3, 0.7], [0.8, 0.2]])
    rows = batch.model_terms(q, v, PayloadModel.point_masses(np.array([0.5, 0.7]), r, shares, np.array([1, 0])))
    K_rows = batch.gain_matrix(rows)
    for b, (m, i) in enumerate(((0.5, 1), (0.7, 0))):
        alone = single.model_terms(q[b], v[b], PayloadModel.point_masses(m, r[b], shares[b], i))
        np.testing.assert_array_equal(single.gain_matrix(alone), K_rows[b])
        np.testing.assert_array_equal(alone.D, rows.D[b])
