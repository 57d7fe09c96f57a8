"""Command-line entry points (the lead wires them into `coop-aerial`):

    coop-aerial evaluate --scenario NAME|FILE.toml|random --policy NAME|module:callable|sb3:PATH.zip
                         [--estimators all|a,b,c|none] [--episodes 30] [--noise paper]
                         [--action-mode thrust] [--frames local] [--grasp tree] [--seed 0] [--t-eval 10]
                         [--pipeline P] [--workers N] [--batch K] [--out DIR] [--no-progress]
                         [--backend local|ray] [--address ADDR] [--task-timeout S]
    coop-aerial table2 [--episodes 30] [--grasp tree] [--workers N] [--batch K] [--out out/table2] [--backend ...]
    coop-aerial leaderboard [--entries a,b] [--episodes 10] [--workers N] [--batch K] [--out-dir .] [--backend ...]

--backend ray [--address ADDR]: the chunks of episodes fly as Ray tasks (`backends.py`, docs/ray.md);
the same seeds, records, results.json and progress bar as the local worker processes.

--batch K: a policy with a batched form (random, the scripted baseline's variants, `agents.train`
checkpoints of a fixed scenario) flies up to K episodes at once per worker process, on a vector env
of K team slots (the same records as one at a time; `runner.DEFAULT_BATCH` by default); the other
policies fly one episode at a time.

--scenario random: the randomised payload family; episode k flies the team (2-4 agents, its own
payload) that `parallel_env(scenario="random").reset(seed=seed + k)` draws, as a fixed team with
that seed, one episode at a time whatever the policy (`runner.episode_scenario`); the figures show
the flight, the tracking error and the leader's mass and COM estimate errors, each episode's
against its own payload (rho, heading and shares are
per other agent, and the teams differ in size; results.json scores them all).

Each `*_main(argv)` returns the exit status: 0 done, 2 bad arguments or a missing extra (one line
naming the bad value or the extra to install; nothing is written), 1 a worker process died (the lost
episodes and the signal named; finished episodes kept), 130 interrupted (finished episodes kept;
rerun the same command to resume).
"""

from __future__ import annotations

import contextlib
import sys

from baselines.evaluation.backends import add_backend_options, backend_from_args
from coop_aerial_env.cli import ArgumentParser, MissingExtra, add_grasp_option, has_modules, one_line
from coop_aerial_env.envs.arguments import start_perturbation_from_text

__all__ = ["evaluate_main", "table2_main", "leaderboard_main", "positive_int", "add_batch_option"]


def _noise(text: str):
    try:
        return float(text)
    except ValueError:
        return text


def _interrupted(out) -> int:
    print(f"\ninterrupted: the finished episodes are kept in {out}; rerun the same command to resume",
          file=sys.stderr)
    return 130


def positive_int(text: str) -> int:
    """argparse type of --workers and --batch: an integer >= 1 (the error names the value)."""
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def add_batch_option(parser) -> None:
    """The `--batch K` option of evaluate, table2 and leaderboard (default None: runner.DEFAULT_BATCH)."""
    from baselines.evaluation.runner import DEFAULT_BATCH

    parser.add_argument("--batch", type=positive_int, default=None, metavar="K",
                        help=f"episodes flown at once per worker process by a policy with a batched form (random, "
                             f"the scripted baseline's variants, agents.train checkpoints of a fixed scenario; "
                             f"default {DEFAULT_BATCH}); the others fly one at a time")


def _failed(command: str, exc: BaseException, status: int) -> int:
    print(f"coop-aerial {command}: error: {one_line(exc)}", file=sys.stderr)
    return status


def evaluate_main(argv: list[str] | None = None) -> int:
    from baselines.evaluation.runner import (EvalConfig, WorkerDied, default_pipeline, resolve_estimators,
                                             run_evaluation)

    p = ArgumentParser(prog="coop-aerial evaluate",
                       description="Seeded Monte Carlo evaluation of a policy and estimators side by side")
    p.add_argument("--scenario", default="two_bar",
                   help="built-in name, TOML file or 'random' (the payload family: a team drawn per episode; "
                        "default two_bar)")
    p.add_argument("--policy", default="paper",
                   help="random | hover | tracker | paper | first_order | improved | nominal | module:callable | "
                        "sb3:PATH.zip (default paper)")
    p.add_argument("--estimators", default="all", help="'all' (default), 'none' or comma-separated registry names")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--noise", default="paper", help="none, paper or a scale (default paper)")
    p.add_argument("--action-mode", default="thrust", choices=["thrust", "wrench"])
    p.add_argument("--frames", default="local", choices=["local", "shared"])
    add_grasp_option(p)
    p.add_argument("--seed", type=int, default=0, help="episode k uses seed + k (default 0)")
    p.add_argument("--t-eval", type=float, default=10.0, help="start of the metric window, s (default 10)")
    p.add_argument("--start-perturbation", default="0,0", metavar="POS,YAW",
                   help="randomised starts: half-widths of each episode's rigid displacement of the team, m and rad "
                        "(default 0,0: the scenario's start)")
    p.add_argument("--pipeline", default=None, choices=["paper", "first_order", "improved"],
                   help="main configuration of the side-by-side pipeline (which observer feeds the main "
                        "mass/com/shares methods); default: the policy's own for a baseline variant, else paper")
    p.add_argument("--workers", type=positive_int, default=None, help="worker processes >= 1 (default: all cores)")
    add_batch_option(p)
    p.add_argument("--out", default="out/eval", help="output folder (default out/eval)")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    p.add_argument("--no-figures", dest="figures", action="store_false",
                   help="write results.json, results.md and the episodes, not the figures (~1 s of matplotlib each)")
    add_backend_options(p)
    args = p.parse_args(argv)
    figures = args.figures and has_modules("matplotlib")
    try:
        backend = backend_from_args(args, args.workers)
        if args.policy.startswith("sb3:") and not has_modules("stable_baselines3", "torch"):
            raise MissingExtra("an sb3: policy needs stable-baselines3 and torch, which are not installed: "
                               "pip install 'coop-aerial-env[rl]'")
        if args.policy.startswith("rllib:") and not has_modules("ray.rllib", "torch"):
            raise MissingExtra("an rllib: policy needs ray[rllib] and torch, which are not installed: "
                               "pip install 'coop-aerial-env[rllib]' (in a venv of its own: docs/rl_libraries.md)")
        config = EvalConfig(scenario=args.scenario, policy=args.policy,
                            estimators=resolve_estimators(args.estimators), episodes=args.episodes,
                            noise=_noise(args.noise), action_mode=args.action_mode, seed=args.seed,
                            frames=args.frames, t_eval=args.t_eval,
                            pipeline=args.pipeline or default_pipeline(args.policy), grasp=args.grasp,
                            start_perturbation=start_perturbation_from_text(args.start_perturbation))
        if args.figures and not figures:
            print("coop-aerial evaluate: matplotlib is not installed: no figures will be drawn "
                  "(pip install 'coop-aerial-env[plot]')", file=sys.stderr)
        with backend or contextlib.nullcontext():
            res = run_evaluation(config, args.out, workers=args.workers, progress=args.progress, batch=args.batch,
                                 backend=backend, figures=figures)
    except KeyboardInterrupt:
        return _interrupted(args.out)
    except (ValueError, MissingExtra) as exc:
        return _failed("evaluate", exc, 2)
    except WorkerDied as exc:
        return _failed("evaluate", exc, 1)
    from baselines.evaluation.results import markdown_table

    print(markdown_table(res))
    wrote = ["results.json", "results.md", "episodes/"]
    if figures:
        wrote.append("figures/")
    print(f"wrote {args.out}/{', '.join(wrote)}" + ("" if figures or not args.figures
                                                     else " (no figures: matplotlib is not installed)"))
    return 0


def _guarded(command: str, main, argv, folder: str) -> int:
    """Run a subcommand's `main(argv)`: Ctrl-C keeps what `folder` holds, a ValueError or a missing
    extra is reported as a bad argument (exit status 2), a dead worker process as status 1."""
    from baselines.evaluation.runner import WorkerDied

    try:
        return main(argv)
    except KeyboardInterrupt:
        return _interrupted(folder)
    except (ValueError, MissingExtra) as exc:
        return _failed(command, exc, 2)
    except WorkerDied as exc:
        return _failed(command, exc, 1)


def table2_main(argv: list[str] | None = None) -> int:
    from baselines.evaluation import table2

    return _guarded("table2", table2.main, argv, "the table2 output folder")


def leaderboard_main(argv: list[str] | None = None) -> int:
    from baselines.evaluation import leaderboard

    return _guarded("leaderboard", leaderboard.main, argv, f"the --runs-dir folder (default {leaderboard.RUNS_DIR})")


if __name__ == "__main__":   # python -m baselines.evaluation.cli evaluate ...
    cmds = {"evaluate": evaluate_main, "table2": table2_main, "leaderboard": leaderboard_main}
    if len(sys.argv) < 2 or sys.argv[1] not in cmds:
        print(f"usage: python -m baselines.evaluation.cli {{{','.join(cmds)}}} ...", file=sys.stderr)
        sys.exit(2)
    sys.exit(cmds[sys.argv[1]](sys.argv[2:]))
