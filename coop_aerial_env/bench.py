"""The benchmark behind `coop-aerial bench`: how fast the environment runs, against its own physics.

    coop-aerial bench [--steps 2000] [--repeats 5] [--scenarios two_bar,three_triangle]
                      [--grasps constraint,tree] [--sections env,reset,pipeline,scaling,vector,rates]
                      [--vector-envs 64] [--memory-envs 256] [--previous PATH]
                      [--json] [--out FILE] [--quick]

Every section but `vector` is run for each grasp model (`parallel_env(grasp=...)`: "constraint", the PyBullet
fixed constraints; "tree", the team as one multibody tree, `sim/tree_world.py`), the two models of
a row back to back (the machine's speed drifts from minute to minute; rows carry `grasp`).

`run_bench(...) -> dict` measures, each figure as the median, min and max over `repeats`
repetitions (wall clock, `time.perf_counter`; the env-step sections also report process CPU time,
which a machine shared with other jobs inflates less):

- `env`: per scenario and action mode, env steps/s and the real-time factor (simulated s per wall s)
  with uniform random actions (paper noise, local frames; episodes that end are reset, and the
  resets are not timed); the env step time while the team flies its mission under the
  `TeamTracker` (the representative flying state; only `env.step` is timed; `flying` = a second pass
  over the same mission times, `flying_cold` = the first, see `_env_rows`); the same scene's raw
  `stepSimulation` cost measured in the same run from a saved flying state (batches of physics
  steps, each from `restoreState`, with the flight's last actuation applied before each step and
  only `stepSimulation` timed - the physics floor of one substep, `physics`, wall and CPU
  (`step_cpu_us`, against which `env_step_cpu_over_physics_cpu` is taken); and without forces,
  `physics_unloaded`, the figure earlier versions reported: with no thrust the team falls freely,
  the grasp constraints carry almost no load, and the step is about 4x cheaper than a loaded one -
  24 against 106 us on two_bar at 200 solver iterations - presumably the solver's early exit); and
  the ratio env step time / (substeps x raw physics step), for the flying and the random-action steps;
  and the physics inside the flying env steps themselves (`flying.physics_in_step_us`: their own
  `stepSimulation` calls, timed by wrapping `pybullet.stepSimulation` during those steps) with
  `flying.env_step_over_own_physics`, the env step over the physics it actually ran. The two
  physics figures differ (two_bar thrust, idle: ~104 us a substep from the saved state, ~130 us
  inside the flight): the saved-state batches repeat one actuation from one state, the flight's
  constraint loads change every substep; the in-flight one is the env's true physics cost.
- `reset`: `env.reset(seed)` time, ms, after a few flown steps; and the env's construction
  (`parallel_env(...)` then `close()`, ms, two a repetition) without a render mode (`construct_ms`:
  the team loads without visual shapes) and with `render_mode="rgb_array"` (`construct_rgb_ms`).
- `pipeline`: cost per agent per control step of the estimators (`EstimationPipeline`, paper
  preset), of the baseline's controller alone (`BaselinePolicy("nominal")`: filter, planner, IK,
  sliding mode - no estimation), of the whole scripted baseline (`BaselinePolicy("paper")`, which
  flies the env) and of the `TeamTracker` test tool; and the real-time factor of the whole loop
  (env step + baseline) - all while the baseline flies the mission. Skipped, with the reason, when
  `baselines/` is not importable.
- `scaling`: regular-polygon payloads with N = 2, 3, 4, 6, 8 grasp points (circumradius 0.5 m, so
  that neighbouring vehicles are more than the validator's 0.4 m apart), hovering under the
  `TeamTracker` (second pass over the times, as `flying`): env step time, raw physics per control step, the Python overhead (their
  difference), each per agent, and the step time relative to N = 2.
- `rates`: random actions on `two_bar` (thrust) at 240 Hz physics and the control rates of
  `rates_control_hz` (120 Hz, the default, and 30 Hz, the rate gym-pybullet-drones' figures are for).
- `vector`: the batched core (issue 15's targets) - `vector_env(num_envs=K)` (K = `vector_num_envs`,
  64; `two_bar`, thrust, noise paper, the tree grasp, infos minimal, uniform random actions with
  the default next-step autoreset, the resets inside the timed steps) in team-steps/s against, in
  the same run: the single `parallel_env` (same options; its resets timed too); the physics alone
  (the same K teams' `stepSimulation` calls, `_BatchPhysics`: segments of 1/30 s of simulated
  time from states the env flies through - the env flies 2 steps, untimed, its state is saved,
  every client is stepped `substeps` times per control step with every team's last actuation
  applied before each step, untimed, then restored; only the clients' `step()` calls are timed;
  floor team-steps/s = K / (substeps x time of one step of all clients)) at 240/120 and
  240/30 Hz; gym-pybullet-drones' 2-drone `MultiHoverAviary` at 240/30 Hz (its env steps/s with
  random actions, resets not timed - skipped with the reason when `gym_pybullet_drones` is not
  importable); `num_workers=2` against 1 (skipped when `vector_env` takes no `num_workers`);
  `teams_per_client` 16, 64, 1 (`vector_teams_per_client`: 4, 1, 64 clients at K = 64), each with
  its physics floor. The measurements compared are interleaved: every round runs one block of
  each (the order reversed every other round), a ratio is taken within each round, and the
  figures are the median [min, max] over `repeats` rounds. Memory per team: the RSS growth of a
  fresh interpreter (after `import coop_aerial_env`) building `vector_env(num_envs=
  vector_memory_envs)`, resetting it and stepping it 10 times, over the number of teams. The
  previous release (`previous`: a work tree of it, `--previous PATH`; skipped without): the
  single env's step time (tree grasp, infos minimal, random actions, resets not timed) in two
  child interpreters, one with PYTHONPATH at each tree, blocks interleaved. `figures` holds each
  target (`VECTOR_TARGETS`) with the measured stats (wall clock) and whether the median meets it,
  and the same ratio from process CPU times (`measured_cpu`: less inflated by other jobs on the
  machine; for the workers, K team-steps over the busiest worker's CPU seconds against the
  in-process env's, the speedup the workers allow with a free core each; their CPU seconds over
  the wall time, `workers_concurrency`, say how many cores they got).

- `research`: the research loop (issue 16's targets) - the research configuration
  (`vector_env(K, wrapper="estimates", residual="paper")`: each agent's estimates of the batched
  paper pipeline appended, actions residuals over the batched paper baseline; K =
  `research_num_envs`, 64; `two_bar`, thrust, noise paper, the tree grasp; uniform random residual
  actions, next-step autoreset inside the timed steps) against the same chain on the single env
  (`EnvSpec(observation="estimates", residual=True, agent_index=False).make()`, its resets
  timed), and the scripted paper baseline with its estimators (`BatchBaselinePolicy("paper")`) at
  K teams against `BaselinePolicy("paper")` on the single env: team-steps/s (wall and per CPU s)
  and the real-time factor per core (simulated s per CPU s); and the research configuration on the
  randomised family (`vector_env("random", ...)`, `research_family_vector`: the physics batched,
  the estimators and the baseline batched per team size, `wrappers/family_teams.py`; its teams' mean
  size at the start as `family_mean_team_size`); the five interleaved as the vector section's,
  `figures` holding the targets (`RESEARCH_TARGETS`), met by the CPU-time ratio.

`machine` records the CPU model (`lscpu`), core count, load average before and after, and the
versions of Python, numpy and PyBullet; `date` the start (local time, ISO 8601); `code` the tree's
git commit and its modified tracked files (uncommitted work is measured too).
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import itertools
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from coop_aerial_env.cli import ArgumentParser

__all__ = ["BenchSettings", "polygon_scenario", "run_bench", "main"]

SECTIONS = ("env", "reset", "pipeline", "scaling", "vector", "rates", "research")
SCALING_N = (2, 3, 4, 6, 8)
POLYGON_RADIUS = 0.5  # m, circumradius of the scaling payloads


@dataclasses.dataclass(frozen=True)
class BenchSettings:
    """What `run_bench` measures and how long.

    scenarios, action_modes: the `env` section's grid. grasps: the grasp models every section is run
    with (`parallel_env(grasp=...)`: "constraint", "tree"). steps: env steps per repetition (random
    actions). fly_steps: env steps flown per repetition for the flying-state timings (env, scaling),
    after `warmup_steps` untimed ones. physics_batch: raw stepSimulation calls per timed batch.
    repeats: repetitions of every figure. pipeline_steps: control steps of the baseline per
    repetition (after `warmup_steps`). reset_count: resets timed per repetition. scaling_n: team
    sizes of the scaling section. rates_control_hz: the rates section's control rates (physics
    240 Hz). The vector section (`repeats` interleaved rounds): vector_num_envs K;
    vector_teams_per_client (the first is the main figures'); vector_workers (num_workers compared);
    vector_steps, vector env steps per block at 240/120 Hz (K team-steps each; at 240/30 Hz a
    quarter of them, the same physics); vector_single_steps, single-env steps per block (also each
    block of the previous-release comparison); vector_gpd_steps, gym-pybullet-drones steps per
    block; vector_memory_envs, the teams of the memory figure; previous, a work tree of the
    previous release (None: that figure skipped). seed: every generator's seed.
    """

    scenarios: tuple = ("two_bar", "three_triangle")
    action_modes: tuple = ("thrust", "wrench")
    grasps: tuple = ("constraint", "tree")
    steps: int = 2000
    fly_steps: int = 400
    warmup_steps: int = 120
    physics_batch: int = 48
    repeats: int = 5
    pipeline_steps: int = 200
    reset_count: int = 10
    scaling_n: tuple = SCALING_N
    rates_control_hz: tuple = (120.0, 30.0)
    vector_num_envs: int = 64
    vector_teams_per_client: tuple = (16, 64, 1)
    vector_workers: tuple = (1, 2)
    vector_steps: int = 40
    vector_single_steps: int = 800
    vector_gpd_steps: int = 200
    vector_memory_envs: int = 256
    previous: str | None = None
    research_num_envs: int = 64
    research_steps: int = 20
    research_single_steps: int = 150
    seed: int = 0

    def __post_init__(self):
        for name in ("steps", "fly_steps", "physics_batch", "repeats", "pipeline_steps", "reset_count",
                     "vector_num_envs", "vector_steps", "vector_single_steps", "vector_gpd_steps",
                     "vector_memory_envs", "research_num_envs", "research_steps", "research_single_steps"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, currently {getattr(self, name)!r}")
        if int(self.warmup_steps) < 0:
            raise ValueError(f"warmup_steps must be >= 0, currently {self.warmup_steps!r}")
        for n in self.scaling_n:
            if not 2 <= int(n) <= 8:
                raise ValueError(f"scaling_n entries must be 2 to 8 agents, currently {n!r}")
        from coop_aerial_env.sim.world import GRASP_MODELS

        for g in self.grasps:
            if g not in GRASP_MODELS:
                raise ValueError(f"grasps entries must be one of {GRASP_MODELS}, currently {g!r}")
        from coop_aerial_env.sim.client import MAX_TEAMS_PER_CLIENT

        if not self.vector_teams_per_client:
            raise ValueError("vector_teams_per_client must name at least one value")
        for k in self.vector_teams_per_client:
            if not 1 <= int(k) <= MAX_TEAMS_PER_CLIENT:
                raise ValueError(f"vector_teams_per_client entries must be 1 to {MAX_TEAMS_PER_CLIENT}, "
                                 f"currently {k!r}")
        for k in self.vector_workers:
            if int(k) < 1:
                raise ValueError(f"vector_workers entries must be >= 1, currently {k!r}")


# ---------------------------------------------------------------------------------------- helpers
def _stats(values: Sequence[float]) -> dict:
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "min": float(a.min()), "max": float(a.max()), "n": int(a.size)}


def _inverse_stats(seconds: Sequence[float], scale: float = 1.0) -> dict:
    """Stats of scale / t for repetition times t (the median of the rates, min and max swapped)."""
    return _stats([scale / t for t in seconds])


def _machine() -> dict:
    import pybullet as p

    model = platform.processor() or platform.machine()
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except (OSError, subprocess.SubprocessError):
        pass
    return {"cpu_model": model, "cpus": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "pybullet_api": p.getAPIVersion(), "platform": platform.platform()}


def _code_state() -> dict:
    """The measured tree: its git commit and how many files differ from it (uncommitted work is
    measured too)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                              cwd=_TREE).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=10, cwd=_TREE).stdout.splitlines()
    except (OSError, subprocess.SubprocessError):
        return {}
    return {"commit": head, "modified_files": [ln[3:] for ln in dirty]} if head else {}


def _load() -> list:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


def _random_actions(env, rng: np.random.Generator) -> dict:
    return {a: rng.uniform(-1.0, 1.0, env.action_space(a).shape).astype(np.float32) for a in env.possible_agents}


def polygon_scenario(n: int, radius: float = POLYGON_RADIUS, mass: float = 0.5):
    """A validated `Scenario`: a flat payload whose N grasp points are the corners of a regular
    polygon of circumradius `radius` m (payload frame; N = 2 is a bar along y, as `two_bar`), COM
    0.05 m off the centroid along y, mass `mass` kg; mission from [0, 0, 0.8] to [1, 1, 0.8] m."""
    from coop_aerial_env.sim.scenario import scenario_from_dict

    angles = np.pi / 2 + 2 * np.pi * np.arange(n) / n
    points = np.column_stack([radius * np.cos(angles), radius * np.sin(angles), np.zeros(n)])
    points[np.abs(points) < 1e-12] = 0.0
    raw = {"name": f"polygon_{n}",
           "payload": {"grasp_points": points.tolist(), "mass": mass, "com": [0.0, 0.05, 0.0]},
           "mission": {"start": [0.0, 0.0, 0.8], "goal": [1.0, 1.0, 0.8]}}
    return scenario_from_dict(raw, source=f"<polygon {n}>")


def _raw_physics_step(env, settings: BenchSettings, loaded: bool = False,
                      clock: Callable[[], float] = time.perf_counter) -> list:
    """Seconds per raw `stepSimulation` of env's scene from its current state, one value per
    repetition (batches of `physics_batch` steps, each from the same saved state). `loaded`: before
    every step the env's last actuation is applied (as `World.step` does), and only the
    `stepSimulation` calls are timed - the physics floor of the env's own substeps. Unloaded (no
    forces) the team falls freely and the grasp constraints carry almost nothing: a far lower figure
    than what the env's substeps cost. `clock`: `time.perf_counter` (wall) or `time.process_time`
    (CPU, for a ratio against the env step's CPU time)."""
    import pybullet as p

    c = env.world.client
    act = env.world.last_actuation if loaded else None
    if loaded and act is None:
        raise ValueError("loaded raw physics needs a flown env (world.last_actuation is None)")
    state = p.saveState(physicsClientId=c)
    out = []
    try:
        for _ in range(settings.repeats):
            p.restoreState(state, physicsClientId=c)
            total = 0.0
            if act is None:
                t0 = clock()
                for _ in range(settings.physics_batch):
                    p.stepSimulation(physicsClientId=c)
                total = clock() - t0
            else:
                for _ in range(settings.physics_batch):
                    env.world.apply_actuation(act)
                    t0 = clock()
                    p.stepSimulation(physicsClientId=c)
                    total += clock() - t0
            out.append(total / settings.physics_batch)
        p.restoreState(state, physicsClientId=c)
    finally:
        p.removeState(state, physicsClientId=c)
    return out


def _step_figures(wall: Sequence[float], cpu: Sequence[float], dt: float, physics: float) -> dict:
    """The stats of env steps timed `wall` and `cpu` s, against the control period `dt` and the
    physics per control step `physics` s."""
    return {"env_step_us": _stats(np.array(wall) * 1e6), "env_step_cpu_us": _stats(np.array(cpu) * 1e6),
            "env_steps_per_s": _inverse_stats(wall), "real_time_factor": _inverse_stats(wall, dt),
            "env_step_over_physics": _stats(np.array(wall) / physics)}


def _fly(env, controller: Callable[[], dict], steps: int) -> tuple[list, list]:
    """Fly `steps` env steps with `controller()` actions; (wall, cpu) seconds of each env.step."""
    wall, cpu = [], []
    for _ in range(steps):
        act = controller()
        t0, c0 = time.perf_counter(), time.process_time()
        env.step(act)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
        if not env.agents:
            raise RuntimeError(f"{env.scenario.name}: the flight ended early (benchmark state not representative)")
    return wall, cpu


class _StepSimulationTimer:
    """Within the `with` block, every `pybullet.stepSimulation` call (the env's own substeps: the
    world looks the function up on each step) is timed; `seconds` is their total wall time. The
    wrapper itself adds well under a microsecond a call."""

    def __enter__(self):
        import pybullet

        self._module, self._orig, self.seconds, self.calls = pybullet, pybullet.stepSimulation, 0.0, 0
        orig, clock = self._orig, time.perf_counter

        def timed(*args, **kwargs):
            t0 = clock()
            try:
                return orig(*args, **kwargs)
            finally:
                self.seconds += clock() - t0
                self.calls += 1

        pybullet.stepSimulation = timed
        return self

    def __exit__(self, *exc):
        self._module.stepSimulation = self._orig
        return False


# ---------------------------------------------------------------------------------------- sections
def _env_rows(settings: BenchSettings) -> list:
    import coop_aerial_env
    from coop_aerial_env.control.tracking import TeamTracker

    rows = []
    # the two grasp models of a row back to back: the machine's speed drifts between rows
    for scenario, mode, grasp in itertools.product(settings.scenarios, settings.action_modes, settings.grasps):
        env = coop_aerial_env.parallel_env(scenario=scenario, action_mode=mode, noise="paper", grasp=grasp)
        try:
            rng = np.random.default_rng(settings.seed)
            env.reset(seed=settings.seed)
            rand_wall, rand_cpu, resets = [], [], 0
            for rep in range(settings.repeats):
                wall = cpu = 0.0
                for k in range(settings.steps):
                    act = _random_actions(env, rng)
                    t0, c0 = time.perf_counter(), time.process_time()
                    env.step(act)
                    cpu += time.process_time() - c0
                    wall += time.perf_counter() - t0
                    if not env.agents:
                        env.reset(seed=settings.seed + 1 + rep * settings.steps + k)
                        resets += 1
                rand_wall.append(wall / settings.steps)
                rand_cpu.append(cpu / settings.steps)
            # the representative flying state: the mission under the tracking controller, flown
            # twice from the same seed - "cold" (the env's first pass over these mission times)
            # and "warm" (times seen before: the env's memo of the mission reference hits, as
            # in every episode of a training run after the first)
            tracker = TeamTracker(env)
            flights = {}
            for kind in ("cold", "warm"):
                env.reset(seed=settings.seed)
                tracker.reset()
                _fly(env, tracker.act, settings.warmup_steps)
                if kind == "cold":
                    physics = _raw_physics_step(env, settings, loaded=True)
                    physics_cpu = _raw_physics_step(env, settings, loaded=True, clock=time.process_time)
                    unloaded = _raw_physics_step(env, settings)
                fw, fc, own = [], [], []
                for _ in range(settings.repeats):
                    n_fly = max(1, settings.fly_steps // settings.repeats)
                    with _StepSimulationTimer() as timer:  # the env's own substeps' physics
                        w, c = _fly(env, tracker.act, n_fly)
                    fw.append(float(np.mean(w)))
                    fc.append(float(np.mean(c)))
                    own.append(timer.seconds / n_fly)
                flights[kind] = (fw, fc, own)
            fly_wall, fly_cpu, fly_own = flights["warm"]
            cold_wall, cold_cpu, _ = flights["cold"]
            sub, dt = env.world.substeps, env.dt
            phys_ctrl = float(np.median(physics)) * sub
            unloaded_ctrl = float(np.median(unloaded)) * sub
            phys_cpu_ctrl = float(np.median(physics_cpu)) * sub
            rows.append({
                "scenario": scenario, "action_mode": mode, "grasp": grasp, "agents": env.n,
                "physics_hz": env.world.physics_hz, "control_hz": env.world.control_hz, "substeps": sub,
                "random_actions": {**_step_figures(rand_wall, rand_cpu, dt, phys_ctrl),
                                   "episodes_reset": resets, "steps": settings.steps * settings.repeats},
                "flying": {
                    **_step_figures(fly_wall, fly_cpu, dt, phys_ctrl),
                    "env_step_cpu_over_physics_cpu": _stats(np.array(fly_cpu) / phys_cpu_ctrl),
                    "env_step_over_physics_unloaded": _stats(np.array(fly_wall) / unloaded_ctrl),
                    # the physics inside these very env steps (their stepSimulation calls)
                    "physics_in_step_us": _stats(np.array(fly_own) * 1e6),
                    "env_step_over_own_physics": _stats(np.array(fly_wall) / np.array(fly_own))},
                "flying_cold": {
                    "env_step_us": _stats(np.array(cold_wall) * 1e6),
                    "env_step_cpu_us": _stats(np.array(cold_cpu) * 1e6),
                    "env_step_over_physics": _stats(np.array(cold_wall) / phys_ctrl)},
                "physics": {
                    "step_us": _stats(np.array(physics) * 1e6),
                    "per_control_step_us": _stats(np.array(physics) * sub * 1e6),
                    "steps_per_s": _inverse_stats(physics),
                    "real_time_factor_bound": _inverse_stats(np.array(physics) * sub, dt),
                    "step_cpu_us": _stats(np.array(physics_cpu) * 1e6)},
                "physics_unloaded": {
                    "step_us": _stats(np.array(unloaded) * 1e6),
                    "per_control_step_us": _stats(np.array(unloaded) * sub * 1e6)},
            })
        finally:
            env.close()
    return rows


def _reset_rows(settings: BenchSettings) -> list:
    import coop_aerial_env

    rows = []
    for scenario, grasp in itertools.product(settings.scenarios, settings.grasps):
        env = coop_aerial_env.parallel_env(scenario=scenario, noise="paper", grasp=grasp)
        try:
            rng = np.random.default_rng(settings.seed)
            env.reset(seed=settings.seed)
            per_rep = []
            for rep in range(settings.repeats):
                times = []
                for k in range(settings.reset_count):
                    for _ in range(5):
                        if not env.agents:
                            break
                        env.step(_random_actions(env, rng))
                    t0 = time.perf_counter()
                    env.reset(seed=settings.seed + rep * settings.reset_count + k)
                    times.append(time.perf_counter() - t0)
                per_rep.append(float(np.mean(times)))
            built = {None: [], "rgb_array": []}
            for rep in range(settings.repeats):
                for mode, times in built.items():
                    t0 = time.perf_counter()
                    for _ in range(2):
                        coop_aerial_env.parallel_env(scenario=scenario, noise="paper", grasp=grasp,
                                                     render_mode=mode).close()
                    times.append((time.perf_counter() - t0) / 2)
            rows.append({"scenario": scenario, "grasp": grasp, "agents": env.n,
                         "reset_ms": _stats(np.array(per_rep) * 1e3),
                         "construct_ms": _stats(np.array(built[None]) * 1e3),
                         "construct_rgb_ms": _stats(np.array(built["rgb_array"]) * 1e3)})
        finally:
            env.close()
    return rows


def _pipeline_rows(settings: BenchSettings) -> dict:
    try:
        from baselines.policy import BaselinePolicy
        from coop_aerial_env.estimation.pipeline import EstimationPipeline, PipelineConfig
    except ImportError as exc:
        return {"available": False, "reason": f"{type(exc).__name__}: {exc}"}
    import coop_aerial_env
    from coop_aerial_env.control.tracking import TeamTracker

    rows = []
    for scenario, grasp in itertools.product(settings.scenarios, settings.grasps):
        env = coop_aerial_env.parallel_env(scenario=scenario, action_mode="thrust", noise="paper", grasp=grasp)
        try:
            n, dt = env.n, env.dt
            policy = BaselinePolicy(env, "paper")
            controller_only = BaselinePolicy(env, "nominal")
            estimators = EstimationPipeline(env, PipelineConfig.paper())
            tracker = TeamTracker(env)
            obs, _ = env.reset(seed=settings.seed)
            for pol in (policy, controller_only):
                pol.reset(seed=settings.seed)
            per = {"estimators": [], "controller": [], "baseline": [], "tracker": [], "env_step": []}
            first = True
            total = settings.warmup_steps + settings.repeats * settings.pipeline_steps
            crashed = None
            for k in range(total):
                t0 = time.perf_counter()
                if first:
                    estimators.reset(obs)
                else:
                    estimators.update(obs)
                t1 = time.perf_counter()
                controller_only.act(obs)
                t2 = time.perf_counter()
                actions = policy.act(obs)
                t3 = time.perf_counter()
                tracker.act()
                t4 = time.perf_counter()
                obs, _, terms, truncs, infos = env.step(actions)
                t5 = time.perf_counter()
                first = False
                if k >= settings.warmup_steps:
                    for key, v in (("estimators", t1 - t0), ("controller", t2 - t1), ("baseline", t3 - t2),
                                   ("tracker", t4 - t3), ("env_step", t5 - t4)):
                        per[key].append(v)
                if not env.agents:
                    crashed = infos[env.possible_agents[0]].get("crash", "truncated")
                    obs, _ = env.reset(seed=settings.seed + 1 + k)
                    for pol in (policy, controller_only):
                        pol.reset()
                    tracker.reset()
                    first = True
            def reps(key):
                a = np.array(per[key])
                m = len(a) // settings.repeats
                return [float(np.mean(a[i * m:(i + 1) * m])) for i in range(settings.repeats)]
            loop = np.array(reps("baseline")) + np.array(reps("env_step"))
            rows.append({
                "scenario": scenario, "grasp": grasp, "agents": n, "action_mode": "thrust", "noise": "paper",
                "estimators_us_per_agent": _stats(np.array(reps("estimators")) * 1e6 / n),
                "controller_us_per_agent": _stats(np.array(reps("controller")) * 1e6 / n),
                "baseline_us_per_agent": _stats(np.array(reps("baseline")) * 1e6 / n),
                "tracker_us_per_agent": _stats(np.array(reps("tracker")) * 1e6 / n),
                "env_step_us": _stats(np.array(reps("env_step")) * 1e6),
                "baseline_plus_env_step_us": _stats(loop * 1e6),
                "pipeline_real_time_factor": _inverse_stats(loop, dt),
                "episode_end": crashed,
            })
        finally:
            env.close()
    return {"available": True, "rows": rows}


def _scaling_rows(settings: BenchSettings) -> list:
    import coop_aerial_env
    from coop_aerial_env.control.tracking import TeamTracker

    rows = []
    for n, grasp in itertools.product(settings.scaling_n, settings.grasps):
        env = coop_aerial_env.parallel_env(scenario=polygon_scenario(int(n)), action_mode="thrust", noise="paper",
                                           grasp=grasp)
        try:
            tracker = TeamTracker(env, hold=True)
            per_rep = max(1, settings.fly_steps // settings.repeats)
            env.reset(seed=settings.seed)  # a first, untimed pass over the times (warms the env's memo)
            _fly(env, tracker.act, settings.warmup_steps + per_rep * settings.repeats)
            env.reset(seed=settings.seed)
            tracker.reset()
            _fly(env, tracker.act, settings.warmup_steps)
            physics = _raw_physics_step(env, settings, loaded=True)
            walls = []
            for _ in range(settings.repeats):
                w, _ = _fly(env, tracker.act, per_rep)
                walls.append(float(np.mean(w)))
            sub = env.world.substeps
            env_us, phys_us = np.array(walls) * 1e6, np.array(physics) * sub * 1e6
            rows.append({"agents": int(n), "grasp": grasp, "scenario": env.scenario.name,
                         "env_step_us": _stats(env_us), "physics_per_control_step_us": _stats(phys_us),
                         "overhead_us": _stats(env_us - np.median(phys_us)),
                         "env_step_us_per_agent": _stats(env_us / n),
                         "overhead_us_per_agent": _stats((env_us - np.median(phys_us)) / n),
                         "real_time_factor": _inverse_stats(walls, env.dt)})
        finally:
            env.close()
    for grasp in settings.grasps:  # relative to the smallest team of the same grasp model
        same = [r for r in rows if r["grasp"] == grasp]
        for r in same:
            r["env_step_relative"] = r["env_step_us"]["median"] / same[0]["env_step_us"]["median"]
            r["agents_relative"] = r["agents"] / same[0]["agents"]
    return rows


# ---------------------------------------------------------------------------------------- vector
VECTOR_SCENARIO = "two_bar"
VECTOR_GRASP = "tree"
VECTOR_INFOS = "minimal"
# key, figure, comparison, target (issue 15)
VECTOR_TARGETS = (
    ("vector_over_single", "team-steps/s, vector_env(K) over the single parallel_env, 240/120 Hz", ">=", 5.0),
    ("vector_over_physics_120", "team-steps/s, vector_env(K) over its physics alone, 240/120 Hz", ">=", 0.4),
    ("vector_over_physics_30", "team-steps/s, vector_env(K) over its physics alone, 240/30 Hz", ">=", 0.5),
    ("vector_over_gpd_30", "team-steps/s, vector_env(K) at 240/30 Hz over gym-pybullet-drones' 2-drone "
     "MultiHoverAviary (env steps/s)", ">=", 2.0),
    ("workers_2_over_1", "team-steps/s, vector_env(K, num_workers=2) over num_workers=1", ">=", 1.7),
    ("memory_mb_per_team", "RSS growth per team, vector_env(num_envs=K_mem), MB", "<=", 5.0),
    ("single_over_previous", "single parallel_env step time over the previous release's", "<=", 1.1),
)


def _vector_env(settings: BenchSettings, k: int, control_hz: float = 120.0, teams_per_client: int | None = None,
                **extra):
    import coop_aerial_env

    tpc = settings.vector_teams_per_client[0] if teams_per_client is None else teams_per_client
    return coop_aerial_env.vector_env(VECTOR_SCENARIO, num_envs=int(k), teams_per_client=int(tpc),
                                      action_mode="thrust", noise="paper", grasp=VECTOR_GRASP, infos=VECTOR_INFOS,
                                      physics_hz=240.0, control_hz=float(control_hz), **extra)


def _process_cpu(pid: int) -> float:
    """User + system CPU seconds of process `pid` so far (/proc/PID/stat; clock ticks, 10 ms here)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _VectorBlocks:
    """A vector env stepped in timed blocks of uniform random actions (autoreset: the resets are
    inside the timed steps); the env's own `stepSimulation` calls are timed alongside (none seen
    when the teams step in worker processes)."""

    def __init__(self, venv, k: int, seed: int):
        self.venv, self.k = venv, int(k)
        self.rng = np.random.default_rng(seed)
        venv.reset(seed=seed)

    def run(self, steps: int) -> dict:
        acts = self.rng.uniform(-1.0, 1.0, (steps,) + tuple(self.venv.action_space.shape)).astype(np.float32)
        step = self.venv.step
        pids = [q for q in getattr(self.venv, "worker_pids", []) if q]
        w0 = [_process_cpu(q) for q in pids]
        with _StepSimulationTimer() as timer:
            t0, c0 = time.perf_counter(), time.process_time()
            for a in acts:
                step(a)
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        out = {"s": wall, "cpu_s": cpu, "team_steps": self.k * steps, "physics_s": timer.seconds,
               "physics_calls": timer.calls}
        if pids:
            out["workers_cpu_s"] = [_process_cpu(q) - c for q, c in zip(pids, w0)]
        return out

    def close(self) -> None:
        self.venv.close()


class _BatchPhysics:
    """The physics alone of a vector env's K teams, in segments: the env flies `FLY_BETWEEN`
    steps (random actions, untimed) to a new state, the state is saved, every client is stepped
    `substeps` times per control step for `hold` s of simulated time (one control step at 30 Hz,
    four at 120 Hz) with every team's last actuation applied before each physics step (untimed),
    only the clients' `step()` calls (one `stepSimulation` each) timed; then every client is
    restored, and the env flies on from that state. Short segments from fresh states, because a
    random actuation held longer flies the teams into the floor: measured in CPU time at K = 64,
    the physics of the first 5 control steps held costs what the env's own does (within 5 %), the
    last 5 of 40 held ~1.5x (contacts)."""

    FLY_BETWEEN = 2

    def __init__(self, blocks: "_VectorBlocks", hold: float = 1.0 / 30.0):
        self.blocks, self.venv, self.k = blocks, blocks.venv, blocks.k
        batch = self.venv.core.batch
        self.substeps = batch.substeps
        self.per_segment = max(1, round(hold * batch.control_hz))

    def run(self, steps: int) -> dict:
        import pybullet as p

        batch = self.venv.core.batch
        clients, worlds = batch.clients, batch.worlds
        total = cpu = 0.0
        done = 0
        while done < steps:
            self.blocks.run(self.FLY_BETWEEN)
            acts = [w.last_actuation for w in worlds]
            states = [p.saveState(physicsClientId=c.id) for c in clients]
            try:
                for _ in range(self.per_segment * self.substeps):
                    for w, a in zip(worlds, acts):
                        if a is not None:
                            w.apply_actuation(a)
                    t0, c0 = time.perf_counter(), time.process_time()
                    for c in clients:
                        c.step()
                    cpu += time.process_time() - c0
                    total += time.perf_counter() - t0
            finally:
                for c, st in zip(clients, states):
                    p.restoreState(st, physicsClientId=c.id)
                    p.removeState(st, physicsClientId=c.id)
                batch.read()  # the kinematics of the restored state (the env's next substep relies on them)
            done += self.per_segment
        return {"s": total, "cpu_s": cpu, "team_steps": self.k * done}

    def close(self) -> None:
        pass


class _SingleBlocks:
    """The single `parallel_env` in timed blocks of random actions, its resets timed (as the
    vector env's autoreset is)."""

    def __init__(self, settings: BenchSettings, control_hz: float = 120.0):
        import coop_aerial_env

        self.env = coop_aerial_env.parallel_env(scenario=VECTOR_SCENARIO, action_mode="thrust", noise="paper",
                                                grasp=VECTOR_GRASP, infos=VECTOR_INFOS, control_hz=control_hz)
        self.rng = np.random.default_rng(settings.seed)
        self.env.reset(seed=settings.seed)

    def run(self, steps: int) -> dict:
        env = self.env
        agents = list(env.possible_agents)
        shape = env.action_space(agents[0]).shape
        acts = [dict(zip(agents, a)) for a in
                self.rng.uniform(-1.0, 1.0, (steps, len(agents)) + tuple(shape)).astype(np.float32)]
        resets = 0
        t0, c0 = time.perf_counter(), time.process_time()
        for a in acts:
            env.step(a)
            if not env.agents:
                env.reset()
                resets += 1
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
        return {"s": wall, "cpu_s": cpu, "team_steps": steps, "resets": resets}

    def close(self) -> None:
        self.env.close()


def _import_gpd():
    """(MultiHoverAviary, None) or (None, the reason it is not importable)."""
    try:
        import warnings

        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            from gym_pybullet_drones.envs import MultiHoverAviary
    except Exception as exc:  # ImportError, or a dependency's own error (pkg_resources, scipy)
        return None, f"gym_pybullet_drones is not importable ({type(exc).__name__}: {exc})"
    return MultiHoverAviary, None


class _GpdBlocks:
    """gym-pybullet-drones' 2-drone hover env (`MultiHoverAviary(num_drones=2)`, its default
    kinematic observations and RPM actions) at 240/30 Hz, random actions (its `action_space`
    seeded); only `step()` is timed (its resets, ~0.2 s each - they reload the URDFs - are timed
    apart); its prints silenced."""

    def __init__(self, cls, settings: BenchSettings):
        import warnings

        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            self.env = cls(num_drones=2, pyb_freq=240, ctrl_freq=30, gui=False, record=False)
            self.env.action_space.seed(settings.seed)
            self.env.reset(seed=settings.seed)

    def run(self, steps: int) -> dict:
        env = self.env
        step_s = reset_s = cpu = 0.0
        resets = 0
        with contextlib.redirect_stdout(io.StringIO()):
            for _ in range(steps):
                a = env.action_space.sample()
                t0, c0 = time.perf_counter(), time.process_time()
                _, _, term, trunc, _ = env.step(a)
                cpu += time.process_time() - c0
                step_s += time.perf_counter() - t0
                if term or trunc:
                    t0 = time.perf_counter()
                    env.reset()
                    reset_s += time.perf_counter() - t0
                    resets += 1
        return {"s": step_s, "cpu_s": cpu, "team_steps": steps, "with_resets_s": step_s + reset_s, "resets": resets}

    def close(self) -> None:
        with contextlib.redirect_stdout(io.StringIO()):
            self.env.close()


_TREE = Path(__file__).resolve().parents[1]  # this tree (its coop_aerial_env/ package)

# the single env in a child interpreter of another tree: one JSON line when ready, then one a
# block (the number of steps on stdin; 0 ends)
_SINGLE_CHILD = r"""
import json, sys, time
import numpy as np
scenario, seed, warmup = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
try:
    import coop_aerial_env
    env = coop_aerial_env.parallel_env(scenario=scenario, action_mode="thrust", noise="paper", grasp="tree",
                                       infos="minimal")
except Exception as exc:
    print(json.dumps({"error": f"{type(exc).__name__}: {exc}"}), flush=True)
    sys.exit(0)
rng = np.random.default_rng(seed)
env.reset(seed=seed)
agents = list(env.possible_agents)
shape = (len(agents),) + tuple(env.action_space(agents[0]).shape)
def block(n):
    total = cpu = 0.0
    for a in rng.uniform(-1.0, 1.0, (n,) + shape).astype(np.float32):
        act = dict(zip(agents, a))
        t0, c0 = time.perf_counter(), time.process_time()
        env.step(act)
        cpu += time.process_time() - c0
        total += time.perf_counter() - t0
        if not env.agents:
            env.reset()
    return total, cpu
block(warmup)
print(json.dumps({"ready": True, "file": coop_aerial_env.__file__}), flush=True)
for line in sys.stdin:
    n = int(line)
    if n <= 0:
        break
    wall, cpu = block(n)
    print(json.dumps({"s": wall, "cpu_s": cpu, "team_steps": n}), flush=True)
"""

_MEMORY_CHILD = r"""
import json, sys
def rss_mb():
    try:
        import psutil
        return psutil.Process().memory_info().rss / 2 ** 20, "psutil"
    except ImportError:
        pass
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024, "/proc/self/status VmRSS"
    raise OSError("no VmRSS in /proc/self/status")
import numpy as np
import coop_aerial_env
k, tpc, seed, steps = (int(a) for a in sys.argv[1:5])
base, how = rss_mb()
venv = coop_aerial_env.vector_env("two_bar", num_envs=k, teams_per_client=tpc, action_mode="thrust", noise="paper",
                                  grasp="tree", infos="minimal")
built = rss_mb()[0]
venv.reset(seed=seed)
rng = np.random.default_rng(seed)
for _ in range(steps):
    venv.step(rng.uniform(-1.0, 1.0, venv.action_space.shape))
stepped = rss_mb()[0]
venv.close()
print(json.dumps({"base_mb": base, "built_mb": built, "stepped_mb": stepped, "how": how}), flush=True)
"""


def _child_env(tree: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tree)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    return env


class _ChildSingle:
    """`_SINGLE_CHILD` running on `tree` (its coop_aerial_env first on the path)."""

    def __init__(self, tree: Path, settings: BenchSettings, warmup: int):
        self.tree = Path(tree).resolve()
        self._err = tempfile.TemporaryFile(mode="w+")
        self.proc = subprocess.Popen([sys.executable, "-c", _SINGLE_CHILD, VECTOR_SCENARIO, str(settings.seed),
                                      str(warmup)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._err,
                                     text=True, cwd=self.tree, env=_child_env(self.tree))
        hello = self._read()
        if "error" in hello:
            self.close()
            raise RuntimeError(f"{self.tree}: {hello['error']}")
        got = Path(hello["file"]).resolve()
        if self.tree not in got.parents:
            self.close()
            raise RuntimeError(f"the child for {self.tree} imported coop_aerial_env from {got}")

    def _read(self) -> dict:
        while True:
            line = self.proc.stdout.readline()
            if not line:
                code = self.proc.wait()
                self._err.seek(0)
                tail = self._err.read()[-400:].strip().replace("\n", " | ")
                raise RuntimeError(f"the child for {self.tree} exited ({code}): {tail}")
            if line.startswith("{"):
                return json.loads(line)

    def run(self, steps: int) -> dict:
        self.proc.stdin.write(f"{int(steps)}\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                self.proc.stdin.write("0\n")
                self.proc.stdin.close()
                self.proc.wait(timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()
        finally:
            self._err.close()


def _rates(blocks: list, key: str = "s") -> np.ndarray:
    return np.array([b["team_steps"] / b[key] for b in blocks])


def _interleaved(subjects: list, rounds: int, warmup: bool = True) -> dict:
    """{name: [one result per round]}: `subjects` = [(name, object with run(steps), steps)], one
    block of each per round, the order reversed every other round (drift then weighs both sides of
    a ratio alike); first one untimed round of short blocks (`warmup`)."""
    if warmup:
        for _, obj, steps in subjects:
            obj.run(max(1, steps // 4))
    out = {name: [] for name, _, _ in subjects}
    for r in range(rounds):
        for name, obj, steps in (subjects if r % 2 == 0 else subjects[::-1]):
            out[name].append(obj.run(steps))
    return out


def _memory_child(k: int, tpc: int, seed: int) -> dict:
    """RSS figures (MB) of a fresh interpreter building vector_env(num_envs=k) (`_MEMORY_CHILD`);
    {"skipped": reason} when it fails."""
    try:
        proc = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, str(k), str(tpc), str(seed), "10"],
                              capture_output=True, text=True, timeout=1800, cwd=_TREE, env=_child_env(_TREE))
    except (OSError, subprocess.SubprocessError) as exc:
        return {"skipped": f"the memory child failed ({type(exc).__name__}: {exc})"}
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        return {"skipped": f"the memory child failed ({proc.returncode}): {proc.stderr[-400:].strip()}"}
    return json.loads(lines[-1])


def _memory_figure(settings: BenchSettings) -> dict:
    """RSS growth per team: (RSS after building K teams, resetting and stepping them 10 times - RSS
    after `import coop_aerial_env`) / K, in a fresh interpreter; and, from a second one with one
    team, the fixed part (the first team's growth: lazily imported modules, parsed models) and the
    marginal growth per further team."""
    k, tpc = int(settings.vector_memory_envs), int(settings.vector_teams_per_client[0])
    m = _memory_child(k, tpc, settings.seed)
    if "skipped" in m:
        return m
    grown = m["stepped_mb"] - m["base_mb"]
    out = {"num_envs": k, "teams_per_client": tpc, "rss_after_import_mb": m["base_mb"], "rss_built_mb": m["built_mb"],
           "rss_after_reset_and_10_steps_mb": m["stepped_mb"], "growth_mb": grown, "mb_per_team": grown / k,
           "rss_source": m["how"]}
    one = _memory_child(1, tpc, settings.seed) if k > 1 else {"skipped": "K = 1"}
    if "skipped" not in one:
        first = one["stepped_mb"] - one["base_mb"]
        out.update(one_team_growth_mb=first, marginal_mb_per_team=(grown - first) / (k - 1))
    return out


def _previous_figure(settings: BenchSettings) -> dict:
    """The single env step time of this tree over the previous release's (`settings.previous`),
    each in its own child interpreter, blocks interleaved."""
    if not settings.previous:
        return {"skipped": "no previous release given (--previous PATH: a work tree of it)"}
    steps = int(settings.vector_single_steps)
    children = {}
    try:
        for name, tree in (("current", _TREE), ("previous", Path(settings.previous))):
            children[name] = _ChildSingle(tree, settings, warmup=max(1, steps // 4))
        res = _interleaved([("current", children["current"], steps), ("previous", children["previous"], steps)],
                           settings.repeats, warmup=False)
    except RuntimeError as exc:
        return {"skipped": str(exc)}
    finally:
        for c in children.values():
            c.close()
    cur, prev = _rates(res["current"]), _rates(res["previous"])
    cur_cpu, prev_cpu = _rates(res["current"], "cpu_s"), _rates(res["previous"], "cpu_s")
    return {"previous_tree": str(Path(settings.previous).resolve()), "steps_per_block": steps,
            "current_step_us": _stats(1e6 / cur), "previous_step_us": _stats(1e6 / prev),
            "ratio": _stats(prev / cur), "ratio_cpu": _stats(prev_cpu / cur_cpu)}


def _vector_section(settings: BenchSettings) -> dict:
    """The `vector` section (module docstring)."""
    import coop_aerial_env  # noqa: F401

    k = int(settings.vector_num_envs)
    tpcs = [int(t) for t in settings.vector_teams_per_client]
    out = {"scenario": VECTOR_SCENARIO, "action_mode": "thrust", "noise": "paper", "grasp": VECTOR_GRASP,
           "infos": VECTOR_INFOS, "num_envs": k, "rounds": settings.repeats,
           "autoreset_mode": "next_step (resets inside the timed steps)",
           "physics_floor": "the K teams' stepSimulation calls alone (substeps per control step), in 1/30 s "
                            "segments from states the env flies through, each team's last actuation applied before "
                            "each (untimed)"}
    out["memory"] = _memory_figure(settings)   # first: a fresh interpreter, this one still small
    subjects, owned, info = [], [], {}
    sub120 = sub30 = None
    try:
        # the worker envs first (processes started from a small parent)
        workers = {}
        reason = None
        for w in settings.vector_workers:
            try:
                venv = _vector_env(settings, k, num_workers=int(w))
            except TypeError as exc:
                if "num_workers" not in str(exc):
                    raise
                reason = f"vector_env takes no num_workers here ({exc})"
                break
            workers[int(w)] = _VectorBlocks(venv, k, settings.seed)
            owned.append(workers[int(w)])
        if reason is not None:
            for wb in workers.values():
                wb.close()
            owned = [o for o in owned if o not in workers.values()]
            workers = {}
            out["workers"] = {"skipped": reason}
        for tpc in dict.fromkeys(tpcs):
            main = tpc == tpcs[0]
            vb = _VectorBlocks(_vector_env(settings, k, teams_per_client=tpc), k, settings.seed)
            owned.append(vb)
            sub120 = vb.venv.core.batch.substeps if main else sub120
            name = "vector_120" if main else f"vector_120_tpc{tpc}"
            subjects += [(name, vb, settings.vector_steps),
                         (name.replace("vector", "physics"), _BatchPhysics(vb), settings.vector_steps)]
            info[name] = {"teams_per_client": tpc, "clients": len(vb.venv.core.batch.clients), "control_hz": 120.0,
                          "substeps": vb.venv.core.batch.substeps}
            if main:
                single = _SingleBlocks(settings)
                owned.append(single)
                subjects.append(("single_120", single, settings.vector_single_steps))
                info["single_120"] = {"control_hz": 120.0, "substeps": single.env.world.substeps}
        v30 = _VectorBlocks(_vector_env(settings, k, control_hz=30.0), k, settings.seed)
        owned.append(v30)
        sub30 = v30.venv.core.batch.substeps
        steps30 = max(1, round(settings.vector_steps * sub120 / sub30))  # the same physics per block
        subjects += [("vector_30", v30, steps30), ("physics_30", _BatchPhysics(v30), steps30)]
        info["vector_30"] = {"teams_per_client": tpcs[0], "clients": len(v30.venv.core.batch.clients),
                             "control_hz": 30.0, "substeps": sub30}
        gpd_cls, gpd_reason = _import_gpd()
        if gpd_cls is not None:
            gpd = _GpdBlocks(gpd_cls, settings)
            owned.append(gpd)
            subjects.append(("gpd_30", gpd, settings.vector_gpd_steps))
            import gym_pybullet_drones

            ver = getattr(gym_pybullet_drones, "__version__", None)
            if ver is None:
                try:
                    from importlib.metadata import version

                    ver = version("gym-pybullet-drones")
                except Exception:
                    ver = "unknown"
            info["gpd_30"] = {"env": "gym_pybullet_drones.envs.MultiHoverAviary(num_drones=2, pyb_freq=240, "
                                     "ctrl_freq=30), obs KIN, act RPM", "version": ver, "control_hz": 30.0,
                              "substeps": gpd.env.PYB_STEPS_PER_CTRL}
        else:
            out["gpd"] = {"skipped": gpd_reason}
        for w, wb in workers.items():
            subjects.append((f"workers_{w}", wb, settings.vector_steps))
            info[f"workers_{w}"] = {"num_workers": w, "control_hz": 120.0}
        t0 = time.perf_counter()
        res = _interleaved(subjects, settings.repeats)
        out["rounds_wall_s"] = time.perf_counter() - t0
    finally:
        for o in owned:
            o.close()

    rates = {name: _rates(blocks) for name, blocks in res.items()}
    cpu_rates = {name: _rates(blocks, "cpu_s") for name, blocks in res.items()}
    rows = {}
    for name, blocks in res.items():
        row = {**info.get(name, {}), "team_steps_per_block": blocks[0]["team_steps"],
               "team_steps_per_s": _stats(rates[name]), "team_steps_per_cpu_s": _stats(cpu_rates[name])}
        if name.startswith(("vector", "workers")) and blocks[0]["physics_calls"]:
            row["own_physics_share"] = _stats([b["physics_s"] / b["s"] for b in blocks])
            row["own_physics_team_steps_per_s"] = _stats(_rates(blocks, "physics_s"))
        if "workers_cpu_s" in blocks[0]:
            del row["team_steps_per_cpu_s"]  # the parent's CPU: not where these steps run
            # the workers' CPU seconds over the wall time of the block: ~W when each had a core
            row["workers_concurrency"] = _stats([sum(b["workers_cpu_s"]) / b["s"] for b in blocks])
            row["team_steps_per_busiest_worker_cpu_s"] = _stats(
                [b["team_steps"] / max(max(b["workers_cpu_s"]), 1e-9) for b in blocks])
        if name == "gpd_30":
            row["team_steps_per_s_with_resets"] = _stats(_rates(blocks, "with_resets_s"))
            row["resets"] = int(sum(b["resets"] for b in blocks))
        if name == "single_120":
            row["resets"] = int(sum(b["resets"] for b in blocks))
        rows[name] = row
    out["subjects"] = rows

    def ratio(a, b, by=rates):
        return _stats(by[a] / by[b]) if a in by and b in by else None

    out["teams_per_client"] = []
    main = "vector_120"
    for tpc in dict.fromkeys(tpcs):
        name = main if tpc == tpcs[0] else f"vector_120_tpc{tpc}"
        phys = name.replace("vector", "physics")
        out["teams_per_client"].append({
            "teams_per_client": tpc, "clients": info[name]["clients"], "team_steps_per_s": rows[name]["team_steps_per_s"],
            "over_main": ratio(name, main), "physics_team_steps_per_s": rows[phys]["team_steps_per_s"],
            "physics_over_main_physics": ratio(phys, "physics_120"), "over_own_physics_floor": ratio(name, phys),
            "own_physics_share": rows[name].get("own_physics_share")})
    if "workers" not in out:
        w1, w2 = (f"workers_{w}" for w in sorted(workers)[:2]) if len(workers) >= 2 else (None, None)
        out["workers"] = {"num_workers": sorted(workers), "ratio": ratio(w2, w1) if w1 else None}
        if w1 and "workers_cpu_s" in res[w2][0]:
            # what the workers' own CPU times allow: K team-steps over the busiest worker's CPU
            # seconds, against num_workers=1's CPU seconds (the speedup with a free core each,
            # less the waits on the pipes)
            bound = np.array([b["team_steps"] / max(max(b["workers_cpu_s"]), 1e-9) for b in res[w2]])
            out["workers"]["ratio_from_cpu"] = _stats(bound / cpu_rates[w1])
            out["workers"]["concurrency"] = rows[w2]["workers_concurrency"]
    out["previous"] = _previous_figure(settings)

    pairs = {"vector_over_single": ("vector_120", "single_120"), "vector_over_physics_120": ("vector_120", "physics_120"),
             "vector_over_physics_30": ("vector_30", "physics_30"), "vector_over_gpd_30": ("vector_30", "gpd_30")}
    measured = {
        "vector_over_single": (ratio("vector_120", "single_120"), None),
        "vector_over_physics_120": (ratio("vector_120", "physics_120"), None),
        "vector_over_physics_30": (ratio("vector_30", "physics_30"), None),
        "vector_over_gpd_30": (ratio("vector_30", "gpd_30"), out.get("gpd", {}).get("skipped")),
        "workers_2_over_1": (out["workers"].get("ratio"), out["workers"].get("skipped")),
        "memory_mb_per_team": (_stats([out["memory"]["mb_per_team"]]) if "mb_per_team" in out["memory"] else None,
                               out["memory"].get("skipped")),
        "single_over_previous": (out["previous"].get("ratio"), out["previous"].get("skipped")),
    }
    figures = []
    for key, what, op, target in VECTOR_TARGETS:
        stats, skipped = measured[key]
        what = what.replace("K_mem", str(settings.vector_memory_envs)).replace("(K)", f"(K={k})").replace(
            "(K,", f"(K={k},")
        fig = {"key": key, "figure": what, "target": f"{op} {target:g}", "measured": stats}
        # the same ratio of process CPU times (less inflated by other jobs on the machine; not for
        # the workers, whose steps run in other processes)
        if key in pairs:
            fig["measured_cpu"] = ratio(*pairs[key], by=cpu_rates)
        elif key == "single_over_previous":
            fig["measured_cpu"] = out["previous"].get("ratio_cpu")
        elif key == "workers_2_over_1":
            fig["measured_cpu"] = out["workers"].get("ratio_from_cpu")
        if stats is None:
            fig["met"] = None
            fig["skipped"] = skipped or "not measured"
        else:
            med = stats["median"]
            fig["met"] = bool(med >= target if op == ">=" else med <= target)
        figures.append(fig)
    out["figures"] = figures
    return out


def _rates_rows(settings: BenchSettings, scenario: str = "two_bar") -> list:
    """Random actions (thrust, noise paper) on `scenario` at 240 Hz physics and each control rate of
    `rates_control_hz`: gym-pybullet-drones' figures are for 240 / 30 Hz, this env's default is
    240 / 120 Hz (4x the env steps per simulated second)."""
    import coop_aerial_env

    rows = []
    for hz, grasp in itertools.product(settings.rates_control_hz, settings.grasps):
        env = coop_aerial_env.parallel_env(scenario=scenario, action_mode="thrust", noise="paper", grasp=grasp,
                                           control_hz=float(hz))
        try:
            rng = np.random.default_rng(settings.seed)
            env.reset(seed=settings.seed)
            walls = []
            for rep in range(settings.repeats):
                wall = 0.0
                for k in range(settings.steps):
                    act = _random_actions(env, rng)
                    t0 = time.perf_counter()
                    env.step(act)
                    wall += time.perf_counter() - t0
                    if not env.agents:
                        env.reset(seed=settings.seed + 1 + rep * settings.steps + k)
                walls.append(wall / settings.steps)
            rows.append({"scenario": scenario, "grasp": grasp, "physics_hz": env.world.physics_hz,
                         "control_hz": env.world.control_hz, "substeps": env.world.substeps,
                         "env_step_us": _stats(np.array(walls) * 1e6),
                         "real_time_factor": _inverse_stats(walls, env.dt)})
        finally:
            env.close()
    return rows


# ---------------------------------------------------------------------------------------- API

# ------------------------------------------------------------------------------ research (issue 16)
RESEARCH_TARGETS = (
    ("research_over_single", "team-steps/s of the research configuration (estimates + residual over paper), "
     "vector_env(K) over the single env's same chain", ">=", 15.0),
    ("baseline_real_time_per_core", "the scripted paper baseline with its estimators at K teams: simulated s per "
     "CPU s (real-time factor per core)", ">=", 30.0),
)


class _ResearchVector:
    """vector_env(K, wrapper="estimates", residual="paper") stepped with uniform random residual
    actions (next-step autoreset inside the timed steps)."""

    def __init__(self, k: int, seed: int, scenario: str = VECTOR_SCENARIO):
        import coop_aerial_env

        self.venv = coop_aerial_env.vector_env(scenario, num_envs=int(k), wrapper="estimates", residual="paper",
                                               action_mode="thrust", noise="paper", grasp=VECTOR_GRASP,
                                               infos=VECTOR_INFOS)
        self.k = int(k)
        self.rng = np.random.default_rng(seed)
        self.venv.reset(seed=seed)

    def run(self, steps: int) -> dict:
        acts = self.rng.uniform(-1.0, 1.0, (steps,) + tuple(self.venv.action_space.shape)).astype(np.float32)
        t0, c0 = time.perf_counter(), time.process_time()
        for a in acts:
            self.venv.step(a)
        return {"s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "team_steps": self.k * steps,
                "sim_s": self.k * steps * self.venv.dt}

    def close(self) -> None:
        self.venv.close()


class _ResearchSingle:
    """The same configuration on the ParallelEnv chain (EnvSpec: estimates over residual over
    paper, no agent index), random residual actions; its resets timed too."""

    def __init__(self, seed: int):
        from coop_aerial_env.wrappers.factory import EnvSpec

        self.env = EnvSpec(scenario=VECTOR_SCENARIO, observation="estimates", residual=True, agent_index=False,
                           grasp=VECTOR_GRASP).make()
        self.rng = np.random.default_rng(seed)
        self.seed = seed
        self.env.reset(seed=seed)

    def run(self, steps: int) -> dict:
        env = self.env
        names = list(env.possible_agents)
        acts = self.rng.uniform(-1.0, 1.0, (steps, len(names), 6)).astype(np.float32)
        t0, c0 = time.perf_counter(), time.process_time()
        for a in acts:
            env.step({n: a[i] for i, n in enumerate(names)})
            if not env.agents:
                self.seed += 1
                env.reset(seed=self.seed)
        return {"s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "team_steps": steps,
                "sim_s": steps * env.unwrapped.dt if hasattr(env, "unwrapped") else steps * env.dt}

    def close(self) -> None:
        self.env.close()


class _BaselineVector:
    """The scripted paper baseline (`BatchBaselinePolicy`, with its own batched estimators) flying
    K teams of vector_env(K); a team that ends restarts (next-step autoreset) and its policy rows
    with it."""

    def __init__(self, k: int, seed: int):
        import coop_aerial_env
        from baselines.batch_policy import BatchBaselinePolicy

        self.venv = coop_aerial_env.vector_env(VECTOR_SCENARIO, num_envs=int(k), action_mode="thrust", noise="paper",
                                               grasp=VECTOR_GRASP, infos=VECTOR_INFOS)
        self.k = int(k)
        self.policy = BatchBaselinePolicy(self.venv, variant="paper", n_teams=self.k)
        self.obs, _ = self.venv.reset(seed=seed)
        self.policy.reset()
        self._restart = np.zeros(self.k, dtype=bool)
        self.ended = 0

    def run(self, steps: int) -> dict:
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            actions = self.policy.act(self.obs)
            self.obs, _, term, trunc, _ = self.venv.step(actions)
            # next-step autoreset: the teams that ended on the previous step were reset by this one,
            # which returned their first observation - their policy rows restart from it
            if self._restart.any():
                self.policy.reset(self._restart)
            self._restart = term.any(axis=1) | trunc.any(axis=1)
            self.ended += int(self._restart.sum())
        return {"s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "team_steps": self.k * steps,
                "sim_s": self.k * steps * self.venv.dt}

    def close(self) -> None:
        self.venv.close()


class _BaselineSingle:
    """The same baseline (`BaselinePolicy("paper")`) on the single env."""

    def __init__(self, seed: int):
        import coop_aerial_env
        from baselines.policy import BaselinePolicy

        self.env = coop_aerial_env.parallel_env(VECTOR_SCENARIO, action_mode="thrust", noise="paper", grasp=VECTOR_GRASP,
                                                infos=VECTOR_INFOS)
        self.policy = BaselinePolicy(self.env, "paper")
        self.seed = seed
        self.obs, _ = self.env.reset(seed=seed)
        self.policy.reset(seed)

    def run(self, steps: int) -> dict:
        env = self.env
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            self.obs, *_ = env.step(self.policy.act(self.obs))
            if not env.agents:
                self.seed += 1
                self.obs, _ = env.reset(seed=self.seed)
                self.policy.reset(self.seed)
        return {"s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "team_steps": steps,
                "sim_s": steps * env.dt}

    def close(self) -> None:
        self.env.close()


def _research_section(settings: BenchSettings) -> dict:
    """The `research` section (module docstring)."""
    k = int(settings.research_num_envs)
    out = {"scenario": VECTOR_SCENARIO, "action_mode": "thrust", "noise": "paper", "grasp": VECTOR_GRASP,
           "infos": VECTOR_INFOS, "num_envs": k, "rounds": settings.repeats,
           "research_configuration": "estimates (paper preset) + residual over the paper baseline; uniform random "
                                     "residual actions; resets inside the timed steps"}
    owned = []
    try:
        rv, rs = _ResearchVector(k, settings.seed), _ResearchSingle(settings.seed)
        bv, bs = _BaselineVector(k, settings.seed), _BaselineSingle(settings.seed)
        rf = _ResearchVector(k, settings.seed, scenario="random")
        owned += [rv, rs, bv, bs, rf]
        res = _interleaved([("research_vector", rv, settings.research_steps),
                            ("research_single", rs, settings.research_single_steps),
                            ("baseline_vector", bv, settings.research_steps),
                            ("baseline_single", bs, settings.research_single_steps),
                            ("research_family_vector", rf, settings.research_steps)], settings.repeats)
        out["family_mean_team_size"] = float(np.mean([sc.n_agents for sc in rf.venv.unwrapped.team_scenarios]))
        out["baseline_episodes_ended"] = bv.ended
    finally:
        for o in owned:
            o.close()
    subjects = {}
    for name, blocks in res.items():
        subjects[name] = {"team_steps_per_s": _stats([b["team_steps"] / b["s"] for b in blocks]),
                          "team_steps_per_cpu_s": _stats([b["team_steps"] / b["cpu_s"] for b in blocks]),
                          "real_time_factor_per_core": _stats([b["sim_s"] / b["cpu_s"] for b in blocks]),
                          "us_per_team_step_cpu": _stats([b["cpu_s"] * 1e6 / b["team_steps"] for b in blocks])}
    out["subjects"] = subjects

    def ratio(a, b, key):
        return _stats([(x["team_steps"] / x[key]) / (y["team_steps"] / y[key]) for x, y in zip(res[a], res[b])])

    measured = {"research_over_single": (ratio("research_vector", "research_single", "s"),
                                         ratio("research_vector", "research_single", "cpu_s")),
                "baseline_real_time_per_core": (subjects["baseline_vector"]["real_time_factor_per_core"], None)}
    figures = []
    for key, what, op, target in RESEARCH_TARGETS:
        stats, cpu = measured[key]
        med = stats["median"] if key != "research_over_single" else cpu["median"]
        figures.append({"key": key, "figure": what.replace("(K)", f"(K={k})").replace("K teams", f"K = {k} teams"),
                        "target": f"{op} {target:g}", "measured": stats, "measured_cpu": cpu,
                        "met": bool(med >= target if op == ">=" else med <= target)})
    out["figures"] = figures
    out["baseline_vector_over_single_real_time"] = _stats(
        [(x["sim_s"] / x["cpu_s"]) / (y["sim_s"] / y["cpu_s"]) for x, y in zip(res["baseline_vector"],
                                                                            res["baseline_single"])])
    return out


def _research_tables(r: dict) -> list:
    lines = ["", f"Research loop (issue 16): {r['scenario']}, {r['action_mode']}, noise {r['noise']}, grasp {r['grasp']}, "
             f"K = {r['num_envs']}; {r['research_configuration']}; {r['rounds']} interleaved rounds, median [min, max]",
             "| figure | target | measured (wall) | from CPU times | met (CPU) |", "|---|---|---|---|---|"]
    for f in r["figures"]:
        cpu = _fmt(f["measured_cpu"], 2) if f.get("measured_cpu") else "-"
        lines.append(f"| {f['figure']} | {f['target']} | {_fmt(f['measured'], 2)} | {cpu} | {'yes' if f['met'] else 'NO'} |")
    lines += ["", "| run | team-steps/s | team-steps per CPU s | CPU us per team-step | real-time factor per core |",
              "|---|---|---|---|---|"]
    for name, s in r["subjects"].items():
        lines.append(f"| {name} | {_fmt(s['team_steps_per_s'])} | {_fmt(s['team_steps_per_cpu_s'])} | "
                     f"{_fmt(s['us_per_team_step_cpu'])} | {_fmt(s['real_time_factor_per_core'], 1)} |")
    return lines


def run_bench(settings: BenchSettings | None = None, sections: Sequence[str] = SECTIONS) -> dict:
    """Run the benchmark sections (`SECTIONS`) and return the JSON-ready results dict:
    {"settings", "machine", "load_average_before", "load_average_after", "wall_s", and one key per
    section}. See the module docstring for what each section measures."""
    settings = settings or BenchSettings()
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        raise ValueError(f"unknown bench section(s) {bad}; expected some of {list(SECTIONS)}")
    out = {"settings": dataclasses.asdict(settings), "machine": _machine(), "load_average_before": _load(),
           "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "code": _code_state()}
    t0 = time.perf_counter()
    runners = {"env": _env_rows, "reset": _reset_rows, "pipeline": _pipeline_rows, "scaling": _scaling_rows,
               "vector": _vector_section, "rates": _rates_rows, "research": _research_section}
    for name in SECTIONS:
        if name in sections:
            out[name] = runners[name](settings)
    out["wall_s"] = time.perf_counter() - t0
    out["load_average_after"] = _load()
    return out


def _fmt(s: dict, digits: int = 0) -> str:
    return f"{s['median']:.{digits}f} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"


def _vector_tables(v: dict) -> list:
    """The vector section's tables (`format_tables`)."""
    k = v["num_envs"]
    lines = ["", f"Batched core (issue 15): {v['scenario']}, {v['action_mode']}, noise {v['noise']}, grasp {v['grasp']}, "
             f"infos {v['infos']}, random actions, autoreset {v['autoreset_mode']}; K = {k}; ratios taken within each "
             f"of {v['rounds']} interleaved rounds, median [min, max]; physics alone = {v['physics_floor']}",
             "| figure | target | measured | met | the same from CPU times |", "|---|---|---|---|---|"]
    for f in v["figures"]:
        cpu = _fmt(f["measured_cpu"], 2) if f.get("measured_cpu") else "-"
        if f["measured"] is None:
            lines.append(f"| {f['figure']} | {f['target']} | not measured: {f['skipped']} | - | - |")
        else:
            lines.append(f"| {f['figure']} | {f['target']} | {_fmt(f['measured'], 2)} | {'yes' if f['met'] else 'NO'} "
                         f"| {cpu} |")
    lines += ["", "| run | physics / control Hz | clients | team-steps/s | own stepSimulation share of the step |",
              "|---|---|---|---|---|"]
    for name, r in v["subjects"].items():
        share = _fmt(r["own_physics_share"], 2) if "own_physics_share" in r else "-"
        hz = f"240 / {r['control_hz']:.0f}" if "control_hz" in r else "-"
        extra = ""
        if "team_steps_per_s_with_resets" in r:
            extra = f" ({_fmt(r['team_steps_per_s_with_resets'])} with its resets)"
        if "workers_concurrency" in r:
            extra = f" (workers' CPU s / wall s {_fmt(r['workers_concurrency'], 2)})"
        lines.append(f"| {name} | {hz} | {r.get('clients', '-')} | {_fmt(r['team_steps_per_s'])}{extra} | {share} |")
    lines += ["", f"teams_per_client at K = {k} (240/120 Hz)",
              "| teams per client | clients | team-steps/s | over the first | physics alone team-steps/s | "
              "physics over the first's | env over its physics |", "|---|---|---|---|---|---|---|"]
    for r in v["teams_per_client"]:
        lines.append(f"| {r['teams_per_client']} | {r['clients']} | {_fmt(r['team_steps_per_s'])} | "
                     f"{_fmt(r['over_main'], 2)} | {_fmt(r['physics_team_steps_per_s'])} | "
                     f"{_fmt(r['physics_over_main_physics'], 2)} | {_fmt(r['over_own_physics_floor'], 2)} |")
    m = v["memory"]
    if "mb_per_team" in m:
        lines += ["", f"memory: RSS {m['rss_after_import_mb']:.0f} MB after import -> {m['rss_built_mb']:.0f} MB built -> "
                  f"{m['rss_after_reset_and_10_steps_mb']:.0f} MB after reset and 10 steps, K = {m['num_envs']}: "
                  f"{m['mb_per_team']:.2f} MB per team ({m['rss_source']})"
                  + (f"; one team alone grows it {m['one_team_growth_mb']:.0f} MB, each further team "
                     f"{m['marginal_mb_per_team']:.2f} MB" if "marginal_mb_per_team" in m else "")]
    pv = v["previous"]
    if "ratio" in pv:
        lines += ["", f"previous release ({pv['previous_tree']}): single env step {_fmt(pv['current_step_us'])} us here, "
                  f"{_fmt(pv['previous_step_us'])} us there; ratio {_fmt(pv['ratio'], 2)}"]
    return lines


def format_tables(res: dict) -> str:
    """Markdown tables of a `run_bench` result (median [min, max])."""
    m = res["machine"]
    st = res["settings"]
    lines = [f"coop-aerial bench: {m['cpu_model']}, {m['cpus']} cpus, Python {m['python']}, numpy {m['numpy']}; "
             f"load average {res['load_average_before']} -> {res['load_average_after']}; "
             f"median [min, max] of {st['repeats']} repetitions; {res['wall_s']:.0f} s"]
    if "env" in res:
        lines += ["", f"Random actions (noise paper, {st['steps']} steps a repetition) and flying the mission "
                  "(TeamTracker; only env.step timed); raw physics = stepSimulation from a saved flying state, "
                  "the flight's actuation applied (unloaded: none)",
                  "| grasp | scenario | mode | env steps/s (random) | real-time factor (random) | env step us (flying) | "
                  "env step us (flying, first pass) | env step CPU us (flying) | raw stepSimulation us | "
                  "raw stepSimulation us, unloaded | env step / physics (flying) | env step CPU / physics CPU (flying) | "
                  "env step / physics (random) | stepSimulation us inside a flying env step | "
                  "env step / its own physics (flying) |",
                  "|" + "---|" * 15]
        for r in res["env"]:
            ra, fl, ph = r["random_actions"], r["flying"], r["physics"]
            lines.append(f"| {r['grasp']} | {r['scenario']} | {r['action_mode']} | {_fmt(ra['env_steps_per_s'])} | "
                         f"{_fmt(ra['real_time_factor'], 1)}x | {_fmt(fl['env_step_us'])} | "
                         f"{_fmt(r['flying_cold']['env_step_us'])} | {_fmt(fl['env_step_cpu_us'])} | "
                         f"{_fmt(ph['step_us'], 1)} | {_fmt(r['physics_unloaded']['step_us'], 1)} | "
                         f"{_fmt(fl['env_step_over_physics'], 2)} | {_fmt(fl['env_step_cpu_over_physics_cpu'], 2)} | "
                         f"{_fmt(ra['env_step_over_physics'], 2)} | {_fmt(fl['physics_in_step_us'])} | "
                         f"{_fmt(fl['env_step_over_own_physics'], 2)} |")
    if "reset" in res:
        lines += ["", "| grasp | scenario | reset ms | construct + close ms | the same, rgb_array |", "|---|---|---|---|---|"]
        lines += [f"| {r['grasp']} | {r['scenario']} | {_fmt(r['reset_ms'], 2)} | {_fmt(r['construct_ms'], 1)} | "
                  f"{_fmt(r['construct_rgb_ms'], 1)} |" for r in res["reset"]]
    if "pipeline" in res:
        pl = res["pipeline"]
        if not pl.get("available"):
            lines += ["", f"pipeline: not measured ({pl.get('reason')})"]
        else:
            lines += ["", "Cost per agent per control step, us (baseline 'paper' flying the mission, thrust, noise paper)",
                      "| grasp | scenario | estimators | controller (nominal baseline) | whole baseline | TeamTracker | "
                      "env step | baseline + env real-time factor |", "|---|---|---|---|---|---|---|---|"]
            for r in pl["rows"]:
                lines.append(f"| {r['grasp']} | {r['scenario']} | {_fmt(r['estimators_us_per_agent'])} | "
                             f"{_fmt(r['controller_us_per_agent'])} | {_fmt(r['baseline_us_per_agent'])} | "
                             f"{_fmt(r['tracker_us_per_agent'])} | {_fmt(r['env_step_us'])} | "
                             f"{_fmt(r['pipeline_real_time_factor'], 1)}x |")
    if "scaling" in res:
        lines += ["", "Scaling in N (regular-polygon payloads, hovering, thrust, noise paper)",
                  "| grasp | N | env step us | physics us / control step | overhead us | env step us / agent | "
                  "overhead us / agent | step relative to N=2 (agents relative) |", "|---|---|---|---|---|---|---|---|"]
        for r in res["scaling"]:
            lines.append(f"| {r['grasp']} | {r['agents']} | {_fmt(r['env_step_us'])} | {_fmt(r['physics_per_control_step_us'])} | "
                         f"{_fmt(r['overhead_us'])} | {_fmt(r['env_step_us_per_agent'])} | "
                         f"{_fmt(r['overhead_us_per_agent'])} | {r['env_step_relative']:.2f} ({r['agents_relative']:.1f}) |")
    if "vector" in res:
        lines += _vector_tables(res["vector"])
    if "research" in res:
        lines += _research_tables(res["research"])
    if "rates" in res:
        lines += ["", "Random actions (two_bar, thrust, noise paper) at other control rates",
                  "| grasp | physics / control Hz | env step us | real-time factor |", "|---|---|---|---|"]
        lines += [f"| {r['grasp']} | {r['physics_hz']:.0f} / {r['control_hz']:.0f} | {_fmt(r['env_step_us'])} | "
                  f"{_fmt(r['real_time_factor'], 1)}x |" for r in res["rates"]]
    return "\n".join(lines)


def _check_args(kw: dict, sections: tuple, out: "str | None") -> None:
    """ValueError naming the bad value of a `coop-aerial bench` argument."""
    from coop_aerial_env.cli import check_writable_dir
    from coop_aerial_env.sim.scenario import load_scenario

    bad = [s for s in sections if s not in SECTIONS]
    if bad or not sections:
        raise ValueError(f"--sections: unknown section(s) {', '.join(map(repr, bad)) or '(none given)'}; "
                         f"expected a comma list of {', '.join(SECTIONS)}")
    if not kw["scenarios"]:
        raise ValueError("--scenarios: no scenario given")
    for scen in kw["scenarios"]:
        load_scenario(scen)
    bad = [m for m in kw["action_modes"] if m not in ("thrust", "wrench")]
    if bad or not kw["action_modes"]:
        raise ValueError(f"--action-modes: unknown mode(s) {', '.join(map(repr, bad)) or '(none given)'}; "
                         "expected a comma list of thrust, wrench")
    BenchSettings(**kw)   # its own range checks (steps, repeats, grasps)
    prev = kw.get("previous")
    if prev is not None and not (Path(prev) / "coop_aerial_env" / "__init__.py").is_file():
        raise ValueError(f"--previous {prev!r} is not a work tree of this project (no coop_aerial_env/__init__.py in it)")
    if out is not None:
        if Path(out).is_dir():
            raise ValueError(f"--out {out!r} is a folder; give a file name")
        check_writable_dir(Path(out).parent or Path("."), "--out's folder")


def main(argv: list[str] | None = None) -> int:
    """`coop-aerial bench`: print the tables (default) or the JSON (`--json`); `--out` also writes
    the JSON to a file."""
    ap = ArgumentParser(prog="coop-aerial bench", description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=BenchSettings.steps, help="random-action env steps per repetition")
    ap.add_argument("--repeats", type=int, default=BenchSettings.repeats)
    ap.add_argument("--scenarios", default=",".join(BenchSettings.scenarios))
    ap.add_argument("--action-modes", default=",".join(BenchSettings.action_modes))
    ap.add_argument("--grasps", default=",".join(BenchSettings.grasps), help="comma list of constraint, tree")
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma list of {', '.join(SECTIONS)}")
    ap.add_argument("--json", action="store_true", help="print JSON instead of tables")
    ap.add_argument("--out", default=None, help="also write the JSON to this file")
    ap.add_argument("--vector-envs", type=int, default=BenchSettings.vector_num_envs,
                    help="vector section: K, the teams of the vector env")
    ap.add_argument("--memory-envs", type=int, default=BenchSettings.vector_memory_envs,
                    help="vector section: the teams of the memory figure")
    ap.add_argument("--previous", default=None, metavar="PATH",
                    help="vector section: a work tree of the previous release (its single env step compared; "
                         "skipped without)")
    ap.add_argument("--research-envs", type=int, default=BenchSettings.research_num_envs,
                    help="research section: K, the teams of the batched research loop")
    ap.add_argument("--quick", action="store_true", help="a short run (smoke check; figures are noisy)")
    args = ap.parse_args(argv)
    kw = dict(steps=args.steps, repeats=args.repeats, scenarios=tuple(s for s in args.scenarios.split(",") if s),
              action_modes=tuple(s for s in args.action_modes.split(",") if s),
              grasps=tuple(s for s in args.grasps.split(",") if s), vector_num_envs=args.vector_envs,
              vector_memory_envs=args.memory_envs, previous=args.previous, research_num_envs=args.research_envs)
    if args.quick:
        kw.update(steps=min(args.steps, 200), repeats=min(args.repeats, 3), fly_steps=60, warmup_steps=30,
                  pipeline_steps=20, reset_count=3, vector_num_envs=min(args.vector_envs, 4),
                  vector_memory_envs=min(args.memory_envs, 8), vector_steps=4, vector_single_steps=40,
                  vector_gpd_steps=10, research_num_envs=min(args.research_envs, 4), research_steps=4,
                  research_single_steps=20)
    sections = tuple(s for s in args.sections.split(",") if s)
    _check_args(kw, sections, args.out)   # before timing anything: one-line errors (coop_aerial_env.cli)
    res = run_bench(BenchSettings(**kw), sections=sections)
    text = json.dumps(res, indent=2)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    print(text if args.json else format_tables(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
