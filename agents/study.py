"""The learning study (issue 20): does knowing the payload help a team learn? Train, evaluate, report.

    coop-aerial study run --condition estimates --seed 0 --team-steps 100000 --out runs/study
    coop-aerial study grid --conditions plain,estimates --seeds 0-4 --team-steps 1000000 --lanes 2 --out runs/study
    coop-aerial study grid --conditions privileged,teacher_student --seeds 0-4 --team-steps 1000000 --lanes 2 \
        --out runs/study                                  # each student distilled once its teacher is done
    coop-aerial study report --runs runs/study --docs docs/learning_study
(`python -m agents.study ...` is the same.)

| condition | observation (per agent) | actions |
|---|---|---|
| `plain` | the env's own observation + agent one-hot | residual over the scripted `paper` baseline, clip(base + 0.2 a, -1, 1) |
| `estimates` | + the agent's own estimates (`est_*`, the `paper` pipeline) | the same |
| `privileged` | + the simulator's ground truth (`true_*`: mass, COM, rho, ...), the upper bound | the same |
| `teacher_student` | as `estimates`; the policy is a `privileged` run distilled by DAgger (`agents/distill.py`) | the same |

Each of the three trained conditions has four arms (`run --learner`, `--from-scratch`): IPPO (the
default) or MAPPO (`--learner mappo`: the same PPO with a centralised critic on the team's
noise-free `state()`, `agents/mappo.py`; the actors see their own observation only), each residual
over `paper` or from scratch (`--from-scratch`: the policy's action is the env's normalised action
itself). An arm's runs go to `<scenario>/<arm>/seed_<s>/`, arm = condition + `_mappo` and/or
`_scratch` (`plain`, `plain_mappo`, `plain_scratch`, `plain_mappo_scratch`, ...), and `report`
tables every arm it finds.

Two more settings of an arm: the residual's base (`--residual-base`: `paper`, the default, which
acts on its own estimates, or `nominal`, the same controller planning for the nominal 0.5 kg payload
at the centroid without estimating anything; arm suffix `_over_nominal`), and training through
faults (`--train-faults`: `TRAIN_FAULT`, a mass step drawn per episode, in half the episodes, of
-0.25..+0.25 kg at 6..20 s; suffix `_mass_faults`). Over `nominal`, an agent must itself make up for
a payload that is not what the base assumes - where knowing the estimates could matter. A third:
training from randomised starts (`--train-starts`: `STARTS`, the leaderboard v3's start perturbation,
each episode's team moved rigidly by up to 0.1 m and 0.2 rad of yaw; suffix `_random_starts`). The zero
residual over each base is its reference (`baseline.json`, `baseline_nominal.json`, `*_fault.json`
through `FAULT` and `*_starts.json` from `STARTS`); evaluation is always without the training faults
and from the scenario's start, then (`STRESSES`) through `FAULT` and from `STARTS`' randomised starts.

Every run: shared-parameter PPO (IPPO: one network for every agent on its own observation,
`coop-aerial train`) on the batched research loop (`agents/sb3_vector.py`: K teams as arrays, the
batched estimates / privileged / residual wrappers), `--scenario` (default `two_bar`) with the
paper's noise, SB3's default PPO hyper-parameters but `n_steps` and `batch_size` below.
Checkpoints every `team_steps / n_curve` team steps are evaluated afterwards on the same fixed
evaluation seeds (10000 + k, k < `eval_episodes`; deterministic actions; one episode per seed,
batched over the seeds): team return, success (payload within the success radius of the goal, no
crash), final payload error (m) and tracking RMSE (m, payload centroid against the mission's
reference, world), from the simulator's ground truth. The zero residual (the `paper` baseline
itself) is evaluated on the same seeds as the reference line.

`report` aggregates runs (one per training seed): per condition the IQM over training seeds of each
run's mean evaluation score with a 95 % stratified-bootstrap interval (rliable's method, written out
in `baselines/evaluation/metrics.py`), the probability of improvement P(X > Y) between conditions
(the Mann-Whitney statistic over training seeds, with a bootstrap interval), learning curves (IQM and
interval per checkpoint) as a PNG, sample efficiency (the training return at fractions of the budget
and its mean over the run, `sample_efficiency`), and the marl-eval-style JSON of every run's evaluation.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

from baselines.evaluation.leaderboard import START_PERTURBATION

CONDITIONS = {"plain": "plain", "estimates": "estimates", "privileged": "privileged",
              "teacher_student": "estimates"}  # the last: agents/distill.py (DAgger of a privileged teacher)
RL_CONDITIONS = ("plain", "estimates", "privileged")  # trained by PPO here
STUDY_CONDITIONS = (*RL_CONDITIONS, "teacher_student")  # what `grid` runs (the last by agents/distill.py)
LEARNERS = ("ippo", "mappo")
BASES = ("paper", "nominal")  # the residual's base: the paper's baseline (estimates inside) or one without estimation
EVAL_SEED = 10_000
# training through faults (`run --train-faults`): in half the episodes the payload gains or loses up to
# half its 0.5 kg at a time drawn in [6, 20] s of the 25 s mission (drawn per episode, sim/faults.py)
TRAIN_FAULT = {"kind": "payload_mass", "delta": [-0.25, 0.25], "start": [6.0, 20.0], "probability": 0.5}
# randomised starts (`run --train-starts`, and the `starts` stress): the leaderboard's task set v3's, (position m, yaw rad)
STARTS = START_PERTURBATION


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def arm_name(condition: str, learner: str = "ippo", residual: bool = True, base: str = "paper",
             train_faults: bool = False, train_starts: bool = False) -> str:
    """The folder and table name of a study arm (module docstring): e.g. `estimates_mappo_scratch`,
    `estimates_over_nominal_mass_faults`, `estimates_random_starts`."""
    if learner not in LEARNERS:
        raise ValueError(f"learner must be one of {LEARNERS}, currently {learner!r}")
    if base not in BASES:
        raise ValueError(f"residual base must be one of {BASES}, currently {base!r}")
    return (condition + ("_mappo" if learner == "mappo" else "") + ("" if residual else "_scratch") +
            ("_over_nominal" if residual and base == "nominal" else "") + ("_mass_faults" if train_faults else "") +
            ("_random_starts" if train_starts else ""))


def baseline_file(base: str = "paper", stress: str | None = None) -> str:
    """The file name of the zero residual's reference over `base` (nominal, or under a stress of `STRESSES`)."""
    if stress is not None and stress not in STRESSES:
        raise ValueError(f"stress must be None or one of {tuple(STRESSES)}, currently {stress!r}")
    return "baseline" + ("" if base == "paper" else f"_{base}") + (f"_{stress}" if stress else "") + ".json"


def team_slots(scenario: str) -> int:
    """Agent slots per team: N of a fixed scenario, the family's M (its largest team) for `random`."""
    if scenario == "random":
        from coop_aerial_env.envs.random_family import RandomPayloadConfig

        return RandomPayloadConfig().n_max
    from coop_aerial_env.sim.scenario import load_scenario

    return len(load_scenario(scenario).payload.grasp_points)


def evaluate_batched(model, norm, spec, seeds, zero_residual: bool = False, env_options=None,
                     central_state: bool = False) -> list[dict]:
    """One deterministic episode per seed of `seeds` (consecutive ints), all teams at once on the
    batched research loop of `spec` (an `EnvSpec`): per seed {seed, return, success, final_error m,
    tracking_rmse m, crash, steps}, scored against the simulator's ground truth. `model` an SB3
    model and `norm` its `ObsNorm` (None both with zero_residual: the residual base alone).
    env_options: more arguments of the env (e.g. `faults=[...]`, `sim/faults.py`). central_state: the
    slots carry the team's `state()` after the agent's own observation (a MAPPO model's input; its
    actor masks that part out)."""
    from agents.sb3_vector import BatchedSharedPolicyVecEnv
    from baselines.evaluation import metrics
    from coop_aerial_env.envs.gym_vector import CoopAerialTeamVectorEnv
    from coop_aerial_env.sim.mission import Mission

    seeds = [int(s) for s in seeds]
    if seeds != list(range(seeds[0], seeds[0] + len(seeds))):
        raise ValueError(f"seeds must be consecutive integers, currently {seeds}")
    vec = BatchedSharedPolicyVecEnv.from_spec(spec, n_teams=len(seeds), seed=seeds[0], infos="full",
                                              central_state=central_state, **(env_options or {}))
    try:
        k, m = vec.n_teams, vec.m
        inner = vec.vector_env
        obs = vec.reset()
        # each team's mission (its reference depends on the payload's layout: the family's differ),
        # taken at the reset (the same-step autoreset at the episode's end draws the next payload)
        by_scenario: dict = {}
        missions = [by_scenario.setdefault(id(sc), Mission(sc))
                    for sc in getattr(inner, "unwrapped", inner).team_scenarios]
        live = np.ones(k, dtype=bool)
        ret, steps = np.zeros(k), np.zeros(k, dtype=np.int64)
        sq_err = np.zeros(k)
        out: list = [None] * k
        desired_cache: dict = {}
        while live.any():
            if zero_residual:
                act = np.zeros((vec.num_envs, *vec.action_space.shape), np.float32)
            else:
                act, _ = model.predict(norm(obs), deterministic=True)
            obs, rew, done, infos = vec.step(np.clip(act, -1.0, 1.0))
            present = np.array([inf["present"] for inf in infos]).reshape(k, m)  # the family's teams differ
            team_rew = CoopAerialTeamVectorEnv.team_reward(rew.reshape(k, m), present)
            ended = done.reshape(k, m)[:, 0]
            truths, times = _last_step_truth(vec.vector_infos)
            for j in np.flatnonzero(live):
                ret[j] += team_rew[j]
                steps[j] += 1
                gt = truths[j]
                t = float(times[j])
                mission = missions[j]
                d = desired_cache.get((id(mission), t))
                if d is None:
                    d = desired_cache[(id(mission), t)] = np.asarray(mission.at(t).position, dtype=float)
                pos = np.asarray(gt.payload_position, dtype=float) if gt is not None else np.full(3, np.nan)
                sq_err[j] += float(np.sum((pos - d) ** 2))
                if ended[j]:
                    crash = infos[j * m].get("crash")
                    final = pos
                    out[j] = {"seed": seeds[j], "return": float(ret[j]), "steps": int(steps[j]), "crash": crash,
                              "success": metrics.is_success(final, mission.goal, crash is not None),
                              "final_error": float(np.linalg.norm(final - mission.goal)),
                              "tracking_rmse": float(np.sqrt(sq_err[j] / steps[j]))}
                    live[j] = False
        return out
    finally:
        vec.close()


def _last_step_truth(infos):
    """(K,) ground truths and (K,) times of the step just taken: for the teams that ended in it (reset
    in the same step), those of their last step (`final_info`)."""
    gt = np.array(list(infos["ground_truth"]), dtype=object)
    t = np.array(infos["time"], dtype=float)
    if "final_info" in infos:
        ended = np.asarray(infos["_final_obs"], dtype=bool)
        gt[ended] = np.array(list(infos["final_info"]["ground_truth"]), dtype=object)[ended]
        t[ended] = np.asarray(infos["final_info"]["time"], dtype=float)[ended]
    return gt, t


def spec_of(condition: str, scenario: str = "two_bar", residual: bool = True, base: str = "paper"):
    """The env a condition's policy is evaluated on (no faults: those of training are not its)."""
    from coop_aerial_env.wrappers import EnvSpec

    if condition not in CONDITIONS:
        raise ValueError(f"condition must be one of {tuple(CONDITIONS)}, currently {condition!r}")
    if base not in BASES:
        raise ValueError(f"residual base must be one of {BASES}, currently {base!r}")
    return EnvSpec(scenario=scenario, observation=CONDITIONS[condition], residual=residual, residual_base=base,
                   noise="paper")


def _base_of(r: dict) -> str:
    return r.get("residual_base") or "paper"  # from-scratch runs record None; their reference is `paper`'s


def _spec_of_run(r: dict):
    """The `EnvSpec` a study run (its `study.json`) is evaluated on (runs before the arms: residual over paper)."""
    return spec_of(r["condition"], r["scenario"], r.get("residual", True), _base_of(r))


def run(condition: str, seed: int, team_steps: int, out_root, scenario: str = "two_bar", n_teams: int = 32,
        n_steps: int = 256, batch_size: int = 2048, n_curve: int = 4, eval_episodes: int = 8,
        learner: str = "ippo", residual: bool = True, base: str = "paper", train_faults: bool = False,
        train_starts: bool = False) -> Path:
    """Train one run (IPPO or MAPPO, residual over the `base` baseline or from scratch; with
    `train_faults`, through `TRAIN_FAULT`'s mass steps; with `train_starts`, from `STARTS`' randomised
    starts) and evaluate its checkpoints (without faults, from the scenario's start);
    returns the run's folder, `out_root/<scenario>/<arm>/seed_<seed>/` (`arm_name`) with the training
    outputs and `study.json`."""
    from agents.policy import ObsNorm
    from agents.train import train_main
    from baselines.evaluation.policies import load_sb3_model
    if condition not in RL_CONDITIONS:
        raise ValueError(f"condition must be one of {RL_CONDITIONS} (teacher_student: agents/distill.py), "
                         f"currently {condition!r}")
    arm = arm_name(condition, learner, residual, base, train_faults, train_starts)
    spec = spec_of(condition, scenario, residual, base)
    out = Path(out_root) / Path(scenario).stem / arm / f"seed_{seed}"
    m = team_slots(scenario)  # agent slots per team
    timesteps = int(team_steps) * m
    per_rollout = n_teams * m * n_steps
    ck_every = max(per_rollout, (timesteps // n_curve) // per_rollout * per_rollout)
    argv = ["--algo", "ppo", "--scenario", scenario, "--wrapper", CONDITIONS[condition],
            *(["--residual", "--residual-base", base] if residual else []), *(["--central-critic"] if learner == "mappo" else []),
            *(["--faults", json.dumps([TRAIN_FAULT])] if train_faults else []),
            *(["--start-perturbation", ",".join(repr(float(x)) for x in STARTS)] if train_starts else []),
            "--noise", "paper", "--timesteps", str(timesteps), "--seed", str(seed),
            "--out", str(out), "--n-envs", str(n_teams), "--batched", "yes", "--n-steps", str(n_steps),
            "--batch-size", str(batch_size), "--eval-freq", "0", "--checkpoint-freq", str(ck_every),
            "--no-progress"]
    t0, c0 = time.time(), _cpu_s()
    rc = train_main(argv)
    if rc != 0:
        raise RuntimeError(f"training {condition} seed {seed} failed (exit {rc})")
    train = {"wall_s": time.time() - t0, "cpu_s": _cpu_s() - c0}
    seeds = list(range(EVAL_SEED, EVAL_SEED + eval_episodes))
    points = sorted((int(p.stem.split("_")[1]), p) for p in (out / "checkpoints").glob("step_*.zip"))
    points = [(t, p) for t, p in points if t < timesteps - per_rollout]  # the final model stands for the last
    points.append((timesteps, out / "model.zip"))
    curve = []
    t1, c1 = time.time(), _cpu_s()
    for t, path in points:
        norm_path = path.with_name(path.stem + "_obs_norm.npz") if path.name != "model.zip" else out / "obs_norm.npz"
        recs = evaluate_batched(load_sb3_model(str(path)), ObsNorm.load(norm_path), spec, seeds,
                                central_state=learner == "mappo")
        curve.append({"timesteps": t, "team_steps": t // m, "episodes": recs})
    algo = "ppo (MAPPO: centralised critic on state(), shared parameters)" if learner == "mappo" else \
        "ppo (IPPO: shared parameters)"
    result = {"format": "coop_aerial_study/1", "scenario": scenario, "condition": condition, "arm": arm,
              "learner": learner, "residual": bool(residual), "seed": seed,
              "team_steps": int(team_steps), "algo": algo, "residual_base": base if residual else None,
              "train_faults": [TRAIN_FAULT] if train_faults else None,
              "train_starts": list(STARTS) if train_starts else None,
              "noise": "paper", "n_teams": n_teams, "n_steps": n_steps, "batch_size": batch_size,
              "eval_seeds": seeds, "curve": curve, "train": train,
              "eval": {"wall_s": time.time() - t1, "cpu_s": _cpu_s() - c1}}
    (out / "study.json").write_text(json.dumps(result, indent=1))
    return out


def baseline_reference(scenario: str, eval_episodes: int, out_root, base: str = "paper") -> Path:
    """The zero residual (the `base` baseline) on the evaluation seeds: `out_root/<scenario>/baseline.json`
    (`baseline_nominal.json` over `nominal`)."""
    spec = spec_of("plain", scenario, base=base)
    seeds = list(range(EVAL_SEED, EVAL_SEED + eval_episodes))
    recs = evaluate_batched(None, None, spec, seeds, zero_residual=True)
    path = Path(out_root) / Path(scenario).stem / baseline_file(base)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"scenario": scenario, "eval_seeds": seeds, "episodes": recs}, indent=1))
    return path


# the fault the runs are also flown through (issue 18's sweep, docs/degradation.md): the payload loses half
# its mass mid-transport, where the scripted baseline without estimates (`nominal`) fails every seed
FAULT = {"kind": "payload_mass", "delta": -0.25, "start": 12.0}
# what every run's final model (and the zero residual) is flown through after its nominal evaluation, on
# the same seeds: {stress: the env's arguments}. `fault`: `FAULT`; `starts`: `STARTS`' randomised starts
# (the team moved from the scenario's start, drawn from each episode's seed; the mission's reference not)
STRESSES = {"fault": {"faults": [FAULT]}, "starts": {"start_perturbation": STARTS}}


def stress_record(stress: str) -> dict:
    """What a stress's files record of it: {"fault": FAULT} or {"start_perturbation": STARTS}."""
    return {"fault": FAULT} if stress == "fault" else {"start_perturbation": list(STARTS)}


def stress_file(stress: str) -> str:
    """A run's results under `stress` (`STRESSES`), beside its study.json."""
    if stress not in STRESSES:
        raise ValueError(f"stress must be one of {tuple(STRESSES)}, currently {stress!r}")
    return f"study_{stress}.json"


def evaluate_stress(runs_root, stress: str, scenario: str = "two_bar", eval_episodes: int = 8,
                    seeds_of_runs=None) -> list:
    """Each run's final model (and the zero residual) flown under `stress` (`STRESSES`) on the
    evaluation seeds: `stress_file(stress)` beside each run's `study.json` (runs that have one are
    skipped), `baseline_<stress>.json` beside `baseline.json` (`baseline_<base>_<stress>.json` for the
    other bases of the runs found). seeds_of_runs: the training seeds to do (None: all). Returns the
    runs' files written."""
    from agents.policy import ObsNorm
    from baselines.evaluation.policies import load_sb3_model

    name = Path(scenario).stem
    out_name = stress_file(stress)  # ValueError naming a stress not in STRESSES
    opts = json.loads(json.dumps(STRESSES[stress]))  # a copy: nothing downstream edits the module's
    seeds = list(range(EVAL_SEED, EVAL_SEED + eval_episodes))
    what = stress_record(stress)
    done = []
    found = sorted(Path(runs_root, name).glob("*/seed_*/study.json"))
    bases = ["paper"] + sorted({_base_of(json.loads(f.read_text())) for f in found} - {"paper"})
    for b in bases:
        path = Path(runs_root, name, baseline_file(b, stress))
        if not path.is_file():
            recs = evaluate_batched(None, None, spec_of("plain", scenario, base=b), seeds, zero_residual=True,
                                    env_options=opts)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"scenario": scenario, **what, "residual_base": b, "eval_seeds": seeds,
                                        "episodes": recs}))
    for f in found:
        r = json.loads(f.read_text())
        out = f.with_name(out_name)
        if out.is_file() or (seeds_of_runs is not None and r["seed"] not in seeds_of_runs):
            continue
        c0 = _cpu_s()
        recs = evaluate_batched(load_sb3_model(str(f.parent / "model.zip")), ObsNorm.load(f.parent / "obs_norm.npz"),
                                _spec_of_run(r), seeds, env_options=opts, central_state=r.get("learner") == "mappo")
        out.write_text(json.dumps({"condition": r["condition"], "arm": _arm(r), "seed": r["seed"], **what,
                                   "eval_seeds": seeds,
                                   "episodes": recs, "cpu_s": _cpu_s() - c0}, indent=1))
        done.append(out)
    return done


def evaluate_fault(runs_root, scenario: str = "two_bar", eval_episodes: int = 8, seeds_of_runs=None) -> list:
    """`evaluate_stress(runs_root, "fault", ...)`: every run through `FAULT`."""
    return evaluate_stress(runs_root, "fault", scenario, eval_episodes, seeds_of_runs)


def parse_seeds(text: str) -> list[int]:
    """'0-4' or '0,2,5' (or a mix, '0-2,7') -> the training seeds; ValueError naming the text."""
    out: list[int] = []
    try:
        for part in str(text).split(","):
            a, _, b = part.strip().partition("-")
            out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    except ValueError:
        raise ValueError(f"seeds must be like '0-4' or '0,2,5', currently {text!r}") from None
    if not out or min(out) < 0 or len(set(out)) != len(out):
        raise ValueError(f"seeds must be distinct integers >= 0, currently {text!r}")
    return out


def grid(conditions, seeds, team_steps: int, out_root, lanes: int = 1, scenario: str = "two_bar",
         learner: str = "ippo", residual: bool = True, run_args=(), fault: bool = True,
         fault_episodes: int = 8, base: str = "paper", train_faults: bool = False, distill_args=(),
         train_starts: bool = False, stresses=tuple(STRESSES)) -> list:
    """Every (seed, condition) run not done yet (no `study.json`), seed by seed, in `lanes` worker
    processes (`python -m agents.study run ...`, one run each; its output in `<run folder>.log`),
    then (`fault`) every finished run flown under each of `stresses` (`STRESSES`: through `FAULT`,
    from `STARTS`; `fault_episodes` seeds each). `teacher_student` (IPPO residual over
    `paper` only) is `python -m agents.distill` of the same seed's `privileged` run, started once
    that run has finished (`privileged` in `conditions`, or done before; `distill_args` passed on).
    An interrupted grid resumes where it stopped (a run restarts from its beginning). Returns
    [(condition, seed, exit status)] of the runs it started; RuntimeError naming the failed runs and
    their logs if any failed."""
    import subprocess

    bad = [c for c in conditions if c not in STUDY_CONDITIONS]
    if bad:
        raise ValueError(f"conditions must be drawn from {STUDY_CONDITIONS}, currently {bad}")
    if int(lanes) != lanes or lanes < 1:
        raise ValueError(f"lanes must be an integer >= 1, currently {lanes!r}")
    if "teacher_student" in conditions and (learner, residual, base, train_faults, train_starts) != (
            "ippo", True, "paper", False, False):
        raise ValueError("teacher_student distils an IPPO residual over paper trained without faults from the "
                         f"scenario's start; currently learner={learner!r}, residual={residual!r}, base={base!r}, "
                         f"train_faults={train_faults!r}, train_starts={train_starts!r}")
    bad = [x for x in stresses if x not in STRESSES]
    if bad:
        raise ValueError(f"stresses must be drawn from {tuple(STRESSES)}, currently {bad}")
    arm_of = {c: ("teacher_student" if c == "teacher_student" else
                  arm_name(c, learner, residual, base, train_faults, train_starts))
              for c in conditions}
    root = Path(out_root) / Path(scenario).stem
    todo = [(c, s) for s in seeds for c in conditions if not (root / arm_of[c] / f"seed_{s}" / "study.json").is_file()]
    running: list = []
    done: list = []

    def teacher(s: int) -> Path:
        return root / arm_name("privileged") / f"seed_{s}"

    def ready(c: str, s: int) -> bool:  # a student waits for its teacher's run
        return c != "teacher_student" or (teacher(s) / "study.json").is_file()

    def reap() -> None:
        for item in list(running):
            proc, c, s, log = item
            if proc.poll() is not None:
                rc = proc.wait()
                log.close()
                running.remove(item)
                done.append((c, s, rc))
                print(f"coop-aerial study grid: {arm_of[c]} seed {s} {'done' if rc == 0 else f'FAILED (exit {rc})'}",
                      flush=True)

    while todo:
        reap()
        job = next((cs for cs in todo if ready(*cs)), None)
        if job is None or len(running) >= lanes:
            if job is None and not running:  # students whose teachers neither ran nor run
                if any(rc != 0 for *_, rc in done):
                    break  # a teacher failed: named below
                missing = sorted({str(teacher(s)) for c, s in todo})
                raise ValueError(f"teacher_student needs the privileged runs {missing}: add privileged to the "
                                 "conditions")
            time.sleep(2.0)
            continue
        todo.remove(job)
        c, s = job
        folder = root / arm_of[c] / f"seed_{s}"
        folder.parent.mkdir(parents=True, exist_ok=True)
        log = open(folder.with_suffix(".log"), "w")
        if c == "teacher_student":
            argv = [sys.executable, "-m", "agents.distill", "--teacher", str(teacher(s)), "--seed", str(s),
                    "--scenario", scenario, "--out", str(out_root), *distill_args]
        else:
            argv = [sys.executable, "-m", "agents.study", "run", "--condition", c, "--seed", str(s), "--team-steps",
                    str(team_steps), "--scenario", scenario, "--learner", learner, "--out", str(out_root),
                    "--residual-base", base, *(["--from-scratch"] if not residual else []),
                    *(["--train-faults"] if train_faults else []), *(["--train-starts"] if train_starts else []),
                    *run_args]
        print(f"coop-aerial study grid: {arm_of[c]} seed {s} started", flush=True)
        running.append((subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT), c, s, log))
    while running:
        time.sleep(2.0)
        reap()
    failed = [(c, s, rc) for c, s, rc in done if rc != 0]
    if failed:
        raise RuntimeError("study runs failed: " + "; ".join(
            f"{arm_of[c]} seed {s} (exit {rc}, log {root / arm_of[c] / f'seed_{s}.log'})" for c, s, rc in failed))
    for stress in (stresses if fault else ()):
        evaluate_stress(out_root, stress, scenario, fault_episodes)
    return done


# ------------------------------------------------------------------ statistics
def score(episodes, metric: str) -> float:
    """A run's score at one checkpoint: the mean over its evaluation episodes."""
    return float(np.mean([float(e[metric]) for e in episodes]))


def probability_of_improvement(x, y) -> float:
    """P(X > Y) + P(X = Y) / 2 over the runs of two conditions (the Mann-Whitney U / (n m); rliable's
    probability of improvement for one task)."""
    x, y = np.asarray(x, dtype=float)[:, None], np.asarray(y, dtype=float)[None, :]
    return float(np.mean((x > y) + 0.5 * (x == y)))


def bootstrap_poi(x, y, n_resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """95 % percentile bootstrap interval of `probability_of_improvement`, resampling each condition's
    runs independently (stratified)."""
    rng = np.random.default_rng(seed)
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    stats = [probability_of_improvement(x[rng.integers(0, x.size, x.size)], y[rng.integers(0, y.size, y.size)])
             for _ in range(n_resamples)]
    return float(np.quantile(stats, 0.025)), float(np.quantile(stats, 0.975))


METRICS = (("return", "team return", True), ("success", "success rate", True),
           ("final_error", "final error (m)", False), ("tracking_rmse", "tracking RMSE (m)", False))


def _arm(r: dict) -> str:
    return r.get("arm", r["condition"])  # runs before the arms: the condition's IPPO residual arm


def load_runs(runs_root, scenario: str) -> dict:
    """{arm: [study.json of each of its runs]} of `runs_root/<scenario>/`."""
    runs: dict = {}
    for f in sorted(Path(runs_root, scenario).glob("*/seed_*/study.json")):
        r = json.loads(f.read_text())
        runs.setdefault(_arm(r), []).append(r)
    return runs


def _arm_order(arm: str) -> tuple:
    cond = next((c for c in CONDITIONS if arm == c or arm.startswith(c + "_")), arm)
    return (list(CONDITIONS).index(cond) if cond in CONDITIONS else len(CONDITIONS), "_scratch" in arm,
            "_mappo" in arm, arm)


def _fmt(name: str, v: float) -> str:
    return f"{v:.1f}" if name == "return" else f"{v:.3f}"


def _final_table(final: dict, runs: dict, refs: dict) -> list:
    """Markdown rows: per condition the IQM over training seeds [95 % bootstrap CI] of each metric,
    then the zero residual over each base in `refs` ({base: its episodes})."""
    from baselines.evaluation.metrics import bootstrap_ci, iqm

    lines = ["| condition | runs (training seeds) | team steps per run | " +
             " | ".join(f"{label}: IQM [95 % CI]" for _, label, _ in METRICS) + " |",
             "|---|---|---|" + "---|" * len(METRICS)]
    for c, per in final.items():
        cells = []
        for name, _, _ in METRICS:
            lo, hi = bootstrap_ci(per[name], iqm)
            cells.append(f"{_fmt(name, iqm(per[name]))} [{_fmt(name, lo)}, {_fmt(name, hi)}]")
        seeds = ", ".join(str(r["seed"]) for r in runs[c])
        lines.append(f"| {c} | {len(runs[c])} ({seeds}) | {runs[c][0]['team_steps']:,} | " + " | ".join(cells) + " |")
    for b, eps in refs.items():
        cells = [_fmt(name, score(eps, name)) for name, _, _ in METRICS]
        lines.append(f"| zero residual (the `{b}` baseline) | - | 0 | " + " | ".join(cells) + " |")
    return lines


def _references(runs_root, scenario: str, runs: dict, stress: str | None = None) -> dict:
    """{base: the zero residual's episodes} (nominal, or under `stress`) for the bases of `runs`' arms
    whose reference file exists (`paper` first)."""
    bases = ["paper"] + sorted({_base_of(r) for rs in runs.values() for r in rs} - {"paper"})
    out = {}
    for b in bases:
        f = Path(runs_root, scenario, baseline_file(b, stress))
        if f.is_file():
            out[b] = json.loads(f.read_text())["episodes"]
    return out


def _poi_table(final: dict) -> tuple[list, dict]:
    """Markdown rows and JSON of the probability of improvement between every pair of conditions."""
    conds = list(final)
    lines = ["| X vs Y | " + " | ".join(f"P(X better), {label} [95 % CI]" for _, label, _ in METRICS) + " |",
             "|---|" + "---|" * len(METRICS)]
    out = {}
    for i, a in enumerate(conds):
        for b in conds[i + 1:]:
            cells = []
            for name, _, higher in METRICS:
                sign = 1.0 if higher else -1.0
                x, y = [sign * v for v in final[a][name]], [sign * v for v in final[b][name]]
                p, (lo, hi) = probability_of_improvement(x, y), bootstrap_poi(x, y)
                cells.append(f"{p:.2f} [{lo:.2f}, {hi:.2f}]")
                out[f"{a}>{b}:{name}"] = [p, lo, hi]
            lines.append(f"| {a} vs {b} | " + " | ".join(cells) + " |")
    return lines, out


EFFICIENCY_FRACTIONS = (0.1, 0.25, 0.5, 1.0)  # of each run's budget


def sample_efficiency(curve: list, budget: int) -> dict | None:
    """One run's sample efficiency from its training curve (`training_curve`: [(team steps, mean
    return of the last 100 training episodes)], one row per PPO update, so evenly spaced in team
    steps): the training return at each fraction of `budget` (team steps) of `EFFICIENCY_FRACTIONS`
    (the last row at or before it; None before the first ended episode) and `auc`, the mean of the
    curve over its rows (the area under it per team step, from the first ended episode on: higher is
    learning sooner). None without a curve (a distilled run)."""
    if not curve:
        return None
    steps = np.array([t for t, _ in curve], dtype=float)
    vals = np.array([v for _, v in curve], dtype=float)
    at = {}
    for f in EFFICIENCY_FRACTIONS:
        i = int(np.searchsorted(steps, f * budget, side="right")) - 1
        at[f"{f:g}"] = float(vals[i]) if i >= 0 else None
    return {"at": at, "auc": float(vals.mean())}


def _efficiency_table(curves: dict, runs: dict) -> tuple[list, dict]:
    """Markdown rows and JSON: per arm with training curves the IQM over training seeds [95 % CI]
    of the training return at each budget fraction and of its mean over the run (`sample_efficiency`),
    then P(X > Y) of that mean between every pair of those arms."""
    from baselines.evaluation.metrics import bootstrap_ci, iqm

    eff = {c: [sample_efficiency(cv, r["team_steps"]) for cv, r in zip(curves[c], runs[c])] for c in curves}
    eff = {c: v for c, v in eff.items() if v and all(e is not None for e in v)}
    if not eff:
        return [], {}
    cols = [f"{f:g}" for f in EFFICIENCY_FRACTIONS]
    lines = ["| condition | " + " | ".join(f"training return at {c} of the budget: IQM [95 % CI]" for c in cols) +
             " | mean training return over the run (area under the curve): IQM [95 % CI] |",
             "|---|" + "---|" * (len(cols) + 1)]
    out: dict = {"fractions": list(EFFICIENCY_FRACTIONS), "runs": eff, "probability_of_improvement": {}}

    def cell(xs):  # "-" where a run had no ended episode yet
        if any(x is None for x in xs):
            return "-"
        lo, hi = bootstrap_ci(xs, iqm)
        return f"{iqm(xs):.1f} [{lo:.1f}, {hi:.1f}]"
    for c, v in eff.items():
        lines.append(f"| {c} | " + " | ".join(cell([e["at"][k] for e in v]) for k in cols) + " | " +
                     cell([e["auc"] for e in v]) + " |")
    arms = list(eff)
    if len(arms) > 1:
        lines += ["", "| X vs Y | P(X learns sooner): mean training return over the run [95 % CI] |", "|---|---|"]
        for i, a in enumerate(arms):
            for b in arms[i + 1:]:
                x, y = [e["auc"] for e in eff[a]], [e["auc"] for e in eff[b]]
                pr, (lo, hi) = probability_of_improvement(x, y), bootstrap_poi(x, y)
                lines.append(f"| {a} vs {b} | {pr:.2f} [{lo:.2f}, {hi:.2f}] |")
                out["probability_of_improvement"][f"{a}>{b}:auc"] = [pr, lo, hi]
    return lines, out


def marl_eval_json(runs: dict, scenario: str) -> dict:
    """marl-eval's raw-data layout {env: {task: {algorithm: {run_i: {step_j: {step_count, metric: [per
    episode]}, absolute_metrics: {metric: [per episode]}}}}}} - runs named run_0, run_1, ... in
    training-seed order (marl-eval reads every algorithm under the first one's run names; the seeds
    are in `summary_*.json`)."""
    out = {}
    for c, rs in runs.items():
        out[c] = {}
        for i, r in enumerate(sorted(rs, key=lambda r: r["seed"])):
            steps = {f"step_{j}": {"step_count": p["team_steps"],
                                   **{name: [float(e[name]) for e in p["episodes"]] for name, _, _ in METRICS}}
                     for j, p in enumerate(r["curve"])}
            last = r["curve"][-1]["episodes"]
            out[c][f"run_{i}"] = {**steps, "absolute_metrics": {name: [float(e[name]) for e in last]
                                                                for name, _, _ in METRICS}}
    return {"coop_aerial": {scenario: out}}


def report(runs_root, docs, scenario: str = "two_bar") -> str:
    """Aggregate the runs of `runs_root/<scenario>/` into `docs/` (table_*.md, curves PNG, summary and
    marl-eval JSON); returns the Markdown."""
    scenario = Path(scenario).stem
    runs = load_runs(runs_root, scenario)
    if not runs:
        raise ValueError(f"no runs in {Path(runs_root, scenario)} (no */seed_*/study.json)")
    docs = Path(docs)
    docs.mkdir(parents=True, exist_ok=True)
    refs = _references(runs_root, scenario, runs)
    conds = sorted(runs, key=_arm_order)
    runs = {c: sorted(runs[c], key=lambda r: r["seed"]) for c in conds}
    final = {c: {name: [score(r["curve"][-1]["episodes"], name) for r in runs[c]] for name, _, _ in METRICS}
             for c in conds}
    lines = _final_table(final, runs, refs)
    poi, poi_json = _poi_table(final)
    cpu_h = sum(r["train"]["cpu_s"] + r["eval"]["cpu_s"] for c in conds for r in runs[c]) / 3600
    # the stresses (evaluate_stress): the runs that have been flown under them
    stress_md, stress_json = [], {}
    for stress in STRESSES:
        md_s, json_s = _stress_tables(runs_root, scenario, runs, stress)
        stress_md += md_s
        stress_json[stress] = json_s
        cpu_h += (json_s or {}).get("cpu_s", 0.0) / 3600
    png = docs / f"curves_{scenario}.png"
    curves = {c: [training_curve(Path(runs_root, scenario, c, f"seed_{r['seed']}"),
                                 r["curve"][-1]["timesteps"] // r["curve"][-1]["team_steps"]) for r in runs[c]]
              for c in conds}
    _plot_curves(runs, conds, refs, png, curves)
    eff_md, eff_json = _efficiency_table(curves, runs)
    if eff_md:
        eff_md = ["Sample efficiency (the training curves: mean team return of the last 100 training episodes, "
                  "stochastic actions):", "", *eff_md, ""]
    (docs / f"marl_eval_{scenario}.json").write_text(json.dumps(marl_eval_json(runs, scenario), indent=1))
    (docs / f"summary_{scenario}.json").write_text(json.dumps(
        {"seeds": {c: [r["seed"] for r in runs[c]] for c in conds}, "final": final,
         "probability_of_improvement": poi_json, "cpu_hours": cpu_h, "training_curves": curves,
         "baseline": refs.get("paper"), "baselines": refs, **stress_json, "sample_efficiency": eff_json,
         "residual_base": {c: _base_of(runs[c][0]) for c in conds},
         "train_faults": {c: runs[c][0].get("train_faults") for c in conds},
         "train_starts": {c: runs[c][0].get("train_starts") for c in conds},
         "runs": {c: [{k: r[k] for k in ("seed", "team_steps", "train", "eval", "n_teams", "n_steps", "batch_size")}
                      for r in runs[c]] for c in conds}}, indent=1))
    md = "\n".join([f"### {scenario}", "", *lines, "", *poi, "", *stress_md, *eff_md, f"![learning curves]({png.name})", "",
                    f"CPU hours spent (training + evaluation, all runs of {scenario}): {cpu_h:.2f}.", ""])
    (docs / f"table_{scenario}.md").write_text(md)
    return md


STRESS_TITLES = {"fault": f"Through the fault {json.dumps(FAULT)} (the same evaluation seeds):",
                 "starts": f"From randomised starts (start_perturbation {list(STARTS)}: the team moved rigidly by up to "
                           f"{STARTS[0]} m on each axis and {STARTS[1]} rad of yaw, drawn from each episode's seed, the "
                           "leaderboard v3's; the same evaluation seeds):"}


def _stress_tables(runs_root, scenario: str, runs: dict, stress: str) -> tuple[list, dict | None]:
    """Markdown and JSON of the runs flown under `stress` (those with its file; `evaluate_stress`):
    per arm the IQM [95 % CI] of each metric, the zero residual's under the same stress, and the
    probability of improvement; ([], None) if no run has been. The JSON's `cpu_s` is their flying's."""
    name = stress_file(stress)
    fr = {c: [json.loads(Path(runs_root, scenario, c, f"seed_{r['seed']}", name).read_text())
              for r in rs if Path(runs_root, scenario, c, f"seed_{r['seed']}", name).is_file()]
          for c, rs in runs.items()}
    fr = {c: v for c, v in fr.items() if v}
    if not fr:
        return [], None
    final = {c: {m: [score(x["episodes"], m) for x in v] for m, _, _ in METRICS} for c, v in fr.items()}
    refs = _references(runs_root, scenario, {c: runs[c] for c in fr}, stress)
    poi, poi_json = _poi_table(final)
    md = [STRESS_TITLES[stress], "",
          *_final_table(final, {c: [r for r in runs[c] if r["seed"] in {x["seed"] for x in v}] for c, v in fr.items()},
                        refs), "", *poi, ""]
    out = {"final": final, "probability_of_improvement": poi_json, "baseline": refs.get("paper"), "baselines": refs,
           "cpu_s": sum(x.get("cpu_s", 0.0) for v in fr.values() for x in v)}
    out.update(stress_record(stress))
    return md, out


def training_curve(run_dir, m: int) -> list:
    """[(team steps, mean team return of the last 100 training episodes)] from SB3's progress.csv of a
    run (stochastic actions, the episodes that ended by then; rows before the first ended episode
    have none)."""
    import csv

    path = Path(run_dir) / "progress.csv"
    if not path.is_file():
        return []
    out = []
    with path.open() as f:
        for row in csv.DictReader(f):
            r = row.get("rollout/ep_rew_mean")
            if r not in (None, ""):
                out.append((int(float(row["time/total_timesteps"])) // m, float(r)))
    return out


def _plot_checkpoints(ax, runs, conds, refs) -> None:
    """The evaluation return at each checkpoint (deterministic, the evaluation seeds): IQM over the
    training seeds with its 95 % interval, the zero residual (the arm's base) at 0 team steps."""
    from baselines.evaluation.metrics import bootstrap_ci, iqm

    for c in conds:
        n = min(len(r["curve"]) for r in runs[c])
        xs = [runs[c][0]["curve"][j]["team_steps"] for j in range(n)]
        vals = np.array([[score(r["curve"][j]["episodes"], "return") for j in range(n)] for r in runs[c]])
        ref = refs.get(_base_of(runs[c][0]))
        if ref is not None and all(r.get("residual", True) for r in runs[c]):
            xs, vals = [0, *xs], np.column_stack([np.full(len(vals), score(ref, "return")), vals])
        mid = [iqm(v) for v in vals.T]
        ci = np.array([bootstrap_ci(v, iqm, n_resamples=500) for v in vals.T])
        ax.plot(xs, mid, marker="o", ms=3, label=f"{c} ({len(vals)} seeds)")
        ax.fill_between(xs, ci[:, 0], ci[:, 1], alpha=0.2)
    ax.set_xlabel("team steps")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))  # 1e5-range ticks would overlap
    ax.set_title("evaluation return at the checkpoints\nIQM over seeds, 95 % CI (0: the baseline)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def _tick(arm: str) -> str:
    """An arm's axis label, its settings on lines of their own (`estimates`, `_over_nominal`, `_mass_faults`,
    `_random_starts`)."""
    for part in ("_over_nominal", "_mass_faults", "_random_starts"):
        arm = arm.replace(part, "\n" + part)
    return arm


def _plot_curves(runs, conds, refs, png, curves) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from baselines.evaluation.metrics import bootstrap_ci, iqm

    fig, axes = plt.subplots(1, 2 + len(METRICS), figsize=(4.0 * (2 + len(METRICS)), 3.4))
    _plot_checkpoints(axes[1], runs, conds, refs)
    axes = [axes[0], *axes[2:]]
    ax = axes[0]
    if max((len(cv) for c in conds for cv in curves[c]), default=0) < 3:
        ax.text(0.5, 0.5, "no training curve:\nfewer than 3 logged points\n(an episode is 3,000 steps;\n"
                "K teams end theirs together)", ha="center", va="center", transform=ax.transAxes, fontsize=8)
    for c in conds:
        runs_c = [np.asarray(cv) for cv in curves[c] if len(cv) >= 3]
        if not runs_c:
            continue
        n = min(len(cv) for cv in runs_c)
        xs = runs_c[0][:n, 0]
        vals = np.array([cv[:n, 1] for cv in runs_c])
        mid = [iqm(v) for v in vals.T]
        ci = np.array([bootstrap_ci(v, iqm, n_resamples=500) for v in vals.T])
        ax.plot(xs, mid, label=f"{c} ({len(runs_c)} seeds)")
        ax.fill_between(xs, ci[:, 0], ci[:, 1], alpha=0.2)
    ax.set_xlabel("team steps")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    ax.set_title("training return (last 100 episodes)\nIQM over seeds, 95 % CI", fontsize=9)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    for ax, (name, label, _) in zip(axes[1:], METRICS):
        for i, c in enumerate(conds):
            v = [score(r["curve"][-1]["episodes"], name) for r in runs[c]]
            lo, hi = bootstrap_ci(v, iqm)
            ax.scatter(np.full(len(v), i) + np.linspace(-0.12, 0.12, len(v)), v, s=14, alpha=0.7)
            ax.errorbar([i + 0.3], [iqm(v)], yerr=[[iqm(v) - lo], [hi - iqm(v)]], fmt="s", color="k", ms=4, capsize=3)
        for (b, eps), ls in zip(refs.items(), ("--", ":", "-.")):
            ax.axhline(score(eps, name), color="k", ls=ls, lw=1, label=f"zero residual ({b})")
        if refs:
            ax.legend(fontsize=7)
        ax.set_xticks(range(len(conds)), [_tick(c) for c in conds], fontsize=8 if len(conds) < 5 else 7)
        ax.set_title(f"{label}, final model\nper training seed; IQM, 95 % CI", fontsize=9)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    p = argparse.ArgumentParser(prog="coop-aerial study", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train and evaluate one run")
    r.add_argument("--condition", required=True, choices=RL_CONDITIONS)
    r.add_argument("--seed", type=int, required=True)
    r.add_argument("--team-steps", type=int, default=300_000)
    r.add_argument("--scenario", default="two_bar")
    r.add_argument("--n-teams", type=int, default=32)
    r.add_argument("--n-curve", type=int, default=4, help="checkpoints evaluated (and the final model)")
    r.add_argument("--eval-episodes", type=int, default=8)
    r.add_argument("--n-steps", type=int, default=256)
    r.add_argument("--batch-size", type=int, default=2048)
    r.add_argument("--learner", choices=LEARNERS, default="ippo",
                   help="ippo: shared-parameter PPO; mappo: the same with a centralised critic on state()")
    r.add_argument("--from-scratch", action="store_true", help="no residual: the policy's action is the env's")
    r.add_argument("--residual-base", choices=BASES, default="paper",
                   help="the residual's base: paper (estimates inside, the default) or nominal (no estimation)")
    r.add_argument("--train-faults", action="store_true", help="train through TRAIN_FAULT's mass steps, drawn per episode")
    r.add_argument("--train-starts", action="store_true",
                   help="train from STARTS' randomised starts (the leaderboard v3's), drawn per episode")
    r.add_argument("--out", required=True)
    g = sub.add_parser("grid", help="every (seed, condition) run not done yet, in parallel lanes, then the stresses")
    g.add_argument("--conditions", default=",".join(RL_CONDITIONS),
                   help=f"comma-separated, from {','.join(STUDY_CONDITIONS)} (default: the three PPO ones)")
    g.add_argument("--seeds", default="0-4", help="training seeds, '0-4' or '0,2,5' (default 0-4)")
    g.add_argument("--team-steps", type=int, default=300_000)
    g.add_argument("--scenario", default="two_bar")
    g.add_argument("--lanes", type=int, default=1, help="runs at once (worker processes; one core each)")
    g.add_argument("--learner", choices=LEARNERS, default="ippo")
    g.add_argument("--from-scratch", action="store_true")
    g.add_argument("--residual-base", choices=BASES, default="paper")
    g.add_argument("--train-faults", action="store_true")
    g.add_argument("--train-starts", action="store_true")
    g.add_argument("--n-curve", type=int, default=4)
    g.add_argument("--eval-episodes", type=int, default=8)
    g.add_argument("--no-fault", dest="fault", action="store_false",
                   help="skip the stress evaluations (through FAULT, from STARTS)")
    g.add_argument("--out", required=True)
    b = sub.add_parser("baseline", help="the zero residual on the evaluation seeds")
    b.add_argument("--scenario", default="two_bar")
    b.add_argument("--eval-episodes", type=int, default=8)
    b.add_argument("--residual-base", choices=BASES, default="paper")
    b.add_argument("--out", required=True)
    fl = sub.add_parser("fault", help="fly the runs' final models through FAULT")
    st = sub.add_parser("starts", help="fly the runs' final models from STARTS' randomised starts")
    for q in (fl, st):
        q.add_argument("--runs", required=True)
        q.add_argument("--scenario", default="two_bar")
        q.add_argument("--eval-episodes", type=int, default=8)
        q.add_argument("--seeds", default=None, help="training seeds to do, comma-separated (default: all)")
    s = sub.add_parser("report", help="aggregate the runs")
    s.add_argument("--runs", required=True)
    s.add_argument("--docs", required=True)
    s.add_argument("--scenario", default="two_bar")
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    if a.cmd == "run":
        print(run(a.condition, a.seed, a.team_steps, a.out, a.scenario, a.n_teams, a.n_steps, a.batch_size,
                  a.n_curve, a.eval_episodes, a.learner, not a.from_scratch, a.residual_base, a.train_faults,
                  a.train_starts))
    elif a.cmd == "grid":
        conds = [c.strip() for c in a.conditions.split(",") if c.strip()]
        for b in dict.fromkeys(["paper", a.residual_base]):
            if not Path(a.out, Path(a.scenario).stem, baseline_file(b)).is_file():
                print(baseline_reference(a.scenario, a.eval_episodes, a.out, b))
        grid(conds, parse_seeds(a.seeds), a.team_steps, a.out, a.lanes, a.scenario, a.learner, not a.from_scratch,
             ["--n-curve", str(a.n_curve), "--eval-episodes", str(a.eval_episodes)], a.fault, a.eval_episodes,
             a.residual_base, a.train_faults, ["--eval-episodes", str(a.eval_episodes)], a.train_starts)
    elif a.cmd == "baseline":
        print(baseline_reference(a.scenario, a.eval_episodes, a.out, a.residual_base))
    elif a.cmd in STRESSES:
        todo = None if a.seeds is None else [int(x) for x in a.seeds.split(",")]
        for path in evaluate_stress(a.runs, a.cmd, a.scenario, a.eval_episodes, todo):
            print(path)
    else:
        print(report(a.runs, a.docs, a.scenario))
    return 0


if __name__ == "__main__":
    sys.exit(main())
