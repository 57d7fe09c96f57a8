"""The leaderboard: a fixed, versioned task set, every registered entry, LEADERBOARD.md + leaderboard.json.

Task set `TASK_SET_VERSION` ("v3"): `two_bar` and `three_triangle` x noise `none` and `paper`,
`thrust` mode, local odometry frames, grasp model `GRASP` = "tree" (the env's default), randomised
starts `START_PERTURBATION` = (0.1 m, 0.2 rad) (each episode's team moved rigidly from the
scenario's start by a uniform offset of up to 0.1 m on each world axis and turned by a yaw of up to 0.2 rad,
drawn from the episode's seed: the env's `start_perturbation`), `EPISODES` = 10 episodes a task
with seeds 0..9 (episode k: seed k, for the env and the policy), metric window t >= 10 s. Changing
any of this is a new version. v2 was the same tasks without the randomised starts (every seed of a
noise-free task flew the same episode: its intervals had zero width); v1 the v2 tasks flown with
grasp "constraint" (release 0.1's default; its task set record has no "grasp" key).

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

A learned entry of several training runs (one checkpoint per training seed, e.g. a study's
runs) names them with `{seed}` in its policy and lists the seeds:

    [[entry]]
    name = "ppo_study_estimates"
    policy = "sb3:agents/checkpoints/study_two_bar/estimates/seed_{seed}/model.zip"
    training_seeds = [0, 1, 2, 3, 4]
    study = "docs/learning_study"          # optional: the study folder they come from (its curves on the page)

Each training seed's checkpoint flies the task's episodes as its own run (`<runs>/<entry>/<task>/
seed_<s>/`); the task row pools them (success and crash rates, tracking RMSE and return over every
run's episodes; the return's IQM over the pooled episodes, its 95 % interval from resampling the
runs - the training seeds - with their episodes, so that it holds the spread between training
runs), keeps each run's own row under `runs` ({seed: row}) and `per_episode` with a
`training_seed` list, and the marl-eval export gives each training seed its own run.

(`scenarios`: an entry that can fly only some of the task set's scenarios - e.g. a checkpoint
trained for `two_bar`, whose observation size is fixed by its team - runs only their tasks and
appears only in their tables; `LEADERBOARD.md` says which. `module:callable`: callable(env) -> object with reset(seed) and act(observations) -> actions;
see `policies.py`), then run it alone - the other rows of leaderboard.json are kept:

    coop-aerial leaderboard --entries my_agent

Rerun one entry the same way; `coop-aerial leaderboard` reruns all (finished episodes are reused
from `out/leaderboard/<version>/<entry>/<task>/`; `--fresh` deletes them first).

Learned entries (a policy whose checkpoint folder holds a `coop_aerial.json`: `sb3:<dir>/model.zip`,
or a `module:callable` whose function names its folder as a string literal, as `agents/entries.py`
does) get `checkpoint`, `training_seeds` and `training_timesteps` from that file
(`checkpoint_metadata`). Each task row also keeps its episodes' own values (`per_episode`: seed,
return, success, tracking RMSE) for the marl-eval export. Without flying anything:

    coop-aerial leaderboard --refresh-metadata        # rewrite only those metadata keys of leaderboard.json
    coop-aerial leaderboard --html site/              # static page (leaderboard_html.py)
    coop-aerial leaderboard --marl-eval marl_eval.json  # marl-eval's raw-data JSON (`marl_eval_export`)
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

__all__ = ["TASK_SET_VERSION", "TASKS", "EPISODES", "GRASP", "START_PERTURBATION", "Entry", "builtin_entries", "load_entries",
           "task_set", "run_leaderboard", "format_leaderboard", "load_board", "checkpoint_metadata",
           "refresh_metadata", "marl_eval_export", "main"]

TASK_SET_VERSION = "v3"
TASKS = tuple((s, n) for s in ("two_bar", "three_triangle") for n in ("none", "paper"))
EPISODES = 10
SEED = 0
ACTION_MODE = "thrust"
FRAMES = "local"
GRASP = "tree"
START_PERTURBATION = (0.1, 0.2)  # (position m, yaw rad): the env's randomised starts
REPO_ROOT = Path(__file__).resolve().parents[2]
RUNS_DIR = Path("out/leaderboard") / TASK_SET_VERSION
ENTRIES_FILE = Path(__file__).resolve().parent / "entries.toml"


def task_id(scenario: str, noise: str) -> str:
    return f"{scenario}/noise={noise}"


SCENARIOS = tuple(dict.fromkeys(s for s, _ in TASKS))


class Entry:
    """A leaderboard entry: name, policy spec, estimators (registry names scored for it),
    description, privileged (reads the true state), scenarios (the task set's scenarios it runs;
    default all of them), training_seeds (None, or the seeds s of a policy spec holding `{seed}`:
    one checkpoint, one run, per training seed), study (None, or the folder, repo-relative, of the
    learning study the checkpoints come from: its `curves_<scenario>.png` is the entry's figure on
    the page)."""

    def __init__(self, name: str, policy: str, estimators=(), description: str = "", privileged: bool = False,
                 scenarios=None, training_seeds=None, study=None):
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"entry name must be a non-empty string without '/', got {name!r}")
        if training_seeds is not None:
            ok = isinstance(training_seeds, (list, tuple)) and training_seeds and all(
                isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in training_seeds) \
                and len(set(training_seeds)) == len(training_seeds)
            if not ok:
                raise ValueError(f"entry {name!r}: training_seeds must be a non-empty list of distinct integers >= 0, "
                                 f"got {training_seeds!r}")
            if "{seed}" not in str(policy):
                raise ValueError(f"entry {name!r}: with training_seeds the policy names each seed's checkpoint "
                                 f"with '{{seed}}', got {policy!r}")
            training_seeds = tuple(training_seeds)
        elif "{seed}" in str(policy):
            raise ValueError(f"entry {name!r}: policy {policy!r} has '{{seed}}' but the entry lists no training_seeds")
        self.training_seeds = training_seeds
        self.name, self.policy = name, policy
        self.estimators = tuple(estimators)
        self.description, self.privileged = description, bool(privileged)
        if scenarios is None:
            scenarios = SCENARIOS
        if isinstance(scenarios, str) or not scenarios or any(sc not in SCENARIOS for sc in scenarios):
            raise ValueError(f"entry {name!r}: scenarios must be a non-empty list drawn from {list(SCENARIOS)}, "
                             f"got {scenarios!r}")
        self.scenarios = tuple(sc for sc in SCENARIOS if sc in scenarios)
        if study is not None and (not isinstance(study, str) or Path(study).is_absolute()
                                  or not (REPO_ROOT / study).is_dir()):
            raise ValueError(f"entry {name!r}: study must be a folder of the repository (repo-relative), "
                             f"got {study!r}")
        self.study = study

    @property
    def tasks(self) -> tuple:
        """The (scenario, noise) tasks of the task set this entry runs."""
        return tuple(t for t in TASKS if t[0] in self.scenarios)

    def policies(self) -> list:
        """[(training seed or None, policy spec)]: one per run the entry flies."""
        if self.training_seeds is None:
            return [(None, self.policy)]
        return [(s, self.policy.replace("{seed}", str(s))) for s in self.training_seeds]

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
        unknown = set(e) - {"name", "policy", "description", "estimators", "privileged", "scenarios", "training_seeds",
                            "study"}
        if unknown or "name" not in e or "policy" not in e:
            raise ValueError(f"{path}: entry {k} needs 'name' and 'policy' (and optionally description, "
                             f"estimators, privileged, scenarios, training_seeds, study); unknown key(s) "
                             f"{sorted(unknown)}")
        out.append(Entry(e["name"], e["policy"], e.get("estimators", ()), e.get("description", ""),
                         e.get("privileged", False), e.get("scenarios"), e.get("training_seeds"), e.get("study")))
    return out


def all_entries() -> dict:
    entries = {}
    for e in builtin_entries() + load_entries():
        if e.name in entries:
            raise ValueError(f"duplicate leaderboard entry name {e.name!r}")
        entries[e.name] = e
    return entries


def _task_row(res: dict, records=None) -> dict:
    est = {m: {c: {"E_ae": row["E_ae"]["mean"], "E_ae_std": row["E_ae"]["std"], "E_me": row["E_me"]["mean"]}
               for c, row in comps.items()} for m, comps in res["estimators"].items()}
    row = {"success_rate": res["success_rate"], "tracking_rmse": res["tracking_rmse"], "return": res["return"],
           "crash_rate": res.get("crash_rate"), "estimators": est, "wall_time_s": res.get("episode_wall_time_s"),
           "episodes": res["episodes"], "flown_with": res.get("flown_with")}
    if records:
        # the episodes' own values (episode k flown with seed SEED + k), in index order
        row["per_episode"] = {"seed": [SEED + r["index"] for r in records],
                              "return": [float(r["return"]) for r in records],
                              "success": [bool(r["success"]) for r in records],
                              "tracking_rmse": [None if r["tracking_rmse"] is None else float(r["tracking_rmse"])
                                                for r in records]}
    return row


def _pooled_row(rows: dict) -> dict:
    """One task row of a multi-seed entry from its runs' rows ({training seed: `_task_row` with
    per_episode}): rates and means over the pooled episodes, the return's IQM over them with a 95 %
    interval from resampling the runs (each with its episodes), each run's row under `runs`."""
    import numpy as np

    seeds = list(rows)
    per = {s: rows[s]["per_episode"] for s in seeds}
    ret = {s: np.asarray(per[s]["return"], dtype=float) for s in seeds}
    pooled = np.concatenate([ret[s] for s in seeds])
    rmse = np.array([v for s in seeds for v in per[s]["tracking_rmse"] if v is not None], dtype=float)
    n = {s: rows[s]["episodes"] for s in seeds}
    total = sum(n.values())
    rng = np.random.default_rng(0)
    stats = [metrics.iqm(np.concatenate([ret[seeds[i]] for i in rng.integers(0, len(seeds), len(seeds))]))
             for _ in range(2000)]
    crash = [rows[s].get("crash_rate") for s in seeds]
    est = {}
    for m in rows[seeds[0]]["estimators"]:
        est[m] = {}
        for c in rows[seeds[0]]["estimators"][m]:
            vals = [rows[s]["estimators"][m][c] for s in seeds]
            est[m][c] = {"E_ae": float(np.mean([v["E_ae"] for v in vals])),
                         "E_ae_std": float(np.std([v["E_ae"] for v in vals])),  # between the runs' means
                         "E_me": float(np.mean([v["E_me"] for v in vals]))}
    return {"success_rate": float(sum(rows[s]["success_rate"] * n[s] for s in seeds) / total),
            "tracking_rmse": {"mean": float(rmse.mean()) if rmse.size else None,
                              "std": float(rmse.std()) if rmse.size else None},
            "return": {"mean": float(pooled.mean()), "std": float(pooled.std()), "iqm": metrics.iqm(pooled),
                       "iqm_ci95": [float(np.quantile(stats, 0.025)), float(np.quantile(stats, 0.975))]},
            "crash_rate": None if None in crash else float(sum(c * n[s] for c, s in zip(crash, seeds)) / total),
            "estimators": est, "wall_time_s": sum(rows[s].get("wall_time_s") or 0.0 for s in seeds),
            "episodes": total, "flown_with": merge_flown({s: rows[s] for s in seeds}),
            "per_episode": {**{k: [v for s in seeds for v in per[s][k]] for k in per[seeds[0]]},
                            "training_seed": [s for s in seeds for _ in per[s]["seed"]]},
            "runs": {str(s): rows[s] for s in seeds}}


def merge_flown(rows: dict) -> dict | None:
    """{git commit: episodes} over task rows (or runs) {key: row with `flown_with` and `episodes`}: a
    row without the record counts its episodes as "unrecorded"; None if no row has one."""
    if not any(r.get("flown_with") for r in rows.values()):
        return None
    out: dict = {}
    for r in rows.values():
        for k, v in (r.get("flown_with") or {"unrecorded": r["episodes"]}).items():
            out[k] = out.get(k, 0) + int(v)
    return out


# ------------------------------------------------------------------ learned entries' checkpoint metadata
METADATA_KEYS = ("checkpoint", "training_seeds", "training_timesteps", "study")
CHECKPOINT_META = "coop_aerial.json"


def _repo_path(p: Path) -> str:
    p = Path(p).resolve()
    try:
        return p.relative_to(REPO_ROOT).as_posix()
    except ValueError:
        return str(p)


def _callable_checkpoint(module: str, func: str):
    """The checkpoint folder a `module:func` policy factory names as a string literal (e.g.
    `CHECKPOINTS / "random_est_s0"` in agents/entries.py): the first literal of its body that is a
    folder holding coop_aerial.json beside the module, in its `checkpoints/` or under the repo. Read
    from the source (ast), nothing imported but the module's parent packages. None if there is none."""
    import ast
    import importlib.util

    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    src = Path(spec.origin)
    tree = ast.parse(src.read_text(), filename=str(src))
    fn = next((n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == func), None)
    if fn is None:
        return None
    for node in ast.walk(fn):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and node.value \
                and "\n" not in node.value and len(node.value) < 200:
            for base in (src.parent / "checkpoints", src.parent, REPO_ROOT):
                d = base / node.value
                if (d / CHECKPOINT_META).is_file():
                    return d
    return None


def checkpoint_metadata(policy: str) -> dict:
    """{checkpoint (folder, repo-relative), training_seeds [int], training_timesteps} of a learned
    entry's policy spec, from its folder's coop_aerial.json ('seed'); training_timesteps: SB3 timesteps
    (slot steps) the run took (throughput.json's 'timesteps'), else the requested budget
    (coop_aerial.json's). {} for an entry with no checkpoint (scripted, random, references).
    ValueError naming the file if coop_aerial.json is unreadable or has no integer seed."""
    folder = None
    if policy.startswith("sb3:"):
        p = Path(policy[4:])
        if not p.is_absolute() and not p.is_file():
            p = REPO_ROOT / p                 # relative to the working directory, else to the repository
        folder = p.parent
    elif ":" in policy:
        module, _, func = policy.partition(":")
        folder = _callable_checkpoint(module, func)
    if folder is None or not (Path(folder) / CHECKPOINT_META).is_file():
        return {}
    meta_path = Path(folder) / CHECKPOINT_META
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{meta_path}: not a readable checkpoint record ({type(exc).__name__}: {exc})") from None
    seed = meta.get("seed") if isinstance(meta, dict) else None
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ValueError(f"{meta_path}: 'seed' must be an integer, got {seed!r}")
    steps = meta.get("timesteps")          # the requested budget
    try:                                   # the run's own total (whole rollouts), where it was recorded
        steps = json.loads((Path(folder) / "throughput.json").read_text())["timesteps"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError):
        pass
    return {"checkpoint": _repo_path(folder), "training_seeds": [seed],
            "training_timesteps": steps if isinstance(steps, int) and not isinstance(steps, bool) else None}


def entry_metadata(policy: str, training_seeds=None) -> dict:
    """`checkpoint_metadata` of an entry: of its policy, or for a multi-seed entry (`training_seeds`,
    the policy naming each checkpoint with `{seed}`) of every seed's checkpoint: checkpoint (the
    folder with `{seed}`), training_seeds (each checkpoint's own, ValueError if one is not the seed
    its folder is named for), training_timesteps (one value if every run took the same, else the
    list in seed order)."""
    if not training_seeds:
        return checkpoint_metadata(policy)
    metas = [checkpoint_metadata(policy.replace("{seed}", str(s))) for s in training_seeds]
    missing = [s for s, m in zip(training_seeds, metas) if not m]
    if missing:
        raise ValueError(f"policy {policy!r}: no checkpoint (coop_aerial.json) for training seed(s) {missing}")
    wrong = [(s, m["training_seeds"][0]) for s, m in zip(training_seeds, metas) if m["training_seeds"] != [s]]
    if wrong:
        raise ValueError(f"policy {policy!r}: the checkpoint of training seed {wrong[0][0]} was trained with seed "
                         f"{wrong[0][1]} (its coop_aerial.json)")
    steps = [m["training_timesteps"] for m in metas]
    folder = metas[0]["checkpoint"].replace(f"seed_{training_seeds[0]}", "seed_{seed}") \
        if f"seed_{training_seeds[0]}" in metas[0]["checkpoint"] else policy
    return {"checkpoint": folder, "training_seeds": list(training_seeds),
            "training_timesteps": steps[0] if len(set(steps)) == 1 else steps}


def row_metadata(e: Entry) -> dict:
    """An entry's METADATA_KEYS for its row: `entry_metadata` of its checkpoints, and its `study`."""
    return {**entry_metadata(e.policy, e.training_seeds), **({"study": e.study} if e.study else {})}


def _with_metadata(row: dict, meta: dict) -> dict:
    """`row` with its METADATA_KEYS replaced by `meta`'s, placed after 'scenarios' (before 'tasks')."""
    out, placed = {}, False
    for k, v in row.items():
        if k in METADATA_KEYS:
            continue
        if k == "tasks" and not placed:
            out.update(meta)
            placed = True
        out[k] = v
        if k == "scenarios" and not placed:
            out.update(meta)
            placed = True
    if not placed:
        out.update(meta)
    return out


def task_set(episodes: int = EPISODES) -> dict:
    """The task set's record in leaderboard.json (what must match for its rows to be merged)."""
    return {"version": TASK_SET_VERSION, "tasks": [task_id(s, n) for s, n in TASKS], "episodes": episodes,
            "seeds": f"{SEED}..{SEED + episodes - 1}", "action_mode": ACTION_MODE, "frames": FRAMES,
            "grasp": GRASP, "start_perturbation": list(START_PERTURBATION), "t_eval": metrics.DEFAULT_T_EVAL}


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
    from baselines.evaluation.runner import (EvalConfig, atomic_write_text, default_pipeline, load_episodes,
                                             run_evaluation)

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
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in names:
        e = entries[name]
        row = {**e.as_dict(), **row_metadata(e), "tasks": {}}
        t_entry = time.perf_counter()
        for scen, noise in e.tasks:
            task_dir = Path(runs_dir) / name / f"{Path(scen).stem}-{noise}"  # a TOML scenario: its file's stem
            if fresh and task_dir.exists():
                shutil.rmtree(task_dir)
            rows = {}
            for seed, policy in e.policies():
                run = task_dir if seed is None else task_dir / f"seed_{seed}"
                cfg = EvalConfig(scenario=scen, policy=policy, estimators=e.estimators, episodes=episodes,
                                 noise=noise, action_mode=ACTION_MODE, seed=SEED, frames=FRAMES,
                                 pipeline=default_pipeline(policy), grasp=GRASP,
                                 start_perturbation=START_PERTURBATION)
                res = run_evaluation(cfg, run, workers=workers, progress=progress, batch=batch, backend=backend)
                row["privileged"] = row["privileged"] or res["privileged"]
                rows[seed] = _task_row(res, load_episodes(run, episodes, SEED))
            row["tasks"][task_id(scen, noise)] = rows[None] if e.training_seeds is None else \
                _pooled_row(rows)
        # the episodes' own wall times (so that a resumed entry reports its whole cost)
        row["wall_time_s"] = sum(t["wall_time_s"] or 0.0 for t in row["tasks"].values())
        row["invocation_wall_time_s"] = time.perf_counter() - t_entry
        row["versions"], row["machine"] = versions(), machine()
        row["flown_with"] = merge_flown(row["tasks"])  # the code that flew its episodes (`versions`: that of this call)
        row["evaluated_at"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        board["entries"][name] = row
        atomic_write_text(board_path, json.dumps(board, indent=1))
        atomic_write_text(out_dir / "LEADERBOARD.md", format_leaderboard(board))
    return board


def _f(x, d=3):
    return "-" if x is None else f"{x:.{d}f}"


def describe_starts(ts: dict) -> str:
    """How a task set's episodes start (its `start_perturbation`), for the page and the Markdown."""
    sp = ts.get("start_perturbation")
    if not sp or not any(sp):
        return "the scenario's own start every episode, "
    return (f"randomised starts (each episode's team moved rigidly by up to {sp[0]:g} m on each axis and "
            f"{sp[1]:g} rad of yaw, drawn from its seed), ")


def format_leaderboard(board: dict) -> str:
    ts = board["task_set"]
    lines = [f"# coop-aerial leaderboard (task set {ts['version']})", "",
             "Generated by `coop-aerial leaderboard`; do not edit by hand. Tasks: "
             + ", ".join(f"`{t}`" for t in ts["tasks"])
             + f"; {ts['action_mode']} mode, {ts['frames']} odometry frames, grasp model "
             f"`{ts.get('grasp', 'constraint')}`, {describe_starts(ts)}{ts['episodes']} episodes a task "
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
            if len(entries[n].get("training_seeds") or ()) > 1 and r.get("runs"):
                label += f" ({len(r['runs'])} training seeds)"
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
        if e.get("flown_with"):
            v += "; episodes flown with " + ", ".join(f"{k} ({n})" for k, n in e["flown_with"].items())
        m = e.get("machine", {})
        lines.append(f"| {n} | {e.get('evaluated_at', '-')} | {_f(e.get('wall_time_s'), 0)} | {v} | "
                     f"{m.get('processor', '')}, {m.get('cpus', '')} cpus |")
    return "\n".join(lines) + "\n"

# ------------------------------------------------------------------ reading the committed file, without flying
def load_board(path: Path) -> dict:
    """The leaderboard dict of `path` (a leaderboard.json), checked enough for the page and the exports:
    ValueError naming the path and what is wrong if it is missing, unreadable or malformed."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such leaderboard file (written by `coop-aerial leaderboard`; "
                         "pass another with --board)")
    try:
        board = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not a readable leaderboard ({type(exc).__name__}: {exc})") from None

    def bad(what: str):
        raise ValueError(f"{path} is not a leaderboard: {what}")

    if not isinstance(board, dict):
        bad(f"the top level is a {type(board).__name__}, not an object")
    ts, entries = board.get("task_set"), board.get("entries")
    if not isinstance(ts, dict) or not isinstance(ts.get("tasks"), list) \
            or not all(isinstance(t, str) for t in ts["tasks"]):
        bad(f"'task_set' must be an object with a list of task names 'tasks', got {ts!r}")
    if not isinstance(entries, dict):
        bad(f"'entries' must be an object, got {type(entries).__name__}")
    for name, e in entries.items():
        if not isinstance(e, dict) or not isinstance(e.get("tasks"), dict):
            bad(f"entry {name!r} has no 'tasks' object")
        for task, row in e["tasks"].items():
            if task not in ts["tasks"]:
                bad(f"entry {name!r} has task {task!r}, not one of the task set's {ts['tasks']}")
            ret = row.get("return") if isinstance(row, dict) else None
            if not isinstance(row.get("success_rate") if isinstance(row, dict) else None, (int, float)) \
                    or not isinstance(ret, dict) or not isinstance(row.get("tracking_rmse"), dict):
                bad(f"entry {name!r}, task {task!r}: a row needs 'success_rate' (number), 'return' and "
                    f"'tracking_rmse' (objects), got {row!r:.200}")
    return board


def refresh_metadata(path: Path, entries: dict | None = None) -> tuple[dict, list[str]]:
    """Rewrite only the learned entries' METADATA_KEYS of the leaderboard file `path` from their
    checkpoints and the registered entry (`row_metadata`; a row no longer registered: its own
    'policy's checkpoints and its own 'study'); nothing is flown and no other key changes (same JSON
    layout: `indent=1`). Returns
    (board, names of the rows whose metadata changed). Deterministic: a second call changes nothing."""
    from baselines.evaluation.runner import atomic_write_text

    board = load_board(path)
    entries = all_entries() if entries is None else entries
    changed = []
    for name, row in list(board["entries"].items()):
        if name in entries:
            meta = row_metadata(entries[name])
        else:
            policy = row.get("policy")
            meta = {**(entry_metadata(policy) if isinstance(policy, str) else {}),
                    **({"study": row["study"]} if row.get("study") else {})}
        new = _with_metadata(row, meta)
        if json.dumps(new) != json.dumps(row):
            changed.append(name)
        board["entries"][name] = new
    if changed:
        atomic_write_text(Path(path), json.dumps(board, indent=1))
    return board, changed


MARL_EVAL_ENV = "coop_aerial"
MARL_EVAL_METRICS = ("return", "success_rate", "tracking_rmse", "crash_rate")


def marl_eval_task(task: str) -> str:
    """marl-eval's task name of a leaderboard task: 'two_bar/noise=paper' -> 'two_bar_noise_paper'
    (marl-eval lower-cases names and uses them in file names)."""
    return task.replace("/noise=", "_noise_").replace("/", "_").replace("=", "_").lower()


def marl_eval_export(board: dict, env_name: str = MARL_EVAL_ENV) -> tuple[dict, list[str]]:
    """The leaderboard as marl-eval's raw-data JSON (github.com/instadeepai/marl-eval, README "Data
    Structure for Raw Experiment data"): {env: {task: {entry: {run: {"step_0": {"step_count": n,
    metric: [values]}, "absolute_metrics": {metric: [values]}}}}}}. Returns (data, notes).

    One marl-eval environment per scenario, `<env_name>_<scenario>` (e.g. `coop_aerial_two_bar`),
    holding that scenario's tasks: marl-eval aggregates an algorithm over every task of an
    environment, and an entry may fly only some scenarios (`scenarios = ["two_bar"]`), so it is
    complete in the environments of the scenarios it flies. The entries of R > 1 training seeds
    (one run each) go to `<env_name>_<scenario>_<R>runs`: marl-eval needs the same runs for every
    algorithm of an environment, so entries are compared with those of as many runs.

    Metrics `MARL_EVAL_METRICS`, the same for every entry (marl-eval requires it): return and
    tracking_rmse [m] list the episodes' values where the row has `per_episode`, else the one mean
    over the task's episodes; success_rate and crash_rate one value each (a rate over the episodes,
    as marl-eval's win rate). The estimator errors are left out (only some entries have them).
    Runs: `run_<k>`, k the index in the entry's `training_seeds` (marl-eval's
    create_matrices_for_rliable reads every algorithm under the first one's run names, so they
    cannot carry the seed); a row of one checkpoint is one run, `run_0` (its training seed:
    `training_seeds[0]` in leaderboard.json), a multi-seed entry's row (`runs`) one run per
    training seed, each with its own episodes (a note says when the entries' run counts differ:
    marl-eval's aggregation needs the same runs for every algorithm). The
    leaderboard evaluates the final checkpoint only, so each run has one
    logging step `step_0` (step_count: its training timesteps, 0 if untrained; marl-eval's pipeline
    needs at least one) holding the same values as `absolute_metrics`. notes: what a marl-eval user
    should know (an entry missing from some tasks of an environment: marl-eval's aggregation needs
    all on all)."""
    entries, tasks = board["entries"], board["task_set"]["tasks"]
    data, notes = {}, []

    def n_runs(e: dict) -> int:
        return max(1, len(e.get("training_seeds") or ())) if any(r.get("runs") for r in e["tasks"].values()) else 1

    def env_of(task: str, e: dict) -> str:
        n = n_runs(e)
        return f"{env_name}_{task.split('/')[0]}" + (f"_{n}runs" if n > 1 else "")

    for task in tasks:
        algos: dict = {}
        for name, e in entries.items():
            r = e["tasks"].get(task)
            if r is None:
                continue
            if "," in name:
                raise ValueError(f"entry name {name!r} has a comma, which marl-eval refuses in algorithm names")

            def values(key, r, per):
                """The episodes' values of `key` where the row `r` keeps them (`per`; a None left out),
                else its one aggregate (a rate, or the mean over the task's episodes)."""
                if per.get(key):
                    vals = [float(v) for v in per[key] if v is not None]
                else:
                    agg = r[key]["mean"] if isinstance(r.get(key), dict) else r.get(key)
                    vals = [] if agg is None else [float(agg)]
                if not vals:
                    raise ValueError(f"entry {name!r}, task {task!r}: no {key} value to export")
                return vals

            steps = e.get("training_timesteps") if e.get("training_seeds") else 0
            runs = {}
            for k, (seed, rr) in enumerate((r.get("runs") or {None: r}).items()):
                per = rr.get("per_episode") or {}
                metrics = {"return": values("return", rr, per), "success_rate": [float(rr["success_rate"])],
                           "tracking_rmse": values("tracking_rmse", rr, per), "crash_rate": values("crash_rate", rr, per)}
                count = steps[k] if isinstance(steps, list) else steps
                runs[f"run_{k}"] = {"step_0": {"step_count": int(count or 0), **metrics},
                                    "absolute_metrics": {key: list(v) for key, v in metrics.items()}}
            algos.setdefault(env_of(task, e), {})[name] = runs
        for env, by_name in algos.items():
            data.setdefault(env, {})[marl_eval_task(task)] = by_name
    for name, e in entries.items():
        flown = {env_of(t, e) for t in e["tasks"]}
        missing = [t for t in tasks if t not in e["tasks"] and env_of(t, e) in flown]
        if missing:
            notes.append(f"entry {name!r} has no row for {', '.join(missing)}: marl-eval's aggregation "
                         "needs every algorithm on every task of an environment")
    counts = {name: len(algo) for env in data.values() for t in env.values() for name, algo in t.items()}
    if len(set(counts.values())) > 1:
        notes.append("the entries have different numbers of runs (" + ", ".join(f"{n}: {c}" for n, c in counts.items())
                     + "): each number of runs has its own environments (<env>_<scenario>_<R>runs), since "
                     "marl-eval compares only algorithms of the same runs")
    if not any(r.get("per_episode") for e in entries.values() for r in e["tasks"].values()):
        notes.append("no row has per-episode values (a leaderboard.json written before they were kept): "
                     "return and tracking_rmse are one mean per run")
    return data, notes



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
    g = ap.add_argument_group("from the committed file, flying nothing")
    g.add_argument("--board", default=None,
                   help="the leaderboard.json to read (default: <--out-dir>/leaderboard.json)")
    g.add_argument("--refresh-metadata", action="store_true",
                   help="rewrite only the learned entries' checkpoint, training_seeds, training_timesteps "
                        "(from their checkpoints' coop_aerial.json) and study (entries.toml) in --board")
    g.add_argument("--html", metavar="DIR", default=None,
                   help="write a static page DIR/index.html (sortable tables, the figures copied beside it)")
    g.add_argument("--marl-eval", metavar="FILE", default=None,
                   help="write the leaderboard as marl-eval's raw-data JSON to FILE")
    args = ap.parse_args(argv)
    if args.refresh_metadata or args.html or args.marl_eval:
        return _from_board(args)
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


def _from_board(args) -> int:
    """--refresh-metadata, --html, --marl-eval: read --board, fly nothing."""
    from baselines.evaluation.runner import atomic_write_text

    if args.entries or args.fresh:
        raise ValueError("--refresh-metadata, --html and --marl-eval read the leaderboard file and fly nothing; "
                         f"they take no --entries/--fresh (got --entries {args.entries!r}, --fresh {args.fresh})")
    board_path = Path(args.board) if args.board else Path(args.out_dir) / "leaderboard.json"
    if args.refresh_metadata:
        board, changed = refresh_metadata(board_path)
        print(f"{board_path}: metadata of {', '.join(changed) if changed else 'no entry'} "
              f"{'rewritten' if changed else 'changed (already up to date)'}")
    board = load_board(board_path)
    if args.html:
        from baselines.evaluation.leaderboard_html import write_html

        page = write_html(board, Path(args.html), source=board_path)
        print(f"wrote {page}")
    if args.marl_eval:
        data, notes = marl_eval_export(board)
        out = Path(args.marl_eval)
        if out.is_dir():
            raise ValueError(f"--marl-eval {out} is a folder; give a file name")
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, json.dumps(data, indent=1))
        for n in notes:
            print(f"coop-aerial leaderboard: marl-eval export: {n}", file=sys.stderr)
        print(f"wrote {out}")
    return 0
