"""Tuning study: first-order momentum observer vs super-twisting observer, on the env's own data.

Method
------
1. Record each episode ONCE (`record_episode`): the env (`thrust` mode, `frames="local"`) flown by
   `TeamTracker` (mission: 5 s PE yaw swing, then transport) from the true state; per step and agent
   the observation slices `q`, `qdot` (paper form, own odometry frame, noisy if noise="paper") and
   `tau_applied`, and the ground-truth vertical grasp force `grasp_wrench_odom[:, 2]` (the force each
   gripper applies ON the payload, odometry axes, averaged over the step's physics substeps).
2. Replay the same recording through every observer and gain (`replay`), so all of them see exactly
   the same measurements. Each observer is reset from the first observation and then updated with
   (q_k, v_k, tau_applied_k, env.dt), tau_applied_k being the input held over the step that ended at
   k; the estimate is turned into the grasp wrench with `grasp_wrench` (axes of the odometry frame).

Metrics (per scenario, noise, observer, gain; averaged over agents and seeds):
- `rms_N`: RMS of (estimated - true) f_z over t >= `settle` (default 10 s), pooled over agents/seeds.
- `t_conv_s`: convergence time on the NOISE-FREE recording: the first time after which the estimate
  stays within 5 % of the true f_z until the end of the episode (worst agent, mean over seeds). For
  the noisy rows it is the same gain's noise-free value: the lag is a property of the gain. NaN if
  an estimate never settles within 5 %.
- Comparison "at equal convergence time": each observer's (t_conv, rms) points are interpolated
  (log rms vs t_conv, over the gains whose t_conv is finite) and, at a few common convergence times
  inside both curves' ranges, the ratio rms_ST / rms_FO is reported (< 1: super-twisting better).

Gains: first-order K (1/s, every component). Super-twisting: a scale s of the observer's default
derivative bound L (DEFAULT_DERIVATIVE_BOUND * s; S1 = 1.1 L, T1 = 1.5 sqrt(L)) with the default
linear part S2 = 10 1/s^2 (T2 = 2 sqrt(S2)).

Cost: one 25 s episode takes ~3000 env steps; replaying costs ~0.1 ms per observer update and agent.
Defaults: 2 scenarios x 2 noises x 3 seeds = 12 recorded episodes (the noise-free episode does not
depend on the seed, but its frame offsets do; it is recorded per seed too) - see the module's `main`
output for timing. Use `--seeds 0` for a quick run.

    PYTHONPATH=/work/main /work/venv/bin/python -m baselines.observer_study --out-dir /tmp/observer_study
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.estimation.grasp_wrench import grasp_wrench
from coop_aerial_env.estimation.observers import (
    DEFAULT_DERIVATIVE_BOUND,
    MomentumObserver,
    SuperTwistingGains,
    SuperTwistingObserver,
)

__all__ = ["Recording", "record_episode", "replay", "convergence_time", "run_study", "format_table", "main"]

DEFAULT_FO_GAINS = (0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
DEFAULT_ST_BOUNDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
CONVERGENCE_TOL = 0.05  # relative to |true f_z|
SETTLE = 10.0  # s


@dataclasses.dataclass
class Recording:
    """One episode. t (K,) s (time at the end of each step); q, qdot, tau (K+1, N, 8) with index 0
    the reset observation (tau zeros there); fz_true (K+1, N) N (index 0 from reset's truth)."""

    scenario: str
    noise: str
    seed: int
    dt: float
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    tau: np.ndarray
    fz_true: np.ndarray
    crashed: str | None = None


def record_episode(scenario: str, noise: str = "none", seed: int = 0, duration: float | None = None,
                   hold: bool = False) -> Recording:
    """Fly one episode with TeamTracker (the mission, or hovering at the start pose with hold=True) and
    record each agent's observations and true grasp f_z."""
    env = coop_aerial_env.parallel_env(scenario, action_mode="thrust", noise=noise, frames="local")
    try:
        obs, infos = env.reset(seed=seed)
        tracker = TeamTracker(env, hold=hold)
        tracker.reset()
        agents = list(env.possible_agents)
        sl = env.obs_slices
        n_steps = env.max_steps if duration is None else min(env.max_steps, int(round(duration / env.dt)))
        qs, qds, taus, fz, ts = [], [], [], [], [0.0]

        def _store(obs, infos):
            qs.append(np.array([obs[a][sl["q"]] for a in agents]))
            qds.append(np.array([obs[a][sl["qdot"]] for a in agents]))
            taus.append(np.array([obs[a][sl["tau_applied"]] for a in agents]))
            fz.append(np.asarray(infos[agents[0]]["ground_truth"].grasp_wrench_odom)[:, 2].copy())

        _store(obs, infos)
        crashed = None
        for _ in range(n_steps):
            obs, _, term, trunc, infos = env.step(tracker.act())
            if "ground_truth" not in infos[agents[0]]:
                crashed = infos[agents[0]].get("crash", "unknown")
                break
            _store(obs, infos)
            ts.append(float(infos[agents[0]]["time"]))
            if any(term.values()):
                crashed = infos[agents[0]].get("crash", "unknown")
                break
            if any(trunc.values()):
                break
        return Recording(scenario, noise, seed, float(env.dt), np.array(ts), np.array(qs), np.array(qds),
                         np.array(taus), np.array(fz), crashed)
    finally:
        env.close()


def make_observer(model, kind: str, gain: float):
    """kind "fo": MomentumObserver(gain K); "st": SuperTwistingObserver with L = default bound * gain."""
    if kind == "fo":
        return MomentumObserver(model, gain)
    if kind == "st":
        L = np.asarray(DEFAULT_DERIVATIVE_BOUND, dtype=float) * gain
        return SuperTwistingObserver(model, SuperTwistingGains.from_derivative_bound(L))
    raise ValueError(f"unknown observer kind {kind!r}")


def replay(rec: Recording, kind: str, gain: float, model=None) -> np.ndarray:
    """Estimated f_z (K+1, N) from replaying `rec` through a fresh observer per agent (0 at index 0)."""
    if model is None:
        from coop_aerial_env.dynamics.robot_model import RobotModel
        from coop_aerial_env.sim.vehicle import load_vehicle

        model = RobotModel(load_vehicle().urdf_path)
    n_k, n = rec.fz_true.shape
    out = np.zeros((n_k, n))
    for i in range(n):
        q0, v0 = model.from_paper(rec.q[0, i], rec.qdot[0, i])
        obs = make_observer(model, kind, gain)
        obs.reset(q0, v0)
        for k in range(1, n_k):
            q, v = model.from_paper(rec.q[k, i], rec.qdot[k, i])
            tau_hat = obs.update(q, v, rec.tau[k, i], rec.dt)
            f, _ = grasp_wrench(model, q, tau_hat)
            out[k, i] = f[2]
    return out


def convergence_time(t: np.ndarray, est: np.ndarray, true: np.ndarray, tol: float = CONVERGENCE_TOL) -> float:
    """First time after which |est - true| <= tol |true| holds to the end (per column, worst column).
    Returns inf if the last sample is outside the band."""
    worst = 0.0
    for i in range(true.shape[1]):
        bad = np.abs(est[:, i] - true[:, i]) > tol * np.abs(true[:, i])
        if not bad.any():
            continue
        last = int(np.nonzero(bad)[0][-1])
        if last == len(t) - 1:
            return math.inf
        worst = max(worst, float(t[last + 1]))
    return worst


def _ratio_at_equal_tconv(rows: list[dict], n_points: int = 4) -> list[dict]:
    """Per (scenario, noise): interpolate log(rms) vs t_conv per observer; ratio ST / FO at common t."""
    out = []
    keys = sorted({(r["scenario"], r["noise"]) for r in rows})
    for sc, nz in keys:
        curves = {}
        for kind in ("fo", "st"):
            pts = sorted((r["t_conv_s"], r["rms_N"]) for r in rows
                         if r["scenario"] == sc and r["noise"] == nz and r["observer"] == kind
                         and np.isfinite(r["t_conv_s"]) and np.isfinite(r["rms_N"]) and r["rms_N"] > 0)
            if len(pts) >= 2:
                tc, e = np.array(pts).T
                tc, idx = np.unique(tc, return_index=True)
                curves[kind] = (tc, np.log(e[idx]))
        if len(curves) < 2 or len(curves["fo"][0]) < 2 or len(curves["st"][0]) < 2:
            continue
        lo = max(curves["fo"][0][0], curves["st"][0][0])
        hi = min(curves["fo"][0][-1], curves["st"][0][-1])
        if hi <= lo:
            out.append({"scenario": sc, "noise": nz, "t_conv_s": math.nan, "rms_fo_N": math.nan,
                        "rms_st_N": math.nan, "ratio_st_fo": math.nan, "note": "no overlap of t_conv ranges"})
            continue
        for tq in np.linspace(lo, hi, n_points):
            e_fo = float(np.exp(np.interp(tq, *curves["fo"])))
            e_st = float(np.exp(np.interp(tq, *curves["st"])))
            out.append({"scenario": sc, "noise": nz, "t_conv_s": float(tq), "rms_fo_N": e_fo,
                        "rms_st_N": e_st, "ratio_st_fo": e_st / e_fo, "note": ""})
    return out


def run_study(scenarios=("two_bar", "three_triangle"), noises=("none", "paper"), fo_gains=DEFAULT_FO_GAINS,
              st_bounds=DEFAULT_ST_BOUNDS, seeds=(0, 1, 2), duration=25.0, out_dir=None, settle=SETTLE,
              verbose=False) -> list[dict]:
    """Run the study; return one row per (scenario, noise, observer, gain):
    {scenario, noise, observer ("fo"/"st"), gain, rms_N, t_conv_s, fz_share_N, n_episodes, crashed}.
    The equal-convergence-time comparison is attached as `run_study.last_comparison` and, with
    out_dir, written with the table (study.md) and the plot (error_vs_convergence.png)."""
    from coop_aerial_env.dynamics.robot_model import RobotModel
    from coop_aerial_env.sim.vehicle import load_vehicle

    model = RobotModel(load_vehicle().urdf_path)
    settle = min(settle, 0.5 * duration)
    noises = tuple(noises)
    replay_noises = tuple(dict.fromkeys(("none",) + noises))  # noise-free always needed for t_conv
    t0 = time.perf_counter()
    # results[(sc, noise, kind, gain)] -> list of (rms_sq_sum, count, t_conv, share)
    acc: dict = {}
    crashes: dict = {}
    for sc in scenarios:
        for seed in seeds:
            for nz in replay_noises:
                rec = record_episode(sc, nz, seed, duration)
                if verbose:
                    print(f"[{time.perf_counter() - t0:6.1f} s] recorded {sc} noise={nz} seed={seed}"
                          f" ({len(rec.t) - 1} steps{', crash ' + rec.crashed if rec.crashed else ''})",
                          file=sys.stderr)
                if rec.crashed:
                    crashes[(sc, nz)] = crashes.get((sc, nz), 0) + 1
                mask = rec.t >= settle
                for kind, gains in (("fo", fo_gains), ("st", st_bounds)):
                    for g in gains:
                        est = replay(rec, kind, float(g), model)
                        err = est[mask] - rec.fz_true[mask]
                        tc = convergence_time(rec.t, est, rec.fz_true) if nz == "none" else math.nan
                        share = float(np.mean(np.abs(rec.fz_true[mask]))) if mask.any() else math.nan
                        acc.setdefault((sc, nz, kind, float(g)), []).append(
                            (float(np.sum(err ** 2)), err.size, tc, share, seed))
    rows = []
    for sc in scenarios:
        for nz in noises:
            for kind, gains in (("fo", fo_gains), ("st", st_bounds)):
                for g in gains:
                    items = acc[(sc, nz, kind, float(g))]
                    ssum = sum(x[0] for x in items)
                    cnt = sum(x[1] for x in items)
                    tcs = [x[2] for x in acc[(sc, "none", kind, float(g))]]
                    rows.append({
                        "scenario": sc, "noise": nz, "observer": kind, "gain": float(g),
                        "rms_N": math.sqrt(ssum / cnt) if cnt else math.nan,
                        "t_conv_s": float(np.mean(tcs)) if tcs else math.nan,
                        "fz_share_N": float(np.mean([x[3] for x in items])),
                        "n_episodes": len(items), "crashed": crashes.get((sc, nz), 0),
                    })
    comparison = _ratio_at_equal_tconv(rows)
    run_study.last_comparison = comparison
    run_study.last_elapsed = time.perf_counter() - t0
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / "study.md").write_text(format_table(rows, comparison))
        _plot(rows, out / "error_vs_convergence.png")
    return rows


run_study.last_comparison = []
run_study.last_elapsed = math.nan


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = sorted({r["scenario"] for r in rows})
    fig, axes = plt.subplots(1, len(scenarios), figsize=(6 * len(scenarios), 4.5), squeeze=False)
    for ax, sc in zip(axes[0], scenarios):
        for nz, ls in (("none", "--"), ("paper", "-")):
            for kind, col, label in (("fo", "tab:blue", "first-order K"), ("st", "tab:red", "super-twisting L x")):
                pts = [(r["t_conv_s"], r["rms_N"], r["gain"]) for r in rows
                       if r["scenario"] == sc and r["noise"] == nz and r["observer"] == kind]
                pts = [p for p in pts if np.isfinite(p[0])]
                if not pts:
                    continue
                pts.sort()
                tc, e, g = zip(*pts)
                ax.plot(tc, e, ls, marker="o", color=col, label=f"{label}, noise={nz}")
                for x, y, gg in zip(tc, e, g):
                    ax.annotate(f"{gg:g}", (x, y), fontsize=7, textcoords="offset points", xytext=(3, 3))
        ax.set_xlabel("convergence time to 5 % (noise-free), s")
        ax.set_ylabel("RMS f_z error after settling, N")
        ax.set_yscale("log")
        ax.set_title(sc)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def format_table(rows: list[dict], comparison: list[dict] | None = None) -> str:
    lines = ["| scenario | noise | observer | gain | RMS f_z error (N) | t_conv 5 % (s) | mean true f_z (N) | episodes |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        name = "first-order K" if r["observer"] == "fo" else "super-twisting L x"
        lines.append(f"| {r['scenario']} | {r['noise']} | {name} | {r['gain']:g} | {r['rms_N']:.4f} | "
                     f"{r['t_conv_s']:.2f} | {r['fz_share_N']:.3f} | {r['n_episodes']}"
                     f"{' (crash ' + str(r['crashed']) + ')' if r['crashed'] else ''} |")
    if comparison:
        lines += ["", "At equal convergence time (log-linear interpolation of RMS error vs t_conv):", "",
                  "| scenario | noise | t_conv (s) | RMS FO (N) | RMS ST (N) | ST / FO |", "|---|---|---|---|---|---|"]
        for c in comparison:
            lines.append(f"| {c['scenario']} | {c['noise']} | {c['t_conv_s']:.2f} | {c['rms_fo_N']:.4f} | "
                         f"{c['rms_st_N']:.4f} | {c['ratio_st_fo']:.3f} |{(' ' + c['note']) if c['note'] else ''}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenarios", nargs="+", default=["two_bar", "three_triangle"])
    ap.add_argument("--noises", nargs="+", default=["none", "paper"])
    ap.add_argument("--fo-gains", nargs="+", type=float, default=list(DEFAULT_FO_GAINS))
    ap.add_argument("--st-bounds", nargs="+", type=float, default=list(DEFAULT_ST_BOUNDS),
                    help="scales of DEFAULT_DERIVATIVE_BOUND")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--duration", type=float, default=25.0)
    ap.add_argument("--settle", type=float, default=SETTLE)
    ap.add_argument("--out-dir", default=None)
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    rows = run_study(a.scenarios, a.noises, a.fo_gains, a.st_bounds, a.seeds, a.duration, a.out_dir,
                     settle=a.settle, verbose=not a.quiet)
    print(format_table(rows, run_study.last_comparison))
    print(f"elapsed {run_study.last_elapsed:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
