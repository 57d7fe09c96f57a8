"""The `coop-aerial` command.

    coop-aerial demo [--scenario two_bar] [--action-mode thrust] [--noise paper] [--out out/demo]
    coop-aerial bench [--json] ...
    coop-aerial evaluate | table2 | leaderboard | train | observer-study | mission-check ...

`demo` lives here; every other subcommand is the `main(argv)` of the module named in `DELEGATED`
(`coop-aerial SUBCOMMAND --help` prints its own options).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def _demo(args) -> int:
    import coop_aerial_env
    from coop_aerial_env.envs.rendering import write_video

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = coop_aerial_env.parallel_env(scenario=args.scenario, action_mode=args.action_mode, noise=args.noise,
                                       render_mode="rgb_array", frames=args.frames, grasp=args.grasp)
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
            log["mass"].append(leader.mass if leader is not None else np.nan)
            log["com"].append(leader.com if leader is not None else np.full(2, np.nan))
            log["rho"].append(leader.rho[1] if leader is not None else np.full(3, np.nan))
        if args.video and step % every == 0:
            frames.append(env.render())
    wall = time.perf_counter() - t0
    frame = env.render()
    final = np.linalg.norm(env.world.payload_state().position - env.mission.goal)
    crash = infos["drone_0"].get("crash")
    pay, des, t = np.array(log["payload"]), np.array(log["desired"]), np.array(log["t"])
    after = t >= env.scenario.mission.pe_duration
    spec = env.scenario.payload
    print(f"coop-aerial demo: {env.scenario.name}, {env.n} agents, action mode {env.action_mode}, noise {args.noise}, "
          f"frames {args.frames}, {env.world.physics_hz:g} Hz physics / {env.world.control_hz:g} Hz control")
    print(f"  policy              {label}")
    print(f"  steps               {step} ({env.world.time:.2f} s simulated in {wall:.1f} s wall)")
    print(f"  outcome             {'crash: ' + crash if crash else 'no crash'}")
    print(f"  final payload error {final:.4f} m from the goal {env.mission.goal.tolist()} "
          f"({'success' if final < 0.1 and not crash else 'failure'}: within 0.1 m, no crash)")
    if after.any():
        print(f"  tracking RMSE       {np.sqrt(np.mean(np.sum((pay[after] - des[after]) ** 2, axis=1))):.4f} m "
              "(payload vs desired, after the PE phase)")
    print(f"  max grasp error     {1000 * max(log['grasp_err']):.3f} mm; max internal grasp force {max(log['internal']):.2f} N")
    if np.isfinite(log["mass"][-1]):
        m, c, r = log["mass"][-1], log["com"][-1], log["rho"][-1]
        print(f"  leader's estimates  mass {m:.3f} kg (true {spec.mass:.3f}); COM offset ({c[0]:+.3f}, {c[1]:+.3f}) m "
              f"(true ({spec.com[0]:+.3f}, {spec.com[1]:+.3f})); rho to drone_1 {np.round(r, 3).tolist()} m "
              f"(true {np.round(log['true_rho'][-1], 3).tolist()})")
    print(f"  return (drone_0)    {ret:.1f}")
    paths = [out / "final_frame.png"]
    _save_png(frame, paths[0])
    if args.video and frames:
        paths.append(write_video(frames, out / "episode.gif", fps=args.fps))
    try:
        paths.append(_plot_flight(log, env, out / "flight.png"))
    except ImportError:
        print("  (matplotlib not installed: no plots; pip install 'coop-aerial-env[plot]')")
    for pth in paths:
        print(f"  wrote {pth}")
    env.close()
    return 0 if crash is None else 1


def _save_png(frame: np.ndarray, path: Path) -> None:
    try:
        import matplotlib.pyplot as plt

        plt.imsave(path, frame)
        return
    except ImportError:
        pass
    try:
        import imageio.v2 as imageio

        imageio.imwrite(path, frame)
    except ImportError as exc:  # pragma: no cover
        raise ImportError("saving a PNG needs matplotlib or imageio: pip install 'coop-aerial-env[plot]'") from exc


def _plot_flight(log: dict, env, path: Path) -> Path:
    """3-D flight, desired vs actual payload position, estimates vs truth, grasp forces."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array(log["t"]); pay = np.array(log["payload"]); des = np.array(log["desired"])
    bases = np.array(log["bases"]); pe = env.scenario.mission.pe_duration
    fig = plt.figure(figsize=(15, 9))
    ax = fig.add_subplot(2, 3, 1, projection="3d")
    ax.plot(*des.T, "r--", label="payload desired")
    ax.plot(*pay.T, "b", label="payload")
    for i in range(bases.shape[1]):
        ax.plot(*bases[:, i].T, lw=0.8, label=f"drone_{i} base")
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]"); ax.set_zlabel("z [m]"); ax.legend(fontsize=7)
    ax.set_title(f"{env.scenario.name}: 3-D flight (world frame)")
    ax2 = fig.add_subplot(2, 3, 2)
    for k, lab in enumerate("xyz"):
        ax2.plot(t, des[:, k], "--", color=f"C{k}")
        ax2.plot(t, pay[:, k], color=f"C{k}", label=f"{lab} (dashed: desired)")
    ax2.axvline(pe, color="k", lw=0.5); ax2.set_xlabel("t [s]"); ax2.set_ylabel("payload position [m]")
    ax2.legend(fontsize=8); ax2.grid(True); ax2.set_title("desired vs actual")
    ax3 = fig.add_subplot(2, 3, 3)
    ax3.plot(t, np.linalg.norm(pay - des, axis=1)); ax3.axvline(pe, color="k", lw=0.5)
    ax3.set_xlabel("t [s]"); ax3.set_ylabel("|payload error| [m]"); ax3.grid(True); ax3.set_title("tracking error")
    ax4 = fig.add_subplot(2, 3, 4)
    ax4.plot(t, log["mass"], label="estimate (leader)")
    ax4.axhline(env.scenario.payload.mass, color="r", ls="--", label="true")
    ax4.set_xlabel("t [s]"); ax4.set_ylabel("payload mass [kg]"); ax4.legend(fontsize=8); ax4.grid(True)
    ax4.set_ylim(0, 2 * env.scenario.payload.mass)
    ax5 = fig.add_subplot(2, 3, 5)
    com, cot = np.array(log["com"]), np.array(log["com_true"])
    for k, lab in enumerate("xy"):
        ax5.plot(t, com[:, k], color=f"C{k}", label=f"o_{lab} estimate")
        ax5.plot(t, cot[:, k], "--", color=f"C{k}", label=f"o_{lab} true")
    ax5.set_xlabel("t [s]"); ax5.set_ylabel("COM offset [m]"); ax5.legend(fontsize=8); ax5.grid(True)
    ax5.set_ylim(-0.6, 0.6)
    ax6 = fig.add_subplot(2, 3, 6)
    rho, rt = np.array(log["rho"]), np.array(log["true_rho"])
    for k, lab in enumerate("xyz"):
        ax6.plot(t, rho[:, k], color=f"C{k}", label=f"rho_{lab} estimate")
        ax6.plot(t, rt[:, k], "--", color=f"C{k}", label=f"rho_{lab} true")
    ax6.set_xlabel("t [s]"); ax6.set_ylabel("rho leader -> drone_1 [m] (leader gripper frame)")
    ax6.legend(fontsize=7); ax6.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


DELEGATED = {
    "bench": ("coop_aerial_env.bench", "main", "benchmark: env steps/s, real-time factor, raw physics, pipeline costs"),
    "evaluate": ("baselines.evaluation.cli", "evaluate_main", "seeded Monte Carlo evaluation of a policy and estimators"),
    "table2": ("baselines.evaluation.cli", "table2_main", "the paper's Table 2 redone side by side"),
    "leaderboard": ("baselines.evaluation.cli", "leaderboard_main", "run the versioned leaderboard task set"),
    "train": ("agents.train", "train_main", "train a Stable-Baselines3 agent"),
    "observer-study": ("baselines.observer_study", "main", "observer gain sweep: error vs convergence time"),
    "mission-check": ("baselines.mission_check", "main", "30-episode success check of the scripted baseline"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in DELEGATED:
        import importlib

        module, func, _ = DELEGATED[argv[0]]
        try:
            target = getattr(importlib.import_module(module), func)
        except ImportError as exc:
            raise SystemExit(f"coop-aerial {argv[0]}: cannot import {module} ({exc}); "
                             "is the project installed with its extras (pip install -e '.[all]')?") from None
        return int(target(argv[1:]) or 0)
    parser = argparse.ArgumentParser(prog="coop-aerial", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (_, _, help_text) in DELEGATED.items():
        sub.add_parser(name, help=help_text, add_help=False)
    d = sub.add_parser("demo", help="fly a mission, print a summary, write a rendered frame, a GIF and a plot")
    d.add_argument("--scenario", default="two_bar", help="built-in name or TOML file (default two_bar)")
    d.add_argument("--action-mode", default="thrust", choices=["thrust", "wrench"])
    d.add_argument("--noise", default="paper", help="none, paper or a scale factor (default paper)")
    d.add_argument("--frames", default="local", choices=["local", "shared"])
    d.add_argument("--grasp", default="constraint", choices=["constraint", "tree"],
                   help="grasp model: PyBullet constraints (default) or the multibody tree (sim/tree_world.py)")
    d.add_argument("--policy", default="paper", choices=["paper", "first_order", "improved", "nominal", "tracker"],
                   help="scripted baseline variant, or the simple tracking controller (default paper)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    d.add_argument("--no-video", dest="video", action="store_false", help="skip the GIF")
    d.add_argument("--fps", type=float, default=10.0, help="GIF frame rate (default 10)")
    d.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    if args.command == "demo":
        try:
            args.noise = float(args.noise)
        except ValueError:
            pass
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
