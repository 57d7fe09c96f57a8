"""Teacher-student distillation (issue 20's fourth condition): a privileged teacher's actions learned by a
student that sees the estimates instead of the truth, by DAgger (Ross et al. 2011).

    python -m agents.distill --teacher runs/study/two_bar/privileged/seed_0 --seed 0 --out runs/study

The teacher is a study run of the `privileged` condition (`agents/study.py`: the agent's observation
+ the ground truth `true_*` + one-hot, residual over the `paper` baseline); the student has the
`estimates` condition's observation (the same layout with `est_*` in place of `true_*`,
`wrappers/_layout.py`) and the same network (SB3's MLP policy, 64 x 64, as `coop-aerial train`).
K teams fly the batched research loop with both slices appended (`estimates+privileged`); at
iteration 0 the teacher acts, at iteration i > 0 the student (beta = 0: the states the student
visits), and every visited state is labelled with the teacher's deterministic action. After each
iteration the student's mean action is fitted to all labels so far (mean squared error, Adam). The
student's observation normalisation is the running statistics of its iteration-0 observations.
Written as a study run of the condition `teacher_student` (`study.json`, `model.zip`,
`obs_norm.npz`, and `coop_aerial.json`: a checkpoint `coop-aerial evaluate --policy sb3:DIR/model.zip`
flies), evaluated on the study's seeds, so `agents.study report` tables it beside the others.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from agents.study import EVAL_SEED, _cpu_s, evaluate_batched, spec_of, team_slots

CONDITION = "teacher_student"


def _split(vec, obs: np.ndarray):
    """(teacher obs, student obs) (K N, D') from the slots of the estimates+privileged env: base +
    est_* + true_* + one-hot -> base + true_* + one-hot and base + est_* + one-hot."""
    sl = vec.vector_env.obs_slices
    est = [s for name, s in sl.items() if name.startswith("est_")]
    true = [s for name, s in sl.items() if name.startswith("true_")]
    e0, e1 = min(s.start for s in est), max(s.stop for s in est)
    t0, t1 = min(s.start for s in true), max(s.stop for s in true)
    if e1 != t0:
        raise ValueError(f"expected est_* then true_* in the observation, found est_* at {e0}:{e1}, true_* at {t0}:{t1}")
    teacher = np.concatenate([obs[:, :e0], obs[:, t0:]], axis=1)
    student = np.concatenate([obs[:, :e1], obs[:, t1:]], axis=1)
    return teacher, student


def distill(teacher_dir, seed: int, out_root, scenario: str = "two_bar", n_teams: int = 16, iterations: int = 3,
            steps_per_iteration: int = 3000, epochs: int = 8, batch_size: int = 4096, lr: float = 1e-3,
            eval_episodes: int = 8) -> Path:
    import torch
    from stable_baselines3 import PPO

    from agents.policy import ObsNorm
    from agents.sb3_vector import BatchedSharedPolicyVecEnv
    from baselines.evaluation.policies import load_sb3_model

    torch.manual_seed(seed)
    teacher_dir = Path(teacher_dir)
    teacher, tnorm = load_sb3_model(str(teacher_dir / "model.zip")), ObsNorm.load(teacher_dir / "obs_norm.npz")
    both = dataclasses.replace(spec_of("estimates", scenario), observation="estimates+privileged")
    out = Path(out_root) / Path(scenario).stem / CONDITION / f"seed_{seed}"
    out.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.time(), _cpu_s()
    vec = BatchedSharedPolicyVecEnv.from_spec(both, n_teams=n_teams, seed=seed)
    shapes = BatchedSharedPolicyVecEnv.from_spec(spec_of("estimates", scenario), n_teams=1)
    student = PPO("MlpPolicy", shapes, seed=seed, device="cpu", policy_kwargs=dict(net_arch=[64, 64], log_std_init=-1.0))
    shapes.close()
    opt = torch.optim.Adam(student.policy.parameters(), lr=lr)
    xs, ys, snorm, log = [], [], None, []
    try:
        obs = vec.reset()
        for it in range(iterations):
            for _ in range(steps_per_iteration):
                t_obs, s_obs = _split(vec, obs)
                label, _ = teacher.predict(tnorm(t_obs.astype(np.float64)), deterministic=True)
                xs.append(s_obs.astype(np.float64))
                ys.append(np.asarray(label, dtype=np.float32))
                if it == 0:
                    act = label
                else:
                    act, _ = student.predict(snorm(s_obs.astype(np.float64)), deterministic=True)
                obs, _, _, _ = vec.step(np.clip(act, -1.0, 1.0))
            if snorm is None:
                x0 = np.concatenate(xs)
                snorm = ObsNorm(x0.mean(axis=0), x0.var(axis=0))
            x = torch.as_tensor(snorm(np.concatenate(xs)))
            y = torch.as_tensor(np.concatenate(ys))
            gen = torch.Generator().manual_seed(seed * 100 + it)
            for _ in range(epochs):
                perm = torch.randperm(len(x), generator=gen)
                for b in range(0, len(x), batch_size):
                    idx = perm[b:b + batch_size]
                    mean = student.policy.get_distribution(x[idx]).distribution.mean
                    loss = torch.mean((mean - y[idx]) ** 2)
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
            with torch.no_grad():
                full = torch.mean((student.policy.get_distribution(x).distribution.mean - y) ** 2).item()
            log.append({"iteration": it, "samples": int(len(x)), "mse": full})
            print(f"distill seed {seed}: iteration {it}, {len(x)} labels, action MSE {full:.5f}", file=sys.stderr)
    finally:
        vec.close()
    student.save(out / "model.zip")
    snorm.save(out / "obs_norm.npz")
    write_meta(out, scenario, seed, iterations * steps_per_iteration * n_teams, n_teams, teacher_dir)
    train = {"wall_s": time.time() - t0, "cpu_s": _cpu_s() - c0}
    seeds = list(range(EVAL_SEED, EVAL_SEED + eval_episodes))
    t1, c1 = time.time(), _cpu_s()
    recs = evaluate_batched(student, snorm, spec_of("estimates", scenario), seeds)
    m = vec.m
    team_steps = iterations * steps_per_iteration * n_teams
    result = {"format": "coop_aerial_study/1", "scenario": scenario, "condition": CONDITION, "seed": seed,
              "team_steps": team_steps, "algo": "DAgger (beta 0 after the first iteration) of the privileged teacher",
              "teacher": str(teacher_dir), "residual_base": "paper", "noise": "paper", "n_teams": n_teams,
              "n_steps": steps_per_iteration, "batch_size": batch_size, "eval_seeds": seeds,
              "curve": [{"timesteps": team_steps * m, "team_steps": team_steps, "episodes": recs}],
              "distill": log, "train": train, "eval": {"wall_s": time.time() - t1, "cpu_s": _cpu_s() - c1}}
    (out / "study.json").write_text(json.dumps(result, indent=1))
    return out


def write_meta(out, scenario: str, seed: int, team_steps: int, n_teams: int, teacher_dir) -> Path:
    """The student's `coop_aerial.json` (`agents/policy.py`'s checkpoint format: the `estimates`
    condition's env spec), so that `coop-aerial evaluate --policy sb3:DIR/model.zip` flies it."""
    from agents.policy import write_meta as write_checkpoint_meta
    m = team_slots(scenario)
    return write_checkpoint_meta(out, "ppo", spec_of("estimates", scenario), seed, int(team_steps) * m, n_teams,
                                 subproc=False, batched=True, slots_per_team=m, distilled_from=str(teacher_dir))


def main(argv=None) -> int:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    p = argparse.ArgumentParser(prog="python -m agents.distill", description=__doc__.split("\n\n")[0])
    p.add_argument("--teacher", required=True, help="a study run of the privileged condition")
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--scenario", default="two_bar")
    p.add_argument("--n-teams", type=int, default=16)
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--steps-per-iteration", type=int, default=3000, help="team steps per team per iteration")
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--eval-episodes", type=int, default=8)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    print(distill(a.teacher, a.seed, a.out, a.scenario, a.n_teams, a.iterations, a.steps_per_iteration, a.epochs,
                  eval_episodes=a.eval_episodes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
