"""The estimation pipeline on a short noise-free flight (local odometry frames): the PE swing of
two_bar's mission with the 10 deg horizontal-axis tilt (which gives the heading its tilt and makes
rho_z observable; the yaw-only swing's heading is limited by the grasp compliance, see
tests/test_estimators_flown.py) and 1 s of transport, flown by TeamTracker from the true state; the
pipeline sees only the observations. Checked against the simulator's ground truth at the end."""

from __future__ import annotations

import math

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.estimation import registry
from coop_aerial_env.estimation.pipeline import (AgentEstimator, EstimationPipeline, MethodEstimates,
                                                 PipelineConfig)
from coop_aerial_env.sim.rotations import wrap_angle
from coop_aerial_env.sim.scenario import load_scenario

FLIGHT_S = 6.0
ALL = tuple(registry.available())


@pytest.fixture(scope="module")
def flight():
    scenario = load_scenario("two_bar").with_mission(pe_tilt_amplitude=math.radians(10.0))
    env = coop_aerial_env.parallel_env(scenario, noise="none", frames="local")
    try:
        obs, _ = env.reset(seed=3)
        tracker = TeamTracker(env)
        pipe = EstimationPipeline(env, PipelineConfig.improved(extra=ALL))
        paper = EstimationPipeline(env, PipelineConfig.paper())
        pipe.reset(obs)
        paper.reset(obs)
        first = None
        # a stand-alone agent 1, fed only drone_1's observation vector and the pipeline's messages
        alone = AgentEstimator(1, env.n, env.grasp_points, env.dt, env.obs_slices, env.noise.q_std,
                               env.noise.qdot_std, pipe.config)
        alone.reset(obs["drone_1"])
        same = []
        for k in range(int(round(FLIGHT_S / env.dt))):
            obs, _, term, _, infos = env.step(tracker.act())
            assert not any(term.values()), infos["drone_0"].get("crash")
            est = pipe.update(obs)
            paper_est = paper.update(obs)
            if first is None:
                first = est
            own = alone.measure(obs["drone_1"])
            got, _ = alone.estimate(pipe.messages)
            same.append(own.f_z == pipe.messages[1].f_z and all(
                np.array_equal(getattr(got, f), getattr(est.agents[1], f))
                for f in ("mass", "com", "rho", "heading", "shares", "centroid", "grasp_force")))
        yield {"env": env, "est": est, "paper": paper_est, "first": first, "same": same, "alone": alone,
               "truth": infos["drone_0"]["ground_truth"], "pipe": pipe}
    finally:
        env.close()


def _check_agents(est, truth, com_tol):
    for i, a in enumerate(est.agents):
        assert all(a.valid.values()), (i, a.valid)
        assert abs(a.mass - truth.payload_mass) < 0.01 * truth.payload_mass, (i, a.mass)
        assert np.max(np.abs(np.degrees(wrap_angle(a.heading - truth.heading[i])))) < 1.0, (i, a.heading)
        assert np.max(np.abs(a.rho - truth.rho[i])) < 0.005, (i, a.rho)
        assert np.max(np.abs(a.shares - truth.force_share)) < 0.01, (i, a.shares)
        assert np.max(np.abs(a.grasp_force - truth.grasp_wrench_odom[i, :3])) < 0.05, i
        assert np.max(np.abs(a.grasp_moment - truth.grasp_wrench_odom[i, 3:])) < 0.05, i
        if com_tol is not None:
            assert np.max(np.abs(a.com - truth.payload_com_offset[:2])) < com_tol, (i, a.com)
    # the leader's centroid r_g
    assert np.max(np.abs(est.agents[0].centroid - truth.centroid)) < 0.005


@pytest.mark.slow
def test_improved_pipeline_converges_to_ground_truth(flight):
    _check_agents(flight["est"], flight["truth"], com_tol=0.005)


@pytest.mark.slow
def test_paper_pipeline_converges_except_eq33_com(flight):
    """Eq. 33 ignores the grasp moments: for two_bar's COM 0.2 m along the bar it is far off."""
    est, truth = flight["paper"], flight["truth"]
    _check_agents(est, truth, com_tol=None)
    assert np.abs(est.agents[0].com[1] - truth.payload_com_offset[1]) > 0.05


@pytest.mark.slow
def test_nothing_valid_at_the_first_step(flight):
    for a in flight["first"].agents:
        assert not any(a.valid.values()), a.valid


@pytest.mark.slow
def test_methods_hold_every_configured_method(flight):
    est, n = flight["est"], flight["env"].n
    assert set(est.methods) == set(ALL)
    for name, m in est.methods.items():
        assert isinstance(m, MethodEstimates) and m.quantity == registry.get(name).quantity
        assert len(m.values) == n and m.valid.shape == (n,) and m.valid.dtype == bool
        for v in m.values:
            assert np.all(np.isfinite(v)), name
    # main methods are the agents' fields
    assert np.array_equal(est.methods[PipelineConfig.improved().rho][1], est.agents[1].rho)
    assert est.methods["mass_paper"][0] == est.agents[0].mass


@pytest.mark.slow
def test_messages_are_the_only_coupling(flight):
    """A stand-alone agent 1, fed only its own observation vector and the messages the pipeline
    passed, reproduces the pipeline's estimates bit for bit at every step; it holds no reference to
    the env."""
    env = flight["env"]
    assert all(flight["same"]), flight["same"].index(False)
    for agent in (flight["alone"], flight["alone"]._batch, flight["pipe"].batch, flight["pipe"].batch.agents):
        assert not any(v is env or v is env.world for v in vars(agent).values())


def test_config_rejects_bad_names():
    with pytest.raises(ValueError, match="mass"):
        PipelineConfig(mass="rho_lsq")
    with pytest.raises(ValueError, match="observer"):
        PipelineConfig(observer="kalman")
    with pytest.raises(ValueError, match="unknown estimator"):
        PipelineConfig(extra=("mass_magic",))
    assert PipelineConfig.first_order().observers_needed == ("first_order",)
    assert PipelineConfig.paper(extra=("mass_first_order",)).observers_needed == ("sosm", "first_order")
