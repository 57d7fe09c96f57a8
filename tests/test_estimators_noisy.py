"""Accuracy under the paper's noise (issue 17 item 4), on the flights of our Table 2.

`coop-aerial table2` (our setting: the improved baseline flying, thrust mode, paper noise, local
frames, the tree grasp, errors over t >= 10 s) flies one fresh seed per scenario (100: not among
the 30 committed runs, seeds 0-29). Every Table 2 estimator's per-run E_ae must lie
within the spread those 30 runs measured (`docs/table2/<scenario>/results.json`):

    E_ae <= mean + 4 std + floor,    floor = 1 mm (rho, COM) or 1 g (mass),

the floor for the rows whose 30 runs agree to the printed digit (std ~ 0: the known-configuration
rho_z, eq. 33's o_x on two_bar). The envelope is wide for the paper's rho law (its E_ae is ~0.9 m
with a std of 0.04 m) and tight for the mass and COM rows (std 0.5-3 g, 0.3-2 mm): a divided-by-N
eq. 29 (0.25 kg off) or a flipped moment term in the moment-inclusive COM fail it. One
seed of two_bar: ~40 s CPU (three_triangle would add as much; its Table 2 runs hold the same rows).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from baselines.evaluation.runner import load_episodes
from baselines.evaluation.table2 import main as table2_main

pytestmark = pytest.mark.slow

DOCS = Path(__file__).resolve().parent.parent / "docs" / "table2"
SEED, EPISODES, SIGMAS = 100, 1, 4.0
FLOOR = {"mass": 1e-3}  # kg; the rest (rho_*, com_*) 1e-3 m


@pytest.mark.parametrize("scenario", ["two_bar"])  # three_triangle: the same test, ~80 s CPU more
def test_table2_estimators_within_the_measured_spread(tmp_path, scenario):
    ref = json.loads((DOCS / scenario / "results.json").read_text())
    assert ref["episodes"] == 30 and ref["seed"] == 0 and ref["noise"] == "paper"
    status = table2_main(["--scenarios", scenario, "--episodes", str(EPISODES), "--seed", str(SEED), "--workers", "1",
                          "--batch", str(EPISODES), "--out", str(tmp_path), "--no-progress"])
    assert status == 0
    recs = load_episodes(tmp_path / scenario)
    assert [r["seed"] for r in recs] == list(range(SEED, SEED + EPISODES))
    assert not any(r["crash"] for r in recs), [r["crash"] for r in recs]
    out, checked = [], 0
    for method, comps in ref["estimators"].items():
        for comp, stats in comps.items():
            e = stats["E_ae"]
            tol = e["mean"] + SIGMAS * e["std"] + FLOOR.get(comp, 1e-3)
            for r in recs:
                got = r["errors"][method][comp]["E_ae"]
                if got is None:  # never fed in this episode's window (no samples)
                    out.append(f"{method} {comp} seed {r['seed']}: no samples")
                    continue
                checked += 1
                if not got <= tol:
                    out.append(f"{method} {comp} seed {r['seed']}: E_ae {got:.4f} > {tol:.4f} "
                               f"(30 runs: {e['mean']:.4f} +- {e['std']:.4f})")
    assert checked >= EPISODES * 20, checked
    assert not out, "\n".join(out)
