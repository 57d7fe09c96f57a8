"""`results.json`: SPEC.md's results format, its validator, and the Markdown table.

Schema (`FORMAT` = "coop-aerial-results/1"); SPEC.md's keys first, then ours:

    {"scenario": str, "policy": str, "action_mode": "thrust"|"wrench", "noise": str|number,
     "episodes": int, "seed": int,
     "estimators": {method: {component: {"E_ae": {"mean", "std", "n"}, "E_me": {"mean", "std", "n"},
                                         "coverage": fraction}}},
     "tracking_rmse": {"mean", "std"} (m: per episode the RMS of |p_o - p_d| over the WHOLE flown
                      episode, `metrics.tracking_rmse`; mission-check's figure is after the PE phase),
     "success_rate": float in [0, 1],
     "return": {"mean", "std", "iqm", "iqm_ci95": [lo, hi]},
     "format", "frames", "t_eval" (s), "pipeline" (the side-by-side pipeline's preset),
     "grasp" (the env's grasp model, "tree" | "constraint"; absent in results written before the
     option existed: those were flown with "constraint"),
     "estimator_info": {method: {"quantity", "origin", "observer" (the one that fed it)}},
     "crash_rate", "crashes": {reason: count}, "max_internal_force": {"mean", "std"} (N),
     "privileged": bool, "wall_time_s", "episode_wall_time_s", "workers", "versions", "machine",
     "flown_with": {git commit: episodes it flew} (runner.flown_with; null for a run flown before
     it was recorded - `versions` is then the code that finalised the run, which may not be the
     code that flew its episodes)}

`method` is a registry name (coop_aerial_env/estimation/registry.py); components are those of
`episode.COMPONENTS` (mass, com_x, com_y, rho_x, rho_y, rho_z, heading, shares), in the quantity's
unit (kg, m, rad, -). E_ae/E_me are `metrics.window_errors` per run, then mean/std over the n runs
with a finite value (`null` where none). `return` is the team return (sum over steps of the mean
reward over agents); its IQM interval is a seeded percentile bootstrap.
"""

from __future__ import annotations

import json
import math
import os
import platform
from pathlib import Path

import numpy as np

from baselines.evaluation import metrics
from baselines.evaluation.episode import COMPONENTS

__all__ = ["FORMAT", "build_results", "validate_results", "markdown_table", "finalize", "versions", "machine"]

FORMAT = "coop-aerial-results/1"
_COMPONENTS = {c for comps in COMPONENTS.values() for c, _ in comps}
_REQUIRED = ("scenario", "policy", "action_mode", "noise", "episodes", "seed", "estimators", "tracking_rmse",
             "success_rate", "return")


def versions() -> dict:
    import importlib.metadata as md

    import coop_aerial_env

    out = {"coop_aerial_env": coop_aerial_env.__version__, "python": platform.python_version()}
    for pkg in ("numpy", "pybullet", "pin", "gymnasium", "pettingzoo", "stable-baselines3", "torch"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    try:
        import subprocess

        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                              cwd=Path(__file__).resolve().parent)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=5, cwd=Path(__file__).resolve().parent).stdout.strip()
        out["git"] = (head.stdout.strip() + ("+modified" if dirty else "")) or None
    except (OSError, subprocess.SubprocessError):
        out["git"] = None
    return out


def machine() -> dict:
    proc = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                proc = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"system": platform.system(), "machine": platform.machine(), "processor": proc,
            "cpus": os.cpu_count()}


def _summary(values) -> dict:
    s = metrics.summarize(values).as_dict()
    return s


def build_results(config, records: list[dict], privileged: bool = False, wall_time: float | None = None,
                  workers: int | None = None) -> dict:
    """The results dict of `config` (runner.EvalConfig) from its episode records (JSON dicts)."""
    from baselines.evaluation.runner import pipeline_config
    from coop_aerial_env.estimation import registry

    pcfg = pipeline_config(config.pipeline, config.estimators)
    est = {}
    for m in config.estimators:
        q = registry.get(m).quantity
        est[m] = {}
        for comp, _ in COMPONENTS[q]:
            rows = [r["errors"][m][comp] for r in records]
            est[m][comp] = {"E_ae": _summary(row["E_ae"] for row in rows),
                            "E_me": _summary(row["E_me"] for row in rows),
                            "coverage": float(np.mean([row["coverage"] for row in rows])) if rows else None}
    rets = np.array([r["return"] for r in records], dtype=float)
    lo, hi = metrics.bootstrap_ci(rets, metrics.iqm)
    crashes: dict = {}
    for r in records:
        if r["crash"] is not None:
            crashes[r["crash"]] = crashes.get(r["crash"], 0) + 1
    nanless = (lambda v: None if v is None or not math.isfinite(v) else float(v))
    rmse = _summary(r["tracking_rmse"] for r in records)
    ret = _summary(rets)
    return {
        "scenario": str(config.scenario), "policy": config.policy, "action_mode": config.action_mode,
        "noise": config.noise, "episodes": len(records), "seed": int(config.seed),
        "estimators": est,
        "tracking_rmse": {"mean": rmse["mean"], "std": rmse["std"]},
        "success_rate": float(np.mean([r["success"] for r in records])) if records else 0.0,
        "return": {"mean": ret["mean"], "std": ret["std"], "iqm": nanless(metrics.iqm(rets)),
                   "iqm_ci95": [nanless(lo), nanless(hi)]},
        "format": FORMAT, "frames": config.frames, "t_eval": float(config.t_eval),
        "estimator_info": {m: {"quantity": registry.get(m).quantity, "origin": registry.get(m).origin,
                               "observer": pcfg.observer_of(m)} for m in config.estimators},
        "pipeline": config.pipeline,
        "grasp": config.grasp,
        "crash_rate": float(np.mean([r["crash"] is not None for r in records])) if records else 0.0,
        "crashes": crashes,
        "max_internal_force": {k: v for k, v in _summary(r["max_internal_force"] for r in records).items()
                               if k != "n"},
        "privileged": bool(privileged),
        "wall_time_s": nanless(wall_time),
        "episode_wall_time_s": float(sum(r["wall_time"] for r in records)),
        "workers": workers,
        "versions": versions(), "machine": machine(),
    }


def _num_or_null(x, where: str) -> None:
    if x is not None and not (isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)):
        raise ValueError(f"{where} must be a finite number or null, got {x!r}")


def _mean_std(d, where: str) -> None:
    if not isinstance(d, dict) or "mean" not in d or "std" not in d:
        raise ValueError(f"{where} must be an object with 'mean' and 'std', got {d!r}")
    _num_or_null(d["mean"], f"{where}.mean")
    _num_or_null(d["std"], f"{where}.std")
    if d["std"] is not None and d["std"] < 0:
        raise ValueError(f"{where}.std must be >= 0, got {d['std']!r}")


def validate_results(obj: dict) -> dict:
    """Check `obj` against the format; ValueError naming the first bad key. Returns obj."""
    if not isinstance(obj, dict):
        raise ValueError(f"results must be a JSON object, got {type(obj).__name__}")
    missing = [k for k in _REQUIRED if k not in obj]
    if missing:
        raise ValueError(f"results: missing key(s) {missing}")
    for k in ("scenario", "policy"):
        if not isinstance(obj[k], str) or not obj[k]:
            raise ValueError(f"results.{k} must be a non-empty string, got {obj[k]!r}")
    if obj["action_mode"] not in ("thrust", "wrench"):
        raise ValueError(f"results.action_mode must be 'thrust' or 'wrench', got {obj['action_mode']!r}")
    if not (obj["noise"] in ("none", "paper") or (isinstance(obj["noise"], (int, float))
                                                  and not isinstance(obj["noise"], bool) and obj["noise"] >= 0)
            or (isinstance(obj["noise"], str) and obj["noise"].startswith("channels:"))):  # runner.noise_model
        raise ValueError(f"results.noise must be 'none', 'paper', a scale >= 0 or 'channels:...', got {obj['noise']!r}")
    for k in ("episodes", "seed"):
        if not isinstance(obj[k], int) or isinstance(obj[k], bool):
            raise ValueError(f"results.{k} must be an integer, got {obj[k]!r}")
    if obj["episodes"] < 1:
        raise ValueError(f"results.episodes must be >= 1, got {obj['episodes']!r}")
    if not isinstance(obj["estimators"], dict):
        raise ValueError(f"results.estimators must be an object, got {obj['estimators']!r}")
    for m, comps in obj["estimators"].items():
        if not isinstance(comps, dict):
            raise ValueError(f"results.estimators.{m} must be an object, got {comps!r}")
        for comp, row in comps.items():
            where = f"results.estimators.{m}.{comp}"
            if comp not in _COMPONENTS:
                raise ValueError(f"{where}: unknown component {comp!r}; valid: {sorted(_COMPONENTS)}")
            if not isinstance(row, dict) or "E_ae" not in row or "E_me" not in row:
                raise ValueError(f"{where} must hold 'E_ae' and 'E_me', got {row!r}")
            _mean_std(row["E_ae"], f"{where}.E_ae")
            _mean_std(row["E_me"], f"{where}.E_me")
            ae, me = row["E_ae"]["mean"], row["E_me"]["mean"]
            if ae is not None and me is not None and me < ae - 1e-12:
                raise ValueError(f"{where}: E_me mean {me} < E_ae mean {ae}, impossible for a max and a mean")
            for stat in ("E_ae", "E_me"):
                if row[stat]["mean"] is not None and row[stat]["mean"] < 0:
                    raise ValueError(f"{where}.{stat}.mean must be >= 0, got {row[stat]['mean']!r}")
    _mean_std(obj["tracking_rmse"], "results.tracking_rmse")
    _mean_std(obj["return"], "results.return")
    sr = obj["success_rate"]
    if not isinstance(sr, (int, float)) or isinstance(sr, bool) or not 0.0 <= sr <= 1.0:
        raise ValueError(f"results.success_rate must be in [0, 1], got {sr!r}")
    if "grasp" in obj and obj["grasp"] not in ("tree", "constraint"):
        raise ValueError(f"results.grasp must be 'tree' or 'constraint', got {obj['grasp']!r}")
    return obj


def _fmt(x, digits=4) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown_table(res: dict) -> str:
    """The run as Markdown: outcome line, then one row per method and component."""
    r, ret = res["tracking_rmse"], res["return"]
    ci = ret.get("iqm_ci95") or [None, None]
    lines = [
        f"## {res['scenario']} / policy `{res['policy']}`{' (privileged reference)' if res.get('privileged') else ''}"
        f" / {res['action_mode']} / noise {res['noise']} / grasp {res.get('grasp', 'constraint')}"
        f" / {res['episodes']} episodes from seed {res['seed']}",
        "",
        f"success rate {res['success_rate']:.2f}; crash rate {res.get('crash_rate', 0):.2f}; payload tracking RMSE "
        f"(whole episode) {_fmt(r['mean'])} +- {_fmt(r['std'])} m; return {_fmt(ret['mean'], 1)} +- {_fmt(ret['std'], 1)} "
        f"(IQM {_fmt(ret.get('iqm'), 1)}, 95 % CI [{_fmt(ci[0], 1)}, {_fmt(ci[1], 1)}])",
        "",
    ]
    if res["estimators"]:
        lines += [f"Errors over t >= {res.get('t_eval', metrics.DEFAULT_T_EVAL):g} s, mean (std) over runs; "
                  "units kg (mass), m (rho, com), rad (heading), - (shares).", "",
                  "| method | origin | component | E_ae mean (std) | E_me mean (std) | runs | coverage |",
                  "|---|---|---|---|---|---|---|"]
        info = res.get("estimator_info", {})
        for m, comps in res["estimators"].items():
            for comp, row in comps.items():
                ae, me = row["E_ae"], row["E_me"]
                lines.append(f"| {m} | {info.get(m, {}).get('origin', '')} | {comp} | {_fmt(ae['mean'])} "
                             f"({_fmt(ae['std'])}) | {_fmt(me['mean'])} ({_fmt(me['std'])}) | {ae.get('n', '')} | "
                             f"{_fmt(row.get('coverage'), 2)} |")
    return "\n".join(lines) + "\n"


def finalize(out: Path, config, wall_time: float | None = None, workers: int | None = None,
             privileged: bool = False, figures: bool = True) -> dict:
    """Aggregate the finished episodes of `out`, write results.json, results.md and the figures."""
    from baselines.evaluation.runner import atomic_write_text, flown_with, load_episodes

    out = Path(out)
    records = load_episodes(out, config.episodes, config.seed)
    if len(records) < config.episodes:
        raise ValueError(f"{out}: only {len(records)} of {config.episodes} episodes are finished")
    res = validate_results(build_results(config, records, privileged, wall_time, workers))
    res["flown_with"] = flown_with(out, config.episodes)
    atomic_write_text(out / "results.json", json.dumps(res, indent=1))
    atomic_write_text(out / "results.md", markdown_table(res))
    if figures:
        try:
            from baselines.evaluation import figures as figs

            figs.write_figures(out, config, records)
        except ImportError:   # pragma: no cover - matplotlib is the plot extra
            pass
    return res
