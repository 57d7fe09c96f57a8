"""The scripted baseline over a batch axis (issue 16): `BatchBaselinePolicy` for K teams x N agents.

- Each batched stage (model terms and eq. 34, thrust cascade with allocation, IK, the planner at
  per-team times, the frame relation, the reference smoother) on B recorded rows equals B
  single-agent (`batch=None`) instances fed the same rows, within 1e-12 relative.
- A vector env of K = 3 teams flown by `BatchBaselinePolicy`, one team reset midway, acts per team
  as `BaselinePolicy` on the single env with that team's seed.
- The estimates are bounded per row as the single-agent controller bounded them.
- `BaselinePolicy` (now the K = 1 view) acts as the code before issue 16 (f625ea5, read from git).
"""

from __future__ import annotations

import copy
import dataclasses
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import coop_aerial_env
from baselines.batch_policy import BatchBaselinePolicy
from baselines.inverse_kinematics import ArmInverseKinematics
from baselines.planner import FrameEstimator, OdometryFrame, PayloadPlanner, ReferenceSmoother
from baselines.policy import BaselinePolicy
from baselines.sliding_mode import PayloadModel, SlidingModeController, ThrustCascade

K, STEPS, RESET_AT, RESET_TEAM, SEED = 3, 150, 75, 1, 10
REL = 1e-12
BEFORE = "f625ea5"  # the last commit before issue 16's batched baseline
REPO = Path(__file__).resolve().parents[1]


def _rel(got, want) -> float:
    """max |got - want| over the largest magnitude of want (1 if want is all zero)."""
    got, want = np.asarray(got, float), np.asarray(want, float)
    assert got.shape == want.shape, (got.shape, want.shape)
    scale = float(np.max(np.abs(want), initial=0.0)) or 1.0
    return float(np.max(np.abs(got - want), initial=0.0)) / scale


def _row(obj, b: int):
    """Row b of a dataclass of batched arrays (scalars of 0-d rows as floats)."""
    return type(obj)(**{f.name: getattr(obj, f.name)[b] for f in dataclasses.fields(obj)})


class _Recorder:
    """Stands in for one of the policy's stages: logs each call (name, method, copied arguments),
    then delegates."""

    def __init__(self, target, log: list, name: str):
        self._target, self._log, self._name = target, log, name

    def __getattr__(self, attr):
        value = getattr(self._target, attr)
        if not callable(value):
            return value

        def call(*args, **kw):
            self._log.append((self._name, attr, copy.deepcopy(args), copy.deepcopy(kw)))
            return value(*args, **kw)
        return call

    def __call__(self, *args, **kw):
        self._log.append((self._name, "__call__", copy.deepcopy(args), copy.deepcopy(kw)))
        return self._target(*args, **kw)


@pytest.fixture(scope="module")
def flight():
    """K teams of two_bar (paper noise, thrust) flown by BatchBaselinePolicy("nominal") for STEPS
    steps, team RESET_TEAM reset at step RESET_AT: (policy, actions (STEPS, K, N, 6), stage log)."""
    venv = coop_aerial_env.vector_env("two_bar", num_envs=K, noise="paper", action_mode="thrust")
    policy = BatchBaselinePolicy(venv, "nominal")
    log: list = []
    for name in ("ctl", "cascade", "ik", "frame", "planner", "smoother"):
        setattr(policy, name, _Recorder(getattr(policy, name), log, name))
    obs, _ = venv.reset(seed=SEED)
    policy.reset()
    actions = []
    for t in range(STEPS):
        if t == RESET_AT:
            mask = np.arange(K) == RESET_TEAM
            obs, _ = venv.reset(options={"reset_mask": mask})
            policy.reset(mask)
        actions.append(policy.act(obs))
        obs, _, term, trunc, _ = venv.step(actions[-1])
        assert not term.any() and not trunc.any()
    venv.close()
    return policy, np.array(actions), log


def _calls(log, name: str, method: str) -> list:
    return [(args, kw) for n, m, args, kw in log if n == name and m == method]


# ------------------------------------------------------------------ (1) batched = batch 1 per row
def test_model_terms_eq_34_and_cascade_equal_batch_one_per_row(flight):
    policy, _, log = flight
    B, veh, urdf = policy.rows, policy.vehicle, policy.vehicle.urdf_path
    ctl, ctl1 = SlidingModeController(urdf, batch=B), SlidingModeController(urdf)
    cascade, cascade1 = ThrustCascade(ctl, veh), ThrustCascade(ctl1, veh)
    commands = _calls(log, "cascade", "command")
    terms_calls = _calls(log, "ctl", "model_terms")
    assert len(commands) == len(terms_calls) == STEPS
    rng = np.random.default_rng(1)
    worst = 0.0
    for step, ((q, v, payload, kin), _), ((_, _, _, target, yaw, roll, _), _) in zip(
            range(STEPS), terms_calls, commands):
        if step % 3:  # every third step (the rows change little between steps)
            continue
        if step % 2:  # the flown prior is uniform: also rows with their own mass (one without), shares, COM
            shares = rng.random((B, policy.n))
            mass = rng.uniform(0.2, 1.0, B) * (np.arange(B) != step % B)
            payload = PayloadModel.point_masses(mass, payload.r + rng.normal(0, 0.05, payload.r.shape),
                                                shares / shares.sum(axis=1, keepdims=True), payload.index)
        terms = ctl.model_terms(q, v, payload, kin)
        tau = ctl.generalized_force(terms, q, v, target)
        out = cascade.command(terms, q, v, target, yaw, roll)
        for b in range(B):
            t1 = ctl1.model_terms(q[b], v[b], _row(payload, b))
            for f in ("D", "C", "G", "delta", "R"):
                worst = max(worst, _rel(getattr(terms, f)[b], getattr(t1, f)))
            tgt = _row(target, b)
            worst = max(worst, _rel(tau[b], ctl1.generalized_force(t1, q[b], v[b], tgt)))
            o1 = cascade1.command(t1, q[b], v[b], tgt, yaw[b], roll[b])
            for f in ("rotors", "joint_torques", "tau_desired", "desired_rotation"):
                worst = max(worst, _rel(getattr(out, f)[b], getattr(o1, f)))
            assert bool(out.saturated[b]) == o1.saturated
    assert worst <= REL, worst


def test_ik_equals_batch_one_per_row(flight):
    policy, _, log = flight
    B = policy.rows
    ik = ArmInverseKinematics(policy.vehicle.urdf_path, policy.vehicle.arm_nominal, batch=B)
    ik1 = ArmInverseKinematics(policy.vehicle.urdf_path, policy.vehicle.arm_nominal)
    rng = np.random.default_rng(0)
    worst = 0.0
    for args, kw in _calls(log, "ik", "solve")[::2]:
        # the recorded plans, with a random base attitude and pitch rate on top (the policy plans level)
        kw = dict(kw, roll=rng.normal(0, 0.1, B), pitch=rng.normal(0, 0.1, B), pitch_rate=rng.normal(0, 0.5, B))
        st = ik.solve(*args, **kw)
        for b in range(B):
            st1 = ik1.solve(*(a[b] for a in args), **{k: x[b] for k, x in kw.items()})
            worst = max(worst, _rel(st.q[b], st1.q), _rel(st.qdot[b], st1.qdot), _rel(st.qddot[b], st1.qddot))
    assert worst <= REL, worst


def test_stateful_stages_equal_batch_one_per_row(flight):
    """Planner (K teams at their own times), frame relation and reference smoother replayed on the
    recorded calls, resets included, against K or B single instances."""
    policy, _, log = flight
    from coop_aerial_env.sim.scenario import load_scenario

    B, dt, scenario = policy.rows, policy.dt, load_scenario("two_bar")
    leader = policy.agent_index == 0
    batched = {"planner": PayloadPlanner(scenario, batch=K), "frame": FrameEstimator(dt, is_leader=leader, batch=B),
               "smoother": ReferenceSmoother(dt, 2.0, batch=B)}
    single = {"planner": [PayloadPlanner(scenario) for _ in range(K)],
              "frame": [FrameEstimator(dt, is_leader=bool(x)) for x in leader],
              "smoother": [ReferenceSmoother(dt, 2.0) for _ in range(B)]}
    worst, counts = 0.0, dict.fromkeys(batched, 0)
    for name, method, args, kw in log:
        if name not in batched:
            continue
        if method == "reset":
            (mask,) = args
            batched[name].reset(mask)
            for one in np.array(single[name], dtype=object)[mask]:
                one.reset()
            continue
        counts[name] += 1
        (x,) = args
        if name == "planner":
            ref, alpha = batched[name].at(x)
            for k, one in enumerate(single[name]):
                ref1, alpha1 = one.at(float(x[k]))
                for f in ("position", "rotation", "linear_velocity", "angular_velocity", "linear_acceleration"):
                    worst = max(worst, _rel(getattr(ref, f)[k], getattr(ref1, f)))
                worst = max(worst, _rel(alpha[k], alpha1))
                assert ref.phase[k] == ref1.phase
        elif name == "frame":
            got = batched[name].update(x)
            for b, one in enumerate(single[name]):
                f1 = one.update(OdometryFrame(x.translation[b], float(x.yaw[b])))
                worst = max(worst, _rel(got.translation[b], f1.translation), _rel(got.yaw[b], f1.yaw))
        else:
            got = batched[name](x)
            for b, one in enumerate(single[name]):
                t1 = one(_row(x, b))
                for f in ("position", "velocity", "acceleration", "yaw", "yaw_rate", "yaw_acceleration"):
                    worst = max(worst, _rel(getattr(got, f)[b], getattr(t1, f)))
    assert counts == dict.fromkeys(batched, STEPS)
    assert worst <= REL, worst


def test_planner_reference_is_the_mission_at_every_time():
    """PayloadPlanner.reference (Mission.at over a batch of times) equals sim/mission.py's Mission.at
    time by time, in both phases, with a tilt swing, within 1e-12 relative."""
    from coop_aerial_env.sim.mission import Mission
    from coop_aerial_env.sim.scenario import load_scenario

    worst = 0.0
    for scenario in (load_scenario("three_triangle").with_mission(pe_tilt_amplitude=0.17), load_scenario("two_bar")):
        mission, planner = Mission(scenario), PayloadPlanner(scenario, batch=5)
        m = scenario.mission
        t = np.concatenate([np.linspace(0.0, m.pe_duration + 30.0, 397), [m.pe_duration, m.pe_duration - 1e-9]])
        ref = planner.reference(t)
        for j, tj in enumerate(t):
            one = mission.at(float(tj))
            for f in ("position", "rotation", "linear_velocity", "angular_velocity", "linear_acceleration"):
                worst = max(worst, _rel(getattr(ref, f)[j], getattr(one, f)))
            assert ref.phase[j] == one.phase
    assert worst <= REL, worst


# ------------------------------------------------------------------ (2) the vector env = single envs
def test_vector_env_teams_fly_as_single_envs_with_their_seeds(flight):
    """Team k (seed SEED + k in the vector env) acts as BaselinePolicy on parallel_env reset with
    SEED + k, team RESET_TEAM reset midway in both (env.reset() without a seed continues the team's
    generator, as the vector env's masked reset)."""
    _, actions, _ = flight
    worst = 0.0
    for k in range(K):
        env = coop_aerial_env.parallel_env("two_bar", noise="paper", action_mode="thrust")
        policy = BaselinePolicy(env, "nominal")
        obs, _ = env.reset(seed=SEED + k)
        policy.reset()
        for t in range(STEPS):
            if t == RESET_AT and k == RESET_TEAM:
                obs, _ = env.reset()
                policy.reset()
            acts = policy.act(obs)
            single = np.stack([acts[a] for a in env.possible_agents])
            worst = max(worst, _rel(single, actions[t, k]))
            obs, *_ = env.step(acts)
        env.close()
    assert worst <= 1e-9, worst


def test_next_step_autoreset_as_documented():
    """The module docstring's loop (reset the teams that ended on the step after their last one) with
    the vector env's next_step autoreset: every team's episodes act as BaselinePolicy on the single
    env, reset there after each episode (the vector env's action on a last observation is ignored)."""
    k, steps, cycles = 2, 110, 50
    venv = coop_aerial_env.vector_env("two_bar", num_envs=k, noise="paper", max_cycles=cycles)
    policy = BatchBaselinePolicy(venv, "nominal")
    obs, _ = venv.reset(seed=SEED)
    policy.reset()
    ended, actions, last = np.zeros(k, dtype=bool), [], []
    for _ in range(steps):
        actions.append(policy.act(obs))
        last.append(ended.copy())  # this action is ignored: the team is being reset
        obs, _, terms, truncs, _ = venv.step(actions[-1])
        if ended.any():
            policy.reset(ended)
        ended = terms[:, 0] | truncs[:, 0]
    venv.close()
    assert np.array(last).sum() == 2 * k  # two episode ends per team
    worst = 0.0
    for team in range(k):
        env = coop_aerial_env.parallel_env("two_bar", noise="paper", max_cycles=cycles)
        single = BaselinePolicy(env, "nominal")
        obs, _ = env.reset(seed=SEED + team)
        single.reset()
        for t in range(steps):
            if last[t][team]:
                obs, _ = env.reset()
                single.reset()
                continue
            acts = single.act(obs)
            worst = max(worst, _rel(np.stack([acts[a] for a in env.possible_agents]), actions[t][team]))
            obs, *_ = env.step(acts)
        env.close()
    assert worst <= 1e-9, worst


# ------------------------------------------------------------------ estimates, bounded per row
def _bounded_one_agent(est, i, prior_mass, radius, mass_limit, n):
    """The single-agent controller's bounds before issue 16 (AgentController._payload), one agent."""
    mass, com, shares = prior_mass, np.zeros(2), np.full(n, 1.0 / n)
    if est["valid"]["mass"][i] and np.isfinite(est["mass"][i]):
        mass = float(np.clip(est["mass"][i], 0.0, mass_limit))
    c = est["com"][i]
    if est["valid"]["com"][i] and np.all(np.isfinite(c)):
        norm = np.linalg.norm(c)
        com = c * (radius / norm) if norm > radius else c
    s = est["shares"][i]
    if est["valid"]["shares"][i] and np.all(np.isfinite(s)):
        s = np.clip(s, 0.0, 1.0)
        if s.sum() > 1e-6:
            shares = s / s.sum()
    return mass, com, shares


def test_estimates_are_bounded_per_row_as_the_single_agent_controller():
    env = types.SimpleNamespace(**{k: getattr(coop_aerial_env.parallel_env("three_triangle", noise="none"), k)
                                   for k in ("possible_agents", "dt", "grasp_points", "vehicle", "action_mode",
                                             "obs_slices", "scenario", "noise")})
    kt, n = 4, len(env.possible_agents)
    policy = BatchBaselinePolicy(env, "nominal", n_teams=kt)
    rng = np.random.default_rng(3)
    est = {"mass": rng.normal(0.5, 2.0, (kt, n)), "com": rng.normal(0, 0.6, (kt, n, 2)),
           "shares": rng.normal(0.3, 0.4, (kt, n, n)),
           "valid": {q: rng.random((kt, n)) < 0.7 for q in ("mass", "com", "shares")}}
    est["mass"][0, 1] = np.nan
    est["com"][1, 0, 1] = np.inf
    est["shares"][2, 2] = -1.0  # all clipped to 0: the prior
    est["shares"][3, 0, 1] = np.nan
    started = np.ones(kt * n, dtype=bool)
    started[-n:] = False  # a team on its first step after reset: the prior
    mass, com, shares = policy._payload(types.SimpleNamespace(**est), started)
    for b in range(kt * n):
        k, i = divmod(b, n)
        team = {"mass": est["mass"][k], "com": est["com"][k], "shares": est["shares"][k],
                "valid": {q: v[k] & started[b] for q, v in est["valid"].items()}}
        m1, c1, s1 = _bounded_one_agent(team, i, policy.prior.mass, policy.radius[b], policy.mass_limit, n)
        assert mass[b] == pytest.approx(m1, rel=1e-15, abs=0) and _rel(com[b], c1) <= REL and _rel(shares[b], s1) <= REL


# ------------------------------------------------------------------ (3) the K = 1 view = the code before
def _load_before():
    """baselines/{state_filter, inverse_kinematics, planner, sliding_mode, policy}.py at BEFORE, as
    the package `baselines_before` (imports renamed); skips without git or that commit."""
    pkg = types.ModuleType("baselines_before")
    pkg.__path__ = []
    modules = {}
    for name in ("state_filter", "inverse_kinematics", "planner", "sliding_mode", "policy"):
        res = subprocess.run(["git", "-C", str(REPO), "show", f"{BEFORE}:baselines/{name}.py"], capture_output=True,
                             text=True)
        if res.returncode != 0:
            pytest.skip(f"the code before issue 16 ({BEFORE}) is not readable from git here")
        modules[name] = res.stdout.replace("from baselines.", "from baselines_before.")
    saved = {k: v for k, v in sys.modules.items() if k.startswith("baselines_before")}
    sys.modules["baselines_before"] = pkg
    try:
        for name, src in modules.items():
            mod = types.ModuleType(f"baselines_before.{name}")
            sys.modules[mod.__name__] = mod
            exec(compile(src, f"<{BEFORE}:baselines/{name}.py>", "exec"), mod.__dict__)
        return sys.modules["baselines_before.policy"]
    finally:
        for k in [k for k in sys.modules if k.startswith("baselines_before")]:
            del sys.modules[k]
        sys.modules.update(saved)


@pytest.mark.parametrize("action_mode,variant,kinematics,steps", [
    ("thrust", "nominal", None, 120), ("wrench", "nominal", None, 120),
    pytest.param("thrust", "paper", "estimated", 270, marks=pytest.mark.slow)])
def test_baseline_policy_acts_as_before_issue_16(action_mode, variant, kinematics, steps, data_dir):
    """The same observations (a seeded paper-noise episode of the short three_triangle mission; for
    `paper` 2.25 s: the PE swing and the start of the transport - shares valid from step 121, rho
    and heading from 153, mass and COM from 241) give the same actions within 1e-6 (measured:
    equal, float32)."""
    before = _load_before()
    env = coop_aerial_env.parallel_env(str(data_dir / "baseline_three_triangle_short.toml"), noise="paper",
                                       action_mode=action_mode)
    new = BaselinePolicy(env, variant, kinematics=kinematics)
    old = before.BaselinePolicy(env, variant, kinematics=kinematics)
    obs, _ = env.reset(seed=3)
    new.reset()
    old.reset()
    worst, valid = 0.0, 0
    for _ in range(steps):
        a, b = new.act(obs), old.act(obs)
        worst = max(worst, max(float(np.max(np.abs(a[n].astype(float) - b[n]))) for n in env.possible_agents))
        assert np.array_equal(new.stats["saturated"], old.stats["saturated"])
        if new.estimates is not None:
            valid += sum(e.valid.get("mass", False) and e.valid.get("rho", False) for e in new.estimates.agents)
        obs, _, term, trunc, _ = env.step(a)
        assert not any(term.values()) and not any(trunc.values())
    env.close()
    assert worst <= 1e-6, worst
    if variant != "nominal":
        assert valid > 0, "the estimates never became valid: the test did not exercise them"


def test_own_estimators_per_team_act_as_baseline_policy(data_dir):
    """BatchBaselinePolicy("paper") runs its BatchEstimationPipeline (a team restarted with it) and acts
    per team as BaselinePolicy("paper") on the single env with that team's seed; the estimates
    (shares valid from step ~121) reach the controller."""
    scenario, k, steps, reset_at = str(data_dir / "baseline_three_triangle_short.toml"), 2, 140, 30
    venv = coop_aerial_env.vector_env(scenario, num_envs=k, noise="paper")
    policy = BatchBaselinePolicy(venv, "paper")
    obs, _ = venv.reset(seed=SEED)
    policy.reset()
    actions, valid = [], 0
    for t in range(steps):
        if t == reset_at:
            obs, _ = venv.reset(options={"reset_mask": np.array([False, True])})
            policy.reset(np.array([False, True]))
        actions.append(policy.act(obs))
        if policy.estimates is not None:
            valid += int(policy.estimates.valid.get("shares", np.zeros(1, bool)).sum())
        obs, *_ = venv.step(actions[-1])
    venv.close()
    assert valid > 0
    worst = 0.0
    for team in range(k):
        env = coop_aerial_env.parallel_env(scenario, noise="paper")
        single = BaselinePolicy(env, "paper")
        obs, _ = env.reset(seed=SEED + team)
        single.reset()
        for t in range(steps):
            if t == reset_at and team == 1:
                obs, _ = env.reset()
                single.reset()
            acts = single.act(obs)
            worst = max(worst, _rel(np.stack([acts[a] for a in env.possible_agents]), actions[t][team]))
            obs, *_ = env.step(acts)
        env.close()
    assert worst <= 1e-9, worst
