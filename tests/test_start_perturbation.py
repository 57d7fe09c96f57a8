"""Randomised starts (`start_perturbation=(position m, yaw rad)`): every episode starts with the
whole team and payload moved rigidly from the scenario's start, drawn from the reset's seed after
the odometry frames; (0, 0) leaves every episode as it was."""

from pathlib import Path

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker

SHORT = str(Path(__file__).parent / "data" / "short_hover.toml")  # the two_bar payload, 2 s episodes


def _yaw(r):
    return float(np.arctan2(r[1, 0], r[0, 0]))


@pytest.mark.parametrize("grasp", ["tree", "constraint"])
def test_the_team_starts_moved_rigidly_within_the_bounds(grasp):
    nominal = coop_aerial_env.parallel_env("two_bar", noise="none", grasp=grasp)
    moved = coop_aerial_env.parallel_env("two_bar", noise="none", grasp=grasp, start_perturbation=(0.3, 1.0))
    try:
        _, i0 = nominal.reset(seed=0)
        g0 = i0["drone_0"]["ground_truth"]
        starts = []
        for seed in range(4):
            _, info = moved.reset(seed=seed)
            g = info["drone_0"]["ground_truth"]
            dp = g.payload_position - g0.payload_position
            dyaw = _yaw(g.payload_rotation)
            assert np.all(np.abs(dp) <= 0.3) and abs(dyaw) <= 1.0 and np.linalg.norm(dp) > 1e-3
            np.testing.assert_allclose(g.payload_rotation[2], [0, 0, 1], atol=1e-9)   # level: a yaw only
            # the team moved as one body: the same relative geometry, every vehicle at rest
            np.testing.assert_allclose(g.rho, g0.rho, atol=1e-6)
            np.testing.assert_allclose(g.heading, g0.heading, atol=1e-6)
            r = g.payload_rotation
            np.testing.assert_allclose((g.q[:, :3] - g.payload_position) @ r, g0.q[:, :3] - g0.payload_position,
                                       atol=1e-6)
            np.testing.assert_allclose(g.q[:, 5] - dyaw, g0.q[:, 5], atol=1e-6)
            np.testing.assert_allclose(g.qdot, 0.0, atol=1e-9)
            starts.append(np.r_[dp, dyaw])
        assert len({tuple(np.round(s, 9)) for s in starts}) == 4      # the seeds really differ
        _, again = moved.reset(seed=2)
        np.testing.assert_array_equal(again["drone_0"]["ground_truth"].payload_position,
                                      g0.payload_position + starts[2][:3])
    finally:
        nominal.close()
        moved.close()


def test_no_perturbation_leaves_the_episode_as_it_was():
    a = coop_aerial_env.parallel_env(SHORT, noise="paper")
    b = coop_aerial_env.parallel_env(SHORT, noise="paper", start_perturbation=(0.0, 0.0))
    try:
        oa, _ = a.reset(seed=11)
        ob, _ = b.reset(seed=11)
        act = {ag: np.full(6, 0.1, np.float32) for ag in a.possible_agents}
        for _ in range(3):
            for ag in oa:
                np.testing.assert_array_equal(oa[ag], ob[ag])
            oa, *_ = a.step(act)
            ob, *_ = b.step(act)
    finally:
        a.close()
        b.close()


def test_a_vector_team_starts_as_the_single_env_also_after_an_autoreset():
    """Team k of the vector env seeded s starts where the single env seeded s does, and after an
    autoreset (the deferred reset inside the step) where the single env's next reset does."""
    kw = dict(noise="paper", start_perturbation=(0.2, 0.5), max_cycles=3)
    venv = coop_aerial_env.vector_env(SHORT, num_envs=3, autoreset_mode="next_step", **kw)
    env = coop_aerial_env.parallel_env(SHORT, **kw)
    try:
        vobs, _ = venv.reset(seed=[7, 8, 9])
        obs, _ = env.reset(seed=8)
        np.testing.assert_array_equal(vobs[1], np.stack([obs[a] for a in env.possible_agents]))
        act = np.full((3, 2, 6), 0.05, np.float32)
        for _ in range(3):
            vobs, *_ = venv.step(act)
            obs, *_ = env.step({a: act[1, i] for i, a in enumerate(env.possible_agents)})
        vobs, *_ = venv.step(act)           # next_step: the ended teams start their next episode now
        obs, _ = env.reset()                # the single env's generator continues the same way
        np.testing.assert_array_equal(vobs[1], np.stack([obs[a] for a in env.possible_agents]))
    finally:
        venv.close()
        env.close()


def test_hover_pulls_the_team_back_to_the_unperturbed_flight():
    """The true-state hover controller (the leaderboard's `hover`) from a moved start: within the
    2 s episode the payload comes back to where the same controller holds it from the scenario's
    own start (it sags there too, ~0.3 m in 2 s: its integrators start at zero), and its yaw to 0."""
    def fly(perturbation):
        env = coop_aerial_env.parallel_env(SHORT, noise="none", start_perturbation=perturbation)
        try:
            _, info = env.reset(seed=4)
            first = info["drone_0"]["ground_truth"]
            start = (first.payload_position.copy(), _yaw(first.payload_rotation))
            pol = TeamTracker(env, hold=True)
            pol.reset()
            while env.agents:
                _, _, _, _, info = env.step(pol.act())
            last = info["drone_0"]["ground_truth"]
            return start, (last.payload_position.copy(), _yaw(last.payload_rotation))
        finally:
            env.close()

    (p0, _), (p1, _) = fly((0.0, 0.0))
    (q0, y0), (q1, y1) = fly((0.15, 0.3))
    e0, e1 = np.linalg.norm(q0 - p0), np.linalg.norm(q1 - p1)
    assert e0 > 0.05 and abs(y0) > 0.01
    assert e1 < 0.3 * e0 and abs(y1) < 0.3 * abs(y0), (e0, e1, y0, y1)


@pytest.mark.parametrize("bad", [(-0.1, 0.0), (0.6, 0.0), (0.1, 4.0), (float("nan"), 0.0), "x", (0.1,)])
def test_bad_perturbation_is_named(bad):
    with pytest.raises(ValueError, match="start_perturbation"):
        coop_aerial_env.parallel_env(SHORT, start_perturbation=bad)


def test_the_spec_carries_it_to_training():
    from coop_aerial_env.wrappers import EnvSpec

    spec = EnvSpec(scenario=SHORT, start_perturbation=[0.1, 0.2])
    assert spec.start_perturbation == (0.1, 0.2) and EnvSpec.from_dict(spec.to_dict()) == spec
    env = spec.make()
    try:
        assert env.unwrapped._core.start_perturbation == (0.1, 0.2)
    finally:
        env.close()
    with pytest.raises(ValueError, match="start_perturbation"):
        EnvSpec(start_perturbation=(1.0, 0.0))


def test_evaluate_flies_randomised_starts(tmp_path):
    """`coop-aerial evaluate --start-perturbation`: the episodes start where the env seeded with
    their seed starts; the run's identity names the perturbation (a rerun without it is refused in
    the same folder); a bad value is named, exit 2."""
    from coop_aerial_env.cli import main as cli_main

    out = tmp_path / "ev"
    argv = ["evaluate", "--scenario", SHORT, "--policy", "hover", "--episodes", "2", "--estimators", "none",
            "--noise", "none", "--workers", "1", "--out", str(out), "--no-progress"]
    assert cli_main(argv + ["--start-perturbation", "0.2,0.5"]) == 0
    import json

    assert json.loads((out / "run.json").read_text())["start_perturbation"] == [0.2, 0.5]
    rec = json.loads((out / "episodes" / "ep_00001.json").read_text())
    from baselines.evaluation.runner import load_series

    first = load_series(out, 1)["payload"][0]
    env = coop_aerial_env.parallel_env(SHORT, noise="none", start_perturbation=(0.2, 0.5))
    try:
        _, info = env.reset(seed=rec["seed"])
        # the series' first sample is after the first step (the team moves ~3e-5 m in it)
        start = info["drone_0"]["ground_truth"].payload_position
        assert np.linalg.norm(first - start) < 1e-3 < 0.02 < np.linalg.norm(start - env.mission.start)
    finally:
        env.close()
    assert cli_main(argv) == 2                                       # the folder holds the perturbed run
    assert cli_main(argv + ["--start-perturbation", "0.2"]) == 2
