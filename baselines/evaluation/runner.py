"""Seeded Monte Carlo evaluation in worker processes, resumable.

`run_evaluation(config, out_dir, workers, batch=K)` flies `config.episodes` episodes; episode k uses
seed `config.seed + k` for the env (noise, odometry frames) and for the policy, so that its outcome
does not depend on which worker runs it, on the order or on the batch - and an interrupted run
resumes exactly.

Batches: a policy with a batched form (`policies.has_batch_form`: `random`, `hover`, `tracker`, the
baseline's variants) flies up to K episodes at once per process, as the K team slots of a vector env
(`episode.run_episodes`; team k reset with seed s flies bit for bit as the single env reset with s,
so the records are those of the episodes flown one at a time); a slot whose episode ends takes the
next missing one. So does an `agents.train` checkpoint of a fixed scenario (`sb3:DIR/model.zip`,
not privileged): its wrappers are put on the vector env and the model acts on all slots in one call;
its records equal those flown one at a time to ~1e-5 relative (the network's float32 arithmetic
over a batch of another size; tests/test_evaluation_batched_checkpoint.py). A `module:callable`,
`rllib:` or other `sb3:` policy flies one episode at a time on the single env.
The missing episodes are dealt to the workers in chunks of min(K, ceil(missing / workers)).

Output folder (every file written to a temporary name and renamed, so nothing is half-written):

| file | content |
|---|---|
| `run.json` | the run's identity (scenario and its file's SHA-256, policy, estimators, noise, mode, frames, seed, t_eval, grasp - absent for `constraint`, see `EvalConfig.identity`) |
| `episodes/ep_00007.json` | one finished episode's record (`EpisodeRecord.summary`) - with a sound `.npz` beside it, it marks the episode done |
| `episodes/ep_00007.npz` | its time series at `record_hz` (figures) |
| `flown.json` | which code flew which episodes: one line per invocation that flew some, {git commit (`results.versions`), episodes, at}; results.json's `flown_with` counts them |
| `results.json` | SPEC.md's results format (`results.py`), once every episode is done |
| `results.md` | the Markdown table |
| `figures/*.png` | flight, estimates vs truth (Monte Carlo spread), tracking error (`figures.py`) |

Files are written with the mode a plain `open()` gives (0o666 less the umask).

Resume: rerunning with the same identity keeps the finished episodes and runs only the missing
ones (a larger `episodes` extends a run). A damaged record - its JSON unreadable, its index or
seed not those of its file name, its `.npz` missing or unreadable - is reported and flown again;
only files named exactly `ep_<5-digit index>.json` with an index below `episodes` count. A different identity in an existing folder is refused,
naming the keys that differ. Everything that can be checked before flying (scenario file, policy
spec, estimator names, noise, mode, frames, grasp, workers, batch, a writable --out) is checked before the
folder is created, and one step of the whole chain (env, policy, pipeline) is flown in the parent as a
preflight. A batch's episodes are saved one by one as they end.

Backends (`backends.py`): `run_evaluation(..., backend=RayBackend(...))` flies each chunk as a Ray
task (`fly_chunk`: a process's evaluator built once and reused for its next chunks) and saves its
episodes here as the task returns - the same seeds, records, results.json and progress bar
(`coop-aerial evaluate --backend ray [--address ADDR]`, docs/ray.md).

Workers: spawned processes, each flying one chunk at a time (`_run_workers`). One that dies (a
segfault, an out-of-memory kill) stops the run with `WorkerDied`, naming the lost episode(s) (those of
its chunk not finished) and the signal; the episodes finished by then are saved, so the same command
resumes.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import multiprocessing as mp
import os
import re
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from baselines.evaluation import metrics
from baselines.evaluation.episode import (EpisodeRecord, EpisodeSettings, core_observations, run_episode,
                                         run_episodes)
from coop_aerial_env.cli import GRASP_MODELS, check_writable_dir, import_pybullet_quietly
from coop_aerial_env.processes import describe_exit

__all__ = ["EvalConfig", "resolve_estimators", "run_evaluation", "load_episodes", "scan_episodes", "load_series",
           "atomic_write_text", "check_writable_dir", "check_workers", "check_batch", "chunks", "DEFAULT_BATCH",
           "WorkerDied", "fly_chunk"]

ALL = "all"
DEFAULT_BATCH = 16   # episodes at once per process (`--batch`), chosen by measurement: docs/evaluation.md


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """One evaluation. scenario: built-in name or TOML path, or "random" (`FAMILY`: the randomised
    payload family, episode k flying the team drawn for its seed, `episode_scenario`); policy: a spec of `policies.py`;
    estimators: registry names (resolved, see `resolve_estimators`); episodes >= 1; noise: "none",
    "paper" or a scale; action_mode: "thrust" | "wrench"; seed: episode k uses seed + k;
    frames: "local" | "shared"; t_eval: s, start of the metric window; record_hz: stored series rate;
    grasp: the env's grasp model, "tree" (the env's default) | "constraint" (`parallel_env(grasp=...)`);
    pipeline: the side-by-side pipeline's main configuration, a `PipelineConfig` preset ("paper",
    "first_order", "improved"): it decides which observer feeds the main mass/com/shares methods
    (for a baseline variant, its own preset, so that its estimators are scored exactly as it runs
    them; see `default_pipeline`);
    mission_reading: how eq. 38 is flown (`sim.mission.EQ38_READINGS`: "rigid", the default, or
    one of the printed readings, `with_eq38_reading`); closed_loop: the baseline policy acts on
    the side-by-side pipeline's main estimates, its kinematics included (`kinematics="estimated"`:
    the estimated rho and heading plan eq. 20) - the paper's closed loop with whatever preset
    `pipeline` names (batched baseline variants only). Both enter the identity only when not
    their defaults (the folders written before they existed keep theirs).
    noise: also "channels:<names>" - the paper preset on the named channels only (`NOISE_CHANNELS`,
    comma-separated), zero elsewhere (`noise_model`). start_perturbation: the env's randomised
    starts, (position m, yaw rad) (`parallel_env(start_perturbation=...)`); in the identity only
    when not (0, 0)."""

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
    grasp: str = "tree"
    mission_reading: str = "rigid"
    closed_loop: bool = False
    start_perturbation: tuple = (0.0, 0.0)

    def identity(self) -> dict:
        """What must match for a rerun to resume (everything but the episode count).

        The grasp model is in it unless it is "constraint": the folders written before the grasp
        option existed (all flown with the constraint model, release 0.1's default) keep their
        identity and resume with grasp="constraint", while a run with the tree default carries
        grasp="tree" and is refused in such a folder (naming the grasp key) instead of mixing the
        two models' episodes."""
        ident = {k: getattr(self, k) for k in ("scenario", "policy", "noise", "action_mode", "seed", "frames",
                                               "t_eval", "record_hz", "pipeline")}
        ident["estimators"] = list(self.estimators)
        if self.grasp != "constraint":  # absent = constraint: the folders of release 0.1 keep their identity
            ident["grasp"] = self.grasp
        if self.mission_reading != "rigid":
            ident["mission_reading"] = self.mission_reading
        if self.closed_loop:
            ident["closed_loop"] = True
        if any(self.start_perturbation):
            ident["start_perturbation"] = [float(v) for v in self.start_perturbation]
        path = Path(str(self.scenario))
        ident["scenario_sha256"] = (hashlib.sha256(path.read_bytes()).hexdigest()
                                    if path.suffix == ".toml" and path.is_file() else None)
        if self.scenario == FAMILY:  # the family's definition: its draws change with it
            from coop_aerial_env.envs.random_family import RandomPayloadConfig

            ident["family"] = json.loads(json.dumps(dataclasses.asdict(RandomPayloadConfig())))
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


# the paper preset's measurement-noise channels (indices into q_std / qdot_std, paper form)
NOISE_CHANNELS = {"pos": ("q", (0, 1, 2)), "att": ("q", (3, 4, 5)), "joint": ("q", (6, 7)),
                  "linrate": ("qdot", (0, 1, 2)), "angrate": ("qdot", (3, 4, 5)), "jointrate": ("qdot", (6, 7))}


def noise_model(noise):
    """The env's noise option for `noise`: "none", "paper", a scale (passed through), or
    "channels:a,b" - a `NoiseModel` with the paper's stds on the channels named (`NOISE_CHANNELS`:
    pos, att, joint = q's position, attitude, joint angles; linrate, angrate, jointrate = qdot's)
    and 0 on the others. ValueError naming a bad channel."""
    from coop_aerial_env.sim.noise import PAPER_Q_STD, PAPER_QDOT_STD, NoiseModel

    if isinstance(noise, str) and noise.startswith("channels:"):
        names = [c.strip() for c in noise[len("channels:"):].split(",") if c.strip()]
        bad = [c for c in names if c not in NOISE_CHANNELS]
        if bad or not names:
            raise ValueError(f"noise {noise!r}: channels must be among {sorted(NOISE_CHANNELS)}, got {bad or names}")
        q, qd = np.zeros(8), np.zeros(8)
        for c in names:
            which, idx = NOISE_CHANNELS[c]
            (q if which == "q" else qd)[list(idx)] = (PAPER_Q_STD if which == "q" else PAPER_QDOT_STD)[list(idx)]
        return NoiseModel(q, qd)
    NoiseModel.from_option(noise)
    return noise


def _start_kw(config: "EvalConfig") -> dict:
    """The env's `start_perturbation` argument when the evaluation has one."""
    return {"start_perturbation": tuple(config.start_perturbation)} if any(config.start_perturbation) else {}


FAMILY = "random"  # `--scenario random`: the randomised payload family (`envs/random_family.py`)


def episode_scenario(config: "EvalConfig", index: int):
    """The scenario episode `index` flies: for the family (`FAMILY`) the payload
    `parallel_env(scenario="random").reset(seed=config.seed + index)` draws (`draw_payload` from
    `default_rng(seed)`, the family's default `RandomPayloadConfig`), flown as a fixed team with that
    seed; else `flown_scenario(config)`, the same for every episode."""
    if config.scenario != FAMILY:
        return flown_scenario(config)
    from coop_aerial_env.envs.random_family import RandomPayloadConfig, draw_payload

    return draw_payload(np.random.default_rng(config.seed + int(index)), RandomPayloadConfig())


def config_mission(config: "EvalConfig"):
    """The mission of the evaluation's episodes (its durations; for the family, episode 0's: every
    draw flies the family's mission, `RandomPayloadConfig`)."""
    if config.scenario == FAMILY:
        return episode_scenario(config, 0).mission
    from coop_aerial_env.sim.scenario import load_scenario

    return load_scenario(config.scenario).mission


def flown_scenario(config: "EvalConfig"):
    """The scenario the env flies: `config.scenario` itself for the default eq. 38 reading (bit for
    bit what it always was), else the loaded scenario with that reading (`with_eq38_reading`)."""
    if config.mission_reading == "rigid":
        return config.scenario
    from coop_aerial_env.sim.mission import with_eq38_reading

    return with_eq38_reading(config.scenario, config.mission_reading)


PIPELINE_PRESETS = ("paper", "first_order", "improved", "paper_setting")


PIPELINE_MODIFIERS = ("gate=full", "gate=partial", "gate=none", "heading=heading_lsq", "heading=heading_paper",
                      "cross_cov=off", "com_arms=layout", "pe_threshold=1e-9")
_PE_METHODS = ("rho_paper", "rho_ref10", "rho_lsq", "rho_lsq_plain")


def pipeline_config(preset: str, methods: Sequence[str]):
    """PipelineConfig.<preset>(extra=methods). `preset` may carry modifiers after a colon, comma-
    separated (`PIPELINE_MODIFIERS`; the ablations of `table2 --ablation`): gate=G (rho_paper's PE
    gate), heading=H (the main heading, and so the paper's rho law's), cross_cov=off (no omega-v
    cross-covariance to the rho methods), com_arms=layout, pe_threshold=1e-9 (the PE monitors of the
    gradient, ref. [10] and LSQ rho methods latch - hence mark the estimates valid - on any excitation:
    noise-free, the yaw-only swing never makes eq. 18's lambda_min positive, so nothing would be
    scored; under noise it latches on the noise)."""
    from coop_aerial_env.estimation.pipeline import PipelineConfig

    name, _, mods = str(preset).partition(":")
    if name not in PIPELINE_PRESETS:
        raise ValueError(f"pipeline must be one of {PIPELINE_PRESETS}, got {preset!r}")
    cfg = getattr(PipelineConfig, name)(extra=tuple(methods))
    for mod in (m.strip() for m in mods.split(",") if m.strip()):
        if mod not in PIPELINE_MODIFIERS:
            raise ValueError(f"pipeline {preset!r}: modifier {mod!r} is not one of {PIPELINE_MODIFIERS}")
        key, _, value = mod.partition("=")
        if key == "gate":
            opts = {k: dict(v) for k, v in cfg.options.items()}
            opts.setdefault("rho_paper", {})["gate"] = value
            cfg = dataclasses.replace(cfg, options=opts)
        elif key == "heading":
            cfg = dataclasses.replace(cfg, heading=value)
        elif key == "cross_cov":
            cfg = dataclasses.replace(cfg, cross_cov=False)
        elif key == "pe_threshold":
            opts = {k: dict(v) for k, v in cfg.options.items()}
            for m in _PE_METHODS:
                if m in cfg.method_names:
                    opts.setdefault(m, {})["pe_threshold"] = float(value)
            cfg = dataclasses.replace(cfg, options=opts)
        else:
            cfg = dataclasses.replace(cfg, com_arms=value)
    return cfg


def default_pipeline(policy: str) -> str:
    """The policy's own preset for a baseline variant named like one ('paper', 'first_order',
    'improved'), else 'paper'."""
    return policy if policy in PIPELINE_PRESETS[:3] else "paper"


# ------------------------------------------------------------------ one process's episode machinery
def make_batch_pipeline(env, n_teams: int, config):
    """The batched estimation pipeline of `config` for `n_teams` teams of `env`'s configuration (a
    vector env or a single env: only its static facts are read)."""
    from coop_aerial_env.estimation.pipeline import BatchEstimationPipeline

    return BatchEstimationPipeline.for_env(env, n_teams, config)


def _same_main(a, b) -> bool:
    """Two PipelineConfigs of the same main configuration (their extra methods aside)."""
    if a is b:   # closed_loop: the policy acts on this very configuration (options for extras included)
        return a is not None
    return a is not None and b is not None and dataclasses.replace(a, extra=()) == dataclasses.replace(b, extra=())


def _is_channels(noise) -> bool:
    return isinstance(noise, str) and noise.startswith("channels:")


class _PaperNoiseView:
    """`env` with the paper's noise spec as its `noise` (what a policy's filter is tuned with)."""

    def __init__(self, env):
        from coop_aerial_env.sim.noise import NoiseModel

        self._env, self.noise = env, NoiseModel.from_option("paper")

    def __getattr__(self, name):
        return getattr(self._env, name)


class _Rig:
    """The batched route for K slots: a vector env (autoreset disabled, full infos), the batched
    policy, the side-by-side pipeline (None without methods) and the policy's own pipeline when it
    is not that one (`shared`: the policy acts on the side-by-side pipeline's estimates)."""

    def __init__(self, config: "EvalConfig", k: int, methods: tuple):
        import coop_aerial_env
        from baselines.evaluation.policies import batch_env_options, make_batch_policy

        self.k = k
        # a checkpoint's wrappers (estimates, residual, agent index) on the vector env: the policy
        # acts on the wrapped observations, the side-by-side pipeline on the core ones
        self.venv = coop_aerial_env.vector_env(flown_scenario(config), num_envs=k, autoreset_mode="disabled",
                                               infos="full", action_mode=config.action_mode,
                                               noise=noise_model(config.noise), frames=config.frames,
                                               grasp=config.grasp, **_start_kw(config),
                                               **batch_env_options(config.policy))
        try:
            cfg = pipeline_config(config.pipeline, methods) if methods else None
            # a channels noise: the policy's state filter keeps the paper's sensor spec (its Kalman
            # gains with some stds at the 1e-6 floor crash the team within 1 s: only_jointrate,
            # measured); the estimators get the env's true channel covariance
            seen = _PaperNoiseView(self.venv) if _is_channels(config.noise) else self.venv
            if config.closed_loop:  # the policy acts on this pipeline's main estimates, kinematics too
                self.policy = make_batch_policy(config.policy, seen, kinematics="estimated")
                self.policy.own_config = cfg
            else:
                self.policy = make_batch_policy(config.policy, seen)
            own = self.policy.own_config
            self.shared = _same_main(cfg, own)
            self.pipeline = make_batch_pipeline(self.venv, k, cfg) if cfg is not None else None
            self.own = make_batch_pipeline(self.venv, k, own) if own is not None and not self.shared else None
        except BaseException:
            self.venv.close()
            raise

    def close(self) -> None:
        self.venv.close()


class _Evaluator:
    """The episode machinery of one process, built once and reused for its episodes: for a policy
    with a batched form (`policies.has_batch_form`), a `_Rig` of `batch` slots (rebuilt for a
    smaller last chunk); for the others, the single env, the policy and a one-team pipeline. Over
    the family (`FAMILY`) every episode has its own team: the single env, policy and pipeline are
    built for each episode's draw (`episode_scenario`), whatever the policy."""

    def __init__(self, config: EvalConfig, batch: int = 1):
        from baselines.evaluation.policies import check_policy_spec, has_batch_form
        from coop_aerial_env.estimation import registry

        self.config = config
        self.methods = tuple(config.estimators)
        self.quantities = {m: registry.get(m).quantity for m in self.methods}
        self.settings = EpisodeSettings(t_eval=config.t_eval, record_hz=config.record_hz)
        self.family = config.scenario == FAMILY
        self.batched = has_batch_form(check_policy_spec(config.policy)) and not self.family
        self.batch = int(batch) if self.batched else 1
        self.env = self.policy = self.pipeline = None
        self.rig: _Rig | None = None
        if not self.batched and not self.family:
            self._build(flown_scenario(config))

    def _build(self, scenario) -> None:
        """The single env of `scenario`, the policy and the one-team pipeline (replacing any)."""
        import coop_aerial_env
        from baselines.evaluation.policies import make_policy

        self.close()
        config = self.config
        self.env = coop_aerial_env.parallel_env(scenario=scenario, action_mode=config.action_mode,
                                                noise=noise_model(config.noise), frames=config.frames,
                                                grasp=config.grasp, **_start_kw(config))
        try:
            self.policy = make_policy(config.policy, self.env)
            if self.methods:
                self.pipeline = make_batch_pipeline(self.env, 1, pipeline_config(config.pipeline, self.methods))
        except BaseException:
            self.close()
            raise

    @property
    def privileged(self) -> bool:
        from baselines.evaluation.policies import is_privileged

        return is_privileged(self.rig.policy if self.rig is not None else self.policy)

    def _rig(self, k: int) -> _Rig:
        if self.rig is None or self.rig.k != k:
            if self.rig is not None:
                self.rig.close()
                self.rig = None
            self.rig = _Rig(self.config, k, self.methods)
        return self.rig

    def run(self, indices: Sequence[int], on_record: Callable[[EpisodeRecord], None] | None = None) -> list:
        """Fly the episodes `indices` (seeds config.seed + index); `on_record(record)` as each ends.
        Batched: at most `batch` at once (the slots refilled as episodes end)."""
        seeds = [self.config.seed + int(i) for i in indices]
        if self.batched:
            rig = self._rig(max(1, min(self.batch, len(indices))))
            return run_episodes(rig.venv, rig.policy, rig.pipeline, self.methods, self.quantities, indices, seeds,
                                self.settings, shared=rig.shared, policy_pipeline=rig.own, on_record=on_record)
        out = []
        for index, seed in zip(indices, seeds):
            if self.family:
                self._build(episode_scenario(self.config, index))
            rec = run_episode(self.env, self.policy, self.pipeline, self.methods, self.quantities, index, seed,
                              self.settings)
            out.append(rec)
            if on_record is not None:
                on_record(rec)
        return out

    def preflight(self) -> None:
        """One step of the whole chain, so that a broken policy fails before any file is written."""
        seed = self.config.seed
        if self.batched:
            rig = self._rig(self.batch)
            seeds = np.arange(rig.k) + seed
            obs, _ = rig.venv.reset(seed=seeds.tolist())
            rig.policy.reset(seeds, np.ones(rig.k, dtype=bool))
            for p in (rig.pipeline, rig.own):
                if p is not None:
                    p.reset(core_observations(rig.venv, obs))
            actions = rig.policy.act(obs, None)
            obs, *_ = rig.venv.step(actions)
            for p in (rig.pipeline, rig.own):
                if p is not None:
                    p.update(core_observations(rig.venv, obs))
            return
        if self.family:
            self._build(episode_scenario(self.config, 0))
        obs, _ = self.env.reset(seed=seed)
        self.policy.reset(seed)
        stacked = np.stack([obs[a] for a in self.env.possible_agents])[None]
        if self.pipeline is not None:
            self.pipeline.reset(stacked)
        actions = self.policy.act(obs)
        missing = [a for a in self.env.possible_agents if a not in actions]
        if missing:
            raise ValueError(f"policy {self.config.policy!r} returned no action for {missing}")
        obs, *_ = self.env.step(actions)
        if self.pipeline is not None:
            self.pipeline.update(np.stack([obs[a] for a in self.env.possible_agents])[None])

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = self.policy = self.pipeline = None
        if self.rig is not None:
            self.rig.close()
            self.rig = None


# ------------------------------------------------------------------ worker processes
class WorkerDied(RuntimeError):
    """A worker process ended without finishing its episode (killed by a signal: a segfault, an
    out-of-memory kill; or an exit without a result). lost: the episode indices it was flying;
    exitcode: the process's exit code (-N: killed by signal N)."""

    def __init__(self, message: str, lost: Sequence[int] = (), exitcode: int | None = None):
        super().__init__(message)
        self.lost, self.exitcode = tuple(lost), exitcode


def _worker_main(conn, config: EvalConfig, batch: int = 1) -> None:
    """A worker process: build the evaluator, then fly the chunks of episode indices received on
    `conn` until None (a chunk at once, `batch` slots), answering ("ok", index, record) per
    finished episode, or ("error", chunk, exception, traceback text) once."""
    import traceback

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent handles Ctrl-C and ends the workers
    chunk = None
    try:
        import_pybullet_quietly()
        evaluator = _Evaluator(config, batch)
        while True:
            chunk = conn.recv()
            if chunk is None:
                break
            evaluator.run(chunk, lambda rec: conn.send(("ok", rec.index, rec)))
        evaluator.close()
    except (EOFError, BrokenPipeError):   # the parent went away
        pass
    except BaseException as exc:   # reported to the parent, which raises it
        tb = traceback.format_exc()
        try:
            conn.send(("error", chunk, exc, tb))
        except Exception:   # an exception that does not pickle: its type and text
            conn.send(("error", chunk, RuntimeError(f"{type(exc).__name__}: {exc}"), tb))
    finally:
        conn.close()


class _Worker:
    """One spawned worker process, its pipe, and the episodes of its chunk not finished yet
    (empty: idle)."""

    def __init__(self, ctx, config: EvalConfig, batch: int = 1):
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child, config, batch), daemon=True,
                                   name="coop-aerial-evaluate-worker")
        self.process.start()
        child.close()
        self.task: list[int] = []
        self.stopped = False   # told to stop, or reported an error: it ends by itself, with status 0

    def give(self, chunk: "list[int] | None") -> None:
        self.conn.send(chunk)
        self.task = list(chunk or ())
        self.stopped = chunk is None


def chunks(missing: Sequence[int], batch: int, workers: int) -> list[list[int]]:
    """The missing episodes in chunks of at most `batch` (a worker flies a chunk at once), no larger
    than an even share of the workers' (so that every worker gets work): size
    min(batch, ceil(len(missing) / workers))."""
    missing = list(missing)
    if not missing:
        return []
    size = max(1, min(int(batch), -(-len(missing) // max(1, int(workers)))))
    return [missing[i:i + size] for i in range(0, len(missing), size)]


def _run_workers(config: EvalConfig, work: Sequence[Sequence[int]], workers: int, on_record: Callable,
                 batch: int = 1) -> None:
    """Fly the chunks of episodes `work` in `workers` spawned processes, a chunk at a time each (so
    that the episodes of a process that dies are known); `on_record(record)` runs here per finished
    episode.

    A worker that dies (a signal, or an exit without its results) stops the run: no new chunk is
    handed out, the other workers' chunks in flight are finished and passed to on_record, then
    WorkerDied is raised naming the lost episode(s) and how the process ended. An exception raised
    in a worker (a bad policy, say) is raised here the same way, after the chunks in flight."""
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    queue = [list(c) for c in work]
    pool: list[_Worker] = []
    failure: "BaseException | None" = None
    lost: list[int] = []
    exits: list[str] = []
    try:
        for _ in range(workers):
            pool.append(_Worker(ctx, config, batch))
        for w in pool:
            w.give(queue.pop(0) if queue else None)
        live = list(pool)
        while live:
            ready = wait([w.conn for w in live] + [w.process.sentinel for w in live])
            for w in list(live):
                if w.conn not in ready and w.process.sentinel not in ready:
                    continue
                try:
                    msg = w.conn.recv() if w.conn.poll() else None
                except Exception:   # EOF, or a message cut short by the process's death
                    msg = None
                if msg is not None:
                    if msg[0] == "ok":
                        if msg[1] in w.task:
                            w.task.remove(msg[1])
                        on_record(msg[2])
                        if not w.task:
                            w.give(queue.pop(0) if queue and failure is None else None)
                    else:
                        if failure is None:
                            failure = msg[2]
                            failure.__cause__ = RuntimeError(f"raised in a worker process:\n{msg[3]}")
                        queue.clear()
                        w.task, w.stopped = [], True
                    continue
                # no message: the process has ended, or is ending (its end of the pipe is closed)
                w.process.join()
                live.remove(w)
                if w.task or not w.stopped or w.process.exitcode != 0:
                    lost.extend(w.task)
                    exits.append(f"pid {w.process.pid} {describe_exit(w.process.exitcode)}")
                    queue.clear()
                    if failure is None:
                        failure = WorkerDied("worker died", exitcode=w.process.exitcode)
                w.task = []
    except BaseException:
        for w in pool:
            if w.process.is_alive():
                w.process.terminate()
        raise
    finally:
        for w in pool:
            w.process.join(timeout=10)
            if w.process.is_alive():   # pragma: no cover - a worker stuck in C code
                w.process.kill()
                w.process.join()
            w.conn.close()
    if isinstance(failure, WorkerDied):
        eps = ", ".join(f"{k} (seed {config.seed + k})" for k in sorted(lost)) or "none"
        raise WorkerDied(f"a worker process died ({'; '.join(exits)}); lost episode(s): {eps}; the finished "
                         "episodes are kept: rerun the same command to resume", lost=sorted(lost),
                         exitcode=failure.exitcode)
    if failure is not None:
        raise failure

# ------------------------------------------------------------------ files
def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mkstemp_like_open(path: Path, suffix: str) -> tuple[int, str]:
    """tempfile.mkstemp beside `path`, with the mode a plain open() would give (0o666 & ~umask;
    mkstemp's own is 0o600)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
    except BaseException:
        os.close(fd)
        os.unlink(tmp)
        raise
    return fd, tmp


def atomic_write_text(path: Path, text: str) -> None:
    """Write `text` to a temporary file beside `path` and rename it over `path` (mode as open())."""
    path = Path(path)
    fd, tmp = _mkstemp_like_open(path, ".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _atomic_npz(path: Path, arrays: dict) -> None:
    fd, tmp = _mkstemp_like_open(path, ".tmp.npz")
    os.close(fd)
    try:
        np.savez_compressed(tmp, **{k.replace("/", "__"): v for k, v in arrays.items()})
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


_EPISODE_NAME = re.compile(r"ep_(\d{5,})\.json")


def _episode_paths(out: Path, index: int) -> tuple[Path, Path]:
    stem = out / "episodes" / f"ep_{index:05d}"
    return stem.with_suffix(".json"), stem.with_suffix(".npz")


FLOWN = "flown.json"


def record_flown(out: Path, indices) -> None:
    """Append to out/flown.json that this code (`results.versions()`'s git commit) flew the episodes
    `indices` now (nothing for none)."""
    import datetime

    from baselines.evaluation.results import versions

    indices = sorted(int(i) for i in indices)
    if not indices:
        return
    path = Path(out) / FLOWN
    try:
        log = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        log = []
    log = log if isinstance(log, list) else []
    log.append({"git": versions().get("git"), "episodes": indices,
                "at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")})
    atomic_write_text(path, json.dumps(log))


def flown_with(out: Path, episodes: int) -> dict | None:
    """{git commit: episodes of 0..episodes-1 it flew} from out/flown.json (an episode flown again:
    its last flight counts; one flown before the file existed: under "unrecorded"); None without the
    file (a run flown before stop 32)."""
    try:
        log = json.loads((Path(out) / FLOWN).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    by_index: dict = {}
    for item in log if isinstance(log, list) else []:
        if isinstance(item, dict):
            for i in item.get("episodes", []):
                by_index[i] = str(item.get("git"))
    counts: dict = {}
    for i in range(int(episodes)):
        key = by_index.get(i, "unrecorded")
        counts[key] = counts.get(key, 0) + 1
    return counts


def save_episode(out: Path, rec: EpisodeRecord) -> None:
    js, npz = _episode_paths(out, rec.index)
    _atomic_npz(npz, rec.series)           # series first: the JSON marks the episode complete
    atomic_write_text(js, json.dumps(rec.summary(), indent=1))


def _check_record(path: Path, index: int, seed: "int | None") -> "tuple[dict | None, str | None]":
    """(record, None) for a sound episode file pair, else (None, what is wrong)."""
    try:
        rec = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return None, f"{path.name} is unreadable ({type(exc).__name__}: {exc})"
    if not isinstance(rec, dict) or not isinstance(rec.get("index"), int) or "errors" not in rec:
        return None, f"{path.name} is not an episode record"
    if rec["index"] != index:
        return None, f"{path.name} holds episode {rec['index']}, not {index}"
    if seed is not None and rec.get("seed") != seed:
        return None, f"{path.name} was flown with seed {rec.get('seed')!r}, not {seed}"
    npz = path.with_suffix(".npz")
    if not npz.is_file():
        return None, f"{npz.name} is missing"
    try:
        with np.load(npz) as z:
            for k in z.files:   # reading every array checks every member's CRC
                z[k]
            if "t" not in z.files:
                return None, f"{npz.name} holds no time series"
    except Exception as exc:   # a truncated or corrupt zip raises several types
        return None, f"{npz.name} is unreadable ({type(exc).__name__}: {exc})"
    return rec, None


def scan_episodes(out: "str | Path", episodes: int | None = None,
                  seed: int | None = None) -> tuple[list[dict], list[tuple[int, str]]]:
    """(records, damaged) of the folder's episodes (indices < episodes if given): the sound records
    in index order, and (index, what is wrong) of every damaged one (its JSON unreadable or not
    matching its file name's index or the run's `seed` + index, its .npz missing or unreadable).
    Only files named exactly `ep_<index>.json` count (a copy such as 'ep_00001 (copy).json' does not)."""
    folder = Path(out) / "episodes"
    recs, damaged = [], []
    if not folder.is_dir():
        return recs, damaged
    for p in sorted(folder.glob("ep_*.json")):
        m = _EPISODE_NAME.fullmatch(p.name)
        if m is None:
            continue
        index = int(m.group(1))
        if p.name != f"ep_{index:05d}.json" or (episodes is not None and index >= episodes):
            continue
        rec, why = _check_record(p, index, None if seed is None else seed + index)
        if rec is None:
            damaged.append((index, why))
        else:
            recs.append(rec)
    return sorted(recs, key=lambda r: r["index"]), damaged


def load_episodes(out: "str | Path", episodes: int | None = None, seed: int | None = None) -> list[dict]:
    """The sound finished episodes' records (JSON dicts) in index order (indices < episodes if given;
    with `seed`, only records flown with seed + index); see `scan_episodes`."""
    return scan_episodes(out, episodes, seed)[0]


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
    mission = config_mission(config)  # ValueError naming a scenario neither built in, a file nor the family
    from baselines.evaluation.policies import has_batch_form
    from coop_aerial_env.sim.mission import EQ38_READINGS

    ps = check_policy_spec(config.policy)
    resolve_estimators(list(config.estimators))
    NoiseModel.from_option(noise_model(config.noise))
    if config.mission_reading not in EQ38_READINGS:
        raise ValueError(f"mission_reading must be one of {EQ38_READINGS}, got {config.mission_reading!r}")
    if config.scenario == FAMILY and (config.mission_reading != "rigid" or config.closed_loop):
        raise ValueError(f"the family (scenario {FAMILY!r}) flies the rigid eq. 38 reading without the closed loop, "
                         f"got mission_reading {config.mission_reading!r}, closed_loop {config.closed_loop!r}")
    if config.closed_loop and not (ps.kind == "baseline" and has_batch_form(ps) and config.estimators):
        raise ValueError(f"closed_loop needs a scripted-baseline policy and estimators (its estimates drive it), "
                         f"got policy {config.policy!r} with estimators {list(config.estimators)!r}")
    if config.action_mode not in ("thrust", "wrench"):
        raise ValueError(f"action_mode must be 'thrust' or 'wrench', got {config.action_mode!r}")
    if config.frames not in ("local", "shared"):
        raise ValueError(f"frames must be 'local' or 'shared', got {config.frames!r}")
    if config.grasp not in GRASP_MODELS:
        raise ValueError(f"grasp must be one of {GRASP_MODELS}, got {config.grasp!r}")
    from coop_aerial_env.envs.arguments import check_start_perturbation

    check_start_perturbation(config.start_perturbation)
    if int(config.episodes) != config.episodes or config.episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {config.episodes!r}")
    if config.estimators and not 0.0 <= config.t_eval < mission.duration:
        raise ValueError(f"t_eval must be in [0, duration = {mission.duration} s) of scenario "
                         f"{config.scenario!r}, got {config.t_eval!r}")
    pipeline_config(config.pipeline, config.estimators)
    if not config.record_hz > 0:
        raise ValueError(f"record_hz must be > 0, got {config.record_hz!r}")


def check_workers(workers) -> "int | None":
    """None (the default: all cores) or an integer >= 1; ValueError naming the value otherwise."""
    if workers is None:
        return None
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1 (or None: all cores), got {workers!r}")
    return int(workers)


def check_batch(batch) -> int:
    """None (the default, `DEFAULT_BATCH`) or an integer >= 1; ValueError naming the value otherwise."""
    if batch is None:
        return DEFAULT_BATCH
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
    return int(batch)


def run_evaluation(config: EvalConfig, out_dir: "str | Path", workers: int | None = None, progress: bool = True,
                   on_episode: Callable[[EpisodeRecord], None] | None = None, finalize: bool = True,
                   batch: int | None = None, backend=None, figures: bool = True) -> dict:
    """Run (or resume) the evaluation into `out_dir`; return the results dict (results.py).

    workers: processes (default None: all cores, at most the chunks of missing episodes); 1 runs in
    this process. batch: episodes flown at once per process (default `DEFAULT_BATCH`) by a policy
    with a batched form (`policies.has_batch_form`: `random`, the baseline's variants), on a vector
    env of that many team slots; each process gets chunks of at most `batch` missing episodes, no
    larger than an even share of the workers' (`chunks`); the other policies fly one episode at a
    time. The records are the same whatever the batch (each episode is seeded on its own).
    on_episode(record): called here after each episode is saved (an exception it raises - e.g.
    KeyboardInterrupt - stops the run; the saved episodes stay: a batch's episodes are saved one by
    one as they end). finalize: write results.json, results.md and (figures: True) the figures at
    the end; the figures are ~1 s of matplotlib each, several seconds of a short run. A
    damaged episode record (see `scan_episodes`) is reported on stderr and flown again. A worker
    process that dies raises WorkerDied (the episodes finished until then are saved).
    backend: None, the worker processes above; or an entered `backends.RayBackend` (or any backend
    of `backends.py`): each chunk a job of the backend (`fly_chunk`), its episodes saved here as the
    job returns; workers then defaults to the backend's parallelism (the cluster's CPUs).
    """
    validate_config(config)
    workers = check_workers(workers)
    batch = check_batch(batch)
    out = Path(out_dir)
    check_writable_dir(out)
    if (out / "episodes").exists():
        check_writable_dir(out / "episodes", "--out episodes folder")
    run_json = out / "run.json"
    if run_json.exists():
        _check_identity(out, config)   # refuse a mismatch before flying anything
    records, damaged = scan_episodes(out, config.episodes, config.seed)
    done = {r["index"] for r in records}
    missing = [k for k in range(config.episodes) if k not in done]
    from baselines.evaluation.policies import check_policy_spec, has_batch_form

    batched = has_batch_form(check_policy_spec(config.policy)) and config.scenario != FAMILY  # a team per episode
    wanted = workers or (backend.parallelism() if backend is not None else os.cpu_count()) or 1
    work = chunks(missing, batch if batched else 1, wanted)
    workers = max(1, min(wanted, len(work)))
    here = backend is None and workers == 1   # every episode flown in this process
    evaluator = _Evaluator(config, batch)
    try:
        # the preflight flies on the machinery this process will use (a rig of the chunk size)
        evaluator.batch = len(work[0]) if here and work and batched else 1
        evaluator.preflight()
        privileged = evaluator.privileged
    except BaseException:
        evaluator.close()
        raise
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    _check_identity(out, config)
    for index, why in damaged:
        print(f"episode {index}: damaged record ({why}): flying it again", file=sys.stderr)
    bar = _progress(progress, config.episodes, len(done), f"{Path(str(config.scenario)).stem}/{config.policy}")
    t0 = time.perf_counter()
    flown: list = []   # the episodes this invocation saved (flown.json)

    def saved(rec):
        flown.append(rec.index)
        if on_episode is not None:
            on_episode(rec)

    try:
        if missing and backend is not None:
            evaluator.close()
            finish = lambda chunk, recs: [_finish(out, rec, bar, saved) for rec in recs]  # noqa: E731
            backend.map(functools.partial(fly_chunk, config, len(work[0])), work, finish,
                        describe=lambda c: f"episodes {_span(c)} (seeds {_span([config.seed + k for k in c])})")
        elif missing and workers == 1:
            # one process: every missing episode through its slots, each slot refilled as it frees
            evaluator.run(missing, lambda rec: _finish(out, rec, bar, saved))
        elif missing:
            evaluator.close()
            _run_workers(config, work, workers, lambda rec: _finish(out, rec, bar, saved), len(work[0]))
    finally:
        evaluator.close()
        if bar is not None:
            bar.close()
        record_flown(out, flown)
    wall = time.perf_counter() - t0
    if not finalize:
        return {}
    from baselines.evaluation import results as res

    return res.finalize(out, config, wall_time=wall, workers=workers, privileged=privileged, figures=figures)


_PROCESS_EVALUATOR: dict = {}   # fly_chunk's evaluator of this (worker) process: {"key", "evaluator"}


def fly_chunk(config: EvalConfig, batch: int, indices: Sequence[int]) -> list:
    """The records of the episodes `indices` (seeds config.seed + index), flown in this process: a
    backend's job (`backends.py`). The evaluator is built once per process and configuration and
    reused by the process's next chunks (a Ray worker process runs many tasks)."""
    key = (config, int(batch))
    ev = _PROCESS_EVALUATOR.get("evaluator")
    if ev is None or _PROCESS_EVALUATOR.get("key") != key:
        if ev is not None:
            ev.close()
        _PROCESS_EVALUATOR.clear()
        ev = _Evaluator(config, batch)
        _PROCESS_EVALUATOR.update(key=key, evaluator=ev)
    return ev.run(list(indices))


def _span(values: Sequence[int]) -> str:
    values = list(values)
    contiguous = values == list(range(values[0], values[0] + len(values))) if values else False
    return f"{values[0]}..{values[-1]}" if contiguous and len(values) > 1 else ", ".join(map(str, values))


def _finish(out: Path, rec: EpisodeRecord, bar, on_episode) -> None:
    save_episode(out, rec)
    if bar is not None:
        bar.update(1)
    if on_episode is not None:
        on_episode(rec)


class _TextProgress:
    """A progress line per finished episode on stderr, where tqdm is not installed."""

    def __init__(self, total: int, initial: int, desc: str):
        self.total, self.n, self.desc = total, initial, desc
        print(f"{desc}: {self.n}/{self.total} episodes", file=sys.stderr, flush=True)

    def update(self, k: int = 1) -> None:
        self.n += k
        print(f"{self.desc}: {self.n}/{self.total} episodes", file=sys.stderr, flush=True)

    def close(self) -> None:
        pass


def _progress(enabled: bool, total: int, initial: int, desc: str):
    """A progress bar redrawn at every finished episode (tqdm's default skips redraws by rate)."""
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:   # tqdm is in the rl extra
        return _TextProgress(total, initial, desc)
    return tqdm(total=total, initial=initial, desc=desc, unit="ep", dynamic_ncols=True, miniters=1, mininterval=0,
                smoothing=0)
