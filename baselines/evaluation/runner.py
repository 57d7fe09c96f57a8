"""Seeded Monte Carlo evaluation in worker processes, resumable.

`run_evaluation(config, out_dir, workers)` flies `config.episodes` episodes; episode k uses seed
`config.seed + k` for the env (noise, odometry frames) and for the policy, so that its outcome does
not depend on which worker runs it or on the order - and an interrupted run resumes exactly.

Output folder (every file written to a temporary name and renamed, so nothing is half-written):

| file | content |
|---|---|
| `run.json` | the run's identity (scenario and its file's SHA-256, policy, estimators, noise, mode, frames, seed, t_eval) |
| `episodes/ep_00007.json` | one finished episode's record (`EpisodeRecord.summary`) - its presence marks the episode done |
| `episodes/ep_00007.npz` | its time series at `record_hz` (figures) |
| `results.json` | SPEC.md's results format (`results.py`), once every episode is done |
| `results.md` | the Markdown table |
| `figures/*.png` | flight, estimates vs truth (Monte Carlo spread), tracking error (`figures.py`) |

Resume: rerunning with the same identity keeps the finished episodes and runs only the missing
ones (a larger `episodes` extends a run). A different identity in an existing folder is refused,
naming the keys that differ. Everything that can be checked before flying (scenario file, policy
spec, estimator names, noise, mode) is checked before the folder is created, and one step of the
whole chain (env, policy, pipeline) is flown in the parent as a preflight.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
import signal
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from baselines.evaluation import metrics
from baselines.evaluation.episode import EpisodeRecord, EpisodeSettings, run_episode

__all__ = ["EvalConfig", "resolve_estimators", "run_evaluation", "load_episodes", "atomic_write_text"]

ALL = "all"


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """One evaluation. scenario: built-in name or TOML path; policy: a spec of `policies.py`;
    estimators: registry names (resolved, see `resolve_estimators`); episodes >= 1; noise: "none",
    "paper" or a scale; action_mode: "thrust" | "wrench"; seed: episode k uses seed + k;
    frames: "local" | "shared"; t_eval: s, start of the metric window; record_hz: stored series rate;
    grasp: the env's grasp model, "constraint" | "tree" (`parallel_env(grasp=...)`);
    pipeline: the side-by-side pipeline's main configuration, a `PipelineConfig` preset ("paper",
    "first_order", "improved"): it decides which observer feeds the main mass/com/shares methods
    (for a baseline variant, its own preset, so that its estimators are scored exactly as it runs
    them; see `default_pipeline`)."""

    scenario: str
    policy: str
    estimators: tuple = ()
    episodes: int = 30
    noise: "str | float" = "paper"
    action_mode: str = "thrust"
    seed: int = 0
    frames: str = "local"
    t_eval: float = metrics.DEFAULT_T_EVAL
    record_hz: float = 20.0
    pipeline: str = "paper"
    grasp: str = "constraint"

    def identity(self) -> dict:
        """What must match for a rerun to resume (everything but the episode count)."""
        ident = {k: getattr(self, k) for k in ("scenario", "policy", "noise", "action_mode", "seed", "frames",
                                               "t_eval", "record_hz", "pipeline")}
        ident["estimators"] = list(self.estimators)
        if self.grasp != "constraint":  # results of the default model keep their earlier identity
            ident["grasp"] = self.grasp
        path = Path(str(self.scenario))
        ident["scenario_sha256"] = (hashlib.sha256(path.read_bytes()).hexdigest()
                                    if path.suffix == ".toml" and path.is_file() else None)
        return ident


def resolve_estimators(text: "str | Sequence[str] | None") -> tuple:
    """'all' (every registered method), '' / 'none' (none), or comma-separated registry names."""
    from coop_aerial_env.estimation import registry

    if text is None:
        return ()
    if isinstance(text, str):
        if text.strip() == ALL:
            return tuple(registry.available())
        if text.strip() in ("", "none"):
            return ()
        names = [s.strip() for s in text.split(",") if s.strip()]
    else:
        names = list(text)
    for n in names:
        registry.get(n)  # ValueError listing the valid names
    return tuple(dict.fromkeys(names))


PIPELINE_PRESETS = ("paper", "first_order", "improved")


def pipeline_config(preset: str, methods: Sequence[str]):
    """PipelineConfig.<preset>(extra=methods)."""
    from coop_aerial_env.estimation.pipeline import PipelineConfig

    if preset not in PIPELINE_PRESETS:
        raise ValueError(f"pipeline must be one of {PIPELINE_PRESETS}, got {preset!r}")
    return getattr(PipelineConfig, preset)(extra=tuple(methods))


def default_pipeline(policy: str) -> str:
    """The policy's own preset for a baseline variant named like one ('paper', 'first_order',
    'improved'), else 'paper'."""
    return policy if policy in PIPELINE_PRESETS else "paper"


# ------------------------------------------------------------------ one process's episode machinery
class _Evaluator:
    """env + policy + pipeline, built once per process and reused for its episodes."""

    def __init__(self, config: EvalConfig):
        import coop_aerial_env
        from baselines.evaluation.policies import make_policy
        from coop_aerial_env.estimation import registry

        self.config = config
        self.env = coop_aerial_env.parallel_env(scenario=config.scenario, action_mode=config.action_mode,
                                                noise=config.noise, frames=config.frames, grasp=config.grasp)
        self.policy = make_policy(config.policy, self.env)
        self.methods = tuple(config.estimators)
        self.quantities = {m: registry.get(m).quantity for m in self.methods}
        self.pipeline = None
        if self.methods:
            from coop_aerial_env.estimation.pipeline import EstimationPipeline, PipelineConfig

            self.pipeline = EstimationPipeline(self.env, pipeline_config(config.pipeline, self.methods))
        # a scripted baseline whose own estimator is the side-by-side pipeline's main configuration
        # shares it (one pipeline update per step instead of two; same numbers)
        adopt = getattr(self.policy, "adopt_pipeline", None)
        self.shared = bool(self.pipeline is not None and adopt is not None and adopt(self.pipeline))
        self.settings = EpisodeSettings(t_eval=config.t_eval, record_hz=config.record_hz)

    def run(self, index: int) -> EpisodeRecord:
        return run_episode(self.env, self.policy, self.pipeline, self.methods, self.quantities, index,
                           self.config.seed + index, self.settings, shared=self.shared)

    def preflight(self) -> None:
        """One step of the whole chain, so that a broken policy fails before any file is written."""
        obs, _ = self.env.reset(seed=self.config.seed)
        self.policy.reset(self.config.seed)
        if self.pipeline is not None:
            self.pipeline.reset(obs)
        actions = self.policy.act(obs)
        missing = [a for a in self.env.possible_agents if a not in actions]
        if missing:
            raise ValueError(f"policy {self.config.policy!r} returned no action for {missing}")
        obs, *_ = self.env.step(actions)
        if self.pipeline is not None:
            self.pipeline.update(obs)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None


_PROCESS_EVALUATOR: "_Evaluator | None" = None   # the worker process's own evaluator


def _init_worker(config: EvalConfig) -> None:
    global _PROCESS_EVALUATOR
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles Ctrl-C and ends the pool
    _PROCESS_EVALUATOR = _Evaluator(config)


def _work(index: int) -> EpisodeRecord:
    return _PROCESS_EVALUATOR.run(index)


# ------------------------------------------------------------------ files
def atomic_write_text(path: Path, text: str) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _atomic_npz(path: Path, arrays: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp.npz")
    os.close(fd)
    try:
        np.savez_compressed(tmp, **{k.replace("/", "__"): v for k, v in arrays.items()})
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _episode_paths(out: Path, index: int) -> tuple[Path, Path]:
    stem = out / "episodes" / f"ep_{index:05d}"
    return stem.with_suffix(".json"), stem.with_suffix(".npz")


def save_episode(out: Path, rec: EpisodeRecord) -> None:
    js, npz = _episode_paths(out, rec.index)
    _atomic_npz(npz, rec.series)           # series first: the JSON marks the episode complete
    atomic_write_text(js, json.dumps(rec.summary(), indent=1))


def load_episodes(out: "str | Path", episodes: int | None = None) -> list[dict]:
    """The finished episodes' records (JSON dicts) in index order (indices < episodes if given)."""
    folder = Path(out) / "episodes"
    recs = []
    if not folder.is_dir():
        return recs
    for p in sorted(folder.glob("ep_*.json")):
        try:
            rec = json.loads(p.read_text())
        except (json.JSONDecodeError, OSError):
            continue   # unreadable: run it again
        if episodes is None or rec["index"] < episodes:
            recs.append(rec)
    return sorted(recs, key=lambda r: r["index"])


def load_series(out: "str | Path", index: int) -> dict:
    """The stored time series of episode `index` ({key: array}, keys as in EpisodeRecord.series)."""
    _, npz = _episode_paths(Path(out), index)
    with np.load(npz) as z:
        return {k.replace("__", "/"): z[k] for k in z.files}


# ------------------------------------------------------------------ the run
def _check_identity(out: Path, config: EvalConfig) -> None:
    run = out / "run.json"
    ident = json.loads(json.dumps(config.identity()))
    if run.exists():
        old = json.loads(run.read_text())
        diff = sorted(k for k in set(old) | set(ident) if old.get(k) != ident.get(k))
        if diff:
            what = "; ".join(f"{k}: {old.get(k)!r} there, {ident.get(k)!r} asked" for k in diff)
            raise ValueError(f"{out} holds a run with different arguments ({what}); use another --out or delete it")
    else:
        atomic_write_text(run, json.dumps(ident, indent=1))


def validate_config(config: EvalConfig) -> None:
    """Everything checkable without flying; ValueError naming the bad value."""
    from baselines.evaluation.policies import check_policy_spec
    from coop_aerial_env.sim.noise import NoiseModel
    from coop_aerial_env.sim.scenario import load_scenario

    scen = load_scenario(config.scenario)
    check_policy_spec(config.policy)
    resolve_estimators(list(config.estimators))
    NoiseModel.from_option(config.noise)
    if config.action_mode not in ("thrust", "wrench"):
        raise ValueError(f"action_mode must be 'thrust' or 'wrench', got {config.action_mode!r}")
    if config.frames not in ("local", "shared"):
        raise ValueError(f"frames must be 'local' or 'shared', got {config.frames!r}")
    if int(config.episodes) != config.episodes or config.episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {config.episodes!r}")
    if config.estimators and not 0.0 <= config.t_eval < scen.mission.duration:
        raise ValueError(f"t_eval must be in [0, duration = {scen.mission.duration} s) of scenario "
                         f"{scen.name!r}, got {config.t_eval!r}")
    pipeline_config(config.pipeline, config.estimators)
    if not config.record_hz > 0:
        raise ValueError(f"record_hz must be > 0, got {config.record_hz!r}")


def run_evaluation(config: EvalConfig, out_dir: "str | Path", workers: int | None = None, progress: bool = True,
                   on_episode: Callable[[EpisodeRecord], None] | None = None, finalize: bool = True) -> dict:
    """Run (or resume) the evaluation into `out_dir`; return the results dict (results.py).

    workers: processes (default: all cores, at most the missing episodes); 1 runs in this process.
    on_episode(record): called here after each episode is saved (an exception it raises - e.g.
    KeyboardInterrupt - stops the run; the saved episodes stay). finalize: write results.json,
    results.md and the figures at the end.
    """
    validate_config(config)
    out = Path(out_dir)
    run_json = out / "run.json"
    if run_json.exists():
        _check_identity(out, config)   # refuse a mismatch before flying anything
    evaluator = _Evaluator(config)
    from baselines.evaluation.policies import is_privileged

    privileged = is_privileged(evaluator.policy)
    try:
        evaluator.preflight()
    except BaseException:
        evaluator.close()
        raise
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    _check_identity(out, config)
    done = {r["index"] for r in load_episodes(out, config.episodes)}
    missing = [k for k in range(config.episodes) if k not in done]
    workers = max(1, min(int(workers or os.cpu_count() or 1), max(1, len(missing))))
    bar = _progress(progress, config.episodes, len(done), f"{Path(str(config.scenario)).stem}/{config.policy}")
    t0 = time.perf_counter()
    try:
        if missing and workers == 1:
            for k in missing:
                rec = evaluator.run(k)
                _finish(out, rec, bar, on_episode)
        elif missing:
            evaluator.close()
            ctx = mp.get_context("spawn")
            pool = ctx.Pool(workers, initializer=_init_worker, initargs=(config,))
            try:
                for rec in pool.imap_unordered(_work, missing):
                    _finish(out, rec, bar, on_episode)
                pool.close()
            except BaseException:
                pool.terminate()
                raise
            finally:
                pool.join()
    finally:
        evaluator.close()
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - t0
    if not finalize:
        return {}
    from baselines.evaluation import results as res

    return res.finalize(out, config, wall_time=wall, workers=workers, privileged=privileged)


def _finish(out: Path, rec: EpisodeRecord, bar, on_episode) -> None:
    save_episode(out, rec)
    if bar is not None:
        bar.update(1)
    if on_episode is not None:
        on_episode(rec)


def _progress(enabled: bool, total: int, initial: int, desc: str):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:   # pragma: no cover - tqdm is in the rl extra
        return None
    return tqdm(total=total, initial=initial, desc=desc, unit="ep", dynamic_ncols=True)
