"""The baseline policy flying the missions (issue 5, "What it must show"), measured with the
simulator's ground truth (the policy itself never reads it).

Shortened missions (tests/data/baseline_*_short.toml: the paper's payloads, a 2 s PE swing with
the paper's peak yaw rate, 0.36 m of transport, 9 s) keep the suite fast; the full missions run in
`python -m baselines.mission_check` (README)."""

from __future__ import annotations

import types

import numpy as np
import pytest

from baselines.mission_check import run_check, run_episode
from baselines.policy import VARIANTS, BaselinePolicy, make_policy

SHORT = {"two_bar": "tests/data/baseline_two_bar_short.toml",
         "three_triangle": "tests/data/baseline_three_triangle_short.toml"}


@pytest.mark.parametrize("action_mode", [pytest.param("wrench", marks=pytest.mark.slow), "thrust"])
@pytest.mark.parametrize("scenario", ["two_bar", "three_triangle"])
def test_noise_free_mission_reaches_the_goal(scenario, action_mode, data_dir, record_property):
    """Noise none, local odometry frames, the paper's estimators: payload within 0.05 m of the goal,
    no crash; tracking RMSE after the PE phase reported. Thrust mode in the default run, the wrench
    mode in the slow tier."""
    res = run_episode(str(data_dir / SHORT[scenario].split("/")[-1]), "paper", seed=4, noise="none",
                      action_mode=action_mode, frames="local")
    record_property("tracking_rmse_after_pe_m", res.tracking_rmse)
    record_property("final_error_m", res.final_error)
    print(f"{scenario} {action_mode}: final {res.final_error:.4f} m, RMSE after PE {res.tracking_rmse:.4f} m, "
          f"internal force {res.internal_force_mean:.2f} N, saturated {100 * res.saturation:.1f} %")
    assert res.crashed is None
    assert res.final_error < 0.05
    assert res.tracking_rmse < 0.1


@pytest.mark.slow
@pytest.mark.parametrize("kinematics", ["layout", "estimated"])
def test_shared_frames_mission_reaches_the_goal(kinematics, data_dir):
    """frames="shared" (every agent measures in the world frame), noise-free, thrust mode: the
    baseline needs no frame offsets to be zero or non-zero - both settings reach the goal."""
    res = run_episode(str(data_dir / "baseline_three_triangle_short.toml"), "paper", seed=2, noise="none",
                      action_mode="thrust", frames="shared", policy_kwargs={"kinematics": kinematics})
    assert res.crashed is None
    assert res.final_error < 0.05, f"final error {res.final_error:.3f} m"


@pytest.mark.slow
def test_paper_noise_smoke_two_bar_through_run_check(data_dir):
    """run_check on one seeded paper-noise episode (thrust mode): it completes without a crash and
    reports every figure."""
    rows = run_check([str(data_dir / "baseline_two_bar_short.toml")], episodes=1, noise="paper",
                     action_mode="thrust", variants=("paper",), workers=1)
    (row,) = rows
    assert row["episodes"] == 1 and row["crashes"] == 0
    for key in ("final_error", "tracking_rmse", "internal_force_mean", "saturation", "max_tilt_deg"):
        assert np.isfinite(row[key]["mean"]), key


@pytest.mark.slow
def test_paper_noise_smoke_three_triangle(data_dir):
    res = run_episode(str(data_dir / "baseline_three_triangle_short.toml"), "paper", seed=0, noise="paper",
                      action_mode="thrust", frames="local")
    assert res.crashed is None
    assert res.steps == int(round(9.0 * 120))


def test_policy_needs_only_static_facts_and_observations(make_env):
    """Decentralised: the policy is built from the env's static facts alone (no world, no ground
    truth, no frame offsets) and acts on the observations."""
    env = make_env(scenario="three_triangle", noise="paper", frames="local")
    facts = types.SimpleNamespace(**{k: getattr(env, k) for k in (
        "possible_agents", "dt", "grasp_points", "vehicle", "action_mode", "obs_slices", "scenario", "noise", "model")})
    policy = BaselinePolicy(facts, "paper")
    obs, _ = env.reset(seed=5)
    policy.reset(5)
    for _ in range(3):
        acts = policy.act(obs)
        assert set(acts) == set(env.possible_agents)
        assert all(a.shape == (6,) and np.all(np.abs(a) <= 1.0) for a in acts.values())
        obs, *_ = env.step(acts)


def test_variants_and_bad_names(make_env):
    env = make_env(scenario="two_bar", noise="none")
    assert set(VARIANTS) == {"paper", "first_order", "improved", "nominal"}
    assert make_policy("nominal", env).pipeline is None
    assert make_policy("first_order", env).pipeline.config.observer == "first_order"
    with pytest.raises(ValueError, match="variant"):
        make_policy("optimal", env)
    with pytest.raises(ValueError, match="kinematics"):
        make_policy("paper", env, kinematics="gps")
