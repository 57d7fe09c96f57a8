"""The rerunnable mission check of the baseline policy: seeded episodes per scenario and variant.

    coop-aerial mission-check --scenarios two_bar three_triangle --episodes 30 [--grasp tree] [--batch K]
    coop-aerial mission-check --bench 600      # controller cost per agent per step
    coop-aerial mission-check ... --backend ray [--address ADDR]   # the jobs as Ray tasks (docs/ray.md)

The env's grasp model is `--grasp` (default "tree", the env's; "constraint": the SPEC's reference
model); every episode record and table row names it (a log line without one was flown with
"constraint", release 0.1's default).

Episode k of every (scenario, variant) uses `env.reset(seed=k)`: the same odometry frames and the
same noise draws for every variant (the env draws the noise from its own seeded generator, a fixed
number of draws per step), so the rows compare like with like. Up to `--batch` seeds fly at once,
as the teams of a vector env (`run_batch`; team k reset with seed s flies as the single env with s,
so the figures do not depend on the batch; a job's wall time is shared evenly by its episodes).

Per episode, from the simulator's ground truth (the policy never sees it):
- success: no crash and the payload (geometric centroid) within `SUCCESS_RADIUS` = 0.1 m of the
  goal at the episode's end (SPEC "Metrics");
- final error: |p_o - goal| at the end, m;
- tracking RMSE after the PE phase: RMS over t >= pe_duration of |p_o - p_d(t)| (the env's
  `reward_terms["position"]` with its weight 1 per m), m. (`evaluate` and the leaderboard report the
  RMS over the whole episode instead; `coop-aerial demo` prints both.)
- internal grasp force: mean and max over the episode of GroundTruth.internal_force, N;
- saturation: fraction of (agent, step) pairs whose command was clipped (rotors, or in `wrench`
  mode the normalised action);
- the largest base tilt over the episode, deg.

`run_check` returns one row (dict) per (scenario, variant, grasp) with the means/stds over episodes;
`main(argv)` prints them as a Markdown table.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import numpy as np

from coop_aerial_env.cli import ArgumentParser, add_grasp_option

SUCCESS_RADIUS = 0.1  # m


@dataclasses.dataclass
class EpisodeResult:
    """One episode's figures (module docstring); units m, N, deg, s."""

    scenario: str
    variant: str
    seed: int
    crashed: str | None
    final_error: float
    tracking_rmse: float
    internal_force_mean: float
    internal_force_max: float
    saturation: float
    max_tilt_deg: float
    steps: int
    wall_time: float
    grasp: str

    @property
    def success(self) -> bool:
        return self.crashed is None and self.final_error <= SUCCESS_RADIUS


def run_batch(scenario, variant: str, seeds, noise="paper", action_mode: str = "thrust", frames: str = "local",
              policy_kwargs: dict | None = None, grasp: str = "tree") -> list[EpisodeResult]:
    """Fly the seeded episodes `seeds` of `variant` on `scenario` at once - team k of a vector env
    (autoreset disabled, full infos) reset with seeds[k], flown by the batched baseline
    (`policies.make_batch_policy`) on its own estimates - and measure each against ground truth;
    each team's results are those of the episode flown alone (`run_episode`). A team that ends
    (a crash, the mission's end) is reset and flies unrecorded until the others end. wall_time:
    the batch's wall time / len(seeds)."""
    import coop_aerial_env
    from baselines.evaluation.policies import make_batch_policy
    from baselines.evaluation.runner import make_batch_pipeline

    seeds = [int(s) for s in seeds]
    k = len(seeds)
    venv = coop_aerial_env.vector_env(scenario, num_envs=k, autoreset_mode="disabled", infos="full",
                                      action_mode=action_mode, noise=noise, frames=frames, grasp=grasp)
    try:
        policy = make_batch_policy(variant, venv, **(policy_kwargs or {}))
        own = None if policy.own_config is None else make_batch_pipeline(venv, k, policy.own_config)
        everyone = np.ones(k, dtype=bool)
        obs, _ = venv.reset(seed=seeds)
        policy.reset(np.array(seeds), everyone)
        if own is not None:
            own.reset(obs)
        pe = venv.scenario.mission.pe_duration
        goal = np.asarray(venv.scenario.mission.goal, float)
        t0 = time.perf_counter()
        errs, fint, sat, tilt = ([[] for _ in range(k)] for _ in range(4))
        crashed, final = [None] * k, [float("nan")] * k
        steps = np.zeros(k, dtype=int)
        live = everyone.copy()
        est = None
        while live.any():
            last = obs
            obs, rewards, terms, truncs, infos = venv.step(policy.act(obs, est))
            broken = ~infos["_ground_truth"]
            if own is not None:
                est = own.update(np.where(broken[:, None, None], last, obs) if broken.any() else obs)
            saturated = np.asarray(policy.stats["saturated"])
            for j in np.flatnonzero(live):
                steps[j] += 1
                sat[j].append(np.mean(saturated[j]))
                code = int(infos["crash_code"][j])
                if code:
                    from coop_aerial_env.envs.core import CRASH_NAMES

                    crashed[j] = str(CRASH_NAMES[code])
                    continue
                gt = infos["ground_truth"][j]
                if infos["time"][j] >= pe - 1e-9:
                    errs[j].append(-float(infos["reward_terms"][j, 0, 1]))
                fint[j].append(gt.internal_force)
                tilt[j].append(float(np.degrees(np.max(np.abs(gt.q[:, 3:5])))))
                final[j] = float(np.linalg.norm(gt.payload_position - goal))
            done = terms.any(axis=1) | truncs.any(axis=1) | broken
            live &= ~done
            if done.any() and live.any():   # the ended teams fly on unrecorded (disabled autoreset)
                obs, _ = venv.reset(seed=seeds, options={"reset_mask": done})
                policy.reset(np.array(seeds), done)
                if own is not None:
                    own.reset(obs, teams=done)
        wall = (time.perf_counter() - t0) / k
    finally:
        venv.close()
    name = scenario if isinstance(scenario, str) else getattr(scenario, "name", str(scenario))
    out = []
    for j in range(k):
        e = np.asarray(errs[j])
        out.append(EpisodeResult(
            str(name), variant, seeds[j], crashed[j], final[j], float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
            float(np.mean(fint[j])) if fint[j] else float("nan"), float(np.max(fint[j])) if fint[j] else float("nan"),
            float(np.mean(sat[j])) if sat[j] else float("nan"), float(np.max(tilt[j])) if tilt[j] else float("nan"),
            int(steps[j]), wall, str(grasp)))
    return out


def run_episode(scenario, variant: str, seed: int, noise="paper", action_mode: str = "thrust",
                frames: str = "local", policy_kwargs: dict | None = None, grasp: str = "tree") -> EpisodeResult:
    """Fly one seeded episode of `variant` on `scenario` (the env's grasp model `grasp`) and measure
    it against ground truth: `run_batch` of one seed."""
    return run_batch(scenario, variant, [seed], noise, action_mode, frames, policy_kwargs, grasp)[0]


def _run(args) -> list[EpisodeResult]:
    return run_batch(*args)


def _stat(values) -> dict:
    v = np.asarray([x for x in values if np.isfinite(x)], float)
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan")}
    return {"mean": float(v.mean()), "std": float(v.std())}


def summarise(results: list[EpisodeResult]) -> list[dict]:
    """One row per (scenario, variant, grasp model), in first-seen order."""
    keys = list(dict.fromkeys((r.scenario, r.variant, r.grasp) for r in results))
    rows = []
    for scen, var, grasp in keys:
        rs = [r for r in results if (r.scenario, r.variant, r.grasp) == (scen, var, grasp)]
        rows.append({
            "scenario": scen, "variant": var, "grasp": grasp, "episodes": len(rs),
            "success_rate": float(np.mean([r.success for r in rs])),
            "crashes": int(sum(r.crashed is not None for r in rs)),
            "crash_kinds": sorted({r.crashed for r in rs if r.crashed is not None}),
            "final_error": _stat([r.final_error for r in rs]),
            "tracking_rmse": _stat([r.tracking_rmse for r in rs]),
            "internal_force_mean": _stat([r.internal_force_mean for r in rs]),
            "internal_force_max": _stat([r.internal_force_max for r in rs]),
            "saturation": _stat([r.saturation for r in rs]),
            "max_tilt_deg": _stat([r.max_tilt_deg for r in rs]),
            "wall_time_per_episode": _stat([r.wall_time for r in rs]),
        })
    return rows


def check_args(scenarios, episodes, noise, action_mode, variants, workers, frames, seed0, log_path=None,
               grasp: str = "tree") -> None:
    """Everything `run_check` can check before flying (in this process, not in a worker); ValueError
    naming the bad value."""
    from baselines.policy import VARIANTS
    from coop_aerial_env.cli import GRASP_MODELS, check_writable_dir
    from coop_aerial_env.sim.noise import NoiseModel
    from coop_aerial_env.sim.scenario import load_scenario

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if isinstance(seed0, bool) or not isinstance(seed0, int) or seed0 < 0:
        raise ValueError(f"seed0 must be an integer >= 0, got {seed0!r}")
    if not scenarios:
        raise ValueError("no scenario given")
    for scen in scenarios:
        load_scenario(scen)
    if not variants:
        raise ValueError("no variant given")
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"variant must be one of {sorted(VARIANTS)}, got {v!r}")
    NoiseModel.from_option(noise)
    if action_mode not in ("thrust", "wrench"):
        raise ValueError(f"action_mode must be 'thrust' or 'wrench', got {action_mode!r}")
    if frames not in ("local", "shared"):
        raise ValueError(f"frames must be 'local' or 'shared', got {frames!r}")
    if grasp not in GRASP_MODELS:
        raise ValueError(f"grasp must be one of {GRASP_MODELS}, got {grasp!r}")
    if log_path is not None:
        from pathlib import Path

        if Path(log_path).is_dir():
            raise ValueError(f"--log {str(log_path)!r} is a folder; give a file name")
        check_writable_dir(Path(log_path).parent, "--log's folder")


def run_check(scenarios=("two_bar", "three_triangle"), episodes: int = 30, noise="paper", action_mode: str = "thrust",
              variants=("paper", "nominal"), workers: int = 2, frames: str = "local", seed0: int = 0,
              policy_kwargs: dict | None = None, log_path=None, grasp: str = "tree", batch: int | None = None,
              backend=None) -> list[dict]:
    """Run `episodes` seeded episodes (seeds seed0 .. seed0 + episodes - 1) of every variant on
    every scenario, with the env's grasp model `grasp`; return the summary rows (`summarise`).
    Jobs of up to `batch` seeds (default `runner.DEFAULT_BATCH`; no larger than an even share of the
    workers') fly at once on a vector env (`run_batch`: the same results as one at a time); workers > 1
    uses a process pool. Jobs run seed chunk by seed chunk (every scenario and variant of one chunk
    before the next); with `log_path`, each finished job's episodes are appended to that file as one
    JSON line each (`load_log` reads it back). backend: an entered backend of
    `baselines/evaluation/backends.py` (Ray: each job a task; `workers` then the jobs wanted at
    once), default the local pool of `workers` processes."""
    from baselines.evaluation.backends import LocalPool
    from baselines.evaluation.runner import check_batch, chunks

    check_args(scenarios, episodes, noise, action_mode, variants, workers, frames, seed0, log_path, grasp)
    batch = check_batch(batch)
    pairs = [(s, v) for s in scenarios for v in variants]
    seed_chunks = chunks(range(seed0, seed0 + episodes), batch, -(-workers // len(pairs)))
    jobs = [(s, v, c, noise, action_mode, frames, policy_kwargs, grasp) for c in seed_chunks for s, v in pairs]
    results = []

    def keep(rs: list[EpisodeResult]) -> None:
        results.extend(rs)
        if log_path is not None:
            with open(log_path, "a") as f:
                for r in rs:
                    f.write(json.dumps(dataclasses.asdict(r)) + "\n")

    def describe(job) -> str:
        name = job[0] if isinstance(job[0], str) else getattr(job[0], "name", str(job[0]))
        return f"{name}/{job[1]} seeds {job[2][0]}..{job[2][-1]}" if len(job[2]) > 1 else f"{name}/{job[1]} seed {job[2][0]}"

    # the local pool's processes (concurrent.futures: a worker that dies - a segfault, an out-of-memory
    # kill - raises WorkerDied here instead of hanging the run), or the backend given (Ray)
    pool = backend if backend is not None else LocalPool(workers)
    pool.map(_run, jobs, lambda job, rs: keep(rs), describe)
    order = {(str(s) if isinstance(s, str) else getattr(s, "name", str(s)), v): n
             for n, (s, v) in enumerate((s, v) for s in scenarios for v in variants)}
    results.sort(key=lambda r: (order.get((r.scenario, r.variant), 0), r.seed))
    return summarise(results)


def load_log(path) -> list[EpisodeResult]:
    """The episodes a `run_check(..., log_path=path)` run has written so far. A line without a
    "grasp" key was written before the option existed: flown with "constraint" (release 0.1's default)."""
    with open(path) as f:
        return [EpisodeResult(**{"grasp": "constraint", **json.loads(line)}) for line in f if line.strip()]


def markdown(rows: list[dict]) -> str:
    """The rows as a Markdown table (means +- stds over episodes)."""
    def f(d, scale=1.0, digits=3):
        return f"{d['mean'] * scale:.{digits}f} +- {d['std'] * scale:.{digits}f}"

    head = ("| scenario | variant | grasp | episodes | success | crashes | final error (m) | tracking RMSE after PE (m) "
            "| internal force mean / max (N) | saturated ticks | max tilt (deg) |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        crashes = f"{r['crashes']}" + (f" ({', '.join(r['crash_kinds'])})" if r["crash_kinds"] else "")
        lines.append(f"| {r['scenario']} | {r['variant']} | {r.get('grasp', 'constraint')} | {r['episodes']} | {100 * r['success_rate']:.0f} % | {crashes} "
                     f"| {f(r['final_error'])} | {f(r['tracking_rmse'])} | {f(r['internal_force_mean'], digits=2)} / "
                     f"{f(r['internal_force_max'], digits=1)} | {f(r['saturation'], 100, 1)} % | {f(r['max_tilt_deg'], digits=1)} |")
    return "\n".join(lines)


def benchmark(scenario="two_bar", variant: str = "paper", steps: int = 600, noise="paper",
              action_mode: str = "thrust", seed: int = 0, grasp: str = "tree") -> dict:
    """Controller cost: CPU seconds (time.process_time, robust on a shared machine) per agent per
    control step of the policy's per-agent part (filter, frame relation, planner, IK, eqs. 34-36,
    cascade and allocation: `BaselinePolicy.control`), and of the estimation pipeline's
    update per agent per step, over `steps` steps of a seeded episode."""
    import coop_aerial_env
    from baselines.policy import make_policy

    env = coop_aerial_env.parallel_env(scenario, action_mode=action_mode, noise=noise, grasp=grasp)
    try:
        policy = make_policy(variant, env)
        obs, _ = env.reset(seed=seed)
        policy.reset(seed)
        names = env.possible_agents
        t_ctl = t_est = 0.0
        n = 0
        for k in range(steps):
            if not env.agents:
                break
            c0 = time.process_time()
            policy.estimate(obs)
            c1 = time.process_time()
            actions = policy.control(obs)
            c2 = time.process_time()
            t_est += c1 - c0
            t_ctl += c2 - c1
            n += 1
            obs, *_ = env.step(actions)
    finally:
        env.close()
    agents = len(names)
    return {"scenario": str(scenario), "variant": variant, "grasp": grasp, "steps": n, "agents": agents,
            "controller_ms_per_agent_step": 1e3 * t_ctl / (n * agents),
            "estimation_ms_per_agent_step": 1e3 * t_est / (n * agents)}


def main(argv=None) -> int:
    import contextlib

    from baselines.evaluation.backends import add_backend_options, backend_from_args
    from baselines.evaluation.cli import positive_int
    from baselines.evaluation.runner import DEFAULT_BATCH

    p = ArgumentParser(prog="coop-aerial mission-check", description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", nargs="+", default=["two_bar", "three_triangle"])
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--noise", default="paper", help="'none', 'paper' or a scale")
    p.add_argument("--action-mode", default="thrust", choices=["thrust", "wrench"])
    p.add_argument("--variants", nargs="+", default=["paper", "nominal"])
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batch", type=positive_int, default=None, metavar="K",
                   help=f"seeds flown at once per job on a vector env (default {DEFAULT_BATCH}; the same results as "
                        "one at a time)")
    p.add_argument("--frames", default="local", choices=["local", "shared"])
    add_grasp_option(p)
    p.add_argument("--seed0", type=int, default=0)
    p.add_argument("--kinematics", default=None, choices=["estimated", "layout"],
                   help="override the policy's source of rho/heading (default: the variant's)")
    p.add_argument("--log", default=None, help="append every finished episode to this JSON-lines file")
    p.add_argument("--from-log", default=None, help="print the table of the episodes in this log and exit")
    p.add_argument("--bench", type=int, default=0, metavar="STEPS",
                   help="instead of the check, time the controller per agent per step over STEPS steps")
    add_backend_options(p)
    a = p.parse_args(argv)
    backend = backend_from_args(a, a.workers)
    if a.from_log:
        import os

        if not os.path.isfile(a.from_log):
            raise ValueError(f"--from-log {a.from_log!r} is not a file")
        try:
            results = load_log(a.from_log)
        except (TypeError, UnicodeDecodeError) as exc:
            raise ValueError(f"--from-log {a.from_log!r} is not a mission-check log: {exc}") from None
        print(markdown(summarise(results)))
        grasps = ", ".join(dict.fromkeys(r.grasp for r in results)) or "-"
        print(f"\n{len(results)} episodes from {a.from_log} (grasp {grasps})")
        return 0
    if a.bench < 0:
        raise ValueError(f"--bench must be a number of steps >= 1, got {a.bench}")
    if a.bench:
        for scen in a.scenarios:
            for var in a.variants:
                b = benchmark(scen, var, a.bench, a.noise, a.action_mode, grasp=a.grasp)
                print(f"{b['scenario']} {b['variant']} (grasp {b['grasp']}): controller {b['controller_ms_per_agent_step']:.3f} ms CPU "
                      f"per agent per step, estimation pipeline {b['estimation_ms_per_agent_step']:.3f} ms "
                      f"({b['steps']} steps, {b['agents']} agents)")
        return 0
    noise = a.noise
    try:
        noise = float(noise)
    except ValueError:
        pass
    kw = {"kinematics": a.kinematics} if a.kinematics else None
    t0 = time.perf_counter()
    from baselines.evaluation.runner import WorkerDied

    try:
        with backend or contextlib.nullcontext():
            rows = run_check(a.scenarios, a.episodes, noise, a.action_mode, tuple(a.variants), a.workers, a.frames,
                             a.seed0, kw, a.log, a.grasp, batch=a.batch, backend=backend)
    except WorkerDied as exc:
        print(f"coop-aerial mission-check: error: {exc}" + (f"; the finished episodes are in {a.log}" if a.log else ""),
              file=sys.stderr)
        return 1
    print(markdown(rows))
    print(f"\n{a.episodes} episodes per row, noise={a.noise}, action_mode={a.action_mode}, frames={a.frames}, "
          f"grasp={a.grasp}, "
          f"seeds {a.seed0}..{a.seed0 + a.episodes - 1}; {time.perf_counter() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
