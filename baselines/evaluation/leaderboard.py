"""The leaderboard: a fixed, versioned task set, every registered entry, LEADERBOARD.md + leaderboard.json.

Task set `TASK_SET_VERSION` ("v2"): `two_bar` and `three_triangle` x noise `none` and `paper`,
`thrust` mode, local odometry frames, grasp model `GRASP` = "tree" (the env's default), `EPISODES` =
10 episodes a task with seeds 0..9 (episode k: seed k, for the env and the policy), metric window
t >= 10 s. Changing any of this is a new version. v1 was the same tasks flown with grasp
"constraint" (release 0.1's default; its task set record has no "grasp" key).

Versions are never mixed. `leaderboard.json` keeps its rows only for the same task set (`task_set`,
the version and grasp model included): a run of some entries (`--entries`) over a file of another
task set is refused before anything is flown (it would drop the other entries' rows); a run of
every entry replaces it (saying so on stderr). The entries' evaluation folders are per version
(`out/leaderboard/<version>/`), and each folder's run identity names the grasp model
(`runner.EvalConfig.identity`), so v1 episodes are never reused for v2.

Columns per task: success rate (payload within 0.1 m of the goal at the end, no crash), payload
tracking RMSE (m, whole episode), team return mean +- std and its interquartile mean with a seeded
bootstrap 95 % interval, wall time (s, the sum of the episodes' wall times - on a shared machine
this measures the load as much as the entry), and for entries that estimate, the
E_ae of their estimators (`metrics.py`). The versions and the machine are recorded.

Entries (`builtin_entries()`): `random`; `hover` and `tracker` (`TeamTracker` - they read the TRUE
state: privileged references, not fair entries); the scripted baseline's variants `paper`,
`first_order`, `improved` (scored on their pipeline's estimators, run side by side on the same
observations the policy gets) and `nominal` (no estimation), when `baselines.policy` is installed;
and the submitted entries of `entries.toml` beside this file.

Submit an entry: add to `baselines/evaluation/entries.toml`

    [[entry]]
    name = "my_agent"                          # unique
    policy = "sb3:agents/checkpoints/my_agent.zip"   # or "my_pkg.my_module:make_policy"
    description = "PPO, parameter sharing, 2M steps"
    estimators = []                            # registry names your policy's estimates come from, if any
    scenarios = ["two_bar"]                    # optional: the task set's scenarios it runs (default all)

(`scenarios`: an entry that can fly only some of the task set's scenarios - e.g. a checkpoint
trained for `two_bar`, whose observation size is fixed by its team - runs only their tasks and
appears only in their tables; `LEADERBOARD.md` says which. `module:callable`: callable(env) -> object with reset(seed) and act(observations) -> actions;
see `policies.py`), then run it alone - the other rows of leaderboard.json are kept:

    coop-aerial leaderboard --entries my_agent

Rerun one entry the same way; `coop-aerial leaderboard` reruns all (finished episodes are reused
from `out/leaderboard/<version>/<entry>/<task>/`; `--fresh` deletes them first).
"""

from __future__ import annotations

import datetime
import json
import shutil
import sys
import time
from pathlib import Path

from coop_aerial_env.cli import ArgumentParser
from baselines.evaluation import metrics

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["TASK_SET_VERSION", "TASKS", "EPISODES", "GRASP", "Entry", "builtin_entries", "load_entries",
           "task_set", "run_leaderboard", "format_leaderboard", "main"]

TASK_SET_VERSION = "v2"
TASKS = tuple((s, n) for s in ("two_bar", "three_triangle") for n in ("none", "paper"))
EPISODES = 10
SEED = 0
ACTION_MODE = "thrust"
FRAMES = "local"
GRASP = "tree"
REPO_ROOT = Path(__file__).resolve().parents[2]
RUNS_DIR = Path("out/leaderboard") / TASK_SET_VERSION
ENTRIES_FILE = Path(__file__).resolve().parent / "entries.toml"


def task_id(scenario: str, noise: str) -> str:
    return f"{scenario}/noise={noise}"


SCENARIOS = tuple(dict.fromkeys(s for s, _ in TASKS))


class Entry:
    """A leaderboard entry: name, policy spec, estimators (registry names scored for it),
    description, privileged (reads the true state), scenarios (the task set's scenarios it runs;
    default all of them)."""

    def __init__(self, name: str, policy: str, estimators=(), description: str = "", privileged: bool = False,
                 scenarios=None):
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"entry name must be a non-empty string without '/', got {name!r}")
        self.name, self.policy = name, policy
        self.estimators = tuple(estimators)
        self.description, self.privileged = description, bool(privileged)
        if scenarios is None:
            scenarios = SCENARIOS
        if isinstance(scenarios, str) or not scenarios or any(sc not in SCENARIOS for sc in scenarios):
            raise ValueError(f"entry {name!r}: scenarios must be a non-empty list drawn from {list(SCENARIOS)}, "
                             f"got {scenarios!r}")
        self.scenarios = tuple(sc for sc in SCENARIOS if sc in scenarios)

    @property
    def tasks(self) -> tuple:
        """The (scenario, noise) tasks of the task set this entry runs."""
        return tuple(t for t in TASKS if t[0] in self.scenarios)

    def as_dict(self) -> dict:
        return {"policy": self.policy, "estimators": list(self.estimators), "description": self.description,
                "privileged": self.privileged, "scenarios": list(self.scenarios)}


def builtin_entries() -> list[Entry]:
    from baselines.evaluation.policies import baseline_variants

    out = [Entry("random", "random", description="uniform random actions in [-1, 1]"),
           Entry("hover", "hover", description="TeamTracker(env, hold=True): holds the start pose from the TRUE "
                 "state (privileged reference)", privileged=True),
           Entry("tracker", "tracker", description="TeamTracker(env): flies the mission from the TRUE state "
                 "(privileged reference)", privileged=True)]
    variants = baseline_variants()
    if variants:
        from coop_aerial_env.estimation.pipeline import PipelineConfig

        presets = {"paper": PipelineConfig.paper, "first_order": PipelineConfig.first_order,
                   "improved": PipelineConfig.improved}
        for v in variants:
            est = presets[v]().method_names if v in presets else ()
            out.append(Entry(v, v, est, description=f"scripted baseline (paper's controller), variant {v!r}"
                             + ("" if est else ", no estimation")))
    return out


def load_entries(path: Path = ENTRIES_FILE) -> list[Entry]:
    """The submitted entries of `path` ([[entry]] tables; see the module docstring)."""
    if not Path(path).is_file():
        return []
    try:
        raw = tomllib.loads(Path(path).read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    bad = set(raw) - {"entry"}
    if bad:
        raise ValueError(f"{path}: unknown key(s) {sorted(bad)}; expected [[entry]] tables")
    out = []
    for k, e in enumerate(raw.get("entry", [])):
        unknown = set(e) - {"name", "policy", "description", "estimators", "privileged", "scenarios"}
        if unknown or "name" not in e or "policy" not in e:
            raise ValueError(f"{path}: entry {k} needs 'name' and 'policy' (and optionally description, "
                             f"estimators, privileged, scenarios); unknown key(s) {sorted(unknown)}")
        out.append(Entry(e["name"], e["policy"], e.get("estimators", ()), e.get("description", ""),
                         e.get("privileged", False), e.get("scenarios")))
    return out


def all_entries() -> dict:
    entries = {}
    for e in builtin_entries() + load_entries():
        if e.name in entries:
            raise ValueError(f"duplicate leaderboard entry name {e.name!r}")
        entries[e.name] = e
    return entries


def _task_row(res: dict) -> dict:
    est = {m: {c: {"E_ae": row["E_ae"]["mean"], "E_ae_std": row["E_ae"]["std"], "E_me": row["E_me"]["mean"]}
               for c, row in comps.items()} for m, comps in res["estimators"].items()}
    return {"success_rate": res["success_rate"], "tracking_rmse": res["tracking_rmse"], "return": res["return"],
            "crash_rate": res.get("crash_rate"), "estimators": est, "wall_time_s": res.get("episode_wall_time_s"),
            "episodes": res["episodes"]}


def task_set(episodes: int = EPISODES) -> dict:
    """The task set's record in leaderboard.json (what must match for its rows to be merged)."""
    return {"version": TASK_SET_VERSION, "tasks": [task_id(s, n) for s, n in TASKS], "episodes": episodes,
            "seeds": f"{SEED}..{SEED + episodes - 1}", "action_mode": ACTION_MODE, "frames": FRAMES,
            "grasp": GRASP, "t_eval": metrics.DEFAULT_T_EVAL}


def _describe_task_set(ts: dict) -> str:
    return (f"task set {ts.get('version', '?')} (grasp {ts.get('grasp', 'constraint')}, "
            f"{ts.get('episodes', '?')} episodes a task)")


def _existing_entries(board_path: Path, wanted: dict, all_names: bool) -> dict:
    """The rows of `board_path` to keep: all of them if it holds the task set `wanted`; none if it
    holds another one and every entry is being run (it is replaced: said on stderr); ValueError
    naming the differing keys if it holds another one and only some entries are run."""
    if not board_path.is_file():
        return {}
    try:
        old = json.loads(board_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{board_path} is not a readable leaderboard ({type(exc).__name__}: {exc}); "
                         "move it away or use another --out-dir") from None
    ts = old.get("task_set") if isinstance(old, dict) else None
    if ts == wanted:
        return dict(old.get("entries", {}))
    ts = ts if isinstance(ts, dict) else {}
    diff = sorted(k for k in set(ts) | set(wanted) if ts.get(k) != wanted.get(k))
    what = "; ".join(f"{k}: {ts.get(k)!r} there, {wanted.get(k)!r} now" for k in diff)
    if not all_names:
        raise ValueError(f"{board_path} holds {_describe_task_set(ts)}, not {_describe_task_set(wanted)} ({what}); "
                         "its rows cannot be merged with this run's: run every entry (coop-aerial leaderboard, "
                         "no --entries) to replace it, or write elsewhere with --out-dir")
    print(f"coop-aerial leaderboard: {board_path} holds {_describe_task_set(ts)} ({what}); it is replaced by "
          f"{_describe_task_set(wanted)} as the entries finish", file=sys.stderr)
    return {}


def run_leaderboard(names=None, episodes: int = EPISODES, workers=None, out_dir: Path = REPO_ROOT,
                    runs_dir: Path = RUNS_DIR, fresh: bool = False, progress: bool = True, batch=None,
                    backend=None) -> dict:
    """Evaluate the entries `names` (default all) on the task set; merge into out_dir/leaderboard.json
    and rewrite out_dir/LEADERBOARD.md. Returns the leaderboard dict. A leaderboard.json of another
    task set (another version, grasp model or episode count) is refused when only some entries are
    run, replaced when all are (`_existing_entries`). batch: episodes at once per process for the
    entries with a batched policy (`runner.run_evaluation`; the records do not depend on it).
    backend: None (local worker processes) or an entered backend of `backends.py` (Ray)."""
    from baselines.evaluation.results import machine, versions
    from baselines.evaluation.runner import EvalConfig, atomic_write_text, default_pipeline, run_evaluation

    entries = all_entries()
    all_names = not names or set(names) >= set(entries)
    names = list(entries) if not names else list(names)
    unknown = [n for n in names if n not in entries]
    if unknown:
        raise ValueError(f"unknown leaderboard entries {unknown}; registered: {', '.join(entries)}")
    if int(episodes) != episodes or episodes < EPISODES:
        raise ValueError(f"episodes must be an integer >= {EPISODES} (task set {TASK_SET_VERSION}), got {episodes!r}")
    out_dir = Path(out_dir)
    board_path = out_dir / "leaderboard.json"
    wanted = task_set(episodes)
    board = {"task_set": wanted, "entries": _existing_entries(board_path, wanted, all_names)}
    for name in names:
        e = entries[name]
        row = {**e.as_dict(), "tasks": {}}
        t_entry = time.perf_counter()
        for scen, noise in e.tasks:
            run = Path(runs_dir) / name / f"{scen}-{noise}"
            if fresh and run.exists():
                shutil.rmtree(run)
            cfg = EvalConfig(scenario=scen, policy=e.policy, estimators=e.estimators, episodes=episodes, noise=noise,
                             action_mode=ACTION_MODE, seed=SEED, frames=FRAMES, pipeline=default_pipeline(e.policy),
                             grasp=GRASP)
            res = run_evaluation(cfg, run, workers=workers, progress=progress, batch=batch, backend=backend)
            row["privileged"] = row["privileged"] or res["privileged"]
            row["tasks"][task_id(scen, noise)] = _task_row(res)
        # the episodes' own wall times (so that a resumed entry reports its whole cost)
        row["wall_time_s"] = sum(t["wall_time_s"] or 0.0 for t in row["tasks"].values())
        row["invocation_wall_time_s"] = time.perf_counter() - t_entry
        row["versions"], row["machine"] = versions(), machine()
        row["evaluated_at"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        board["entries"][name] = row
        atomic_write_text(board_path, json.dumps(board, indent=1))
        atomic_write_text(out_dir / "LEADERBOARD.md", format_leaderboard(board))
    return board


def _f(x, d=3):
    return "-" if x is None else f"{x:.{d}f}"


def format_leaderboard(board: dict) -> str:
    ts = board["task_set"]
    lines = [f"# coop-aerial leaderboard (task set {ts['version']})", "",
             "Generated by `coop-aerial leaderboard`; do not edit by hand. Tasks: "
             + ", ".join(f"`{t}`" for t in ts["tasks"])
             + f"; {ts['action_mode']} mode, {ts['frames']} odometry frames, grasp model "
             f"`{ts.get('grasp', 'constraint')}`, {ts['episodes']} episodes a task "
             f"(seeds {ts['seeds']}). Success: payload within 0.1 m of the goal at the end and no crash. "
             "Tracking RMSE: RMS of the payload position error over the whole flown episode, PE phase included "
             "(a crashed episode ends early; mission-check reports it after the PE phase instead). Rows: by success rate, "
             "then return IQM. Return: team return (sum of the mean "
             "reward over agents); IQM with a bootstrap 95 % interval. Entries marked (privileged) read "
             "the simulator's true state: references, not fair entries. How to submit or rerun an entry: "
             "`baselines/evaluation/leaderboard.py`.", ""]
    entries = board["entries"]
    for task in ts["tasks"]:
        lines += [f"## {task}", "", "| entry | success | tracking RMSE, whole episode [m] | return mean +- std "
                  "| return IQM [95 % CI] | crash rate | wall time [s] |", "|---|---|---|---|---|---|---|"]
        rows = [(n, e["tasks"][task]) for n, e in entries.items() if task in e["tasks"]]
        rows.sort(key=lambda r: (-r[1]["success_rate"], -(r[1]["return"].get("iqm") or -1e9)))
        for n, r in rows:
            ret, ci = r["return"], r["return"].get("iqm_ci95") or [None, None]
            label = n + (" (privileged)" if entries[n].get("privileged") else "")
            only = entries[n].get("scenarios")
            if only and len(only) < len(SCENARIOS):
                label += f" ({', '.join(only)} only)"
            lines.append(f"| {label} | {r['success_rate']:.2f} | {_f(r['tracking_rmse']['mean'])} +- "
                         f"{_f(r['tracking_rmse']['std'])} | {_f(ret['mean'], 1)} +- {_f(ret['std'], 1)} | "
                         f"{_f(ret.get('iqm'), 1)} [{_f(ci[0], 1)}, {_f(ci[1], 1)}] | {_f(r.get('crash_rate'), 2)} | "
                         f"{_f(r.get('wall_time_s'), 0)} |")
        est_rows = [(n, r) for n, r in rows if r["estimators"]]
        if est_rows:
            lines += ["", "Estimator errors, E_ae mean over runs (t >= 10 s):", "",
                      "| entry | method | component | E_ae | E_me |", "|---|---|---|---|---|"]
            for n, r in est_rows:
                for m, comps in r["estimators"].items():
                    for c, v in comps.items():
                        lines.append(f"| {n} | {m} | {c} | {_f(v['E_ae'], 4)} | {_f(v['E_me'], 4)} |")
        lines.append("")
    lines += ["## Versions and machine", "", "| entry | evaluated | wall time [s] | versions | machine |",
              "|---|---|---|---|---|"]
    for n, e in entries.items():
        v = ", ".join(f"{k} {val}" for k, val in e.get("versions", {}).items() if val)
        m = e.get("machine", {})
        lines.append(f"| {n} | {e.get('evaluated_at', '-')} | {_f(e.get('wall_time_s'), 0)} | {v} | "
                     f"{m.get('processor', '')}, {m.get('cpus', '')} cpus |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    import contextlib

    from baselines.evaluation.backends import add_backend_options, backend_from_args
    from baselines.evaluation.cli import add_batch_option, positive_int

    ap = ArgumentParser(prog="coop-aerial leaderboard",
                        description=f"Run the fixed task set {TASK_SET_VERSION} for the registered entries")
    ap.add_argument("--entries", default="", help="comma-separated entry names (default: all registered)")
    ap.add_argument("--list", action="store_true", help="list the registered entries and exit")
    ap.add_argument("--episodes", type=int, default=EPISODES)
    ap.add_argument("--workers", type=positive_int, default=None, help="worker processes >= 1 (default: all cores)")
    add_batch_option(ap)
    ap.add_argument("--out-dir", default=str(REPO_ROOT), help="where LEADERBOARD.md and leaderboard.json go")
    ap.add_argument("--runs-dir", default=str(RUNS_DIR),
                    help=f"the entries' evaluation folders (default {RUNS_DIR}: one folder per task set version)")
    ap.add_argument("--fresh", action="store_true", help="delete an entry's finished episodes first")
    ap.add_argument("--no-progress", dest="progress", action="store_false")
    add_backend_options(ap)
    args = ap.parse_args(argv)
    backend = backend_from_args(args, args.workers)
    if args.list:
        for n, e in all_entries().items():
            print(f"{n:16s} {e.policy:40s} {'(privileged) ' if e.privileged else ''}{e.description}")
        return 0
    names = [s.strip() for s in args.entries.split(",") if s.strip()] or None
    with backend or contextlib.nullcontext():
        board = run_leaderboard(names, args.episodes, args.workers, Path(args.out_dir), Path(args.runs_dir),
                                args.fresh, args.progress, batch=args.batch, backend=backend)
    print(format_leaderboard(board))
    return 0
