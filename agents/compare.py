"""Comparisons of trained agents: learning curves, the base policy alone, training throughput.

    python -m agents.compare baseline --scenario two_bar --out runs/baseline_two_bar.json
    python -m agents.compare plot --runs runs/two_bar_est runs/two_bar_plain runs/random_est runs/random_plain \
        --baselines runs/baseline_two_bar.json runs/baseline_random.json --out docs/learning_curves.png
    python -m agents.compare throughput --n-envs 1 2 --timesteps 2048 --out runs/throughput

`baseline` flies the residual env with a zero correction (exactly the base policy) on the
evaluation seeds the training runs use (10000, 10001 by default), with the same metrics as
`agents.train.evaluate`. `plot` draws, per scenario, each run's periodic evaluation (top row: mean
team return on the fixed seeds, deterministic actions) and its training-episode return (bottom
row: `rollout/ep_rew_mean`, exploration on), against the base policy alone on the evaluation
seeds; seed 0 solid, seed 1 dashed. `throughput` trains PPO for --timesteps
with 1, 2, ... teams (no evaluation; n = 1 in-process unless --subproc yes, n > 1 in subprocesses) and
reports agent-slot and team steps per wall second and per CPU second (this process plus its joined
subprocesses), with the load average before and after each run.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from coop_aerial_env.wrappers import EnvSpec


def baseline(args) -> dict:
    spec = EnvSpec(scenario=args.scenario, noise=args.noise, observation="plain", residual=True,
                   residual_base=args.base, agent_index=False)
    env = spec.make()
    rets, lens, crashes, errs = [], [], 0, []
    try:
        for s in args.seeds:
            obs, _ = env.reset(seed=s)
            ret, n = 0.0, 0
            while env.agents:
                active = list(env.agents)
                obs, rew, _, _, infos = env.step({a: np.zeros(env.action_space(a).shape, np.float32) for a in active})
                ret += float(np.mean([rew[a] for a in active]))
                n += 1
            first = infos[active[0]]
            crashes += first.get("crash") is not None
            errs.append(-first["reward_terms"]["position"])
            rets.append(ret), lens.append(n)
    finally:
        env.close()
    res = {"scenario": args.scenario, "base": args.base, "seeds": list(args.seeds), "returns": rets,
           "mean_return": float(np.mean(rets)), "mean_length": float(np.mean(lens)), "crashes": crashes,
           "final_position_error": float(np.mean(errs))}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2))
    print(json.dumps(res))
    return res


def _read_csv(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def plot(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [Path(r) for r in args.runs]
    metas = [json.loads((r / "coop_aerial.json").read_text()) for r in runs]
    scenarios = sorted({m["env"]["scenario"] for m in metas}, key=lambda s: (s != "two_bar", s))
    base = {}
    for b in args.baselines or []:
        d = json.loads(Path(b).read_text())
        base[d["scenario"]] = d
    reeval = {}
    for f in args.reeval or []:
        reeval.update(json.loads(Path(f).read_text()))
    fig, axes = plt.subplots(2, len(scenarios), figsize=(6.4 * len(scenarios), 8.0), squeeze=False)
    colours = {"estimates": "tab:blue", "plain": "tab:orange", "privileged": "tab:green"}
    for k, scen in enumerate(scenarios):
        ax, ax_tr = axes[0][k], axes[1][k]
        for r, m in zip(runs, metas):
            if m["env"]["scenario"] != scen:
                continue
            obs = m["env"]["observation"]
            c = colours.get(obs, None)
            seed = m.get("seed", 0)
            mk, ls = ("o", "-") if seed == 0 else ("s", "--")
            tag = f"{obs}, seed {seed}"
            ev = _read_csv(r / "eval.csv")
            if ev:
                t = [int(e["timesteps"]) for e in ev]
                y = [float(e["mean_return"]) for e in ev]
                ax.plot(t, y, marker=mk, ls=ls, color=c, label=f"{tag}")
            if r.name in reeval:
                t_end = int(json.loads((r / "throughput.json").read_text())["timesteps"]) if (r / "throughput.json").is_file() \
                    else (int(ev[-1]["timesteps"]) if ev else 0)
                first_star = not any(ln.get_marker() == "*" for ln in ax.get_lines())
                ax.plot([t_end], [reeval[r.name]["mean_return"]], "*", ms=14, color=c, markeredgecolor="k",
                        label="final saved model, re-evaluated (--reeval)" if first_star else None)
            pr = [p for p in _read_csv(r / "progress.csv") if p.get("rollout/ep_rew_mean")]
            if pr:
                ax_tr.plot([int(p["time/total_timesteps"]) for p in pr], [float(p["rollout/ep_rew_mean"]) for p in pr],
                           marker=mk, ms=3, ls=ls, color=c, lw=1, label=tag)
        for a in (ax, ax_tr):
            a.margins(y=0.25)
            if scen in base:
                a.axhline(base[scen]["mean_return"], color="k", ls=":", lw=1.5,
                          label=f"base policy '{base[scen]['base']}' alone (eval seeds)")
            a.set_xlim(left=0)
            a.set_xlabel("agent-slot timesteps")
            a.grid(alpha=0.3)
            a.legend(fontsize=7, loc="best", ncol=2, framealpha=0.6)
        ax.set_title(f"residual PPO, {scen}, paper noise: deterministic evaluation, seeds {args.eval_seeds}", fontsize=9)
        ax.set_ylabel("team episode return (max 3000)")
        ax_tr.set_title(f"{scen}: training episodes (exploration on), SB3 ep_rew_mean (mean of the finished ones)",
                        fontsize=8)
        ax_tr.set_ylabel("team episode return (max 3000)")
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


def throughput(args) -> list[dict]:
    import os

    from agents.train import train_main

    rows = []
    for n in args.n_envs:
        out = Path(args.out) / f"n{n}"
        subproc = "yes" if args.subproc == "yes" or n > 1 else "no"
        argv = ["--algo", "ppo", "--scenario", args.scenario, "--wrapper", args.wrapper, "--timesteps",
                str(args.timesteps), "--n-envs", str(n), "--subproc", subproc, "--eval-freq", "0",
                "--checkpoint-freq", "0", "--n-steps", str(args.n_steps), "--out", str(out), "--no-progress",
                "--noise", "paper", "--seed", "0"]
        if args.residual:
            argv += ["--residual", "--residual-base", args.base]
        load_before = os.getloadavg()
        train_main(argv)
        load_after = os.getloadavg()
        thr = json.loads((out / "throughput.json").read_text())
        meta = json.loads((out / "coop_aerial.json").read_text())
        m = meta["slots_per_team"]
        rows.append({"n_envs": n, "subproc": subproc == "yes", "timesteps": thr["timesteps"],
                     "wall_s": thr["wall_s_incl_eval"], "cpu_s": thr["cpu_s"],
                     "cpu_s_main": thr["cpu_s_main"], "cpu_s_children": thr["cpu_s_children"],
                     "slot_steps_per_s": thr["slot_steps_per_s_incl_eval"],
                     "team_steps_per_s": round(thr["slot_steps_per_s_incl_eval"] / m, 1),
                     "team_steps_per_cpu_s": round(thr["timesteps"] / m / max(thr["cpu_s"], 1e-9), 1),
                     "loadavg_1_5_15_before": [round(x, 2) for x in load_before],
                     "loadavg_1_5_15_after": [round(x, 2) for x in load_after]})
    (Path(args.out) / "throughput.json").write_text(json.dumps(rows, indent=2))
    print(json.dumps(rows, indent=2))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m agents.compare")
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("baseline")
    b.add_argument("--scenario", default="two_bar")
    b.add_argument("--base", default="paper")
    b.add_argument("--noise", default="paper")
    b.add_argument("--seeds", type=int, nargs="+", default=[10000, 10001])
    b.add_argument("--out", required=True)
    pl = sub.add_parser("plot")
    pl.add_argument("--runs", nargs="+", required=True)
    pl.add_argument("--baselines", nargs="*")
    pl.add_argument("--eval-seeds", default="10000, 10001")
    pl.add_argument("--reeval", nargs="*", help="JSON {run name: {mean_return: ...}} of later re-evaluations")
    pl.add_argument("--out", default="docs/learning_curves.png")
    t = sub.add_parser("throughput")
    t.add_argument("--n-envs", type=int, nargs="+", default=[1, 2])
    t.add_argument("--scenario", default="two_bar")
    t.add_argument("--wrapper", default="estimates")
    t.add_argument("--residual", action="store_true")
    t.add_argument("--base", default="paper")
    t.add_argument("--timesteps", type=int, default=2048)
    t.add_argument("--n-steps", type=int, default=256)
    t.add_argument("--subproc", choices=("yes", "auto"), default="auto",
                   help="yes: every team in a subprocess (also n = 1); auto: n = 1 in-process")
    t.add_argument("--out", default="runs/throughput")
    args = p.parse_args(argv)
    {"baseline": baseline, "plot": plot, "throughput": throughput}[args.cmd](args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
