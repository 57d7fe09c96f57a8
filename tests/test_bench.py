"""Smoke test of the benchmark (`coop_aerial_env/bench.py`) on a tiny setting: every section runs
and reports well-formed, physically consistent figures. No timing assertions (a shared machine's
speed is not a property of the code)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from coop_aerial_env import bench
from coop_aerial_env.sim.scenario import initial_base_layout

TINY = bench.BenchSettings(scenarios=("two_bar",), action_modes=("thrust",), steps=20, fly_steps=6, warmup_steps=5,
                           physics_batch=4, repeats=2, pipeline_steps=3, reset_count=2, scaling_n=(2, 3),
                           vector_num_envs=2, vector_teams_per_client=(16, 1), vector_steps=2, vector_single_steps=5,
                           vector_gpd_steps=3, vector_memory_envs=2, grasps=("constraint", "tree"))


def _check_stats(s: dict, positive: bool = True):
    assert set(s) == {"median", "min", "max", "n"}
    assert s["min"] <= s["median"] <= s["max"]
    assert np.isfinite([s["min"], s["max"]]).all()
    if positive:
        assert s["min"] > 0


def test_run_bench_tiny_all_sections():
    res = bench.run_bench(TINY, sections=("env", "reset", "scaling", "vector", "rates"))
    json.dumps(res)  # JSON-ready
    assert res["machine"]["cpus"] >= 1 and res["machine"]["cpu_model"]
    assert [r["grasp"] for r in res["env"]] == ["constraint", "tree"]
    for row in res["env"]:
        assert (row["scenario"], row["action_mode"], row["agents"], row["substeps"]) == ("two_bar", "thrust", 2, 2)
        for part in ("random_actions", "flying"):
            for key in ("env_step_us", "env_steps_per_s", "real_time_factor", "env_step_over_physics"):
                _check_stats(row[part][key])
            # steps/s and real-time factor are two views of the same times: rtf = steps/s * dt
            assert row[part]["real_time_factor"]["median"] == pytest.approx(
                row[part]["env_steps_per_s"]["median"] / row["control_hz"], rel=1e-9)
        assert row["random_actions"]["steps"] == TINY.steps * TINY.repeats
        _check_stats(row["physics"]["step_us"])
        # the env step contains `substeps` physics steps: it cannot be cheaper than its raw physics
        assert row["flying"]["env_step_over_physics"]["median"] > 1.0
        # the physics timed inside the flying steps is part of them, and the timer is removed afterwards
        _check_stats(row["flying"]["physics_in_step_us"])
        assert row["flying"]["physics_in_step_us"]["median"] < row["flying"]["env_step_us"]["median"]
        assert row["flying"]["env_step_over_own_physics"]["median"] > 1.0
    import pybullet
    assert pybullet.stepSimulation.__module__ != bench.__name__ and not hasattr(pybullet.stepSimulation, "__wrapped__")
    assert [r["grasp"] for r in res["reset"]] == ["constraint", "tree"]
    for reset in res["reset"]:
        _check_stats(reset["reset_ms"])
        _check_stats(reset["construct_ms"])
        _check_stats(reset["construct_rgb_ms"])
    assert [(r["grasp"], r["agents"]) for r in res["scaling"]] == [("constraint", 2), ("tree", 2),
                                                                    ("constraint", 3), ("tree", 3)]
    assert res["scaling"][0]["env_step_relative"] == 1.0 and res["scaling"][1]["env_step_relative"] == 1.0
    for r in res["scaling"]:
        _check_stats(r["env_step_us"])
        _check_stats(r["physics_per_control_step_us"])
    _check_vector(res["vector"], TINY)
    assert [(r["grasp"], r["control_hz"], r["substeps"]) for r in res["rates"]] == [
        ("constraint", 120.0, 2), ("tree", 120.0, 2), ("constraint", 30.0, 8), ("tree", 30.0, 8)]
    for r in res["rates"]:
        _check_stats(r["real_time_factor"])
    text = bench.format_tables(res)
    assert "two_bar" in text and "| 3 |" in text
    assert "Batched core" in text and "| >= 5 |" in text and "| <= 1.1 |" in text


def _check_vector(v: dict, settings):
    """The vector section's figures are well formed: every target reported (measured, or skipped
    with a reason), each ratio's runs present and consistent."""
    assert v["num_envs"] == settings.vector_num_envs and v["rounds"] == settings.repeats
    assert [f["key"] for f in v["figures"]] == [t[0] for t in bench.VECTOR_TARGETS]
    for f in v["figures"]:
        if f["measured"] is None:
            assert f["met"] is None and f["skipped"]
        else:
            _check_stats(f["measured"])
            assert f["measured"]["n"] == (1 if f["key"] == "memory_mb_per_team" else settings.repeats)
            assert isinstance(f["met"], bool)
    figs = {f["key"]: f for f in v["figures"]}
    for key in ("vector_over_single", "vector_over_physics_120", "vector_over_physics_30", "memory_mb_per_team"):
        assert figs[key]["measured"] is not None, key
    # the env step contains its physics: the physics alone runs more team-steps per second
    assert figs["vector_over_physics_120"]["measured"]["median"] < 1.0
    assert figs["vector_over_physics_30"]["measured"]["median"] < 1.0
    assert figs["single_over_previous"]["skipped"]  # no --previous given
    subj = v["subjects"]
    k = settings.vector_num_envs
    for name in ("vector_120", "physics_120", "single_120", "vector_30", "physics_30"):
        _check_stats(subj[name]["team_steps_per_s"])
    assert subj["vector_120"]["team_steps_per_block"] == k * settings.vector_steps
    assert subj["single_120"]["team_steps_per_block"] == settings.vector_single_steps
    assert (subj["vector_120"]["substeps"], subj["vector_30"]["substeps"]) == (2, 8)
    assert 0 < subj["vector_120"]["own_physics_share"]["median"] < 1
    if "gpd_30" in subj:
        _check_stats(subj["gpd_30"]["team_steps_per_s"])
        assert figs["vector_over_gpd_30"]["measured"] is not None
    else:
        assert "not importable" in v["gpd"]["skipped"]
    assert [(r["teams_per_client"], r["clients"]) for r in v["teams_per_client"]] == [
        (tpc, -(-k // tpc)) for tpc in settings.vector_teams_per_client]
    assert v["teams_per_client"][0]["over_main"]["median"] == 1.0
    m = v["memory"]
    assert m["num_envs"] == settings.vector_memory_envs and m["growth_mb"] > 0
    assert m["mb_per_team"] == pytest.approx(m["growth_mb"] / m["num_envs"])
    if "skipped" in v["workers"]:  # vector_env without num_workers
        assert figs["workers_2_over_1"]["measured"] is None
    else:
        _check_stats(v["workers"]["ratio"])
        # the workers' CPU seconds come from /proc in clock ticks (10 ms): a tiny block can read 0
        _check_stats(subj["workers_2"]["workers_concurrency"], positive=False)
        assert subj["workers_2"]["workers_concurrency"]["min"] >= 0
        assert "own_physics_share" not in subj["workers_2"]  # its physics runs in the workers


def test_vector_previous_release_against_itself():
    """The previous-release figure's child interpreters, with this tree given as the previous one:
    both children import the tree they are pointed at and report step times."""
    root = str(bench._TREE)
    settings = bench.BenchSettings(vector_single_steps=5, repeats=2, previous=root)
    pv = bench._previous_figure(settings)
    assert pv["previous_tree"] == root and pv["steps_per_block"] == 5
    for key in ("current_step_us", "previous_step_us", "ratio"):
        _check_stats(pv[key])
    assert pv["ratio"]["n"] == 2


def test_vector_previous_release_errors(tmp_path):
    assert "no previous release" in bench._previous_figure(bench.BenchSettings())["skipped"]
    with pytest.raises(ValueError, match="--previous"):
        bench._check_args(dict(scenarios=("two_bar",), action_modes=("thrust",), previous=str(tmp_path)),
                          ("vector",), None)


def test_gym_pybullet_drones_missing_is_a_reason(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "gym_pybullet_drones", None)
    monkeypatch.delitem(sys.modules, "gym_pybullet_drones.envs", raising=False)
    cls, reason = bench._import_gpd()
    assert cls is None and "not importable" in reason


def test_pipeline_section_reports_or_explains():
    res = bench.run_bench(TINY, sections=("pipeline",))
    pl = res["pipeline"]
    if not pl["available"]:
        assert pl["reason"]  # says why (the baseline is not importable)
        return
    assert [r["grasp"] for r in pl["rows"]] == ["constraint", "tree"]
    for row in pl["rows"]:
        for key in ("estimators_us_per_agent", "controller_us_per_agent", "baseline_us_per_agent",
                    "tracker_us_per_agent", "env_step_us", "pipeline_real_time_factor"):
            _check_stats(row[key])


@pytest.mark.parametrize("n", bench.SCALING_N)
def test_polygon_scenarios_are_valid_and_spaced(n):
    """The scaling payloads pass the scenario validator (vehicles >= 0.4 m apart, liftable) and are
    regular polygons of the stated circumradius about the centroid."""
    sc = bench.polygon_scenario(n)
    pts = sc.payload.grasp_points
    assert sc.n_agents == n
    np.testing.assert_allclose(np.linalg.norm(pts[:, :2], axis=1), bench.POLYGON_RADIUS, atol=1e-12)
    np.testing.assert_allclose(pts.mean(axis=0), 0.0, atol=1e-12)
    bases, _ = initial_base_layout(sc.payload)
    d = np.linalg.norm(bases[:, None, :2] - bases[None, :, :2], axis=-1) + np.eye(n) * 1e9
    assert d.min() > 0.4


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="repeats"):
        bench.BenchSettings(repeats=0)
    with pytest.raises(ValueError, match="scaling_n"):
        bench.BenchSettings(scaling_n=(9,))
    with pytest.raises(ValueError, match="'weld'"):
        bench.BenchSettings(grasps=("weld",))
    with pytest.raises(ValueError, match="vector_teams_per_client"):
        bench.BenchSettings(vector_teams_per_client=(0,))
    with pytest.raises(ValueError, match="vector_num_envs"):
        bench.BenchSettings(vector_num_envs=0)
    with pytest.raises(ValueError, match="section"):
        bench.run_bench(TINY, sections=("nope",))


def test_main_json(capsys):
    assert bench.main(["--quick", "--steps", "10", "--repeats", "1", "--scenarios", "two_bar", "--action-modes",
                       "wrench", "--sections", "reset", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["reset"][0]["scenario"] == "two_bar"


def test_research_section_tiny():
    """The research loop's subjects, the randomised family's among them (one baseline per team size)."""
    import dataclasses

    full = bench.run_bench(dataclasses.replace(TINY, research_num_envs=2, research_steps=2, research_single_steps=2),
                           sections=("research",))
    res = full["research"]
    assert set(res["subjects"]) == {"research_vector", "research_single", "baseline_vector", "baseline_single",
                                    "research_family_vector"}
    for s in res["subjects"].values():
        _check_stats(s["team_steps_per_cpu_s"])
    assert 2.0 <= res["family_mean_team_size"] <= 4.0
    assert {f["key"] for f in res["figures"]} == {"research_over_single", "baseline_real_time_per_core"}
    assert "| research_family_vector |" in bench.format_tables(full)
