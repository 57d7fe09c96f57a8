"""The benchmark behind `coop-aerial bench`: how fast the environment runs, against its own physics.

    coop-aerial bench [--steps 2000] [--repeats 5] [--scenarios two_bar,three_triangle]
                      [--grasps constraint,tree] [--sections env,reset,pipeline,scaling,vector,rates]
                      [--json] [--out FILE] [--quick]

Every section is run for each grasp model (`parallel_env(grasp=...)`: "constraint", the PyBullet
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
- `reset`: `env.reset(seed)` time, ms, after a few flown steps.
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
- `vector`: gymnasium `AsyncVectorEnv` of `CoopAerial-v0` (two_bar) with 1 and 2 worker processes,
  random actions, total env steps/s and real-time factor (worker start-up not timed).

`machine` records the CPU model (`lscpu`), core count, load average before and after, and the
versions of Python, numpy and PyBullet.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import os
import platform
import subprocess
import sys
import time
from typing import Callable, Sequence

import numpy as np

from coop_aerial_env.cli import ArgumentParser

__all__ = ["BenchSettings", "polygon_scenario", "run_bench", "main"]

SECTIONS = ("env", "reset", "pipeline", "scaling", "vector", "rates")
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
    sizes of the scaling section. vector_processes, vector_steps: the vector section (steps per
    worker per repetition). rates_control_hz: the rates section's control rates (physics 240 Hz).
    seed: every generator's seed.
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
    vector_processes: tuple = (1, 2)
    rates_control_hz: tuple = (120.0, 30.0)
    vector_steps: int = 500
    seed: int = 0

    def __post_init__(self):
        for name in ("steps", "fly_steps", "physics_batch", "repeats", "pipeline_steps", "reset_count",
                     "vector_steps"):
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
        for k in self.vector_processes:
            if int(k) < 1:
                raise ValueError(f"vector_processes entries must be >= 1, currently {k!r}")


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
            rows.append({"scenario": scenario, "grasp": grasp, "agents": env.n,
                         "reset_ms": _stats(np.array(per_rep) * 1e3)})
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


def _make_gym_env(scenario: str, grasp: str = "constraint"):
    import gymnasium

    import coop_aerial_env  # noqa: F401  (registers CoopAerial-v0)

    return gymnasium.make("CoopAerial-v0", scenario=scenario, noise="paper", grasp=grasp)


def _vector_rows(settings: BenchSettings, scenario: str = "two_bar") -> list:
    from gymnasium.vector import AsyncVectorEnv

    rows = []
    for k, grasp in itertools.product(settings.vector_processes, settings.grasps):
        venv = AsyncVectorEnv([functools.partial(_make_gym_env, scenario, grasp) for _ in range(int(k))])
        try:
            venv.action_space.seed(settings.seed)
            venv.reset(seed=settings.seed)
            for _ in range(10):
                venv.step(venv.action_space.sample())
            times = []
            for _ in range(settings.repeats):
                t0 = time.perf_counter()
                for _ in range(settings.vector_steps):
                    venv.step(venv.action_space.sample())
                times.append((time.perf_counter() - t0) / (settings.vector_steps * int(k)))
            dt = venv.get_attr("dt")[0]
            rows.append({"scenario": scenario, "grasp": grasp, "processes": int(k), "env_steps_per_s": _inverse_stats(times),
                         "real_time_factor": _inverse_stats(times, dt)})
        finally:
            venv.close()
    return rows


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
def run_bench(settings: BenchSettings | None = None, sections: Sequence[str] = SECTIONS) -> dict:
    """Run the benchmark sections (`SECTIONS`) and return the JSON-ready results dict:
    {"settings", "machine", "load_average_before", "load_average_after", "wall_s", and one key per
    section}. See the module docstring for what each section measures."""
    settings = settings or BenchSettings()
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        raise ValueError(f"unknown bench section(s) {bad}; expected some of {list(SECTIONS)}")
    out = {"settings": dataclasses.asdict(settings), "machine": _machine(), "load_average_before": _load()}
    t0 = time.perf_counter()
    runners = {"env": _env_rows, "reset": _reset_rows, "pipeline": _pipeline_rows, "scaling": _scaling_rows,
               "vector": _vector_rows, "rates": _rates_rows}
    for name in SECTIONS:
        if name in sections:
            out[name] = runners[name](settings)
    out["wall_s"] = time.perf_counter() - t0
    out["load_average_after"] = _load()
    return out


def _fmt(s: dict, digits: int = 0) -> str:
    return f"{s['median']:.{digits}f} [{s['min']:.{digits}f}, {s['max']:.{digits}f}]"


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
        lines += ["", "| grasp | scenario | reset ms |", "|---|---|---|"]
        lines += [f"| {r['grasp']} | {r['scenario']} | {_fmt(r['reset_ms'], 2)} |" for r in res["reset"]]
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
        lines += ["", "gymnasium AsyncVectorEnv of CoopAerial-v0 (two_bar, random actions)",
                  "| grasp | processes | total env steps/s | real-time factor |", "|---|---|---|---|"]
        lines += [f"| {r['grasp']} | {r['processes']} | {_fmt(r['env_steps_per_s'])} | {_fmt(r['real_time_factor'], 1)}x |"
                  for r in res["vector"]]
    if "rates" in res:
        lines += ["", "Random actions (two_bar, thrust, noise paper) at other control rates",
                  "| grasp | physics / control Hz | env step us | real-time factor |", "|---|---|---|---|"]
        lines += [f"| {r['grasp']} | {r['physics_hz']:.0f} / {r['control_hz']:.0f} | {_fmt(r['env_step_us'])} | "
                  f"{_fmt(r['real_time_factor'], 1)}x |" for r in res["rates"]]
    return "\n".join(lines)


def _check_args(kw: dict, sections: tuple, out: "str | None") -> None:
    """ValueError naming the bad value of a `coop-aerial bench` argument."""
    from pathlib import Path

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
    ap.add_argument("--quick", action="store_true", help="a short run (smoke check; figures are noisy)")
    args = ap.parse_args(argv)
    kw = dict(steps=args.steps, repeats=args.repeats, scenarios=tuple(s for s in args.scenarios.split(",") if s),
              action_modes=tuple(s for s in args.action_modes.split(",") if s),
              grasps=tuple(s for s in args.grasps.split(",") if s))
    if args.quick:
        kw.update(steps=min(args.steps, 200), repeats=min(args.repeats, 3), fly_steps=60, warmup_steps=30,
                  pipeline_steps=20, reset_count=3, vector_steps=50)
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
