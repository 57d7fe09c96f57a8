"""Observation wrappers (estimates, privileged ground truth, agent index), the residual-action
wrapper and the Gymnasium team view: API conformance, determinism, and the appended slices
checked against an independently run estimation pipeline and against the simulator's truth."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.estimation.pipeline import EstimationPipeline, PipelineConfig
from coop_aerial_env.wrappers import (AgentIndexWrapper, EnvSpec, EstimatesWrapper, PrivilegedTruthWrapper,
                                      ResidualActionWrapper, TeamGymEnv)

N_STEPS = 150


def _tracker_actions(env, rng, n_steps, jitter=0.2):
    """Yield hover-tracker actions plus seeded jitter, for the transport env under `env`."""
    core = env
    while not isinstance(core, coop_aerial_env.envs.transport.CoopAerialParallelEnv):
        core = core.env
    tracker = TeamTracker(core, hold=True)
    for _ in range(n_steps):
        base = tracker.act()
        yield {a: np.clip(base[a] + rng.uniform(-jitter, jitter, base[a].shape), -1, 1).astype(np.float32)
               for a in core.possible_agents}


@pytest.fixture
def closing():
    made = []
    yield made.append
    for env in made:
        env.close()


@pytest.mark.parametrize("wrap", ["estimates", "privileged", "index", "residual"])
def test_parallel_api(wrap, closing):
    base = coop_aerial_env.parallel_env("two_bar", noise="paper")
    env = {"estimates": lambda e: EstimatesWrapper(e, "paper"), "privileged": PrivilegedTruthWrapper,
           "index": AgentIndexWrapper, "residual": lambda e: ResidualActionWrapper(e, base="tracker", scale=0.1)}[wrap](base)
    closing(env)
    parallel_api_test(env, num_cycles=60)
    n_extra = {"estimates": 1 + 2 + 1 + 3 + 3 + 1 + 5, "privileged": 16, "index": 2, "residual": 0}[wrap]
    assert env.observation_space("drone_0").shape == (24 + 8 + 15 + n_extra,)


def test_aec_view_of_a_wrapped_env(closing):
    """Composable with PettingZoo's own conversions: the AEC view of the estimate-wrapped env."""
    env = parallel_to_aec(EstimatesWrapper(coop_aerial_env.parallel_env("two_bar"), "paper"))
    closing(env)
    api_test(env, num_cycles=40)


def _run(env, seed, n_steps):
    rng = np.random.default_rng(seed + 1)
    out = [env.reset(seed=seed)[0]]
    for act in _tracker_actions(env, rng, n_steps):
        obs, *_ = env.step(act)
        out.append(obs)
    return out


def test_estimates_deterministic(closing):
    spec = EnvSpec(scenario="two_bar", observation="estimates+privileged")
    a, b, c = spec.make(), spec.make(), spec.make()
    for e in (a, b, c):
        closing(e)
    ra, rb, rc = _run(a, 3, 80), _run(b, 3, 80), _run(c, 4, 80)
    for oa, ob in zip(ra, rb):
        for k in oa:
            assert np.array_equal(oa[k], ob[k])
    assert not np.array_equal(ra[-1]["drone_1"], rc[-1]["drone_1"])


def test_estimate_slices_equal_pipeline_outputs(closing):
    """The appended est_* slices are what an EstimationPipeline run on the bare env's observations
    (a twin env, same seed and actions) estimates, agent by agent."""
    cfg = PipelineConfig.paper()
    wrapped = EstimatesWrapper(coop_aerial_env.parallel_env("two_bar", noise="paper"), cfg)
    bare = coop_aerial_env.parallel_env("two_bar", noise="paper")
    closing(wrapped), closing(bare)
    pipe = EstimationPipeline(bare, cfg)
    ow, _ = wrapped.reset(seed=7)
    ob, _ = bare.reset(seed=7)
    pipe.reset(ob)
    sl = wrapped.obs_slices
    for a in ow:  # nothing estimated at reset: zeros, flags 0
        assert np.all(ow[a][sl["est_mass"].start:] == 0.0)
    rng = np.random.default_rng(8)
    seen_valid = set()
    for k, act in enumerate(_tracker_actions(bare, rng, N_STEPS)):
        ow, *_ , infos = wrapped.step(act)
        ob, *_ = bare.step(act)
        est = pipe.update(ob)
        for i, a in enumerate(bare.possible_agents):
            o, e = ow[a], est.agents[i]
            j = 1 - i
            assert np.array_equal(o[:sl["est_mass"].start], ob[a])
            assert o[sl["est_mass"]][0] == np.nan_to_num(e.mass)
            assert np.array_equal(o[sl["est_com"]], np.nan_to_num(e.com))
            assert o[sl["est_share"]][0] == np.nan_to_num(e.shares[i])
            assert np.array_equal(o[sl["est_centroid"]], np.nan_to_num(e.centroid))
            assert np.array_equal(o[sl["est_rho"]], np.nan_to_num(e.rho[j]))
            assert o[sl["est_heading"]][0] == np.nan_to_num(e.heading[j])
            flags = o[sl["est_valid"]]
            assert list(flags) == [float(e.valid[q]) for q in ("mass", "com", "shares", "rho", "heading")]
            seen_valid |= {q for q, f in zip(("mass", "com", "shares", "rho", "heading"), flags) if f}
            assert infos[a]["estimates"] is not None
    assert seen_valid  # some estimate became valid within 1.25 s (the flags are not stuck at 0)


def test_privileged_slices_equal_ground_truth(closing):
    env = PrivilegedTruthWrapper(coop_aerial_env.parallel_env("two_bar", noise="paper"))
    closing(env)
    env.reset(seed=2)
    sl = env.obs_slices
    rng = np.random.default_rng(3)
    for act in _tracker_actions(env, rng, 120, jitter=0.0):
        obs, _, _, _, infos = env.step(act)
    truth = infos["drone_0"]["ground_truth"]
    shares = []
    for i, a in enumerate(env.possible_agents):
        o = obs[a]
        j = 1 - i
        assert o[sl["true_mass"]][0] == 0.5                      # two_bar's payload
        assert np.allclose(o[sl["true_com"]], [0.0, -0.2])
        assert np.allclose(o[sl["true_rho"]], truth.rho[i, j])
        assert np.isclose(np.linalg.norm(o[sl["true_rho"]]), 0.8, atol=2e-3)  # the bar's grasp distance
        assert o[sl["true_heading"]][0] == truth.heading[i, j]
        assert np.allclose(o[sl["true_centroid"]], truth.rho[i].mean(axis=0))
        assert np.all(o[sl["true_valid"]] == 1.0)
        assert o[sl["true_share"]][0] == truth.force_share[i]
        shares.append(o[sl["true_share"]][0])
    assert np.allclose(obs["drone_0"][sl["true_centroid"]], truth.centroid)
    assert np.isclose(sum(shares), 1.0)
    # in a hover the grasps carry the payload's weight: the appended true mass is the one simulated
    lift = float(np.sum(truth.grasp_wrench[:, 2]))
    assert np.isclose(lift, obs["drone_0"][sl["true_mass"]][0] * 9.81, rtol=0.05)


def test_residual_adds_scaled_action_to_base(closing):
    """The applied input (the next observation's tau_applied, thrust mode: base z force = sum of the
    four rotor thrusts) is that of clip(a_base + scale * a_agent)."""
    env = ResidualActionWrapper(coop_aerial_env.parallel_env("two_bar", noise="none"), base="tracker", scale=0.25)
    closing(env)
    obs, infos = env.reset(seed=0)
    veh = env.unwrapped.vehicle
    rng = np.random.default_rng(0)
    for _ in range(20):
        base = {a: infos_a["base_action"] for a, infos_a in infos.items()} if "base_action" in infos["drone_0"] \
            else dict(env.base_policy.act({}))
        agent = {a: rng.uniform(-1, 1, 6).astype(np.float32) for a in env.agents}
        obs, _, _, _, infos_next = env.step(agent)
        for a in env.possible_agents:
            applied = np.clip(base[a] + 0.25 * agent[a], -1, 1)
            thrust = float(np.sum((applied[:4] + 1) / 2 * veh.max_thrust))
            tau = obs[a][env.unwrapped.obs_slices["tau_applied"]]
            assert np.isclose(tau[2], thrust, rtol=1e-5)
            assert np.allclose(tau[6:8], applied[4:6] * veh.max_joint_torque, rtol=1e-5)
        infos = infos_next


def test_residual_unknown_base_is_refused(closing):
    env = coop_aerial_env.parallel_env("two_bar")
    closing(env)
    with pytest.raises(ValueError, match="no_such_policy"):
        ResidualActionWrapper(env, base="no_such_policy")
    with pytest.raises(ValueError, match="scale"):
        ResidualActionWrapper(env, base="tracker", scale=0.0)


def test_gym_view_of_wrapped_env(closing):
    from gymnasium.utils.env_checker import check_env

    env = TeamGymEnv(EnvSpec(scenario="two_bar", observation="estimates").make())
    closing(env)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (2 * (47 + 16 + 2),) and info["present"].all()


def test_spec_pickles_and_builds_in_another_process():
    """Subprocess vector envs pickle the EnvSpec; a child builds the wrapped env and steps it."""
    import multiprocessing as mp

    spec = EnvSpec(scenario="two_bar", observation="estimates", residual=True, residual_base="tracker")
    spec2 = pickle.loads(pickle.dumps(spec))
    assert spec2 == spec and EnvSpec.from_dict(spec.to_dict()) == spec
    ctx = mp.get_context("forkserver")
    with ctx.Pool(1) as pool:
        shape, finite = pool.apply(_child_run, (spec2,))
    assert shape == (47 + 16 + 2,) and finite


def _child_run(spec):
    env = spec.make()
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step({a: np.zeros(6, np.float32) for a in env.agents})
    env.close()
    return obs["drone_0"].shape, bool(np.all(np.isfinite(obs["drone_0"])))


def test_estimates_over_residual_share_the_policy_pipeline():
    """EstimatesWrapper over a ResidualActionWrapper whose baseline runs the same main pipeline reads
    the policy's estimates (no second pipeline) and sees exactly what a second pipeline would."""
    import coop_aerial_env as ca
    from coop_aerial_env.wrappers import EstimatesWrapper, ResidualActionWrapper

    def chain(share):
        env = EstimatesWrapper(ResidualActionWrapper(ca.parallel_env("two_bar", noise="paper"), base="paper"),
                               "paper")
        if not share:
            env._shared_policy = lambda: None
        return env

    a, b = chain(True), chain(False)
    try:
        oa, _ = a.reset(seed=3)
        ob, _ = b.reset(seed=3)
        assert a._shared_policy() is not None and a.pipeline is None and b.pipeline is not None
        rng = np.random.default_rng(0)
        valid_seen = False
        for _ in range(150):
            act = {n: rng.uniform(-1, 1, 6).astype(np.float32) for n in a.possible_agents}
            oa, *_ = a.step(act)
            ob, *_ = b.step(act)
            for n in oa:
                assert np.array_equal(oa[n], ob[n])
            valid_seen |= bool(oa["drone_0"][a.obs_slices["est_valid"]].any())
            if not a.agents:
                break
        assert valid_seen
    finally:
        a.close()
        b.close()


def test_spec_uncertainty_reaches_both_routes_and_the_train_command(closing):
    """EnvSpec(uncertainty=True) (issue 17 item 6 for learners): the ParallelEnv chain and the batched
    env both append the estimates' standard errors and converged flags after the est_* slices, the
    same width; the spec round-trips its JSON; without an estimates observation it is refused naming
    the observation; `coop-aerial train --uncertainty` sets it."""
    from agents.train import build_parser, check_args
    from coop_aerial_env.wrappers.estimates import uncertainty_layout

    plain = EnvSpec(scenario="two_bar", observation="estimates").make()
    unc = EnvSpec(scenario="two_bar", observation="estimates", uncertainty=True).make()
    vec = EnvSpec(scenario="two_bar", observation="estimates", uncertainty=True, num_envs=2).make()
    for e in (plain, unc, vec):
        closing(e)
    extra = sum(w for _, w in uncertainty_layout("est", 2))  # two_bar: N = 2 slots
    d0, d1 = plain.observation_space("drone_0").shape[0], unc.observation_space("drone_0").shape[0]
    assert d1 - d0 == extra > 0
    o1, _ = unc.reset(seed=3)
    assert o1["drone_0"].shape == (d1,) and np.all(np.isfinite(o1["drone_0"]))
    x, _ = vec.reset(seed=3)
    assert x.shape == (2, 2, d1)  # K teams, N agents, the same slices as the ParallelEnv chain
    spec = EnvSpec(observation="estimates", uncertainty=True)
    assert EnvSpec.from_dict(spec.to_dict()) == spec and EnvSpec.from_dict(EnvSpec().to_dict()).uncertainty is False
    with pytest.raises(ValueError, match="'privileged'"):
        EnvSpec(observation="privileged", uncertainty=True)
    args = build_parser().parse_args(["--wrapper", "estimates", "--uncertainty", "--out", "x"])
    assert check_args(args).uncertainty is True
