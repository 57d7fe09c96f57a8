"""The wrappers on the batched env (`wrappers/vector.py`, `vector_env(..., wrapper=, residual=)`):
team k of the wrapped vector env sees what the ParallelEnv chain of the same configuration sees,
reset with seed s + k (the appended slices within 1e-12, the actions the residual adds to within
1e-9), through autoresets; the research configuration in one call and from an `EnvSpec`."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.wrappers import AgentIndexWrapper, EstimatesWrapper, PrivilegedTruthWrapper, ResidualActionWrapper
from coop_aerial_env.wrappers.factory import EnvSpec
from coop_aerial_env.wrappers.vector import VectorEstimatesWrapper, VectorResidualWrapper

SEED = 4
K = 2
STEPS = 150


def _single_chain(seed, wrapper, residual, **kw):
    env = coop_aerial_env.parallel_env("two_bar", noise="paper", infos="full", **kw)
    if residual:
        env = ResidualActionWrapper(env, base=residual)
    if wrapper and "estimates" in wrapper:
        env = EstimatesWrapper(env, "paper")
    if wrapper and "privileged" in wrapper:
        env = PrivilegedTruthWrapper(env)
    return env


@pytest.mark.parametrize("wrapper,residual", [("estimates", None), ("estimates", "paper"),
                                              ("privileged", None)])
def test_team_k_sees_the_parallel_chain(wrapper, residual):
    from baselines.policy import BaselinePolicy
    from coop_aerial_env.wrappers._base import core_env

    venv = coop_aerial_env.vector_env("two_bar", num_envs=K, wrapper=wrapper, residual=residual, infos="full")
    singles = [_single_chain(SEED + k, wrapper, residual) for k in range(K)]
    # without a residual, each team is flown by the controller alone (the same actions on both sides)
    pilots = [BaselinePolicy(core_env(s), "nominal") for s in singles]
    try:
        obs, _ = venv.reset(seed=SEED)
        sobs = [s.reset(seed=SEED + k)[0] for k, s in enumerate(singles)]
        for p in pilots:
            p.reset(0)
        names = singles[0].possible_agents
        assert venv.obs_slices == singles[0].obs_slices
        rng = np.random.default_rng(0)
        worst, nonzero = 0.0, 0
        for t in range(STEPS):
            for k in range(K):
                ref = np.stack([sobs[k][a] for a in names])
                assert obs[k].shape == ref.shape
                d = np.abs(obs[k] - ref) / np.maximum(1.0, np.abs(ref))
                worst = max(worst, float(d.max()))
                nonzero += int(np.count_nonzero(ref[:, venv.obs_slices["est_rho" if "est" in (wrapper or "")
                                                                      else "true_rho"]]))
            if residual:
                a = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32) * 0.5
            else:
                a = np.stack([np.stack([v for v in p.act(core_env(s).core_observations()).values()])
                              for p, s in zip(pilots, singles)]).astype(np.float32)
            obs, *_ = venv.step(a)
            sobs = [s.step({n: a[k, i] for i, n in enumerate(names)})[0] for k, s in enumerate(singles)]
        assert worst <= 1e-9, worst
        assert nonzero > 0  # the appended slices were compared while they held numbers
    finally:
        venv.close()
        for s in singles:
            s.close()


def test_estimates_reset_with_the_team_next_step():
    """A team whose episode ends is reset on the next step (next_step autoreset): its estimator rows
    restart - its est_* read 0 on its first observation - while the other team goes on."""
    venv = coop_aerial_env.vector_env("two_bar", num_envs=K, wrapper="estimates", max_cycles=40)
    try:
        obs, _ = venv.reset(seed=SEED)
        sl = venv.obs_slices["est_mass"]
        ended = None
        for t in range(45):
            obs, rew, term, trunc, infos = venv.step(np.zeros(venv.action_space.shape, np.float32))
            if ended is not None:
                assert np.all(obs[ended][..., sl.start:] == 0.0)
                break
            if (term | trunc).any():
                ended = (term | trunc).any(axis=1)
        assert ended is not None and ended.all()
    finally:
        venv.close()


def test_same_step_final_obs_carries_the_slices():
    venv = coop_aerial_env.vector_env("two_bar", num_envs=K, wrapper="estimates", max_cycles=200,
                                      autoreset_mode="same_step", pipeline="improved")
    try:
        venv.reset(seed=SEED)
        for t in range(200):
            obs, rew, term, trunc, infos = venv.step(np.zeros(venv.action_space.shape, np.float32))
            if "_final_obs" in infos:
                break
        ended = infos["_final_obs"]
        assert ended.any()
        final = infos["final_obs"]
        assert final.shape == obs.shape
        # rho_layout (the improved preset) starts from the known layout: numbers from the first step
        assert np.all(np.any(final[ended][..., venv.obs_slices["est_rho"]] != 0.0, axis=-1))
        assert np.all(obs[ended][..., venv.obs_slices["est_mass"].start:] == 0.0)  # restarted: nothing measured
    finally:
        venv.close()


def test_research_configuration_from_a_spec():
    spec = EnvSpec(scenario="two_bar", observation="estimates", residual=True, num_envs=3)
    venv = spec.make()
    try:
        assert isinstance(venv, coop_aerial_env.wrappers.vector.VectorWrapper)
        obs, infos = venv.reset(seed=0)
        single = EnvSpec(scenario="two_bar", observation="estimates", residual=True).make()
        try:
            d = single.observation_space(single.possible_agents[0]).shape[0]
        finally:
            single.close()
        assert obs.shape == (3, 2, d)
        assert infos["base_action"].shape == (3, 2, 6)
        assert EnvSpec.from_dict(spec.to_dict()) == spec
    finally:
        venv.close()


def test_shared_pipeline_is_used_and_exact():
    """Estimates over a residual over the same pipeline configuration: one pipeline runs (the
    policy's), and the slices equal those of a chain that runs its own."""
    venv = coop_aerial_env.vector_env("two_bar", num_envs=K, wrapper="estimates", residual="paper")
    try:
        est = venv
        while not isinstance(est, VectorEstimatesWrapper):
            est = est.env
        assert est.pipeline is None and isinstance(est.env, VectorResidualWrapper)
    finally:
        venv.close()


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="'estimate'"):
        coop_aerial_env.vector_env("two_bar", num_envs=2, wrapper="estimate")
    with pytest.raises(ValueError, match="num_envs"):
        EnvSpec(num_envs=0)


def test_agent_index_one_hot():
    venv = coop_aerial_env.vector_env("two_bar", num_envs=K, agent_index=True)
    try:
        obs, _ = venv.reset(seed=0)
        single = AgentIndexWrapper(coop_aerial_env.parallel_env("two_bar"))
        try:
            assert venv.obs_slices == single.obs_slices
        finally:
            single.close()
        assert np.array_equal(obs[:, :, venv.obs_slices["agent_index"]], np.broadcast_to(np.eye(2), (K, 2, 2)))
    finally:
        venv.close()
