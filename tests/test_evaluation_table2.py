"""Table 2 side by side (baselines/evaluation/table2.py): the paper's values, ours, the ratios."""

import pytest

from baselines.evaluation import table2
from coop_aerial_env.estimation import registry


def _res(ae, me):
    row = {"E_ae": {"mean": ae, "std": 0.01, "n": 30}, "E_me": {"mean": me, "std": 0.02, "n": 30}, "coverage": 1.0}
    return {"estimators": {"mass_paper": {"mass": row}, "rho_ref10": {"rho_z": row}}}


def test_paper_values_and_ratios():
    assert all(registry.get(m).quantity in ("mass", "rho", "com") for m in table2.TABLE2_METHODS)
    # the headline of the paper's abstract: 60 % less mass error than the first-order observer
    sosm, fo = table2.PAPER_TABLE2[("mass_paper", "mass")], table2.PAPER_TABLE2[("mass_first_order", "mass")]
    assert 1 - sosm[0] / fo[0] == pytest.approx(0.595, abs=0.001)
    rows = table2.build_table({"two_bar": _res(0.0984, 0.2), "three_triangle": _res(0.05, 0.1)})
    two = {(r["method"], r["component"]): r for r in rows if r["scenario"] == "two_bar"}
    assert two[("mass_paper", "mass")]["ratio"]["E_ae"] == pytest.approx(0.5)
    assert two[("rho_ref10", "rho_z")]["paper"]["E_me"] == 0.3757
    three = [r for r in rows if r["scenario"] == "three_triangle"]
    assert three and all(r["paper"] is None and r["ratio"] is None for r in three)   # not published
    text = table2.format_table(rows, {"episodes": 30, "noise": "paper", "action_mode": "thrust", "policy": "paper",
                                      "frames": "local", "t_eval": 10.0, "wall_time_s": 1.0, "workers": 2,
                                      "machine": {"processor": "cpu", "cpus": 2}})
    assert "| mass [kg], super-twisting observer, eq. 29 (paper) | 0.0984 (0.0100) | 0.2000 (0.0200) | " \
           "0.1968 (0.0094) | 0.1883 | 0.50 | 1.06 |" in text


# ------------------------------------------------------------------ issue 17: --setting ours / paper
def test_setting_ours_unchanged():
    """`--setting ours` (the default) builds the run identities it always did (no new keys), and the
    committed docs/table2 rows and text are what build_table / format_table make of its results."""
    import json
    from pathlib import Path

    from baselines.evaluation.runner import EvalConfig, pipeline_config
    from coop_aerial_env.estimation.pipeline import PipelineConfig

    cfg = EvalConfig(scenario="two_bar", policy="improved", estimators=table2.TABLE2_METHODS, episodes=30,
                     noise="paper", action_mode="thrust", seed=0, frames="local", t_eval=10.0, pipeline="improved",
                     grasp="tree")
    assert cfg.identity() == {"scenario": "two_bar", "policy": "improved", "noise": "paper", "action_mode": "thrust",
                              "seed": 0, "frames": "local", "t_eval": 10.0, "record_hz": 20.0, "pipeline": "improved",
                              "estimators": list(table2.TABLE2_METHODS), "grasp": "tree", "scenario_sha256": None}
    assert pipeline_config("improved", ()) == PipelineConfig.improved()
    assert PipelineConfig.improved().rho_headings == {} and PipelineConfig.improved().com_arms == "layout"
    docs = Path(__file__).resolve().parents[1] / "docs" / "table2"
    stored = json.loads((docs / "table2.json").read_text())
    results = {s: json.loads((docs / s / "results.json").read_text()) for s in table2.SCENARIOS}
    rows = table2.build_table(results)
    assert json.loads(json.dumps(rows)) == stored["rows"]
    text = table2.format_table(rows, stored["meta"]).splitlines()
    assert text[:-1] == (docs / "TABLE2.md").read_text().splitlines()[:-1]   # the last line: the wall time


def test_mission_default_and_printed_readings():
    """The default mission is the rigid reading of eq. 38; the printed readings flip the yaw and (drift)
    translate the reference at (0.05, 0.05, 0) m/s; the planner's vectorised reference agrees."""
    import numpy as np

    from baselines.planner import PayloadPlanner
    from coop_aerial_env.sim.mission import Mission, with_eq38_reading
    from coop_aerial_env.sim.scenario import load_scenario

    base = Mission(load_scenario("two_bar"))
    assert with_eq38_reading("two_bar", "rigid") is load_scenario("two_bar")
    pivot = Mission(with_eq38_reading("two_bar", "printed_pivot"))
    drift = Mission(with_eq38_reading("two_bar", "printed_drift"))
    t = 1.3
    a, b, c = base.at(t), pivot.at(t), drift.at(t)
    assert np.allclose(b.angular_velocity, -a.angular_velocity)          # the printed sign
    assert np.allclose(c.position, b.position + np.array([0.05, 0.05, 0.0]) * t)
    assert np.allclose(c.linear_velocity, b.linear_velocity + [0.05, 0.05, 0.0])
    assert np.allclose(drift.at(5.0).position, base.start + [0.25, 0.25, 0.0])   # eq. 39 starts where PE ends
    assert np.array_equal(pivot.at(5.0).position, base.at(5.0).position)
    for reading in ("rigid", "printed_pivot", "printed_drift"):
        scen = with_eq38_reading("two_bar", reading)
        mis, plan = Mission(scen), PayloadPlanner(scen, batch=3)
        ts = np.array([0.7, 4.2, 9.0])
        ref = plan.reference(ts)
        for k, tk in enumerate(ts):
            r = mis.at(tk)
            assert np.allclose(ref.position[k], r.position) and np.allclose(ref.linear_velocity[k], r.linear_velocity)
            assert np.allclose(ref.angular_velocity[k], r.angular_velocity)
    with pytest.raises(ValueError, match="printed_tilt"):
        with_eq38_reading("two_bar", "printed_tilt")


def test_setting_paper_smoke(tmp_path):
    """`--setting paper`: one short run (a 2.5 s copy of two_bar, PE 1 s at 1 Hz) in wrench mode, the
    printed-drift reading, the paper's closed loop: TABLE2.md, table2.json and the run's identity."""
    import json

    from baselines.evaluation.table2_ablation import scenario_toml

    toml = tmp_path / "short.toml"
    toml.write_text(scenario_toml("two_bar", {"pe_duration": 1.0, "pe_frequency": 1.0, "duration": 2.5}))
    out = tmp_path / "t2p"
    assert table2.main(["--setting", "paper", "--scenarios", str(toml), "--episodes", "1", "--readings",
                        "printed_drift", "--t-eval", "1.5", "--workers", "1", "--out", str(out), "--no-progress"]) == 0
    run = json.loads((out / "printed_drift" / "short" / "run.json").read_text())
    assert run["action_mode"] == "wrench" and run["policy"] == "paper" and run["pipeline"] == "paper_setting"
    assert run["mission_reading"] == "printed_drift" and run["closed_loop"] is True
    data = json.loads((out / "table2.json").read_text())
    assert data["meta"]["setting"] == "paper" and data["meta"]["readings"] == ["printed_drift"]
    methods = {(r["method"], r["component"]) for r in data["rows"]}
    assert ("rho_paper", "rho_x") in methods and ("heading_paper", "heading") in methods
    assert all(r["reading"] == "printed_drift" for r in data["rows"])
    assert "eq. 38 reading `printed_drift`" in (out / "TABLE2.md").read_text()
