"""`coop-aerial train --framework rllib`: RLlib PPO (new API stack), one policy shared by every agent.

    coop-aerial train --framework rllib --scenario two_bar --wrapper estimates --residual \\
        --timesteps 50000 --seed 0 --out runs/rllib_two_bar [--central-critic] \\
        [--env-runners N] [--n-envs K] [--address ADDR]

The env is the same wrapped ParallelEnv as the Stable-Baselines3 route (`EnvSpec`: --wrapper
estimates / privileged, --residual over --residual-base, --scenario random for the random family,
the agent one-hot), through RLlib's `ParallelPettingZooEnv` (`agents/rllib_env.py`); every agent is
mapped to the policy "shared". `--central-critic`: the critic reads the team's global state
(`state()`, padded to the family's M slots) beside the agent's own observation, the actor its own
observation only (`agents/rllib_module.py`).

Sampling: `--env-runners 0` (the default) samples in this process; N > 0 starts N env-runner actors,
each with `--n-envs` envs, on the Ray instance: a local one with max(cores, N + 1) CPUs, or the
cluster at `--address` (docs/ray.md). The learner runs here (one, CPU). PPO: train batch `--n-steps`
env steps per iteration, minibatches of `--batch-size`, 5 epochs, `--lr`, gamma 0.99, lambda 0.95,
clip 0.2, MLP 64-64 (tanh). `--timesteps` counts agent steps (the sum over agents of their sampled
steps: SB3's agent-slot transitions); training stops after the first iteration that reaches it.

Written to --out (`agents/rllib_policy.py` reads them; `coop-aerial evaluate --policy rllib:OUT`
flies the result): coop_aerial.json, checkpoint/ (RLlib's algorithm checkpoint),
checkpoints/step_<t>/ every --checkpoint-freq agent steps, progress.csv (one row per iteration),
eval.csv (deterministic episodes on fixed seeds every --eval-freq agent steps and at the end; the
same columns as the SB3 route) and throughput.json.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from pathlib import Path

from agents.rllib_policy import CHECKPOINT_DIR, FORMAT, POLICY_ID
from coop_aerial_env.wrappers import EnvSpec

__all__ = ["train_rllib", "shared_policy", "check_rllib_args"]

PROGRESS_COLUMNS = ("iteration", "agent_steps", "env_steps", "wall_s", "episode_return_mean", "episode_len_mean",
                    "total_loss", "policy_loss", "vf_loss", "entropy")


def shared_policy(agent_id, *args, **kwargs) -> str:
    """RLlib's policy_mapping_fn: every agent acts with the one shared policy."""
    return POLICY_ID


def check_rllib_args(args) -> None:
    """What only the RLlib route checks; ValueError naming the bad value, MissingExtra naming `rllib`."""
    from coop_aerial_env.cli import require_extra

    if args.algo != "ppo":
        raise ValueError(f"--framework rllib trains PPO only, got --algo {args.algo!r}")
    if args.env_runners < 0:
        raise ValueError(f"--env-runners must be >= 0, currently {args.env_runners}")
    if args.batched == "yes" or args.subproc == "yes":
        raise ValueError("--batched and --subproc belong to the sb3 framework; with --framework rllib use "
                         "--env-runners N (and --n-envs K per runner)")
    require_extra("rllib", ("ray.rllib", "torch"), "coop-aerial train --framework rllib")


def _agent_steps(runners: dict) -> int:
    from ray.rllib.utils.metrics import NUM_AGENT_STEPS_SAMPLED_LIFETIME

    v = runners.get(NUM_AGENT_STEPS_SAMPLED_LIFETIME, 0)
    return int(sum(v.values()) if isinstance(v, dict) else v)


def _start_ray(args) -> bool:
    """Initialise Ray unless it is; True if this call started it."""
    import ray

    if ray.is_initialized():
        return False
    env = {"env_vars": {"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}}
    if args.address:
        ray.init(address=args.address, runtime_env=env, log_to_driver=False, configure_logging=False)
    else:
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        ray.init(num_cpus=max(os.cpu_count() or 1, args.env_runners + 1), include_dashboard=False,
                 log_to_driver=False, configure_logging=False, runtime_env=env, _node_ip_address="127.0.0.1")
    return True


def build_config(args, spec: EnvSpec):
    """The PPOConfig of the run (module docstring)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    env_config = {"spec": spec.to_dict(), "central_state": bool(args.central_critic)}
    config = (PPOConfig()
              .environment("coop_aerial", env_config=env_config)
              .env_runners(num_env_runners=args.env_runners, num_envs_per_env_runner=args.n_envs,
                           rollout_fragment_length="auto", num_cpus_per_env_runner=1)
              .learners(num_learners=0)
              .training(train_batch_size_per_learner=args.n_steps, minibatch_size=min(args.batch_size, args.n_steps),
                        num_epochs=5, lr=args.lr, gamma=0.99, lambda_=0.95, clip_param=0.2, entropy_coeff=0.0)
              .multi_agent(policies={POLICY_ID}, policy_mapping_fn=shared_policy)
              .debugging(seed=args.seed))
    if args.central_critic:
        from agents.rllib_module import CentralCriticModule

        config = config.rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={
            POLICY_ID: RLModuleSpec(module_class=CentralCriticModule, model_config={"hidden": [64, 64]})}))
    else:
        config = config.rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[64, 64], fcnet_activation="tanh",
                                                                  vf_share_layers=False))
    return config


def _row(it: int, result: dict, wall: float) -> dict:
    runners, learner = result.get("env_runners", {}), result.get("learners", {}).get(POLICY_ID, {})
    return {"iteration": it, "agent_steps": _agent_steps(runners),
            "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)), "wall_s": round(wall, 1),
            "episode_return_mean": runners.get("episode_return_mean"), "episode_len_mean": runners.get("episode_len_mean"),
            "total_loss": learner.get("total_loss"), "policy_loss": learner.get("policy_loss"),
            "vf_loss": learner.get("vf_loss"), "entropy": learner.get("entropy")}


def train_rllib(args, spec: EnvSpec, argv=None) -> int:
    """The run (module docstring); `args` from `agents.train.build_parser`, checked."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray
    import torch
    from ray.tune.registry import register_env

    from agents.rllib_env import make_parallel_env, make_rllib_env
    from agents.rllib_policy import ModuleActor
    from agents.train import evaluate

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meta = {"format": FORMAT, "framework": "rllib", "algo": "ppo", "env": spec.to_dict(),
            "central_critic": bool(args.central_critic), "policy_id": POLICY_ID, "checkpoint": CHECKPOINT_DIR,
            "seed": args.seed, "timesteps": args.timesteps, "env_runners": args.env_runners, "n_envs": args.n_envs,
            "ray": ray.__version__, "argv": list(argv) if argv is not None else None}
    started = _start_ray(args)
    print(f"coop-aerial train: RLlib PPO, {args.env_runners or 'no'} env runner(s)"
          f"{' (sampling in this process)' if not args.env_runners else ''}, "
          f"{'centralised critic on state()' if args.central_critic else 'critic on the own observation'}; "
          f"Ray {'started here' if started else 'already running'}"
          f"{' at ' + args.address if args.address else ''}", file=sys.stderr)
    register_env("coop_aerial", make_rllib_env)
    algo = build_config(args, spec).build_algo()
    eval_env = None
    eval_wall = 0.0
    t0, c0 = time.time(), time.process_time()
    final = None
    try:
        with open(out / "progress.csv", "w", newline="") as f:
            csv.writer(f).writerow(PROGRESS_COLUMNS)
        with open(out / "eval.csv", "w", newline="") as f:
            csv.writer(f).writerow(["timesteps", "wall_s", "mean_return", "std_return", "mean_length", "crashes",
                                    "final_position_error", "episodes"])

        def run_eval(t: int) -> dict:
            nonlocal eval_env, eval_wall
            w0 = time.time()
            if eval_env is None:
                eval_env = make_parallel_env({"spec": spec.to_dict(), "central_state": False})
            module = algo.get_module(POLICY_ID)
            space = module.observation_space
            actor = ModuleActor(module, args.central_critic,
                                space["obs"].shape[0] if args.central_critic else space.shape[0],
                                space["state"].shape[0] if args.central_critic else 0)
            seeds = range(args.eval_seed, args.eval_seed + args.eval_episodes)
            res = evaluate(None, None, spec, seeds, eval_env, policy=actor)
            with open(out / "eval.csv", "a", newline="") as f:
                csv.writer(f).writerow([t, round(time.time() - t0, 1), res["mean_return"], res["std_return"],
                                        res["mean_length"], res["crashes"], res["final_position_error"],
                                        res["episodes"]])
            eval_wall += time.time() - w0
            return res

        next_eval = args.eval_freq if args.eval_freq > 0 else None
        next_ckpt = args.checkpoint_freq if args.checkpoint_freq > 0 else None
        steps, it = 0, 0
        while steps < args.timesteps:
            result = algo.train()
            it += 1
            row = _row(it, result, time.time() - t0)
            steps = row["agent_steps"]
            with open(out / "progress.csv", "a", newline="") as f:
                csv.writer(f).writerow([row[k] for k in PROGRESS_COLUMNS])
            if not args.no_progress:
                print(f"rllib ppo {spec.scenario}: iteration {it}, {steps}/{args.timesteps} agent steps, "
                      f"return {row['episode_return_mean']}", file=sys.stderr)
            if next_ckpt is not None and steps >= next_ckpt and steps < args.timesteps:
                algo.save_to_path(str((out / "checkpoints" / f"step_{steps}").resolve()))
                while next_ckpt <= steps:
                    next_ckpt += args.checkpoint_freq
            if next_eval is not None and steps >= next_eval and steps < args.timesteps:
                run_eval(steps)
                while next_eval <= steps:
                    next_eval += args.eval_freq
        algo.save_to_path(str((out / CHECKPOINT_DIR).resolve()))
        (out / "coop_aerial.json").write_text(json.dumps(meta, indent=2))
        final = run_eval(steps) if args.eval_freq > 0 else None
    finally:
        if eval_env is not None:
            eval_env.close()
        algo.stop()
        if started:
            ray.shutdown()
    wall, cpu = time.time() - t0, time.process_time() - c0
    thr = {"timesteps": steps, "iterations": it, "wall_s_incl_eval": round(wall, 1), "eval_wall_s": round(eval_wall, 1),
           "train_wall_s": round(wall - eval_wall, 1),
           "agent_steps_per_s_train": round(steps / max(wall - eval_wall, 1e-9), 1), "cpu_s_main": round(cpu, 1),
           "env_runners": args.env_runners, "n_envs": args.n_envs, "framework": "rllib"}
    (out / "throughput.json").write_text(json.dumps(thr, indent=2))
    print(json.dumps({"out": str(out), "final_eval": final, **thr}))
    return 0
