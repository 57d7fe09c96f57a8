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
                           vector_processes=(1,), vector_steps=3, grasps=("constraint", "tree"))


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
    assert [(r["grasp"], r["agents"]) for r in res["scaling"]] == [("constraint", 2), ("tree", 2),
                                                                    ("constraint", 3), ("tree", 3)]
    assert res["scaling"][0]["env_step_relative"] == 1.0 and res["scaling"][1]["env_step_relative"] == 1.0
    for r in res["scaling"]:
        _check_stats(r["env_step_us"])
        _check_stats(r["physics_per_control_step_us"])
    assert [(v["grasp"], v["processes"]) for v in res["vector"]] == [("constraint", 1), ("tree", 1)]
    for vec in res["vector"]:
        _check_stats(vec["env_steps_per_s"])
    assert [(r["grasp"], r["control_hz"], r["substeps"]) for r in res["rates"]] == [
        ("constraint", 120.0, 2), ("tree", 120.0, 2), ("constraint", 30.0, 8), ("tree", 30.0, 8)]
    for r in res["rates"]:
        _check_stats(r["real_time_factor"])
    text = bench.format_tables(res)
    assert "two_bar" in text and "| 3 |" in text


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
    with pytest.raises(ValueError, match="section"):
        bench.run_bench(TINY, sections=("nope",))


def test_main_json(capsys):
    assert bench.main(["--quick", "--steps", "10", "--repeats", "1", "--scenarios", "two_bar", "--action-modes",
                       "wrench", "--sections", "reset", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["reset"][0]["scenario"] == "two_bar"
