"""The batched estimation pipeline: K teams in one `BatchEstimationPipeline` give, team by team and
step by step, what K single-team pipelines give on the same observations - every method run
(all of the registry, with the paper's noise), every validity flag - including a team reset in the
middle of the others' episode (its rows restart; the other teams go on) and the masked feeding of
the static methods (the teams are settled and in transport at different times then).

The observations are recorded from three seeded single envs flown by the test tracker (the
pipeline sees only observations), so the comparison is of the pipeline alone.
"""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.estimation import registry
from coop_aerial_env.estimation.pipeline import BatchEstimationPipeline, EstimationPipeline, PipelineConfig

K = 3
STEPS = 480          # 4 s at 120 Hz: the PE swing, rho valid, transport starts for the statics
RESET_TEAM, RESET_AT = 1, 200
ALL = tuple(registry.available())


@pytest.fixture(scope="module")
def recorded():
    """obs (STEPS + 1, K, N, D) of K seeded flights; team RESET_TEAM's episode restarts at RESET_AT
    (its observation there is its first of a new episode with another seed)."""
    frames = []
    for k in range(K):
        env = coop_aerial_env.parallel_env("three_triangle", noise="paper", frames="local")
        try:
            obs, _ = env.reset(seed=10 + k)
            tracker = TeamTracker(env)
            seq = [np.stack([obs[a] for a in env.possible_agents])]
            for t in range(STEPS):
                if k == RESET_TEAM and t + 1 == RESET_AT:
                    obs, _ = env.reset(seed=99)
                    tracker = TeamTracker(env)
                else:
                    obs, *_ = env.step(tracker.act())
                seq.append(np.stack([obs[a] for a in env.possible_agents]))
            frames.append(np.stack(seq))
        finally:
            cfg = env, env.n, env.grasp_points, env.dt, dict(env.obs_slices), env.noise, env.model.urdf_path
            env.close()
    return np.stack(frames, axis=1), cfg


def _single(cfg, config):
    env, n, layout, dt, slices, noise, urdf = cfg
    return BatchEstimationPipeline(1, n, layout, dt, slices, noise.q_std, noise.qdot_std, config, urdf)


@pytest.mark.parametrize("preset,in_transport,extra", [("improved", False, ALL), ("paper", True, ())],
                         ids=["improved-settled-every-method", "paper-transport-own-methods"])
def test_batch_equals_single_teams(recorded, preset, in_transport, extra):
    """statics_in_transport False: the mass and COM methods are fed from the observers' settling
    on (so that they are valid within the flight), every method of the registry run; True: the
    paper's default (fed from transport), its own methods only (the extra methods' batching is the
    first case's; this case checks the other feeding of the statics, at a third of the cost)."""
    obs, cfg = recorded
    env, n, layout, dt, slices, noise, urdf = cfg
    config = getattr(PipelineConfig, preset)(extra=extra, statics_in_transport=in_transport)
    batch = BatchEstimationPipeline(K, n, layout, dt, slices, noise.q_std, noise.qdot_std, config, urdf)
    singles = [_single(cfg, config) for _ in range(K)]
    batch.reset(obs[0])
    for k, s in enumerate(singles):
        s.reset(obs[0, k:k + 1])
    worst, valid_seen, compared = 0.0, set(), 0
    for t in range(1, STEPS + 1):
        if t == RESET_AT:
            mask = np.arange(K) == RESET_TEAM
            batch.update(obs[t])  # the other teams step; the restarting team's rows are reset below
            batch.reset(obs[t], teams=mask)
            singles[RESET_TEAM].reset(obs[t, RESET_TEAM:RESET_TEAM + 1])
            for k, s in enumerate(singles):
                if k != RESET_TEAM:
                    s.update(obs[t, k:k + 1])
            continue
        got = batch.update(obs[t])
        for k, s in enumerate(singles):
            ref = s.update(obs[t, k:k + 1])
            for name, (vals, ok) in ref.methods.items():
                bv, bo = got.methods[name]
                assert np.array_equal(bo[k], ok[0]), (t, k, name)
                a, b = np.asarray(bv[k], float), np.asarray(vals[0], float)
                assert np.array_equal(np.isnan(a), np.isnan(b)), (t, k, name)
                scale = np.maximum(1.0, np.abs(b))
                d = np.nanmax(np.abs(a - b) / scale, initial=0.0)
                worst = max(worst, d)
                compared += 1
                if ok[0].any():
                    valid_seen.add(name)
            for q, v in ref.valid.items():
                assert np.array_equal(got.valid[q][k], v[0]), (t, k, q)
            assert got.time[k] == ref.time[0]
    assert worst <= 1e-12, worst
    # not vacuous: the methods became valid during the flight (rho, heading, the statics)
    for q in ("heading", "rho", "shares") + (() if in_transport else ("mass",)):
        assert any(registry.get(m).quantity == q for m in valid_seen), (q, sorted(valid_seen))
    assert compared > 1000


def test_single_env_view_is_batch_one(recorded):
    """`EstimationPipeline` (dict in, TeamEstimates out) is the K = 1 batch: the same numbers."""
    obs, cfg = recorded
    env = coop_aerial_env.parallel_env("three_triangle", noise="paper", frames="local")
    try:
        pipe = EstimationPipeline(env, PipelineConfig.improved())
        ref = _single(cfg, PipelineConfig.improved())
        names = env.possible_agents
        pipe.reset({a: obs[0, 0, i] for i, a in enumerate(names)})
        ref.reset(obs[0, :1])
        for t in range(1, 150):
            team = pipe.update({a: obs[t, 0, i] for i, a in enumerate(names)})
            b = ref.update(obs[t, :1])
            for i in range(env.n):
                assert np.array_equal(team.agents[i].rho, b.rho[0, i])
                assert team.agents[i].mass == b.mass[0, i] or (np.isnan(team.agents[i].mass) and np.isnan(b.mass[0, i]))
                assert team.agents[i].valid == {q: bool(v[0, i]) for q, v in b.valid.items()}
    finally:
        env.close()


def test_bad_shapes_are_named(recorded):
    obs, cfg = recorded
    pipe = _single(cfg, PipelineConfig.paper())
    with pytest.raises(ValueError, match=r"obs must be shape \(1, 3, D\)"):
        pipe.reset(obs[0])
    with pytest.raises(ValueError, match="teams"):
        pipe.reset(obs[0, :1], teams=np.ones(2, bool))
    with pytest.raises(ValueError, match="n_teams"):
        BatchEstimationPipeline(0, 3, cfg[2], cfg[3], cfg[4], cfg[5].q_std, cfg[5].qdot_std)
