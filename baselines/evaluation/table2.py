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

# --setting paper (issue 17): the paper's own setting, as far as it is printed (module docstring)
_PAPER_LABELS = {
    ("mass_ref4", "mass"): "mass [kg], ref. [4] consensus, fed by the first-order residual (own state)",
    ("rho_paper", "rho_x"): "rho_x [m], gradient law eqs. 15-17, ungated, heading eq. 12 (paper)",
    ("com_eq33", "com_x"): "o_x [m], eq. 33 on the estimated rho's arms (paper)",
    ("com_eq33", "com_y"): "o_y [m], eq. 33 on the estimated rho's arms (paper)",
    ("com_moment", "com_x"): "o_x [m], moment-inclusive, estimated rho's arms (ours)",
    ("com_moment", "com_y"): "o_y [m], moment-inclusive, estimated rho's arms (ours)",
}
PAPER_SETTING_ROWS = tuple(
    [(m, c, _PAPER_LABELS.get((m, c), lab)) for m, c, lab in TABLE2_ROWS if m.startswith(("mass", "rho_paper",
                                                                                          "rho_ref10"))]
    + [("rho_lsq_plain", "rho_x", "rho_x [m], plain LSQ, no compensation (ablation)"),
       ("rho_lsq_plain", "rho_y", "rho_y [m], plain LSQ (ablation)"),
       ("rho_lsq_plain", "rho_z", "rho_z [m], plain LSQ (ablation)")]
    + [(m, c, lab) for m, c, lab in TABLE2_ROWS if m.startswith(("rho_lsq", "rho_layout"))]
    + [(m, c, _PAPER_LABELS.get((m, c), lab)) for m, c, lab in TABLE2_ROWS if m.startswith("com")]
    + [("heading_paper", "heading", "psi [rad], eq. 12 corrected (paper)"),
       ("heading_lsq", "heading", "psi [rad], tilt-weighted LSQ (ours)")])
PAPER_SETTING_METHODS = tuple(dict.fromkeys(m for m, _, _ in PAPER_SETTING_ROWS))
PAPER_READINGS = ("printed_pivot", "printed_drift")
SETTINGS = ("ours", "paper")


def build_table(results_by_scenario: dict, table_rows=TABLE2_ROWS) -> list[dict]:
    """Rows {scenario, method, component, label, ours: {E_ae, E_ae_std, E_me, E_me_std, runs},
    paper: {E_ae, E_ae_std, E_me} or None, ratio: {E_ae, E_me} or None}. results_by_scenario:
    {scenario: results}, or for the paper setting {(reading, scenario): results} (each row then
    also names its reading)."""
    rows = []
    for key, res in results_by_scenario.items():
        reading, scen = key if isinstance(key, tuple) else (None, key)
        for method, comp, label in table_rows:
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
            row = {"scenario": scen, "method": method, "component": comp, "label": label, "ours": ours,
                   "paper": paper, "ratio": ratio}
            if reading is not None:
                row = {"reading": reading, **row}
            rows.append(row)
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


def format_paper_table(rows: list[dict], meta: dict) -> str:
    """TABLE2.md of `--setting paper`: one table per (reading, scenario), paper / ours / ratio."""
    lines = [f"# Table 2 in the paper's setting: runs per reading as in each section's title, noise "
             f"{meta['noise']}, {meta['action_mode']} mode, policy `{meta['policy']}` in closed loop on pipeline "
             f"`{meta['pipeline']}`, frames {meta['frames']}, grasp {meta.get('grasp', 'tree')}, window t >= "
             f"{meta['t_eval']:g} s", "",
             "`coop-aerial table2 --setting paper` (issue 17). The paper's setting as printed: the fully actuated "
             "eq. 1 (wrench mode), eq. 38 as printed, the paper's heading (eq. 12) feeding its rho law (eqs. 15-17) "
             "with no PE gate, its estimates driving the controller (the estimated rho and heading plan eq. 20, the "
             "eq. 29 mass and eq. 33 COM enter eqs. 5-10), eq. 33 on the arms of the estimated rho (eq. 30), ref. [4] "
             "fed from the robot's own state (the first-order momentum residual). Eq. 38 in two readings, because "
             "the printed follower drift (0.05 t, 0.05 t) and the fixed leader cannot both hold with a rigid grasp:",
             "",
             "- `printed_pivot`: the printed yaw sign (-30 sin(2 pi t / 5) deg), the leader fixed as printed, the "
             "drift dropped;",
             "- `printed_drift`: the printed yaw sign and the printed drift, as a translation of the whole payload "
             "reference during the PE phase (the leader moves with it); eq. 39 starts where the PE phase ends.",
             "",
             "Still not the paper's (each for a stated reason): the equations are the corrected ones of "
             "ALGORITHM-NOTES (eq. 12 with atan2 and a circular mean, eq. 17 with its S(omega)^T factor and the "
             "rho^j_i consensus - as printed it diverges -, eq. 29 without the division by N, eq. 33 with f_jz); "
             "the vehicle, observer gains and noise realisation are ours; the baseline's yaw-torque cap of 0.1 N m "
             "(`SlidingModeGains.yaw_torque_limit`) also holds in wrench mode; the controller switches to the "
             "estimated rho and heading when the pipeline marks them valid (eq. 18 latched once), not at a "
             "fixed time; ref. [4]'s own adaptive law on the controller's sliding variable is not available "
             "to the estimators (the reconstruction's regressor is the robot's vertical force balance). "
             "Our methods run beside the paper's on the same flights (our rho methods on the LSQ heading).", "",
             "Ours: E_ae and E_me per run, then mean (std) over runs. Paper: as printed in its Table 2 (two robots "
             "only; its E_me has no std and is below its E_ae in the rho rows). Ratio = ours / paper.", ""]
    keys = list(dict.fromkeys((r["reading"], r["scenario"]) for r in rows))
    for reading, scen in keys:
        n = meta.get("runs", {}).get(reading, meta["episodes"])
        lines += [f"## {scen}, eq. 38 reading `{reading}` ({n} runs)", "",
                  "| quantity, method | ours E_ae (std) | ours E_me (std) | paper E_ae (std) | paper E_me | "
                  "ratio E_ae | ratio E_me |", "|---|---|---|---|---|---|---|"]
        for r in (r for r in rows if (r["reading"], r["scenario"]) == (reading, scen)):
            o, p, q = r["ours"], r["paper"], r["ratio"]
            lines.append(f"| {r['label']} | {_f(o['E_ae'])} ({_f(o['E_ae_std'])}) | {_f(o['E_me'])} "
                         f"({_f(o['E_me_std'])}) | "
                         + (f"{_f(p['E_ae'])} ({_f(p['E_ae_std'])}) | {_f(p['E_me'])} | {_f(q['E_ae'], 2)} | "
                            f"{_f(q['E_me'], 2)} |" if p else "- | - | - | - |"))
        fl = meta.get("flight", {}).get(f"{reading}/{scen}")
        if fl:
            lines += ["", f"Flight: success {fl['success_rate']:.2f}, tracking RMSE {fl['tracking_rmse']:.4f} m, "
                          f"crash rate {fl['crash_rate']}."]
        lines.append("")
    batch = f", batch {meta['batch']}" if meta.get("batch") else ""
    lines.append(f"Wall time of this invocation: {meta['wall_time_s']:.0f} s ({meta['workers']} workers{batch}; machine: "
                 f"{meta['machine']['processor']}, {meta['machine']['cpus']} cpus; a rerun reuses finished episodes). "
                 f"Sum of the episodes' own wall times: {meta.get('episode_wall_time_s') or 0:.0f} s.")
    return "\n".join(lines) + "\n"


def paper_config(scen: str, reading: str, args, estimators=PAPER_SETTING_METHODS, pipeline: str = "paper_setting"):
    """The `EvalConfig` of `--setting paper` for one scenario and eq. 38 reading."""
    from baselines.evaluation.runner import EvalConfig

    return EvalConfig(scenario=scen, policy="paper", estimators=tuple(estimators), episodes=args.episodes,
                      noise=args.noise, action_mode="wrench", seed=args.seed, frames=args.frames, t_eval=args.t_eval,
                      pipeline=pipeline, grasp=args.grasp, mission_reading=reading, closed_loop=True)


def _flight(res: dict) -> dict:
    return {"success_rate": res.get("success_rate"), "tracking_rmse": (res.get("tracking_rmse") or {}).get("mean"),
            "crash_rate": res.get("crash_rate"), "crashes": res.get("crashes"),
            "max_internal_force": res.get("max_internal_force")}


def run_paper_setting(args, backend) -> int:
    """`--setting paper`: every (reading, scenario) run, then TABLE2.md / table2.json."""
    import contextlib
    import dataclasses
    import time

    from baselines.evaluation.cli import positive_int
    from baselines.evaluation.results import machine
    from baselines.evaluation.runner import atomic_write_text, check_batch, run_evaluation

    out = Path(args.out)
    readings, runs = [], {}
    for item in (r.strip() for r in args.readings.split(",") if r.strip()):
        reading, _, n = item.partition(":")   # reading[:episodes] (default --episodes)
        readings.append(reading)
        runs[reading] = positive_int(n) if n else args.episodes
    t0 = time.perf_counter()
    results, workers = {}, None
    with backend or contextlib.nullcontext():
        for reading in readings:
            for scen in args.scenarios.split(","):
                cfg = dataclasses.replace(paper_config(scen, reading, args), episodes=runs[reading])
                results[(reading, scen)] = run_evaluation(cfg, out / reading / Path(scen).stem, workers=args.workers,
                                                          progress=args.progress, batch=args.batch, backend=backend)
                workers = results[(reading, scen)].get("workers")
    wall = time.perf_counter() - t0
    rows = build_table(results, PAPER_SETTING_ROWS)
    meta = {"setting": "paper", "episodes": args.episodes, "runs": runs, "noise": args.noise, "action_mode": "wrench",
            "policy": "paper", "closed_loop": True, "pipeline": "paper_setting", "readings": readings,
            "grasp": args.grasp, "frames": args.frames, "t_eval": args.t_eval, "wall_time_s": wall, "workers": workers,
            "batch": check_batch(args.batch), "machine": machine(), "seed": args.seed,
            "episode_wall_time_s": sum(r.get("episode_wall_time_s") or 0.0 for r in results.values()),
            "flight": {f"{k[0]}/{k[1]}": _flight(r) for k, r in results.items()}}
    text = format_paper_table(rows, meta)
    atomic_write_text(out / "TABLE2.md", text)
    atomic_write_text(out / "table2.json", json.dumps({"meta": meta, "rows": rows}, indent=1))
    print(text)
    print(f"wrote {out / 'TABLE2.md'}, {out / 'table2.json'} and the runs' folders")
    return 0


def main(argv=None) -> int:
    import contextlib
    import time

    from baselines.evaluation.backends import add_backend_options, backend_from_args
    from baselines.evaluation.cli import add_batch_option, positive_int
    from baselines.evaluation.results import machine
    from baselines.evaluation.runner import EvalConfig, atomic_write_text, check_batch, run_evaluation

    ap = ArgumentParser(prog="coop-aerial table2", description="The paper's Table 2, redone side by side")
    ap.add_argument("--setting", default="ours", choices=SETTINGS,
                    help="ours (default): the table of docs/table2 (thrust mode, the rigid reading of eq. 38, the "
                         "improved baseline flying); paper: the paper's setting (wrench mode, eq. 38 as printed in "
                         "two readings, its closed loop, heading and ungated rho law; docs/table2_paper)")
    ap.add_argument("--readings", default=",".join(PAPER_READINGS),
                    help="--setting paper: the eq. 38 readings to fly, reading[:runs] comma-separated "
                         "(printed_pivot, printed_drift; runs default --episodes)")
    ap.add_argument("--ablation", action="store_true",
                    help="--setting paper: the ablation of issue 17 item 2 (baselines/evaluation/table2_ablation.py) "
                         "instead of the table; --episodes runs per cell")
    ap.add_argument("--cells", default=None, help="--ablation: comma-separated cells (default all; "
                                                  "table2_ablation.CELLS)")
    ap.add_argument("--base", default=None, help="--ablation: a --setting paper run's printed_pivot/two_bar "
                                                 "folder whose episodes the base cell reuses")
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
    ap.add_argument("--out", default=None, help="output folder (default out/table2, out/table2_paper with "
                                                "--setting paper, out/table2_ablation with --ablation)")
    ap.add_argument("--no-progress", dest="progress", action="store_false")
    add_backend_options(ap)
    args = ap.parse_args(argv)
    backend = backend_from_args(args, args.workers)
    try:
        noise = float(args.noise)
    except ValueError:
        noise = args.noise
    if args.setting == "paper" or args.ablation:
        args.noise = noise
        if args.ablation:
            from baselines.evaluation.table2_ablation import run_ablation

            args.out = args.out or "out/table2_ablation"
            return run_ablation(args, backend)
        args.out = args.out or "out/table2_paper"
        return run_paper_setting(args, backend)
    out = Path(args.out or "out/table2")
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
