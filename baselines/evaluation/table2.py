"""The paper's Table 2 redone side by side: published values, ours, and the ratio ours / paper.

Our numbers come from `evaluate` runs (one per scenario, the same episodes for every method):

    coop-aerial table2 [--policy improved] [--episodes 30] [--noise paper] [--pipeline improved] [--grasp tree]
                       [--workers N] [--batch K] [--out out/table2] [--backend local|ray [--address ADDR]]

which is `coop-aerial evaluate --scenario S --policy improved --estimators <TABLE2_METHODS> --episodes 30
--noise paper --action-mode thrust --seed 0 --pipeline improved --grasp tree --out out/table2/S` for S in two_bar,
three_triangle, then `out/table2/TABLE2.md` and `table2.json` (their header / meta name the grasp model; a
table without one was flown with `constraint`, release 0.1's default).

The team is flown by the `improved` baseline, whose own estimator is the side-by-side pipeline's
main configuration: the pipeline then runs once per step and drives the controller, and every other
method (the paper's included) is scored on the same measurements of those flights. `--policy paper`
flies the paper's own closed loop instead (its estimates drive the controller, the side-by-side
pipeline runs beside it): measured on this 2-core machine, 2 workers, one episode each, two_bar
27.9 s against 20.3 s with the default, three_triangle 39.8 s against 28.4 s.

The paper's Table 2 (Lee & Kim 2021) gives E_ae (std) and E_me for the mass and rho (x, y, z) of the
two-robot simulation only (Section 5.2, where the table is introduced); nothing for the COM or for
three robots. Its E_me has no std, and its E_ae exceeds its E_me in every rho row - impossible for
a mean and a maximum of the same errors (ALGORITHM-NOTES, "Table 2"): its columns were computed
differently (most likely E_me from the Monte Carlo mean trajectory). Ours are both per run over
t >= t_eval (default 10 s), then mean (std) over runs (`metrics.py`), so E_me >= E_ae always; the
ratio is shown for both, but only the E_ae ratio compares like with like.
"""

from __future__ import annotations

import json
from pathlib import Path

from coop_aerial_env.cli import ArgumentParser, add_grasp_option
from baselines.evaluation import metrics

__all__ = ["PAPER_TABLE2", "TABLE2_ROWS", "TABLE2_METHODS", "build_table", "format_table", "main"]

# (E_ae mean, E_ae std, E_me) as printed; scenario two_bar; method = our registry name
PAPER_TABLE2 = {
    ("mass_paper", "mass"): (0.1968, 0.0094, 0.1883),
    ("mass_first_order", "mass"): (0.4859, 0.0134, 1.0196),
    ("mass_ref4", "mass"): (0.3275, 0.0104, 0.4604),
    ("rho_paper", "rho_x"): (0.1265, 0.0107, 0.0242),
    ("rho_paper", "rho_y"): (0.2456, 0.0463, 0.0363),
    ("rho_paper", "rho_z"): (0.0549, 0.0055, 0.0048),
    ("rho_ref10", "rho_x"): (0.2015, 0.0479, 0.1120),
    ("rho_ref10", "rho_y"): (0.2550, 0.0680, 0.1004),
    ("rho_ref10", "rho_z"): (0.4081, 0.1073, 0.3757),
}
PAPER_SCENARIO = "two_bar"

# (method, component, label) in table order: the paper's rows, then the COM forms, then ours
TABLE2_ROWS = (
    ("mass_paper", "mass", "mass [kg], super-twisting observer, eq. 29 (paper)"),
    ("mass_first_order", "mass", "mass [kg], first-order observer (ref. [14])"),
    ("mass_ref4", "mass", "mass [kg], ref. [4] consensus"),
    ("mass_rls", "mass", "mass [kg], RLS momentum balance (ours)"),
    ("mass_rls_intercept", "mass", "mass [kg], RLS with intercept (ours)"),
    ("mass_accel", "mass", "mass [kg], sum f = m (g + a) (ours)"),
    ("rho_paper", "rho_x", "rho_x [m], gradient law eqs. 15-17 (paper)"),
    ("rho_paper", "rho_y", "rho_y [m], gradient law (paper)"),
    ("rho_paper", "rho_z", "rho_z [m], gradient law (paper)"),
    ("rho_ref10", "rho_x", "rho_x [m], ref. [10]"),
    ("rho_ref10", "rho_y", "rho_y [m], ref. [10]"),
    ("rho_ref10", "rho_z", "rho_z [m], ref. [10]"),
    ("rho_lsq", "rho_x", "rho_x [m], compensated LSQ (ours)"),
    ("rho_lsq", "rho_y", "rho_y [m], compensated LSQ (ours)"),
    ("rho_lsq", "rho_z", "rho_z [m], compensated LSQ (ours)"),
    ("rho_lsq_filtered", "rho_x", "rho_x [m], prefiltered LSQ, noise-derived floor (ours)"),
    ("rho_lsq_filtered", "rho_y", "rho_y [m], prefiltered LSQ (ours)"),
    ("rho_lsq_filtered", "rho_z", "rho_z [m], prefiltered LSQ (ours)"),
    ("rho_layout", "rho_x", "rho_x [m], known configuration + one fitted angle (ours)"),
    ("rho_layout", "rho_y", "rho_y [m], known configuration (ours)"),
    ("rho_layout", "rho_z", "rho_z [m], known configuration (ours)"),
    ("com_eq33", "com_x", "o_x [m], eq. 33 (paper)"),
    ("com_eq33", "com_y", "o_y [m], eq. 33 (paper)"),
    ("com_moment", "com_x", "o_x [m], moment-inclusive (ours)"),
    ("com_moment", "com_y", "o_y [m], moment-inclusive (ours)"),
    ("com_full_wrench", "com_x", "o_x [m], full-wrench LSQ (ours)"),
    ("com_full_wrench", "com_y", "o_y [m], full-wrench LSQ (ours)"),
)
TABLE2_METHODS = tuple(dict.fromkeys(m for m, _, _ in TABLE2_ROWS))
SCENARIOS = ("two_bar", "three_triangle")


def build_table(results_by_scenario: dict) -> list[dict]:
    """Rows {scenario, method, component, label, ours: {E_ae, E_ae_std, E_me, E_me_std, runs},
    paper: {E_ae, E_ae_std, E_me} or None, ratio: {E_ae, E_me} or None}."""
    rows = []
    for scen, res in results_by_scenario.items():
        for method, comp, label in TABLE2_ROWS:
            row = res["estimators"].get(method, {}).get(comp)
            if row is None:
                continue
            ours = {"E_ae": row["E_ae"]["mean"], "E_ae_std": row["E_ae"]["std"], "E_me": row["E_me"]["mean"],
                    "E_me_std": row["E_me"]["std"], "runs": row["E_ae"].get("n"), "coverage": row.get("coverage")}
            pub = PAPER_TABLE2.get((method, comp)) if scen == PAPER_SCENARIO else None
            paper = None if pub is None else {"E_ae": pub[0], "E_ae_std": pub[1], "E_me": pub[2]}
            ratio = None
            if paper is not None:
                ratio = {k: (None if ours[k] is None else ours[k] / paper[k]) for k in ("E_ae", "E_me")}
            rows.append({"scenario": scen, "method": method, "component": comp, "label": label, "ours": ours,
                         "paper": paper, "ratio": ratio})
    return rows


def _f(x, d=4):
    return "-" if x is None else f"{x:.{d}f}"


def format_table(rows: list[dict], meta: dict) -> str:
    lines = [f"# Table 2 redone: {meta['episodes']} runs per scenario, noise {meta['noise']}, "
             f"{meta['action_mode']} mode, policy `{meta['policy']}`, side-by-side pipeline "
             f"`{meta.get('pipeline', 'paper')}`, frames {meta['frames']}, grasp {meta.get('grasp', 'constraint')}, "
             f"window t >= {meta['t_eval']:g} s", "",
             "Ours: E_ae and E_me per run, then mean (std) over runs. Paper: as printed in its Table 2 "
             "(two robots only; its E_me has no std and is below its E_ae in the rho rows). "
             "Ratio = ours / paper.", ""]
    for scen in dict.fromkeys(r["scenario"] for r in rows):
        lines += [f"## {scen}", "",
                  "| quantity, method | ours E_ae (std) | ours E_me (std) | paper E_ae (std) | paper E_me | "
                  "ratio E_ae | ratio E_me |", "|---|---|---|---|---|---|---|"]
        for r in (r for r in rows if r["scenario"] == scen):
            o, p, q = r["ours"], r["paper"], r["ratio"]
            lines.append(f"| {r['label']} | {_f(o['E_ae'])} ({_f(o['E_ae_std'])}) | {_f(o['E_me'])} "
                         f"({_f(o['E_me_std'])}) | "
                         + (f"{_f(p['E_ae'])} ({_f(p['E_ae_std'])}) | {_f(p['E_me'])} | {_f(q['E_ae'], 2)} | "
                            f"{_f(q['E_me'], 2)} |" if p else "- | - | - | - |"))
        lines.append("")
    batch = f", batch {meta['batch']}" if meta.get("batch") else ""
    lines.append(f"Wall time of this invocation: {meta['wall_time_s']:.0f} s ({meta['workers']} workers{batch}; machine: "
                 f"{meta['machine']['processor']}, {meta['machine']['cpus']} cpus; a rerun reuses finished episodes). "
                 f"Sum of the episodes' own wall times: {meta.get('episode_wall_time_s') or 0:.0f} s.")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    import contextlib
    import time

    from baselines.evaluation.backends import add_backend_options, backend_from_args
    from baselines.evaluation.cli import add_batch_option, positive_int
    from baselines.evaluation.results import machine
    from baselines.evaluation.runner import EvalConfig, atomic_write_text, check_batch, run_evaluation

    ap = ArgumentParser(prog="coop-aerial table2", description="The paper's Table 2, redone side by side")
    ap.add_argument("--policy", default="improved",
                    help="the policy flying the team (default: the improved baseline, which shares the side-by-side "
                         "pipeline; 'paper' flies the paper's own closed loop, ~40 %% slower)")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--noise", default="paper")
    ap.add_argument("--frames", default="local", choices=["local", "shared"])
    add_grasp_option(ap)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-eval", type=float, default=metrics.DEFAULT_T_EVAL)
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--workers", type=positive_int, default=None, help="worker processes >= 1 (default: all cores)")
    add_batch_option(ap)
    ap.add_argument("--pipeline", default="improved",
                    help="preset of the side-by-side pipeline; its main rho gives every COM method its payload "
                         "axes (default improved: the known-configuration rho, so the COM rows compare the "
                         "formulas on equal axes)")
    ap.add_argument("--out", default="out/table2")
    ap.add_argument("--no-progress", dest="progress", action="store_false")
    add_backend_options(ap)
    args = ap.parse_args(argv)
    backend = backend_from_args(args, args.workers)
    try:
        noise = float(args.noise)
    except ValueError:
        noise = args.noise
    out = Path(args.out)
    t0 = time.perf_counter()
    results = {}
    workers = None
    with backend or contextlib.nullcontext():
        for scen in args.scenarios.split(","):
            cfg = EvalConfig(scenario=scen, policy=args.policy, estimators=TABLE2_METHODS, episodes=args.episodes,
                             noise=noise, action_mode="thrust", seed=args.seed, frames=args.frames,
                             t_eval=args.t_eval, pipeline=args.pipeline, grasp=args.grasp)
            results[scen] = run_evaluation(cfg, out / scen, workers=args.workers, progress=args.progress,
                                           batch=args.batch, backend=backend)
            workers = results[scen].get("workers")
    wall = time.perf_counter() - t0
    rows = build_table(results)
    meta = {"episodes": args.episodes, "noise": noise, "action_mode": "thrust", "policy": args.policy,
            "pipeline": args.pipeline, "grasp": args.grasp,
            "frames": args.frames, "t_eval": args.t_eval, "wall_time_s": wall, "workers": workers,
            "batch": check_batch(args.batch),
            "machine": machine(), "seed": args.seed,
            "episode_wall_time_s": sum(r.get("episode_wall_time_s") or 0.0 for r in results.values())}
    text = format_table(rows, meta)
    atomic_write_text(out / "TABLE2.md", text)
    atomic_write_text(out / "table2.json", json.dumps({"meta": meta, "rows": rows}, indent=1))
    print(text)
    print(f"wrote {out / 'TABLE2.md'}, {out / 'table2.json'} and the runs' folders")
    return 0
