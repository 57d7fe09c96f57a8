"""`coop-aerial train`: Stable-Baselines3 PPO / SAC with parameter sharing across agents (or RLlib PPO).

    coop-aerial train --algo ppo --scenario two_bar --wrapper estimates --residual \
        --timesteps 50000 --seed 0 --out runs/ppo_two_bar_est

One network acts for every agent on its own observation (the wrapped env of `EnvSpec`,
`coop_aerial_env/wrappers/factory.py`, with the agent one-hot appended), n_envs teams of M agents
as n_envs x M SB3 environments. Two routes (the same slots and infos; each team's first episode
bit for bit the same, later episodes seeded differently):
- batched (`agents/sb3_vector.py`): the n_envs teams stepped as arrays in this process by the
  batched core (`coop_aerial_env.vector_env`) with the batched observation and residual wrappers
  (`coop_aerial_env/wrappers/vector.py`; bit for bit the per-team wrappers). Every configuration
  but the random family's `--uncertainty` slices; over the family the estimators and the residual's
  baseline run batched per team size (`coop_aerial_env/wrappers/family_teams.py`).
- per-team (`agents/sb3_adaptor.py`): one wrapped ParallelEnv per team, in subprocesses
  (`--subproc`) or in this process; every configuration.
`--batched auto` (the default) takes the batched route where it can and `--subproc` is not `yes`,
and prints which route it took (stderr). Observations are normalised by a running mean /
variance (SB3's VecNormalize; rewards too, for learning only). `--timesteps` counts agent-slot
transitions (SB3's convention: n_envs x M per team step); the team steps flown are timesteps / M.

Written to --out: `model.zip`, `obs_norm.npz`, `coop_aerial.json` (the checkpoint: `agents/policy.py`),
`checkpoints/step_<t>.zip` (+ `step_<t>_obs_norm.npz`) every --checkpoint-freq, `best/` (best
evaluation), `eval.csv` (evaluation on fixed seeds, deterministic actions: at the first rollout
boundary past every --eval-freq steps, i.e. of the model after a policy update, and of the final
saved model), `progress.csv` and `events.out.tfevents.*` (TensorBoard: `tensorboard --logdir DIR`),
`throughput.json` (steps, wall and CPU seconds: the whole run including the evaluations, the
evaluations alone, this process and the subprocess teams' CPU after their start-up).

`--framework rllib` trains RLlib's PPO instead, on the same wrapped env, with one shared policy,
optionally a centralised critic on `state()` (`--central-critic`), env runners on a Ray instance
or cluster (`--env-runners`, `--address`): `agents/rllib_train.py`; the rllib extra, in a venv of
its own (docs/rl_libraries.md).
"""

from __future__ import annotations

import argparse
import csv
import json
import resource
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from coop_aerial_env.cli import ArgumentParser
from coop_aerial_env.envs.arguments import start_perturbation_from_text
from coop_aerial_env.wrappers import EnvSpec
from coop_aerial_env.wrappers.factory import OBSERVATIONS

ALGOS = ("ppo", "sac")
FRAMEWORKS = ("sb3", "rllib")


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="coop-aerial train", description=__doc__.split("\n\n")[0])
    p.add_argument("--framework", choices=FRAMEWORKS, default="sb3",
                   help="sb3 (default: Stable-Baselines3, the rl extra) or rllib (RLlib PPO, the rllib extra in a "
                        "venv of its own: agents/rllib_train.py)")
    p.add_argument("--algo", choices=ALGOS, default="ppo")
    p.add_argument("--scenario", default="two_bar", help="built-in name, TOML path, or 'random'")
    p.add_argument("--wrapper", choices=OBSERVATIONS + ("none",), default="plain",
                   help="observation: plain (= none), estimates, privileged, estimates+privileged")
    p.add_argument("--pipeline", default="paper", help="estimates preset: paper, first_order, improved")
    p.add_argument("--uncertainty", action="store_true",
                   help="with estimates: also each estimate's standard error and converged flag (docs/uncertainty.md)")
    p.add_argument("--residual", action="store_true", help="residual actions over --residual-base")
    p.add_argument("--residual-base", default="paper", help="base policy spec (paper, ..., tracker = privileged)")
    p.add_argument("--residual-scale", type=float, default=0.2)
    p.add_argument("--action-mode", default="thrust", choices=("thrust", "wrench"))
    p.add_argument("--noise", default="paper", help="none, paper or a scale")
    p.add_argument("--frames", default="local", choices=("local", "shared"))
    p.add_argument("--grasp", default="tree", choices=("tree", "constraint"),
                   help="grasp model: the multibody tree (default: exact rigid grasp, sim/tree_world.py) or "
                        "PyBullet fixed constraints (SPEC's reference model)")
    p.add_argument("--random-config", default="{}", help="JSON overrides of RandomPayloadConfig")
    p.add_argument("--start-perturbation", default="0,0", metavar="POS,YAW",
                   help="randomised starts: half-widths of each episode's rigid displacement of the team (m, rad)")
    p.add_argument("--faults", default=None, metavar="JSON|FILE",
                   help="train through faults: a JSON list of fault tables (sim/faults.py; a mass step with ranges "
                        "is drawn per episode), or a file holding one; default: the scenario's")
    p.add_argument("--no-agent-index", action="store_true", help="do not append the agent one-hot")
    p.add_argument("--timesteps", type=int, default=50_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--n-envs", type=int, default=1, help="teams simulated in parallel")
    p.add_argument("--subproc", choices=("auto", "yes", "no"), default="auto",
                   help="per-team route: teams in subprocesses (auto: when n-envs > 1)")
    p.add_argument("--batched", choices=("auto", "yes", "no"), default="auto",
                   help="step the n-envs teams as arrays in this process (agents/sb3_vector.py), the "
                        "observation and residual wrappers batched too; the random family takes the raw or "
                        "privileged observation only there (its estimates and residual keep the per-team "
                        "adaptor). auto: batched where the configuration allows it and --subproc is not yes")
    p.add_argument("--eval-freq", type=int, default=10_000,
                   help="timesteps between evaluations, and one at the end (0: no evaluation at all)")
    p.add_argument("--eval-episodes", type=int, default=2)
    p.add_argument("--eval-seed", type=int, default=10_000, help="first evaluation seed (seeds s, s+1, ...)")
    p.add_argument("--checkpoint-freq", type=int, default=10_000)
    p.add_argument("--n-steps", type=int, default=256, help="PPO rollout length per slot")
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--log-std-init", type=float, default=-1.0, help="initial log std of the Gaussian policy")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--central-critic", action="store_true",
                   help="MAPPO: the critic reads the team's global state() beside the agent's observation, the "
                        "actor only the agent's own (sb3: PPO on the batched route, agents/mappo.py; rllib: "
                        "agents/rllib_module.py)")
    r = p.add_argument_group("--framework rllib only (agents/rllib_train.py)")
    r.add_argument("--env-runners", type=int, default=0,
                   help="RLlib env-runner actors sampling on the Ray instance (default 0: sample in this process); "
                        "--n-envs envs each")
    r.add_argument("--address", default=None, metavar="ADDR",
                   help="a running Ray cluster ('auto' or HOST:PORT; default: a Ray started here)")
    return p


def spec_from_args(args) -> EnvSpec:
    noise = args.noise
    try:
        noise = float(noise)
    except ValueError:
        pass
    obs = "plain" if args.wrapper == "none" else args.wrapper
    return EnvSpec(scenario=args.scenario, action_mode=args.action_mode, noise=noise, frames=args.frames,
                   observation=obs, pipeline=args.pipeline, residual=args.residual,
                   residual_base=args.residual_base, residual_scale=args.residual_scale,
                   agent_index=not args.no_agent_index, random_config=json.loads(args.random_config),
                   grasp=args.grasp, uncertainty=args.uncertainty,
                   start_perturbation=start_perturbation_from_text(args.start_perturbation),
                   faults=faults_from_text(args.faults))


def faults_from_text(text: str | None) -> tuple:
    """`--faults`: a JSON list of fault tables, or the path of a file holding one; () for None.
    ValueError naming the text when it is neither."""
    if text is None:
        return ()
    path = Path(text)
    src = path.read_text() if path.is_file() else text
    try:
        faults = json.loads(src)
    except json.JSONDecodeError as e:
        raise ValueError(f"--faults must be a JSON list of fault tables or a file holding one, currently {text!r} "
                         f"({e.msg})") from None
    if not isinstance(faults, list):
        raise ValueError(f"--faults must be a JSON list of fault tables, currently {text!r}")
    return tuple(faults)


def evaluate(model, norm, spec: EnvSpec, seeds, env=None, policy=None) -> dict:
    """Deterministic episodes on `seeds` with the wrapped env: mean team return, length, crashes,
    final payload position error (m). policy: acts on the wrapped env's observations (default: the
    SB3 `model` with its normalisation `norm`)."""
    from agents.policy import WrappedEnvPolicy

    own = env is None
    env = env or spec.make()
    pol = policy if policy is not None else WrappedEnvPolicy(None, True, model, norm)
    rets, lens, crashes, final_err = [], [], 0, []
    try:
        for s in seeds:
            obs, infos = env.reset(seed=int(s))
            pol.reset(int(s))
            ret, n = 0.0, 0
            while env.agents:
                active = list(env.agents)
                obs, rew, term, trunc, infos = env.step(pol.act({a: obs[a] for a in active}))
                ret += float(np.mean([rew[a] for a in active]))
                n += 1
            first = infos[active[0]]
            crashes += first.get("crash") is not None
            final_err.append(-first["reward_terms"]["position"])
            rets.append(ret), lens.append(n)
    finally:
        if own:
            env.close()
    return {"mean_return": float(np.mean(rets)), "std_return": float(np.std(rets)), "mean_length": float(np.mean(lens)),
            "crashes": int(crashes), "final_position_error": float(np.mean(final_err)), "episodes": len(rets)}


def _callbacks(args, spec, out: Path, vec_norm):
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    from agents.policy import ObsNorm

    def norm_of():
        return ObsNorm(vec_norm.obs_rms.mean, vec_norm.obs_rms.var, vec_norm.clip_obs, vec_norm.epsilon)

    class Periodic(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next_eval = args.eval_freq if args.eval_freq > 0 else None
            self.next_ckpt = args.checkpoint_freq if args.checkpoint_freq > 0 else None
            self.best = -np.inf
            self.last, self.last_t = None, None
            self.bar = None
            self.eval_env = None
            self.t0 = time.time()
            self.eval_wall, self.eval_cpu = 0.0, 0.0  # s spent in evaluations (wall, this process's CPU)
            self.csv = out / "eval.csv"
            with open(self.csv, "w", newline="") as f:
                csv.writer(f).writerow(["timesteps", "wall_s", "mean_return", "std_return", "mean_length", "crashes",
                                        "final_position_error", "episodes"])

        def _on_training_start(self):
            if not args.no_progress:
                self.bar = tqdm(total=args.timesteps, unit="step", desc=f"{args.algo} {spec.scenario}")

        def _on_step(self):
            t = self.num_timesteps
            if self.bar is not None:
                self.bar.n = min(t, args.timesteps)
                self.bar.refresh() if t % 512 == 0 else None
            return True

        def _on_rollout_start(self):
            # between rollouts, after the previous policy update: the model evaluated and saved here
            # is the one that reached t steps (mid-rollout it would be the model before the update)
            t = self.num_timesteps
            if self.next_ckpt is not None and t >= self.next_ckpt:
                ck = out / "checkpoints"
                ck.mkdir(exist_ok=True)
                self.model.save(ck / f"step_{t}.zip")
                norm_of().save(ck / f"step_{t}_obs_norm.npz")
                while self.next_ckpt <= t:
                    self.next_ckpt += args.checkpoint_freq
            if self.next_eval is not None and t >= self.next_eval:
                self.run_eval(t)
                while self.next_eval <= t:
                    self.next_eval += args.eval_freq

        def run_eval(self, t):
            w0, c0 = time.time(), time.process_time()
            try:
                return self._run_eval(t)
            finally:
                self.eval_wall += time.time() - w0
                self.eval_cpu += time.process_time() - c0

        def _run_eval(self, t):
            if self.eval_env is None:
                self.eval_env = spec.make()
            seeds = range(args.eval_seed, args.eval_seed + args.eval_episodes)
            policy = None
            if args.central_critic:  # the actor on the per-team env: the state entries it masks out are zeros
                from agents.mappo import LocalActorPolicy
                from agents.policy import WrappedEnvPolicy

                policy = LocalActorPolicy(WrappedEnvPolicy(None, True, self.model, norm_of()), vec_norm.venv.state_dim)
            res = evaluate(self.model, norm_of(), spec, seeds, self.eval_env, policy=policy)
            self.last, self.last_t = res, t
            for k, v in res.items():
                self.logger.record(f"eval/{k}", v)
            self.logger.dump(t)
            with open(self.csv, "a", newline="") as f:
                csv.writer(f).writerow([t, round(time.time() - self.t0, 1), res["mean_return"], res["std_return"],
                                        res["mean_length"], res["crashes"], res["final_position_error"],
                                        res["episodes"]])
            if res["mean_return"] > self.best:
                self.best = res["mean_return"]
                (out / "best").mkdir(exist_ok=True)
                self.model.save(out / "best" / "model.zip")
                norm_of().save(out / "best" / "obs_norm.npz")
            return res

        def _on_training_end(self):
            if self.bar is not None:
                self.bar.n = self.num_timesteps
                self.bar.close()

    return Periodic(), norm_of


def check_args(args) -> EnvSpec:
    """Everything checkable before training: the argument ranges, the env spec, a writable --out and
    the rl extra's packages. ValueError naming the bad value, or MissingExtra naming the extra
    (`coop-aerial train` prints either as one line, exit status 2). Returns the env spec."""
    from coop_aerial_env.cli import check_writable_dir, require_extra
    from coop_aerial_env.sim.noise import NoiseModel
    from coop_aerial_env.sim.scenario import load_scenario

    for name, low in (("timesteps", 1), ("n_envs", 1), ("eval_episodes", 1), ("n_steps", 1), ("batch_size", 1),
                      ("eval_freq", 0), ("checkpoint_freq", 0), ("eval_seed", 0), ("seed", 0)):
        value = getattr(args, name)
        if value < low:
            raise ValueError(f"--{name.replace('_', '-')} must be >= {low}, currently {value}")
    if not (np.isfinite(args.lr) and args.lr > 0):
        raise ValueError(f"--lr must be a finite number > 0, currently {args.lr}")
    if not np.isfinite(args.residual_scale):
        raise ValueError(f"--residual-scale must be a finite number, currently {args.residual_scale}")
    try:
        config = json.loads(args.random_config)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--random-config {args.random_config!r} is not JSON: {exc}") from None
    if not isinstance(config, dict):
        raise ValueError(f"--random-config must be a JSON object, currently {args.random_config!r}")
    from coop_aerial_env.wrappers.estimates import PRESETS

    if args.pipeline not in PRESETS:
        raise ValueError(f"--pipeline must be one of {', '.join(PRESETS)}, currently {args.pipeline!r}")
    if args.scenario != "random":
        load_scenario(args.scenario)
    NoiseModel.from_option(float(args.noise) if _is_number(args.noise) else args.noise)
    check_writable_dir(args.out)
    if args.framework == "rllib":
        from agents.rllib_train import check_rllib_args

        check_rllib_args(args)
    else:
        if args.env_runners or args.address:
            raise ValueError("--env-runners and --address belong to --framework rllib")
        if args.central_critic and args.algo != "ppo":
            raise ValueError(f"--central-critic is MAPPO (PPO with a centralised critic), not --algo {args.algo}")
        if args.central_critic and (args.batched == "no" or args.subproc == "yes"):
            raise ValueError("--central-critic reads the batched env's state(): it needs the batched route, "
                             "not --batched no / --subproc yes")
        require_extra("rl", ("torch", "stable_baselines3", "tqdm", "tensorboard"), "coop-aerial train")
    spec = spec_from_args(args)
    if args.batched == "yes" and args.framework == "sb3":
        from agents.sb3_vector import batched_unsupported

        reason = batched_unsupported(spec)
        if reason is not None:
            raise ValueError(f"--batched yes: {reason}; use --batched auto or no")
        if args.subproc == "yes":
            raise ValueError("--batched yes steps the teams in this process; it cannot take --subproc yes")
    try:   # the wrapped env once: the pipeline preset, the residual base, the random family's overrides
        spec.make().close()
    except TypeError as exc:
        raise ValueError(f"bad env arguments: {exc}") from None
    return spec


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def choose_route(args, spec: EnvSpec) -> tuple[bool, str]:
    """(batched, a line naming the route and why) for --batched and --subproc (the module docstring)."""
    from agents.sb3_vector import batched_unsupported

    reason = batched_unsupported(spec)
    if args.batched == "no":
        return False, "per-team adaptor (agents/sb3_adaptor.py): --batched no"
    if args.batched == "auto" and reason is not None:
        return False, f"per-team adaptor (agents/sb3_adaptor.py): {reason}"
    if args.batched == "auto" and args.subproc == "yes":
        return False, "per-team adaptor (agents/sb3_adaptor.py): --subproc yes"
    return True, f"batched VecEnv (agents/sb3_vector.py): {args.n_envs} teams stepped as arrays in this process"


def train_main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    spec = check_args(args)   # before building anything: a bad argument or a missing extra is one line
    if args.framework == "rllib":
        from agents.rllib_train import train_rllib

        return train_rllib(args, spec, argv)
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import VecNormalize

    from agents.policy import MODEL_FILE, NORM_FILE, SPEC_FILE, write_meta
    from agents.sb3_adaptor import SharedPolicyVecEnv

    torch.set_num_threads(1)
    spec = spec_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    batched, route = choose_route(args, spec)
    print(f"coop-aerial train: {route}", file=sys.stderr)
    if batched:
        from agents.sb3_vector import BatchedSharedPolicyVecEnv

        subproc = False
        venv = BatchedSharedPolicyVecEnv.from_spec(spec, n_teams=args.n_envs, seed=args.seed,
                                                   central_state=args.central_critic)
    elif args.central_critic:
        raise ValueError(f"--central-critic needs the batched route; this configuration has none: {route}")
    else:
        subproc = args.n_envs > 1 if args.subproc == "auto" else args.subproc == "yes"
        venv = SharedPolicyVecEnv(spec, n_envs=args.n_envs, subproc=subproc, seed=args.seed)
    vec = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=0.99)
    policy_kwargs = dict(net_arch=[64, 64], log_std_init=args.log_std_init)
    if args.algo == "ppo" and args.central_critic:
        from agents.mappo import CentralCriticPolicy, mappo_policy_kwargs

        model = PPO(CentralCriticPolicy, vec, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=5,
                    learning_rate=args.lr, gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0,
                    policy_kwargs=mappo_policy_kwargs(venv, **policy_kwargs), seed=args.seed, device="cpu", verbose=0)
    elif args.algo == "ppo":
        model = PPO("MlpPolicy", vec, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=5,
                    learning_rate=args.lr, gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0,
                    policy_kwargs=policy_kwargs, seed=args.seed, device="cpu", verbose=0)
    else:
        model = SAC("MlpPolicy", vec, learning_rate=args.lr, buffer_size=200_000, batch_size=256,
                    learning_starts=min(2_000, args.timesteps // 2), train_freq=4, gradient_steps=1,
                    policy_kwargs=dict(net_arch=[64, 64], log_std_init=args.log_std_init), seed=args.seed,
                    device="cpu", verbose=0)
    model.set_logger(configure(str(out), ["csv", "tensorboard"]))
    write_meta(out, args.algo, spec, args.seed, args.timesteps, args.n_envs, subproc, batched, venv.m,
               args.central_critic, int(getattr(venv, "state_dim", 0)), argv)
    cb, norm_of = _callbacks(args, spec, out, vec)
    t0, c0 = time.time(), time.process_time()
    ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_workers0 = venv.worker_cpu_seconds()  # their start-up (imports, env build) is not training
    try:
        model.learn(total_timesteps=args.timesteps, callback=cb)
        model.save(out / MODEL_FILE)
        norm_of().save(out / NORM_FILE)
        for name in (SPEC_FILE,):
            if (out / "best").is_dir():
                shutil.copy(out / name, out / "best" / name)
        # the final model (after the last update; periodic evaluations run before a rollout, so none
        # has seen it)
        final = cb.run_eval(model.num_timesteps) if args.eval_freq > 0 else None
    finally:
        if cb.eval_env is not None:
            cb.eval_env.close()
        cpu_workers = venv.worker_cpu_seconds() - cpu_workers0
        vec.close()
    wall, cpu_main = time.time() - t0, time.process_time() - c0  # both include every evaluation
    ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the subprocess teams (forkserver children: read from /proc) + any child this process waited for
    cpu_children = cpu_workers + (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime)
    if (out / "checkpoints").is_dir():
        shutil.copy(out / SPEC_FILE, out / "checkpoints" / SPEC_FILE)
    thr = {"timesteps": int(model.num_timesteps), "team_steps": int(model.num_timesteps // venv.m),
           "wall_s_incl_eval": round(wall, 1),
           "slot_steps_per_s_incl_eval": round(model.num_timesteps / wall, 1),
           "eval_wall_s": round(cb.eval_wall, 1), "eval_cpu_s": round(cb.eval_cpu, 1),
           "train_wall_s": round(wall - cb.eval_wall, 1),
           "slot_steps_per_s_train": round(model.num_timesteps / max(wall - cb.eval_wall, 1e-9), 1),
           "cpu_s_main": round(cpu_main, 1), "cpu_s_children": round(cpu_children, 1),
           "cpu_s": round(cpu_main + cpu_children, 1),
           "slot_steps_per_cpu_s_train": round(model.num_timesteps / max(cpu_main + cpu_children - cb.eval_cpu, 1e-9), 1),
           "n_envs": args.n_envs, "subproc": subproc, "batched": batched}
    (out / "throughput.json").write_text(json.dumps(thr, indent=2))
    print(json.dumps({"out": str(out), "final_eval": final, **thr}))
    return 0


if __name__ == "__main__":
    raise SystemExit(train_main())
