"""The `coop-aerial` command.

    coop-aerial demo [--scenario two_bar] [--action-mode thrust] [--noise paper] [--grasp tree] [--out out/demo]
    coop-aerial bench [--json] ...
    coop-aerial evaluate | table2 | leaderboard | train | observer-study | mission-check ...

`demo` lives here; every other subcommand is the `main(argv)` of the module named in `DELEGATED`
(`coop-aerial SUBCOMMAND --help` prints its own options).

Errors: a bad argument (a ValueError naming the bad value, an argparse error) or a missing optional
dependency (`MissingExtra`, naming the extra to install) is one line on stderr and exit status 2,
never a traceback (set COOP_AERIAL_TRACEBACK=1 to see one); Ctrl-C is exit status 130. The helpers
here (`ArgumentParser`, `require_extra`, `check_writable_dir`) are shared by the subcommands.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PACKAGE = "coop-aerial-env"

# the env's grasp models, its default first (`coop_aerial_env.parallel_env(grasp=...)`)
GRASP_MODELS = ("tree", "constraint")
GRASP_HELP = ("grasp model: tree (default: exact rigid grasp, sim/tree_world.py) or constraint "
              "(PyBullet fixed constraints, SPEC's reference model)")


# ------------------------------------------------------------------ shared by the subcommands
def one_line(text: object) -> str:
    """`text` on one line (an error message that spans several is joined with '; ')."""
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser with a one-line error (no usage block) and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


class MissingExtra(ImportError):
    """An optional dependency is not installed; the message names the extra that brings it."""


def require_extra(extra: str, modules: "tuple[str, ...] | list[str]", purpose: str) -> None:
    """Import `modules` (dotted names); MissingExtra naming `extra` of pyproject.toml
    (`pip install 'coop-aerial-env[extra]'`) and `purpose` if one is missing."""
    import importlib

    missing = []
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise MissingExtra(f"{purpose} needs {', '.join(missing)}, which is not installed: "
                           f"pip install '{PACKAGE}[{extra}]'")


def has_modules(*modules: str) -> bool:
    try:
        require_extra("all", modules, "")
    except MissingExtra:
        return False
    return True


def add_grasp_option(parser: argparse.ArgumentParser, flag: str = "--grasp") -> None:
    """The subcommands' `--grasp` option: one of GRASP_MODELS, default the env's ("tree")."""
    parser.add_argument(flag, default=GRASP_MODELS[0], choices=GRASP_MODELS, help=GRASP_HELP)


def check_writable_dir(path: "str | Path", what: str = "--out") -> Path:
    """ValueError unless the folder `path` exists and is writable, or can be created (its nearest
    existing ancestor is a writable folder). Probes with a temporary file that is removed again:
    creates nothing."""
    path = Path(path)
    probe = path
    while not probe.exists():
        if probe.is_symlink():
            raise ValueError(f"{what} {str(path)!r}: {str(probe)!r} is a dangling symbolic link")
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        where = "is" if probe == path else f"cannot be created: {str(probe)!r} is"
        raise ValueError(f"{what} {str(path)!r} {where} a file, not a folder")
    try:
        fd, tmp = tempfile.mkstemp(dir=probe, prefix=".coop-aerial-write-check.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        where = "" if probe == path else f" (cannot create it in {str(probe)!r})"
        raise ValueError(f"{what} {str(path)!r} is not writable{where}: {exc.strerror or exc}") from None
    return path


def import_pybullet_quietly() -> None:
    """Import pybullet with file descriptors 1 and 2 sent to /dev/null: its C extension prints
    'pybullet build time: ...' when imported, which would cut through the parent's progress bar."""
    if "pybullet" in sys.modules:
        return
    saved = []
    try:
        for stream in (sys.stdout, sys.stderr):
            if stream is not None:
                stream.flush()
        saved = [(fd, os.dup(fd)) for fd in (1, 2)]
    except (OSError, ValueError, AttributeError):   # no usable fds: nothing to protect
        for _, copy in saved:
            os.close(copy)
        import pybullet  # noqa: F401
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd, _ in saved:
            os.dup2(devnull, fd)
        import pybullet  # noqa: F401
        try:   # the banner may still sit in C's stdio buffers: flush them while they point to /dev/null
            import ctypes

            ctypes.CDLL(None).fflush(None)
        except (OSError, AttributeError, TypeError):   # pragma: no cover - no C library symbols
            pass
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


def run_guarded(command: str, func, *args) -> int:
    """`func(*args)` as the exit status of `coop-aerial command`: a ValueError or MissingExtra is one
    line on stderr and status 2, Ctrl-C status 130, argparse's exit (its one-line error, --help) its status."""
    try:
        return int(func(*args) or 0)
    except SystemExit as exc:   # argparse's errors (already printed, one line) and --help
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except KeyboardInterrupt:
        print(f"\ncoop-aerial {command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, MissingExtra) as exc:
        if os.environ.get("COOP_AERIAL_TRACEBACK"):
            raise
        print(f"coop-aerial {command}: error: {one_line(exc)}", file=sys.stderr)
        return 2


# ------------------------------------------------------------------ demo
def _check_demo_args(args) -> None:
    """Everything `demo` can check before flying; ValueError / MissingExtra naming the bad value."""
    from coop_aerial_env.sim.noise import NoiseModel
    from coop_aerial_env.sim.scenario import load_scenario

    load_scenario(args.scenario)
    NoiseModel.from_option(args.noise)
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if args.video and not (math.isfinite(args.fps) and args.fps > 0):
        raise ValueError(f"--fps must be a finite number > 0, got {args.fps:g}")
    check_writable_dir(args.out)
    if args.plot:
        require_extra("plot", ("matplotlib",), "demo's flight.png and final_frame.png (skip them: --no-plot)")
    if args.video:
        require_extra("video", ("imageio", "PIL"), "demo's episode.gif (skip it: --no-video)")


def _demo(args) -> int:
    _check_demo_args(args)   # before flying: a bad argument or a missing extra fails now, not at the PNG
    import coop_aerial_env
    from coop_aerial_env.envs.rendering import write_video

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = coop_aerial_env.parallel_env(scenario=args.scenario, action_mode=args.action_mode, noise=args.noise,
                                       render_mode="rgb_array", frames=args.frames, grasp=args.grasp)
    try:
        return _fly_demo(args, env, out, write_video)
    finally:
        env.close()


def _fly_demo(args, env, out: Path, write_video) -> int:
    from baselines.evaluation import metrics

    obs, infos = env.reset(seed=args.seed)
    if args.policy == "tracker":
        from coop_aerial_env.control.tracking import TeamTracker

        policy, label = TeamTracker(env), "simple tracking controller (test tool: reads the true state)"
        act = lambda o: policy.act()  # noqa: E731
    else:
        from baselines.policy import make_policy

        policy = make_policy(args.policy, env)
        policy.reset(seed=args.seed)
        label = f"scripted baseline '{args.policy}' (paper's estimators, planner, IK, sliding-mode control)"
        act = policy.act
    log = {k: [] for k in ("t", "payload", "desired", "bases", "grasp_err", "internal", "mass", "com", "rho",
                           "true_rho", "com_true")}
    frames, ret, step = [], 0.0, 0
    every = max(1, int(round(1.0 / (env.dt * args.fps))))
    t0 = time.perf_counter()
    while env.agents:
        obs, rew, term, trunc, infos = env.step(act(obs))
        ret += rew["drone_0"]
        step += 1
        gt = infos["drone_0"].get("ground_truth")
        if gt is not None:
            team = env.world.team_state()
            grasp = gt.payload_position + env.grasp_points @ gt.payload_rotation.T
            log["t"].append(env.world.time)
            log["payload"].append(gt.payload_position)
            log["desired"].append(env.mission.at(env.world.time).position)
            log["bases"].append(team.position.copy())
            log["grasp_err"].append(float(np.max(np.linalg.norm(team.gripper_position - grasp, axis=1))))
            log["internal"].append(gt.internal_force)
            log["true_rho"].append(gt.rho[0, 1])
            log["com_true"].append(gt.payload_com_offset[:2])
            est = getattr(policy, "estimates", None)
            leader = est.agents[0] if est is not None else None
            valid = getattr(leader, "valid", None) or {}
            # an estimate counts from the step its estimator reports it valid (NaN before: not 0)
            log["mass"].append(float(leader.mass) if leader is not None and valid.get("mass") else np.nan)
            log["com"].append(np.asarray(leader.com, float) if leader is not None and valid.get("com")
                              else np.full(2, np.nan))
            log["rho"].append(np.asarray(leader.rho[1], float) if leader is not None and valid.get("rho")
                              else np.full(3, np.nan))
        if args.video and step % every == 0:
            frames.append(env.render())
    wall = time.perf_counter() - t0
    frame = env.render()
    final = np.linalg.norm(env.world.payload_state().position - env.mission.goal)
    crash = infos["drone_0"].get("crash")
    pay, des, t = (np.array(log["payload"]).reshape(-1, 3), np.array(log["desired"]).reshape(-1, 3),
                   np.array(log["t"]))
    pe = env.scenario.mission.pe_duration
    after = t >= pe
    spec = env.scenario.payload
    print(f"coop-aerial demo: {env.scenario.name}, {env.n} agents, action mode {env.action_mode}, noise {args.noise}, "
          f"frames {args.frames}, grasp {args.grasp}, {env.world.physics_hz:g} Hz physics / "
          f"{env.world.control_hz:g} Hz control")
    print(f"  policy              {label}")
    print(f"  steps               {step} ({env.world.time:.2f} s simulated in {wall:.1f} s wall)")
    print(f"  outcome             {'crash: ' + crash if crash else 'no crash'}")
    print(f"  final payload error {final:.4f} m from the goal {env.mission.goal.tolist()} "
          f"({'success' if final < 0.1 and not crash else 'failure'}: within 0.1 m, no crash)")
    if len(t):
        print(f"  tracking RMSE       {metrics.tracking_rmse(pay, des):.4f} m over the whole episode (payload vs desired; "
              "as in evaluate and the leaderboard)")
    if after.any():
        print(f"  tracking RMSE       {metrics.tracking_rmse(pay[after], des[after]):.4f} m after the PE phase (t >= {pe:g} s; "
              "as in mission-check)")
    if log["grasp_err"]:
        print(f"  max grasp error     {1000 * max(log['grasp_err']):.3f} mm; max internal grasp force "
              f"{max(log['internal']):.2f} N")
    if log["mass"] and np.isfinite(log["mass"][-1]):
        m, c, r = log["mass"][-1], log["com"][-1], log["rho"][-1]
        print(f"  leader's estimates  mass {m:.3f} kg (true {spec.mass:.3f}); COM offset ({c[0]:+.3f}, {c[1]:+.3f}) m "
              f"(true ({spec.com[0]:+.3f}, {spec.com[1]:+.3f})); rho to drone_1 {np.round(r, 3).tolist()} m "
              f"(true {np.round(log['true_rho'][-1], 3).tolist()})")
    print(f"  return (drone_0)    {ret:.1f}")
    paths = []
    if args.plot:
        paths.append(_save_png(frame, out / "final_frame.png"))
        if len(t):
            title = (f"{env.scenario.name}, policy {args.policy}, noise {args.noise}, seed {args.seed}, "
                     f"{env.action_mode} mode, grasp {args.grasp}")
            paths.append(_plot_flight(log, env, out / "flight.png", title))
    if args.video and frames:
        paths.append(write_video(frames, out / "episode.gif", fps=args.fps))
    for pth in paths:
        print(f"  wrote {pth}")
    return 0 if crash is None else 1


def _save_png(frame: np.ndarray, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.imsave(path, frame)
    return path


def _plot_flight(log: dict, env, path: Path, title: str) -> Path:
    """3-D flight, desired vs actual payload position, estimates vs truth (from the step each estimate
    is valid), grasp forces. The dashed line: the end of the PE phase; dotted: the metric window's start
    (evaluate's t >= 10 s)."""
    from baselines.evaluation import metrics
    from baselines.evaluation.figures import mark_phases, set_equal_3d
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array(log["t"]); pay = np.array(log["payload"]); des = np.array(log["desired"])
    bases = np.array(log["bases"]); pe = env.scenario.mission.pe_duration
    t_eval = metrics.DEFAULT_T_EVAL if env.scenario.mission.duration > metrics.DEFAULT_T_EVAL else None
    fig = plt.figure(figsize=(15, 9.5))
    fig.suptitle(title, fontsize=11)
    ax = fig.add_subplot(2, 3, 1, projection="3d")
    ax.plot(*des.T, "r--", label="payload desired")
    ax.plot(*pay.T, "b", label="payload")
    for i in range(bases.shape[1]):
        ax.plot(*bases[:, i].T, lw=0.8, label=f"drone_{i} base")
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]"); ax.set_zlabel("z [m]"); ax.legend(fontsize=7)
    set_equal_3d(ax, des, pay, bases)
    ax.set_title("3-D flight (world frame, equal axes)", fontsize=9)
    ax2 = fig.add_subplot(2, 3, 2)
    for k, lab in enumerate("xyz"):
        ax2.plot(t, des[:, k], "--", color=f"C{k}")
        ax2.plot(t, pay[:, k], color=f"C{k}", label=f"{lab} (dashed: desired)")
    mark_phases(ax2, pe, t_eval)
    ax2.set_xlabel("t [s]"); ax2.set_ylabel("payload position [m]")
    ax2.legend(fontsize=7); ax2.grid(True); ax2.set_title("desired vs actual", fontsize=9)
    ax3 = fig.add_subplot(2, 3, 3)
    ax3.plot(t, np.linalg.norm(pay - des, axis=1), label="|p_o - p_d|")
    mark_phases(ax3, pe, t_eval)
    ax3.set_xlabel("t [s]"); ax3.set_ylabel("|payload error| [m]"); ax3.grid(True); ax3.legend(fontsize=7)
    ax3.set_title("tracking error", fontsize=9)
    ax4 = fig.add_subplot(2, 3, 4)
    ax4.plot(t, log["mass"], label="estimate (leader; from when valid)")
    ax4.axhline(env.scenario.payload.mass, color="r", ls="--", label="true")
    mark_phases(ax4, pe, t_eval)
    ax4.set_xlabel("t [s]"); ax4.set_ylabel("payload mass [kg]"); ax4.legend(fontsize=7); ax4.grid(True)
    ax4.set_ylim(0, 2 * env.scenario.payload.mass); ax4.set_xlim(t[0] if len(t) else 0, t[-1] if len(t) else 1)
    ax4.set_title("mass estimate", fontsize=9)
    ax5 = fig.add_subplot(2, 3, 5)
    com, cot = np.array(log["com"]), np.array(log["com_true"])
    for k, lab in enumerate("xy"):
        ax5.plot(t, com[:, k], color=f"C{k}", label=f"o_{lab} estimate")
        ax5.plot(t, cot[:, k], "--", color=f"C{k}", label=f"o_{lab} true")
    mark_phases(ax5, pe, t_eval)
    ax5.set_xlabel("t [s]"); ax5.set_ylabel("COM offset [m]"); ax5.legend(fontsize=7); ax5.grid(True)
    ax5.set_ylim(-0.6, 0.6); ax5.set_xlim(ax4.get_xlim())
    ax5.set_title("COM offset estimate (from when valid)", fontsize=9)
    ax6 = fig.add_subplot(2, 3, 6)
    rho, rt = np.array(log["rho"]), np.array(log["true_rho"])
    for k, lab in enumerate("xyz"):
        ax6.plot(t, rho[:, k], color=f"C{k}", label=f"rho_{lab} estimate")
        ax6.plot(t, rt[:, k], "--", color=f"C{k}", label=f"rho_{lab} true")
    mark_phases(ax6, pe, t_eval)
    ax6.set_xlabel("t [s]"); ax6.set_ylabel("rho leader -> drone_1 [m] (leader gripper frame)")
    ax6.legend(fontsize=7); ax6.grid(True); ax6.set_xlim(ax4.get_xlim())
    ax6.set_title("rho estimate (from when valid)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


DELEGATED = {
    "bench": ("coop_aerial_env.bench", "main", "benchmark: env steps/s, real-time factor, raw physics, pipeline costs"),
    "evaluate": ("baselines.evaluation.cli", "evaluate_main", "seeded Monte Carlo evaluation of a policy and estimators"),
    "table2": ("baselines.evaluation.cli", "table2_main", "the paper's Table 2 redone side by side"),
    "leaderboard": ("baselines.evaluation.cli", "leaderboard_main", "run the versioned leaderboard task set"),
    "train": ("agents.train", "train_main", "train an agent: Stable-Baselines3 (default) or RLlib (--framework rllib)"),
    "observer-study": ("baselines.observer_study", "main", "observer gain sweep: error vs convergence time"),
    "mission-check": ("baselines.mission_check", "main", "30-episode success check of the scripted baseline"),
    "soak": ("coop_aerial_env.soak", "main", "soak benchmark: memory and PyBullet clients over create/step/close cycles"),
    "degradation": ("baselines.degradation", "main", "fault sweeps: how the baseline and its estimators degrade"),
    "generalisation": ("baselines.generalisation", "main",
                       "every estimator on the randomised payload family and hard cases, against the targets"),
    "study": ("agents.study", "main", "the learning study: train, evaluate, report (plain / estimates / privileged)"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    import_pybullet_quietly()   # its banner would be a line before every message (and in every worker)
    if argv and argv[0] in DELEGATED:
        import importlib

        module, func, _ = DELEGATED[argv[0]]
        try:
            target = getattr(importlib.import_module(module), func)
        except ImportError as exc:
            print(f"coop-aerial {argv[0]}: error: cannot import {module} ({one_line(exc)}); is the project "
                  f"installed with its extras (pip install '{PACKAGE}[all]')?", file=sys.stderr)
            return 2
        return run_guarded(argv[0], target, argv[1:])
    parser = ArgumentParser(prog="coop-aerial", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    for name, (_, _, help_text) in DELEGATED.items():
        sub.add_parser(name, help=help_text, add_help=False)
    d = sub.add_parser("demo", prog="coop-aerial demo",
                       help="fly a mission, print a summary, write a rendered frame, a GIF and a plot")
    d.add_argument("--scenario", default="two_bar", help="built-in name or TOML file (default two_bar)")
    d.add_argument("--action-mode", default="thrust", choices=["thrust", "wrench"])
    d.add_argument("--noise", default="paper", help="none, paper or a scale factor (default paper)")
    d.add_argument("--frames", default="local", choices=["local", "shared"])
    add_grasp_option(d)
    d.add_argument("--policy", default="paper", choices=["paper", "first_order", "improved", "nominal", "tracker"],
                   help="scripted baseline variant, or the simple tracking controller (default paper)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    d.add_argument("--no-video", dest="video", action="store_false", help="skip the GIF (needs the video extra)")
    d.add_argument("--no-plot", dest="plot", action="store_false",
                   help="skip final_frame.png and flight.png (need the plot extra)")
    d.add_argument("--fps", type=float, default=10.0, help="GIF frame rate (default 10)")
    d.set_defaults(func=_demo)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:   # an argparse error (printed on one line) or --help
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    if args.command == "demo":
        try:
            args.noise = float(args.noise)
        except ValueError:
            pass
    return run_guarded(args.command, args.func, args)


if __name__ == "__main__":
    sys.exit(main())
