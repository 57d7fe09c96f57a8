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
