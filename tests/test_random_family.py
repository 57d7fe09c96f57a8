"""The randomised-payload family: reproducible draws within the configured ranges, fixed padded
shapes, the PettingZoo API, the inner env rebuilt only for a new payload, and the simulated payload
being the drawn one (its weight carried by the grasps in a hover)."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.envs.random_family import RandomPayloadConfig, draw_payload, make_random_env
from coop_aerial_env.sim.scenario import inside_polygon
from coop_aerial_env.wrappers import EstimatesWrapper, PrivilegedTruthWrapper


@pytest.fixture
def family():
    made = []

    def _make(**kw):
        env = make_random_env(**kw)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


def test_draws_reproducible_and_within_ranges():
    cfg = RandomPayloadConfig()
    sizes = set()
    for seed in range(40):
        a = draw_payload(np.random.default_rng(seed), cfg).payload
        b = draw_payload(np.random.default_rng(seed), cfg).payload
        assert np.array_equal(a.grasp_points, b.grasp_points) and a.mass == b.mass and np.array_equal(a.com, b.com)
        n = a.n_points
        sizes.add(n)
        assert n in cfg.team_sizes
        assert cfg.mass[0] <= a.mass <= cfg.mass[1]
        r = np.linalg.norm(a.grasp_points[:, :2], axis=1)
        assert np.all(np.abs(a.grasp_points.mean(axis=0)) < 1e-9)
        assert np.all(r > 0.6 * cfg.radius[0]) and np.all(r < 1.4 * cfg.radius[1])
        assert inside_polygon(a.com[:2], a.footprint()) and a.com[2] == 0.0
    assert sizes == {2, 3, 4}
    other = draw_payload(np.random.default_rng(1), cfg).payload
    assert draw_payload(np.random.default_rng(0), cfg).payload.mass != other.mass


def test_config_overrides_and_refusals():
    cfg = RandomPayloadConfig(team_sizes=(3,), mass=(0.4, 0.4), com_fraction=(0.0, 0.0))
    for seed in range(5):
        p = draw_payload(np.random.default_rng(seed), cfg).payload
        assert p.n_points == 3 and p.mass == 0.4 and np.all(p.com == 0.0)
    for bad in (dict(team_sizes=(1, 2)), dict(mass=(1.0, 0.5)), dict(radius=(0.01, 0.2)), dict(mass=(0.0, 1.0)),
                dict(com_fraction=(0.0, 1.0))):
        with pytest.raises(ValueError, match=next(iter(bad))):
            RandomPayloadConfig(**bad)
    with pytest.raises(ValueError, match="no valid payload"):  # the team cannot lift 30 kg
        draw_payload(np.random.default_rng(0), RandomPayloadConfig(mass=(30.0, 30.0), max_tries=3))


def test_parallel_api(family):
    env = family(noise="paper")
    parallel_api_test(env, num_cycles=100)


def test_reset_reproducible_padded_and_rebuilt_only_on_change(family):
    a, b = family(noise="paper"), family(noise="paper")
    shapes = set()
    for seed in (5, 6, 7, 8):
        oa, ia = a.reset(seed=seed)
        ob, ib = b.reset(seed=seed)
        assert oa.keys() == ob.keys() and all(np.array_equal(oa[k], ob[k]) for k in oa)
        assert ia["drone_0"]["payload_draw"].mass == ib["drone_0"]["payload_draw"].mass
        n = a.n
        assert a.agents == [f"drone_{i}" for i in range(n)] and len(a.possible_agents) == 4
        sl = ia["drone_0"]["obs_slices"]
        core = a.core_observations()
        for i, ag in enumerate(a.agents):
            o = oa[ag]
            shapes.add(o.shape)
            others = o[sl["others"]]
            assert np.array_equal(others[:8 * (n - 1)], core[ag][a.core.obs_slices["others"]])
            assert np.all(others[8 * (n - 1):] == 0.0)
            assert list(o[sl["others_mask"]]) == [1.0] * (n - 1) + [0.0] * (4 - n)
            lay = o[sl["grasp_layout"]].reshape(4, 3)
            assert np.array_equal(lay[0], a.grasp_points[i])
            assert np.all(lay[n:] == 0.0)
        truth = ia["drone_0"]["ground_truth"]
        assert truth.payload_mass == ia["drone_0"]["payload_draw"].mass
    assert shapes == {(78,)}
    rebuilds = a.rebuilds
    a.reset(seed=8)  # same draw as the last reset: no rebuild
    assert a.rebuilds == rebuilds
    before = a.core.scenario.payload
    a.reset(seed=9)
    assert a.core.scenario.payload.mass != before.mass  # a new draw ...
    assert a.rebuilds == rebuilds + 1                    # ... rebuilds the inner env once


def test_hover_carries_the_drawn_payload(family):
    """The simulated payload is the drawn one: in a 1.5 s hover the grasps carry its weight."""
    env = PrivilegedTruthWrapper(family(noise="none", config=RandomPayloadConfig(team_sizes=(3,))))
    obs, infos = env.reset(seed=11)
    m = infos["drone_0"]["payload_draw"].mass
    tracker = TeamTracker(env.env.core, hold=True)
    for _ in range(180):
        obs, _, term, _, infos = env.step(tracker.act())
        assert not any(term.values())
    truth = infos["drone_0"]["ground_truth"]
    assert np.isclose(np.sum(truth.grasp_wrench[:, 2]), m * 9.81, rtol=0.05)
    sl = env.obs_slices
    assert obs["drone_2"][sl["true_mass"]][0] == m
    assert np.all(obs["drone_0"][sl["true_rho"]][6:] == 0.0)  # the absent 4th agent's slot


def test_estimates_over_the_family_follow_the_rebuilt_env(family):
    env = EstimatesWrapper(family(noise="paper"), "paper")
    dims = set()
    for seed in (0, 3):
        obs, _ = env.reset(seed=seed)
        assert env.pipeline.n == env.env.core.n
        for _ in range(3):
            obs, *_ = env.step({a: np.zeros(6, np.float32) for a in env.agents})
        dims |= {o.shape for o in obs.values()}
    assert dims == {(78 + 1 + 2 + 1 + 3 + 9 + 3 + 5,)}
