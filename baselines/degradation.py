"""How the scripted baseline and each estimator degrade under faults: `coop-aerial degradation`.

    coop-aerial degradation --out out/degradation [--scenario two_bar] [--seeds 3]
        [--sweeps wind,gusts,comm_drop,comm_delay,rotor,sensor_outliers,payload_mass]
        [--variants paper,first_order,improved,nominal] [--batch 8] [--grasp tree]
        [--workers N] [--backend local|ray] [--address ADDR] [--task-timeout S]

For every sweep (`SWEEPS`: one fault or disturbance at a few levels, the first level the nominal
condition), every baseline variant (`baselines.policy.VARIANTS`: its own estimators) and N seeds
(episode seeds 0..N-1, the same seeds at every point so that the points differ by the fault only),
the episode is flown on the vector env with that fault (`coop_aerial_env.sim.faults`), the
variant acting on its own estimates. Recorded per episode: success (payload within 0.1 m of the
goal at the end, no crash), crash, tracking RMSE (m), each of the variant's estimators' window
errors E_ae (t >= t_eval, against the ground truth - after a mass step, the new mass) and, for
a mass step, each mass estimator's tracking time: the time from the step until every agent's
estimate stays within `SETTLE_FRACTION` of |delta| (or 0.05 kg) of the new mass to the episode's
end, for at least `SETTLE_HOLD` s (NaN: not so within the episode), and the estimates' series
(20 Hz) for re-analysis.

Resumable: every (condition, variant, seed) episode is one JSON file in
`DIR/episodes/<condition>/<variant>/seed_<s>.json` (condition: `nominal` or a digest of its
disturbances and faults, so that equal conditions of two sweeps are flown once), written when it
ends (to a temporary name, then renamed); a rerun flies only the missing ones. `DIR/degradation.json` aggregates them (means
with 95 % confidence intervals: Wilson for the success rate, a seeded percentile bootstrap of the
mean for the rest), `DIR/degradation.md` tabulates them and `DIR/<sweep>.png` plots them (bands:
the intervals). docs/degradation.md has a
measured run.

Where the episodes fly: by default in this process, one point after the other, each episode saved
as it ends. `--workers N` (N > 1) or `--backend ray [--address ADDR]` (docs/ray.md) cut the missing
episodes into jobs (`Job`: one point's seeds, at most `--batch` of them, no more than an even share
of the workers') flown by the local pool's N processes or as Ray tasks (`fly_job`); a job's episodes
are saved here when it returns. The records do not depend on where or with which others an episode
flies (each is seeded on its own, its record's index is its seed): only their `wall_time` differs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

SETTLE_FRACTION = 0.2   # of |delta|: a mass estimate within it (or SETTLE_FLOOR) has tracked the step
SETTLE_FLOOR = 0.05     # kg
SETTLE_HOLD = 1.0       # s: the estimate must stay in the band at least this long before the episode ends
FAULT_TIME = 12.0       # s: when the mid-mission faults (rotor, mass step) start (transport phase)
VARIANTS = ("paper", "first_order", "improved", "nominal")


@dataclasses.dataclass(frozen=True)
class Sweep:
    """One fault at several levels: `unit`, the levels, and per level (disturbances, faults)."""

    name: str
    label: str
    unit: str
    levels: tuple
    make: object  # level -> (disturbances dict or None, faults list or None)


def _wind(v):
    return ({"wind": [float(v), 0.0, 0.0]}, []) if v else (None, [])


def _gusts(v):
    return {"wind": [2.0, 0.0, 0.0], **({"gusts": float(v)} if v else {})}, []


def _comm_drop(v):
    return None, ([{"kind": "comm", "drop": float(v)}] if v else [])


def _comm_delay(v):
    return None, ([{"kind": "comm", "delay": float(v)}] if v else [])


def _rotor(v):
    return None, ([{"kind": "rotor", "agent": 1, "rotor": 0, "efficiency": float(v), "start": FAULT_TIME}]
                  if v < 1.0 else [])


def _outliers(v):
    return None, ([{"kind": "sensor", "agent": 1, "channel": "position", "mode": "outliers", "rate": float(v),
                    "scale": 0.5}] if v else [])


def _mass(v):
    return None, ([{"kind": "payload_mass", "delta": float(v), "start": FAULT_TIME}] if v else [])


SWEEPS = {s.name: s for s in (
    Sweep("wind", "steady wind along x", "m/s", (0.0, 2.0, 4.0, 6.0), _wind),
    Sweep("gusts", "Dryden gust intensity (2 m/s mean wind)", "m/s rms", (0.0, 0.5, 1.0, 2.0), _gusts),
    Sweep("comm_drop", "message drop probability, every link", "-", (0.0, 0.1, 0.25, 0.5), _comm_drop),
    Sweep("comm_delay", "message delay, every link", "s", (0.0, 0.05, 0.1, 0.2), _comm_delay),
    Sweep("rotor", f"efficiency of agent 1's rotor 0 from t = {FAULT_TIME:g} s", "-", (1.0, 0.8, 0.6, 0.4), _rotor),
    Sweep("sensor_outliers", "position outlier rate, agent 1 (0.5 m spikes)", "per step", (0.0, 0.01, 0.05, 0.2),
          _outliers),
    Sweep("payload_mass", f"payload mass step at t = {FAULT_TIME:g} s (0.5 kg payload)", "kg",
          (0.0, -0.25, -0.125, 0.125, 0.25), _mass),
)}


def condition_key(disturbances: dict | None, faults: list | None) -> str:
    """'nominal' (no disturbance, no fault), else a digest of the disturbances and faults."""
    import hashlib

    if not disturbances and not faults:
        return "nominal"
    text = json.dumps([disturbances or {}, faults or []], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def point_key(sweep: Sweep, level: float) -> str:
    """The folder name of a condition: 'nominal', or a digest of its disturbances and faults (so
    that two sweeps' equal conditions - every sweep's no-fault level, the gusts' zero and the wind's
    2 m/s - are flown once)."""
    return condition_key(*sweep.make(level))


def mass_step(faults: list | None) -> tuple[float, float]:
    """(delta kg, start s) of the payload mass steps in `faults`: their summed delta, the first's
    start (0.0, FAULT_TIME without one)."""
    steps = [f for f in (faults or []) if f["kind"] == "payload_mass"]
    if not steps:
        return 0.0, FAULT_TIME
    return float(sum(f.get("delta", 0.0) for f in steps)), float(min(f.get("start", 0.0) for f in steps))


def episode_path(out: Path, sweep: Sweep, level: float, variant: str, seed: int) -> Path:
    return out / "episodes" / point_key(sweep, level) / variant / f"seed_{seed}.json"


def _plain(x):
    """numpy scalars and arrays as JSON numbers and lists."""
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def _atomic_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=True, default=_plain))
    os.replace(tmp, path)


# ------------------------------------------------------------------ flying
def settle_time(t: np.ndarray, est: np.ndarray, true: np.ndarray, t0: float, delta: float) -> float:
    """s from t0 until `est` (T,) or (T, N) (every column) stays within the band of `true` (T,)."""
    after = t >= t0 - 1e-9
    if not after.any():
        return math.nan
    e = np.asarray(est, dtype=float).reshape(len(t), -1)
    tr = np.asarray(true, dtype=float).reshape(len(t), -1)
    err = np.abs(e - tr)  # (T, values): every agent's estimate against the truth
    ok = np.all(np.isfinite(err) & (err <= max(SETTLE_FRACTION * abs(delta), SETTLE_FLOOR)), axis=1)
    ta, oka = t[after], ok[after]
    bad = np.flatnonzero(~oka)
    if len(bad) == 0:
        return float(ta[0] - t0)
    if bad[-1] == len(ta) - 1 or ta[-1] - ta[bad[-1] + 1] < SETTLE_HOLD - 1e-9:
        return math.nan  # never in the band, or only in the episode's last SETTLE_HOLD s
    return float(ta[bad[-1] + 1] - t0)


def entry_time(t: np.ndarray, est: np.ndarray, true: np.ndarray, t0: float, delta: float) -> float:
    """s from t0 until every agent's estimate first enters the band of `settle_time` (NaN: never)."""
    t = np.asarray(t, dtype=float)
    e = np.asarray(est, dtype=float).reshape(len(t), -1)
    err = np.abs(e - np.asarray(true, dtype=float).reshape(len(t), -1))
    ok = np.all(np.isfinite(err) & (err <= max(SETTLE_FRACTION * abs(delta), SETTLE_FLOOR)), axis=1) & (t >= t0 - 1e-9)
    hit = np.flatnonzero(ok)
    return float(t[hit[0]] - t0) if len(hit) else math.nan


def fly_point(scenario: str, sweep: Sweep, level: float, variant: str, seeds, batch: int, grasp: str,
              t_eval: float, noise="paper", on_episode=None, conditions=None) -> list[dict]:
    """Fly `seeds` at one (sweep, level, variant) on a vector env of min(batch, len(seeds)) teams;
    each episode's result dict to `on_episode(seed, result)` as it ends; all returned.
    conditions: (disturbances, faults) as `sweep.make(level)` gave them in the caller's process
    (default: made here); a mass step's tracking time counts from its fault's `start`."""
    import coop_aerial_env
    from baselines.evaluation.episode import EpisodeSettings, run_episodes
    from baselines.evaluation.policies import make_batch_policy
    from baselines.evaluation.runner import make_batch_pipeline
    from coop_aerial_env.estimation import registry

    disturbances, faults = sweep.make(level) if conditions is None else conditions
    condition = condition_key(disturbances, faults)
    k = max(1, min(int(batch), len(seeds)))
    venv = coop_aerial_env.vector_env(scenario, num_envs=k, autoreset_mode="disabled", infos="full", noise=noise,
                                      grasp=grasp, disturbances=disturbances, faults=faults)
    results = []
    try:
        policy = make_batch_policy(variant, venv)
        own = policy.own_config
        methods = tuple(own.method_names) if own is not None else ()
        methods = tuple(m for m in methods if registry.get(m).quantity != "heading")
        quantities = {m: registry.get(m).quantity for m in methods}
        pipeline = make_batch_pipeline(venv, k, own) if own is not None else None
        delta, t_step = mass_step(faults)

        def done(rec):
            r = rec.summary()
            r["variant"], r["condition"] = variant, condition
            r["sweep"], r["level"] = sweep.name, level
            r["disturbances"], r["faults"] = disturbances, faults
            r["errors"] = {m: {c: {"E_ae": v["E_ae"], "E_me": v["E_me"]} for c, v in comp.items()}
                           for m, comp in r["errors"].items()}
            if delta and "t" in rec.series:
                r["settle_time"], r["mass_series"] = {}, {"t": np.asarray(rec.series["t"]).tolist()}
                for m in methods:
                    q = quantities[m]
                    if q == "mass" and f"est/{m}" in rec.series and f"true/{q}" in rec.series:
                        r["settle_time"][m] = settle_time(rec.series["t"], rec.series[f"est/{m}"],
                                                          rec.series[f"true/{q}"], t_step, delta)
                        r["mass_series"][m] = np.asarray(rec.series[f"est/{m}"]).tolist()
                        r["mass_series"]["true"] = np.asarray(rec.series[f"true/{q}"]).tolist()
            results.append(r)
            if on_episode is not None:
                on_episode(rec.seed, r)

        # the record's index is its seed: the same record whichever seeds fly beside it
        run_episodes(venv, policy, pipeline, methods, quantities, [int(s) for s in seeds], [int(s) for s in seeds],
                     EpisodeSettings(t_eval=t_eval, record_hz=20.0), shared=pipeline is not None,
                     on_record=done)
    finally:
        venv.close()
    return results


@dataclasses.dataclass(frozen=True)
class Job:
    """One job of a backend (`baselines/evaluation/backends.py`): the episodes `seeds` of one
    (sweep, level, variant), flown at once on a vector env of len(seeds) teams. `conditions`: the
    (disturbances, faults) made in the driver, so that the worker flies what the driver names."""

    scenario: str
    sweep: Sweep
    level: float
    variant: str
    seeds: tuple
    grasp: str
    t_eval: float
    conditions: tuple

    def describe(self) -> str:
        seeds = f"seeds {self.seeds[0]}..{self.seeds[-1]}" if len(self.seeds) > 1 else f"seed {self.seeds[0]}"
        return f"{self.sweep.name}={self.level:g} {self.variant} {seeds}"


def fly_job(job: Job) -> list[tuple[int, dict]]:
    """A backend's job, in a worker process: the (seed, result) of each of its episodes, in the
    order they ended (`fly_point`)."""
    got: list[tuple[int, dict]] = []
    fly_point(job.scenario, job.sweep, job.level, job.variant, list(job.seeds), len(job.seeds), job.grasp,
              job.t_eval, on_episode=lambda s, r: got.append((int(s), r)), conditions=job.conditions)
    return got


# ------------------------------------------------------------------ statistics
def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return math.nan, math.nan
    p = successes / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, c - h), min(1.0, c + h)


def mean_ci(values) -> dict:
    """Mean and a seeded percentile-bootstrap 95 % interval of the finite values."""
    from baselines.evaluation.metrics import bootstrap_ci

    x = np.array([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"mean": math.nan, "low": math.nan, "high": math.nan, "n": 0}
    low, high = bootstrap_ci(x, statistic=np.mean, n_resamples=1000)
    return {"mean": float(x.mean()), "low": float(low), "high": float(high), "n": int(x.size)}


def _entry_time(episode: dict, method: str) -> float:
    """`entry_time` of `method` in a saved episode, from its mass step's start."""
    delta, t_step = mass_step(episode.get("faults"))
    ms = episode["mass_series"]
    return entry_time(ms["t"], ms[method], ms["true"], t_step, delta)


def aggregate(out: Path, sweeps, variants, seeds) -> dict:
    """degradation.json's content from the episode files present."""
    table: dict = {"seeds": list(seeds), "variants": list(variants), "sweeps": {}}
    for sw in sweeps:
        entry = {"label": sw.label, "unit": sw.unit, "levels": list(sw.levels), "variants": {}}
        for v in variants:
            rows = []
            for level in sw.levels:
                eps = []
                for s in seeds:
                    p = episode_path(out, sw, level, v, s)
                    if p.is_file():
                        eps.append(json.loads(p.read_text()))
                n = len(eps)
                if n == 0:
                    continue
                wins = sum(bool(e["success"]) for e in eps)
                row = {"level": level, "episodes": n, "success_rate": wins / n if n else math.nan,
                       "success_ci": list(wilson(wins, n)),
                       "crashes": sorted({e["crash"] for e in eps if e["crash"]}),
                       "tracking_rmse": mean_ci([e["tracking_rmse"] for e in eps]),
                       "final_error": mean_ci([e["final_error"] for e in eps]), "errors": {}}
                methods = sorted({m for e in eps for m in e["errors"]})
                for m in methods:
                    comps = sorted({c for e in eps for c in e["errors"].get(m, {})})
                    row["errors"][m] = {c: mean_ci([e["errors"].get(m, {}).get(c, {}).get("E_ae") for e in eps])
                                        for c in comps}
                settle = sorted({m for e in eps for m in e.get("settle_time", {})})
                if settle:
                    row["settle_time"] = {m: mean_ci([e["settle_time"].get(m) for e in eps]) for m in settle}
                    row["entry_time"] = {m: mean_ci([_entry_time(e, m) for e in eps if m in e.get("mass_series", {})])
                                         for m in settle}
                    row["settled"] = {m: int(sum(np.isfinite(e["settle_time"].get(m, math.nan)) for e in eps))
                                      for m in settle}
                rows.append(row)
            entry["variants"][v] = rows
        table["sweeps"][sw.name] = entry
    return table


def _fmt(ci: dict, digits: int = 3) -> str:
    if not ci or ci.get("n", 0) == 0 or not np.isfinite(ci["mean"]):
        return "-"
    return f"{ci['mean']:.{digits}f} [{ci['low']:.{digits}f}, {ci['high']:.{digits}f}]"


def markdown(table: dict) -> str:
    """The table as Markdown: per sweep, per variant and level, the success rate (of n), the
    tracking RMSE and each estimator's E_ae (mean [95 % interval]); mass tracking times."""
    lines = []
    for name, sw in table["sweeps"].items():
        lines += [f"### {name}: {sw['label']} ({sw['unit']})", ""]
        methods = sorted({m for rows in sw["variants"].values() for r in rows for m in r["errors"]})
        comps = [(m, c) for m in methods for c in sorted({c for rows in sw["variants"].values() for r in rows
                                                          for c in r["errors"].get(m, {})})]
        settle = sorted({m for rows in sw["variants"].values() for r in rows for m in r.get("settle_time", {})})
        head = ["variant", "level", "success", "tracking RMSE (m)"] + [f"{m} {c} E_ae" for m, c in comps] + \
            [f"{m} time to the band (s)" for m in settle] + [f"{m} time to stay in it (s), of n" for m in settle]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for v, rows in sw["variants"].items():
            for r in sorted(rows, key=lambda r: r["level"]):
                cells = [v, f"{r['level']:g}", f"{r['success_rate']:.2f} of {r['episodes']}"
                         + (f" ({', '.join(r['crashes'])})" if r["crashes"] else ""),
                         _fmt(r["tracking_rmse"])]
                cells += [_fmt(r["errors"].get(m, {}).get(c)) for m, c in comps]
                cells += [_fmt(r.get("entry_time", {}).get(m), 1) if m in r.get("entry_time", {}) else "-"
                          for m in settle]
                cells += [(_fmt(r["settle_time"][m], 1) + f", {r['settled'][m]} of {r['episodes']}")
                          if m in r.get("settle_time", {}) else "-" for m in settle]
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


# ------------------------------------------------------------------ figures
def _component_of(quantity_errors: dict) -> str | None:
    for c in ("mass", "value", "x", "all"):
        if c in quantity_errors:
            return c
    return next(iter(quantity_errors), None)


def plot(table: dict, out: Path) -> list[Path]:
    """One PNG per sweep: success rate, tracking RMSE, the mass estimators' E_ae (and for the
    mass step their tracking time), each against the level, bands = 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    colours = {"paper": "C0", "first_order": "C1", "improved": "C2", "nominal": "C3"}
    for name, sw in table["sweeps"].items():
        has_settle = any("settle_time" in r for rows in sw["variants"].values() for r in rows)
        panels = 4 if has_settle else 3
        fig, axes = plt.subplots(1, panels, figsize=(4.2 * panels, 3.4))
        for v, rows in sw["variants"].items():
            if not rows:
                continue
            x = np.array([r["level"] for r in rows], dtype=float)
            order = np.argsort(x)
            c = colours.get(v, None)
            sr = np.array([r["success_rate"] for r in rows])[order]
            ci = np.array([r["success_ci"] for r in rows])[order]
            axes[0].plot(x[order], sr, "o-", color=c, label=v)
            axes[0].fill_between(x[order], ci[:, 0], ci[:, 1], color=c, alpha=0.12)
            m = np.array([r["tracking_rmse"]["mean"] for r in rows])[order]
            lo = np.array([r["tracking_rmse"]["low"] for r in rows])[order]
            hi = np.array([r["tracking_rmse"]["high"] for r in rows])[order]
            axes[1].plot(x[order], m, "o-", color=c, label=v)
            axes[1].fill_between(x[order], lo, hi, color=c, alpha=0.15)
            methods = sorted({mm for r in rows for mm in r["errors"] if mm.startswith("mass")})
            for mm in methods:
                comp = _component_of(next(r["errors"][mm] for r in rows if mm in r["errors"]))
                vals = [r["errors"].get(mm, {}).get(comp, {"mean": np.nan, "low": np.nan, "high": np.nan})
                        for r in rows]
                me = np.array([e["mean"] for e in vals])[order]
                axes[2].plot(x[order], me, "o-", color=c, label=f"{mm} ({v})")
                axes[2].fill_between(x[order], np.array([e["low"] for e in vals])[order],
                                     np.array([e["high"] for e in vals])[order], color=c, alpha=0.15)
                if has_settle:
                    st = [r.get("settle_time", {}).get(mm, {"mean": np.nan, "low": np.nan, "high": np.nan})
                          for r in rows]
                    axes[3].plot(x[order], np.array([e["mean"] for e in st])[order], "o-", color=c,
                                 label=f"{mm} ({v})")
                    axes[3].fill_between(x[order], np.array([e["low"] for e in st])[order],
                                         np.array([e["high"] for e in st])[order], color=c, alpha=0.15)
        axes[0].set_ylabel("success rate")
        axes[0].set_ylim(-0.05, 1.05)
        axes[1].set_ylabel("tracking RMSE (m)")
        axes[2].set_ylabel("mass estimate E_ae (kg)")
        if has_settle:
            axes[3].set_ylabel("mass tracking time (s)")
        for ax in axes:
            ax.set_xlabel(f"{sw['label']} ({sw['unit']})", fontsize=8)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=7)
        axes[2].legend(fontsize=6)
        fig.suptitle(f"{name}: {len(table['seeds'])} seeds per point, 95 % intervals", fontsize=9)
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def _flown_levels(out: Path, sweep: Sweep) -> set:
    """The levels of `sweep` with an episode in `out` (read from the records)."""
    found = set()
    root = out / "episodes"
    if not root.is_dir():
        return found
    for path in root.glob("*/*/seed_*.json"):
        try:
            r = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if r.get("sweep") == sweep.name:
            found.add(float(r["level"]))
    return found


# ------------------------------------------------------------------ the command
def run(out, scenario="two_bar", sweeps=tuple(SWEEPS), variants=VARIANTS, seeds=3, batch=8, grasp="tree",
        t_eval=None, progress=True, figures=True, levels=None, workers=None, backend=None) -> dict:
    """Fly every missing episode, then write degradation.json (every episode in `out`, also of
    earlier runs with other sweeps, variants or levels) and the figures; returns the table.
    `levels`: the levels to fly instead of the sweep's (one sweep only).
    workers: None or 1 without a backend flies in this process, point after point (each episode
    saved as it ends); N > 1 in the local pool's N processes. backend: an entered backend of
    `baselines/evaluation/backends.py` (Ray: each `Job` a task; workers then the jobs wanted at
    once, default the backend's parallelism). Jobs: each point's missing seeds in chunks of at most
    `batch`, no larger than an even share of the workers' (`runner.chunks`); saved here as each returns."""
    from baselines.evaluation import metrics
    from baselines.evaluation.runner import check_workers, chunks

    out = Path(out)
    chosen = [SWEEPS[s] for s in sweeps]
    if levels is not None:
        if len(chosen) != 1:
            raise ValueError(f"levels are for one sweep, currently {len(chosen)} sweeps")
        chosen = [dataclasses.replace(chosen[0], levels=tuple(float(v) for v in levels))]
    seed_list = list(range(int(seeds)))
    t_eval = metrics.DEFAULT_T_EVAL if t_eval is None else float(t_eval)
    workers = check_workers(workers)
    out.mkdir(parents=True, exist_ok=True)
    ident = {"scenario": scenario, "grasp": grasp, "t_eval": t_eval}
    ident_path = out / "run.json"
    if ident_path.is_file():
        old = json.loads(ident_path.read_text())
        diff = sorted(k for k in ident if old.get(k) != ident[k])
        if diff:
            raise ValueError(f"--out {str(out)!r} holds a degradation run with other {diff}: "
                             f"{ {k: old.get(k) for k in diff} }; choose another folder")
    else:
        _atomic_json(ident_path, ident)
    todo, seen = [], set()
    for sw in chosen:
        for level in sw.levels:
            for v in variants:
                if (point_key(sw, level), v) not in seen:
                    seen.add((point_key(sw, level), v))
                    todo.append((sw, level, v))
    t0 = time.perf_counter()
    points = [(i, sw, level, v, [s for s in seed_list if not episode_path(out, sw, level, v, s).is_file()])
              for i, (sw, level, v) in enumerate(todo)]
    points = [p for p in points if p[4]]
    if backend is None and (workers or 1) == 1:   # this process, point after point
        for i, sw, level, v, missing in points:
            if progress:
                print(f"[{i + 1}/{len(todo)}] {sw.name}={level:g} {v}: {len(missing)} episode(s) "
                      f"({time.perf_counter() - t0:.0f} s so far)", file=sys.stderr, flush=True)
            fly_point(scenario, sw, level, v, missing, batch, grasp, t_eval,
                      on_episode=lambda s, r, sw=sw, level=level, v=v: _atomic_json(
                          episode_path(out, sw, level, v, s), r))
    elif points:
        from baselines.evaluation.backends import LocalPool

        wanted = workers or backend.parallelism()
        share = -(-wanted // len(points))   # chunks per point so that every worker gets work
        jobs = [Job(scenario, sw, level, v, tuple(c), grasp, t_eval, tuple(sw.make(level)))
                for _, sw, level, v, missing in points for c in chunks(missing, batch, share)]
        pool = backend if backend is not None else LocalPool(wanted)
        done = [0, 0]   # jobs, episodes

        def save(job: Job, results) -> None:
            for s, r in results:
                _atomic_json(episode_path(out, job.sweep, job.level, job.variant, s), r)
            done[0] += 1
            done[1] += len(results)
            if progress:
                print(f"[{done[0]}/{len(jobs)} jobs] {job.describe()}: saved ({done[1]} episode(s), "
                      f"{time.perf_counter() - t0:.0f} s so far)", file=sys.stderr, flush=True)

        if progress:
            print(f"{sum(len(p[4]) for p in points)} episode(s) of {len(points)} point(s) in {len(jobs)} job(s), "
                  f"{pool.name} backend, {wanted} at once", file=sys.stderr, flush=True)
        pool.map(fly_job, jobs, save, Job.describe)
    # the table: every sweep and variant with episodes in the folder, at the sweep's levels and any
    # level flown (a merged view of the runs into this folder)
    table = aggregate(out, [dataclasses.replace(sw, levels=tuple(sorted(set(sw.levels) | _flown_levels(out, sw))))
                            for sw in SWEEPS.values()], VARIANTS, seed_list)
    for sname, entry in table["sweeps"].items():  # a variant flown at the nominal level only: not in that sweep
        sw = SWEEPS[sname]
        entry["variants"] = {v: rows for v, rows in entry["variants"].items()
                             if any(point_key(sw, r["level"]) != "nominal" for r in rows)}
    table["sweeps"] = {k: v for k, v in table["sweeps"].items() if any(v["variants"].values())}
    table["variants"] = [v for v in VARIANTS if any(e["variants"].get(v) for e in table["sweeps"].values())]
    table.update(ident)
    _atomic_json(out / "degradation.json", table)
    tmp = out / f"degradation.md.tmp{os.getpid()}"
    tmp.write_text(markdown(table))
    os.replace(tmp, out / "degradation.md")
    if figures:
        plot(table, out)
    return table


def main(argv=None) -> int:
    import contextlib

    from baselines.evaluation.backends import add_backend_options, backend_from_args
    from baselines.evaluation.cli import positive_int
    from baselines.evaluation.runner import WorkerDied
    from coop_aerial_env.cli import ArgumentParser, add_grasp_option, check_writable_dir, has_modules

    parser = ArgumentParser(prog="coop-aerial degradation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="output folder (resumable)")
    parser.add_argument("--scenario", default="two_bar")
    parser.add_argument("--seeds", type=int, default=3, help="episodes per point (seeds 0..N-1)")
    parser.add_argument("--sweeps", default=",".join(SWEEPS), help=f"comma-separated, of {', '.join(SWEEPS)}")
    parser.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    parser.add_argument("--batch", type=int, default=8, help="episodes flown at once (vector env teams)")
    parser.add_argument("--t-eval", type=float, default=None, help="s, start of the estimators' error window")
    parser.add_argument("--levels", default=None, help="comma-separated levels to fly instead of the sweep's "
                        "(with one --sweeps name)")
    add_grasp_option(parser)
    parser.add_argument("--workers", type=positive_int, default=None, metavar="N",
                        help="local: worker processes (default 1: this process, each episode saved as it ends); "
                             "ray: the local Ray's CPUs (default all cores), on a cluster the jobs wanted at once "
                             "(default its CPUs)")
    add_backend_options(parser)
    args = parser.parse_args(argv)
    sweeps = [s.strip() for s in args.sweeps.split(",") if s.strip()]
    bad = [s for s in sweeps if s not in SWEEPS]
    if bad:
        parser.error(f"--sweeps: unknown {bad}; choose from {list(SWEEPS)}")
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        parser.error(f"--variants: unknown {bad}; choose from {list(VARIANTS)}")
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, currently {args.seeds}")
    if args.batch < 1:
        parser.error(f"--batch must be >= 1, currently {args.batch}")
    levels = None
    if args.levels is not None:
        if len(sweeps) != 1:
            parser.error("--levels needs exactly one --sweeps name")
        try:
            levels = [float(v) for v in args.levels.split(",") if v.strip()]
        except ValueError:
            parser.error(f"--levels must be comma-separated numbers, currently {args.levels!r}")
    backend = backend_from_args(args, args.workers)   # ValueError / MissingExtra naming the value: exit 2
    check_writable_dir(args.out)
    figures = has_modules("matplotlib")
    if not figures:
        print("coop-aerial degradation: matplotlib is not installed: no figures will be drawn "
              "(pip install 'coop-aerial-env[plot]')", file=sys.stderr)
    try:
        with backend or contextlib.nullcontext():
            table = run(args.out, args.scenario, sweeps, variants, args.seeds, args.batch, args.grasp, args.t_eval,
                        figures=figures, levels=levels, workers=args.workers, backend=backend)
    except WorkerDied as exc:
        print(f"coop-aerial degradation: error: {exc}; the finished episodes are in {args.out}", file=sys.stderr)
        return 1
    print(f"wrote {Path(args.out) / 'degradation.json'}, degradation.md and "
          + (f"{len(table['sweeps'])} figure(s)" if figures else "no figures (matplotlib is not installed)"))
    return 0


__all__ = ["SWEEPS", "Sweep", "Job", "fly_job", "run", "aggregate", "plot", "settle_time", "wilson", "main"]
