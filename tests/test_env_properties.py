"""Property-based invariants of the transport env (issue 14, "Invariants, property-based").

Hypothesis draws a valid scenario (N = 2-8 grasp points on a jittered polygon, built through
`scenario_from_dict` from the TOML layout of `sim/scenario.py`), the env's settings (noise
"none" / "paper" / a float scale, frames "local" / "shared", grasp "constraint" / "tree", action
mode "thrust" / "wrench", an optional `max_cycles` cap) and an action sequence (10-30 steps, from
near-hover to well outside [-1, 1], so that some episodes crash and some are truncated). Checked
on every step: every observation finite and inside its observation space, rewards finite,
`agents` consistent with terminations and truncations (the dicts hold exactly the agents that
acted; all agents end together; `agents` is empty after any termination or truncation, and a
truncation happens exactly at `max_cycles`); and bitwise determinism: a second env built with the
same arguments, reset with the same seed and given the same actions returns byte-identical
observations, rewards, terminations and truncations.

Kept to about a minute: few examples, short episodes, every env closed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import coop_aerial_env
from coop_aerial_env.sim.scenario import (ARM_REACH, MAX_AGENTS, MIN_AGENTS, VEHICLE_CLEARANCE, PayloadSpec,
                                          Scenario, scenario_from_dict)

JITTER = 0.25  # of the polygon's half-sector pi / N


def _min_radius(n: int) -> float:
    """Smallest circumradius (m) at which neighbouring vehicles keep VEHICLE_CLEARANCE + 5 cm when
    each grasp point's angle is jittered by up to JITTER of the half-sector."""
    half_gap = (1.0 - JITTER) * math.pi / n
    return max(0.3, (VEHICLE_CLEARANCE + 0.05) / (2.0 * math.sin(half_gap)) - ARM_REACH)


@st.composite
def scenarios(draw) -> Scenario:
    n = draw(st.integers(MIN_AGENTS, MAX_AGENTS))
    radius = _min_radius(n) + draw(st.floats(0.0, 0.2))
    rotation = draw(st.floats(-math.pi, math.pi))
    jitter = draw(st.lists(st.floats(-JITTER, JITTER), min_size=n, max_size=n))
    ang = rotation + 2 * math.pi * np.arange(n) / n + np.asarray(jitter) * math.pi / n
    pts = np.column_stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)])
    pts[:, :2] -= pts[:, :2].mean(axis=0)
    corners = PayloadSpec(grasp_points=pts, mass=1.0, com=np.zeros(3)).footprint()
    toward = corners[draw(st.integers(0, len(corners) - 1))]
    frac = draw(st.floats(0.0, 0.6))
    raw = {
        "name": f"prop_{n}",
        "payload": {"grasp_points": pts.tolist(), "mass": draw(st.floats(0.1, 1.5)),
                    "com": [frac * toward[0], frac * toward[1], 0.0]},
        "mission": {"start": [0.0, 0.6, 0.8], "goal": [1.2, 1.6, 0.8],
                    "pe_duration": draw(st.sampled_from([0.0, 5.0])),
                    "pe_tilt_amplitude": draw(st.sampled_from([0.0, 0.15]))},
    }
    return scenario_from_dict(raw, source="<hypothesis>")


settings_kw = dict(max_examples=50, deadline=None, derandomize=True, print_blob=True,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def _same_step(a, b) -> None:
    """Two step (or reset) outputs bitwise equal: observations, rewards, terminations, truncations."""
    assert list(a[0]) == list(b[0])
    for agent in a[0]:
        assert a[0][agent].tobytes() == b[0][agent].tobytes(), f"{agent}: observations differ"
    if len(a) == 5:
        for k in (1, 2, 3):
            assert list(a[k]) == list(b[k])
        assert np.array(list(a[1].values())).tobytes() == np.array(list(b[1].values())).tobytes(), "rewards differ"
        assert a[2] == b[2] and a[3] == b[3]


def _check_observations(env, obs: dict, agents: list, k: int) -> None:
    for a in agents:
        space = env.observation_space(a)
        assert np.all(np.isfinite(obs[a])) and space.contains(obs[a]), (k, a, obs[a])


@settings(**settings_kw)
@given(scenario=scenarios(),
       noise=st.one_of(st.sampled_from(["none", "paper"]), st.floats(0.0, 2.0)),
       frames=st.sampled_from(["local", "shared"]),
       grasp=st.sampled_from(["constraint", "tree"]),
       action_mode=st.sampled_from(["thrust", "wrench"]),
       max_cycles=st.one_of(st.none(), st.integers(5, 25)),
       steps=st.integers(10, 30),
       amplitude=st.sampled_from([0.05, 0.3, 1.5, "saturated"]),
       seed=st.integers(0, 2**31 - 1))
def test_env_invariants(scenario, noise, frames, grasp, action_mode, max_cycles, steps, amplitude, seed):
    for name, value in (("N", scenario.n_agents), ("grasp", grasp), ("mode", action_mode), ("frames", frames),
                        ("noise", type(noise).__name__ if isinstance(noise, float) else noise)):
        event(f"{name}={value}")
    kwargs = dict(scenario=scenario, noise=noise, frames=frames, grasp=grasp, action_mode=action_mode,
                  max_cycles=max_cycles)
    envs = []
    try:
        for _ in range(2):
            envs.append(coop_aerial_env.parallel_env(**kwargs))
        env, twin = envs
        agents = list(env.possible_agents)
        assert len(agents) == scenario.n_agents
        out = env.reset(seed=seed)
        _same_step(out, twin.reset(seed=seed))
        assert env.agents == agents
        rng = np.random.default_rng(seed)
        act_dim = env.action_space(agents[0]).shape[0]
        bias = np.sign(rng.standard_normal((len(agents), act_dim))).astype(np.float32)
        ended_at = None
        _check_observations(env, out[0], agents, 0)
        for k in range(1, steps + 1):
            if not env.agents:
                break
            if amplitude == "saturated":  # one constant corner of the action box per agent: crashes fast
                actions = {a: bias[i] for i, a in enumerate(env.agents)}
            else:
                actions = {a: (amplitude * rng.standard_normal(act_dim)).astype(np.float32) for a in env.agents}
            out = env.step(actions)
            _same_step(out, twin.step(actions))
            obs, rewards, terms, truncs, infos = out
            for d in out:
                assert list(d) == agents, f"step {k}: keys {list(d)} != agents {agents}"
            _check_observations(env, obs, agents, k)
            assert all(np.isfinite(r) for r in rewards.values()), rewards
            assert len(set(terms.values())) == 1 and len(set(truncs.values())) == 1, (terms, truncs)
            terminated, truncated = terms[agents[0]], truncs[agents[0]]
            assert not (terminated and truncated)
            crashes = {infos[a].get("crash") for a in agents}
            assert len(crashes) == 1 and ((None in crashes) != terminated), (terminated, crashes)
            if max_cycles is not None and not terminated:
                assert truncated == (k >= max_cycles), (k, max_cycles)
            if terminated or truncated:
                assert env.agents == [] and twin.agents == []
                ended_at = k
                event("truncated" if truncated else f"crash={infos[agents[0]]['crash']}")
            else:
                assert env.agents == agents
        if ended_at is not None:
            with pytest.raises(RuntimeError):
                env.step({a: np.zeros(act_dim, np.float32) for a in agents})
    finally:
        for e in envs:
            e.close()
