"""`coop_aerial_env.batching.load_team`: one team's rows of a batched object set from a one-team
object of the same class - the per-row and per-team arrays along their batch axis, nothing else -
and the batched objects of the randomised family built from per-team layouts equal to one-team ones."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.batching import load_team
from coop_aerial_env.estimation.pipeline import BatchEstimationPipeline, PipelineConfig
from coop_aerial_env.wrappers.family_teams import group_env, transport_rows


class _Part:
    def __init__(self, k, n, value):
        b = k * n
        self.per_row = np.full((b, 3), value)              # (B, 3): loaded
        self.time_major = np.full((5, b), value)           # (T, B): the batch on axis 1, loaded
        self.buffer = np.full((7 * k, b, 2), value)        # grown by the steps (two axes differ): shared


class _Batched:
    def __init__(self, k, n, value):
        self.k = k
        self.per_team = np.full((k, 2), value)             # (K, 2): loaded
        self.index = np.arange(k * n)                      # an index: never loaded
        self.constant = np.full((3, 3), value)             # one shape for any batch: shared
        self.read_only = np.broadcast_to(np.full(3, value), (k * n, 3))  # a broadcast view: replaced, loaded
        self.parts = {"a": _Part(k, n, value)}
        self.pair = (np.full((k * n, 1), value), None)
        self.gain = float(value)                           # a number: shared


def test_load_team_sets_the_team_along_its_batch_axis_only():
    k, n = 3, 2
    dst, src = _Batched(k, n, 1.0), _Batched(1, n, 7.0)
    load_team(dst, 1, src, k, n, packages=(__name__.split(".")[0],))
    rows = np.zeros(k * n, dtype=bool)
    rows[2:4] = True
    np.testing.assert_array_equal(dst.parts["a"].per_row[:, 0], np.where(rows, 7.0, 1.0))
    np.testing.assert_array_equal(dst.parts["a"].time_major[0], np.where(rows, 7.0, 1.0))
    np.testing.assert_array_equal(dst.per_team[:, 0], [1.0, 7.0, 1.0])
    np.testing.assert_array_equal(dst.read_only[:, 0], np.where(rows, 7.0, 1.0))
    np.testing.assert_array_equal(dst.pair[0][:, 0], np.where(rows, 7.0, 1.0))
    np.testing.assert_array_equal(dst.index, np.arange(k * n))
    assert np.all(dst.constant == 1.0) and np.all(dst.parts["a"].buffer == 1.0) and dst.gain == 1.0


def test_load_team_refuses_a_team_out_of_range_and_two_classes():
    with pytest.raises(ValueError, match="k must be a team in \\[0, 3\\), got 3"):
        load_team(_Batched(3, 2, 0.0), 3, _Batched(1, 2, 0.0), 3, 2)
    with pytest.raises(TypeError, match="two objects of one class, got _Part and _Batched"):
        load_team(_Batched(3, 2, 0.0), 0, _Part(1, 2, 0.0), 3, 2)


@pytest.fixture(scope="module")
def three_draws():
    """The family vector env and the first three seeds whose draws are three-agent teams."""
    venv = coop_aerial_env.vector_env("random", num_envs=1, noise="paper")
    seeds, seed = [], 0
    while len(seeds) < 3:
        venv.reset(seed=seed)
        if int(venv.team_scenarios[0].n_agents) == 3:
            seeds.append(seed)
        seed += 1
    yield venv, seeds
    venv.close()


def _fly(venv, seed, steps):
    """(scenario, (steps + 1, 3, D)) a three-agent draw and its transport-layout observations
    flown near hover."""
    obs, _ = venv.reset(seed=seed)
    scenario = venv.team_scenarios[0]
    out = [transport_rows(obs[0], 3, venv.n_agents)]
    for _ in range(steps):
        a = np.zeros(venv.action_space.shape, dtype=np.float32)
        a[..., :4] = 0.3
        obs, *_ = venv.step(a)
        out.append(transport_rows(obs[0], 3, venv.n_agents))
    return scenario, np.array(out)


@pytest.mark.parametrize("make", ["pipeline", "baseline"])
def test_a_loaded_team_flies_as_the_batch_built_with_its_layout(three_draws, make):
    """Team 1 of a batch built for draws (a, a, c) and loaded with draw b acts as team 1 of the
    batch built for (a, b, c), step by step (the pipeline's estimates, the baseline's actions)."""
    from baselines.batch_policy import BatchBaselinePolicy

    venv, seeds = three_draws
    (a, oa), (b, ob), (c, oc) = (_fly(venv, s, 120) for s in seeds)
    cfg = PipelineConfig.paper()
    if make == "pipeline":
        def build(scs):
            return BatchEstimationPipeline.for_env(group_env(venv, scs), len(scs), cfg)
    else:
        def build(scs):
            return BatchBaselinePolicy(group_env(venv, scs), "paper", n_teams=len(scs))
    loaded, built = build([a, a, c]), build([a, b, c])
    load_team(loaded, 1, build([b]), 3, 3)
    obs = np.stack([oa, ob, oc], axis=1)  # (T, 3 teams, 3, D): each team flies its own draw
    worst = 0.0
    for t, o in enumerate(obs):
        if make == "pipeline":
            if t == 0:
                loaded.reset(o), built.reset(o)
                continue
            x, y = loaded.update(o), built.update(o)
            pairs = [(x.rho, y.rho), (x.heading, y.heading), (x.mass, y.mass), (x.com, y.com)]
        else:
            if t == 0:
                loaded.reset(), built.reset()
            pairs = [(loaded.act(o), built.act(o))]
        for u, v in pairs:
            worst = max(worst, float(np.nanmax(np.abs(np.asarray(u, float) - np.asarray(v, float)))))
    assert worst <= 1e-12, worst
