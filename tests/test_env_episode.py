"""Episode end and reward: a non-finite simulation, a crash to the floor, truncation at the episode
length, and the reward terms in infos summing to the reward."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from coop_aerial_env.control.tracking import TeamTracker

CRASH_PENALTY = 10.0
TERMS = ("healthy", "position", "attitude", "control", "crash")


def assert_terms_sum(rewards, infos):
    for agent, r in rewards.items():
        terms = infos[agent]["reward_terms"]
        assert set(terms) == set(TERMS), f"{agent}: reward terms {sorted(terms)}"
        assert r == pytest.approx(sum(terms.values()), abs=1e-12), f"{agent}: {r} != sum of {terms}"


def _poison_payload(env):
    """Make the simulation non-finite honestly: the payload's velocity becomes NaN in PyBullet."""
    p.resetBaseVelocity(env.world.payload, [np.nan] * 3, [0.0, 0.0, 0.0], physicsClientId=env.world.client)


@pytest.mark.parametrize("action_mode", ["thrust", "wrench"])
def test_non_finite_simulation_ends_episode(make_env, action_mode):
    env = make_env(scenario="two_bar", action_mode=action_mode, noise="paper")
    env.reset(seed=0)
    tracker = TeamTracker(env, hold=True)
    for _ in range(5):
        env.step(tracker.act())
    act = tracker.act()
    _poison_payload(env)
    obs, rewards, terms, truncs, infos = env.step(act)
    for agent in env.possible_agents:
        assert infos[agent]["crash"] == "non_finite"
        assert terms[agent] is True and truncs[agent] is False
        assert obs[agent].shape == env.observation_space(agent).shape
        assert np.all(np.isfinite(obs[agent])), f"{agent}: NaN/inf in the observation"
        assert np.isfinite(rewards[agent])
        assert infos[agent]["reward_terms"]["crash"] == -CRASH_PENALTY
    assert_terms_sum(rewards, infos)
    assert env.agents == []


def test_reset_after_non_finite_simulation_recovers(make_env, grasp_errors):
    """An RL loop resets after a crash: after a non-finite step, reset() must give a working
    simulation again (the grasp holds during a hover, as in a fresh env)."""
    env = make_env(scenario="two_bar", noise="none")
    env.reset(seed=0)
    tracker = TeamTracker(env, hold=True)
    act = tracker.act()
    _poison_payload(env)
    *_, infos = env.step(act)
    assert infos["drone_0"]["crash"] == "non_finite"
    obs, _ = env.reset(seed=0)
    tracker.reset()
    assert all(np.all(np.isfinite(o)) for o in obs.values())
    for k in range(60):
        _, _, terms, _, infos = env.step(tracker.act())
        assert not any(terms.values()), f"step {k} after reset: crash={infos['drone_0'].get('crash')!r}"
        wrench_finite = bool(np.all(np.isfinite(infos["drone_0"]["ground_truth"].grasp_wrench)))
        assert wrench_finite, f"step {k} after reset: the grasp constraint forces are NaN"
        err = float(grasp_errors(env).max())
        assert err < 1e-3, f"step {k} after reset: grasp error {err * 1e3:.2f} mm"


@pytest.mark.parametrize("action_mode", ["thrust", "wrench"])
def test_unpowered_team_falls_to_the_floor(make_env, action_mode):
    """Zero thrust (all rotor actions -1 in `thrust` mode; zero force in `wrench` mode): the team
    falls, the episode terminates with crash "floor" and the reward carries the -10 penalty."""
    env = make_env(scenario="two_bar", action_mode=action_mode, noise="none")
    env.reset(seed=0)
    a = np.zeros(env.action_space("drone_0").shape, np.float32)
    if action_mode == "thrust":
        a[:4] = -1.0
    steps = 0
    while env.agents and steps < 240:
        obs, rewards, terms, truncs, infos = env.step({ag: a for ag in env.agents})
        steps += 1
        assert_terms_sum(rewards, infos)
    assert all(terms.values()) and not any(truncs.values()), f"not terminated after {steps} steps"
    # from 0.6 m, a base reaches 0.1 m after about sqrt(2 * 0.5 / 9.81) = 0.32 s
    assert 0.25 < steps * env.dt < 0.45, f"fell in {steps * env.dt:.3f} s"
    for agent in env.possible_agents:
        assert infos[agent]["crash"] == "floor"
        assert infos[agent]["reward_terms"]["crash"] == -CRASH_PENALTY
        assert rewards[agent] < -CRASH_PENALTY + 1.0
    assert min(env.world.team_state().position[:, 2]) < 0.1


def test_truncation_at_episode_length(make_env, data_dir):
    """A hovering team on a 2 s scenario: truncated (not terminated) at exactly 2 s."""
    env = make_env(scenario=data_dir / "short_hover.toml", noise="none")
    assert env.scenario.mission.duration == 2.0
    env.reset(seed=0)
    tracker = TeamTracker(env, hold=True)
    n_expected = int(round(2.0 / env.dt))
    for k in range(1, n_expected + 1):
        obs, rewards, terms, truncs, infos = env.step(tracker.act())
        assert not any(terms.values()), f"terminated at step {k}: {infos['drone_0'].get('crash')!r}"
        assert all(v == (k == n_expected) for v in truncs.values()), f"truncation flags {truncs} at step {k}"
        assert "crash" not in infos["drone_0"]
    assert infos["drone_0"]["time"] == pytest.approx(2.0)
    assert env.agents == []
    # the phase block: transport after the 1 s PE phase, time / duration = 1 at the end
    np.testing.assert_allclose(obs["drone_0"][env.obs_slices["phase"]], [0.0, 1.0, 1.0], atol=1e-9)


def test_gym_view_truncates_too(data_dir):
    import gymnasium

    env = gymnasium.make("CoopAerial-v0", scenario=str(data_dir / "short_hover.toml"), noise="none")
    try:
        env.reset(seed=0)
        tracker = TeamTracker(env.unwrapped.par, hold=True)
        n = 0
        while True:
            act = tracker.act()
            flat = np.concatenate([act[a] for a in env.unwrapped.agents])
            _, _, term, trunc, _ = env.step(flat)
            n += 1
            if term or trunc:
                break
        assert trunc and not term and n == int(round(2.0 / env.unwrapped.dt))
    finally:
        env.close()


def test_reward_terms_sum_to_reward_and_match_their_definitions(make_env):
    """Every step of a noisy flight: reward = sum of the terms; the position and attitude terms are
    -|p_o - p_d| and -0.5 angle(R_d^T R_o) from the true payload pose and the mission; the control
    term is -0.01 mean(a^2) of the agent's own (clipped) action."""
    env = make_env(scenario="three_triangle", noise="paper")
    env.reset(seed=1)
    tracker = TeamTracker(env)  # flies the mission (PE swing): non-zero tracking errors
    rng = np.random.default_rng(0)
    for _ in range(120):
        act = {a: np.clip(v + rng.normal(0, 0.05, v.shape), -1, 1).astype(np.float32) for a, v in tracker.act().items()}
        _, rewards, terms, _, infos = env.step(act)
        assert_terms_sum(rewards, infos)
        ps = env.world.payload_state()
        ref = env.mission.at(env.world.time)
        pos_err = np.linalg.norm(ps.position - ref.position)
        ang = np.arccos(np.clip((np.trace(ref.rotation.T @ ps.rotation) - 1) / 2, -1, 1))
        for agent in env.possible_agents:
            t = infos[agent]["reward_terms"]
            assert t["healthy"] == 1.0 and t["crash"] == 0.0
            assert t["position"] == pytest.approx(-pos_err, abs=1e-9)
            assert t["attitude"] == pytest.approx(-0.5 * ang, abs=1e-9)
            assert t["control"] == pytest.approx(-0.01 * np.mean(act[agent].astype(float) ** 2), abs=1e-9)
        assert not any(terms.values())
