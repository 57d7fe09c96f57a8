"""The `coop-aerial` command: `coop-aerial demo`, `coop-aerial bench`.

    coop-aerial demo [--scenario two_bar] [--action-mode thrust] [--noise paper] [--out out/demo]
    coop-aerial bench [--steps 2000] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _demo(args) -> int:
    import coop_aerial_env
    from coop_aerial_env.control.tracking import TeamTracker
    from coop_aerial_env.envs.rendering import write_video

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = coop_aerial_env.parallel_env(scenario=args.scenario, action_mode=args.action_mode, noise=args.noise,
                                       render_mode="rgb_array", frames=args.frames)
    obs, infos = env.reset(seed=args.seed)
    tracker = TeamTracker(env)
    frames, log = [], {"t": [], "payload": [], "desired": [], "grasp_err": [], "internal": [], "fz_sum": []}
    ret, every = 0.0, max(1, int(round(1.0 / (env.dt * args.fps))))
    step = 0
    t0 = time.perf_counter()
    while env.agents:
        obs, rew, term, trunc, infos = env.step(tracker.act())
        ret += rew["drone_0"]
        step += 1
        info = infos["drone_0"]
        gt = info.get("ground_truth")
        if gt is not None:
            grasp = gt.payload_position + env.grasp_points @ gt.payload_rotation.T
            team = env.world.team_state()
            log["t"].append(env.world.time)
            log["payload"].append(gt.payload_position)
            log["desired"].append(env.mission.at(env.world.time).position)
            log["grasp_err"].append(float(np.max(np.linalg.norm(team.gripper_position - grasp, axis=1))))
            log["internal"].append(gt.internal_force)
            log["fz_sum"].append(float(gt.grasp_wrench[:, 2].sum()))
        if args.video and step % every == 0:
            frames.append(env.render())
    wall = time.perf_counter() - t0
    frame = env.render()
    final = np.linalg.norm(env.world.payload_state().position - env.mission.goal)
    crash = infos["drone_0"].get("crash")
    pay = np.array(log["payload"]); des = np.array(log["desired"])
    print(f"coop-aerial demo: {env.scenario.name}, {env.n} agents, action mode {env.action_mode}, noise {args.noise}, "
          f"frames {args.frames}, {env.world.physics_hz:g} Hz physics / {env.world.control_hz:g} Hz control")
    print("  controller          simple tracking controller (test tool; the paper's baseline comes with issue 5)")
    print(f"  steps               {step} ({env.world.time:.2f} s simulated in {wall:.1f} s wall)")
    print(f"  outcome             {'crash: ' + crash if crash else 'no crash'}")
    print(f"  final payload error {final:.4f} m from the goal {env.mission.goal.tolist()}")
    print(f"  tracking RMSE       {np.sqrt(np.mean(np.sum((pay - des) ** 2, axis=1))):.4f} m (payload vs desired, whole episode)")
    print(f"  max grasp error     {1000 * max(log['grasp_err']):.3f} mm (gripper to grasp point)")
    print(f"  max internal force  {max(log['internal']):.2f} N; payload weight carried {np.mean(log['fz_sum'][-60:]):.3f} N "
          f"(true m_o g = {env.scenario.payload.mass * 9.81:.3f} N)")
    print(f"  return (drone_0)    {ret:.1f}")
    paths = [out / "final_frame.png"]
    _save_png(frame, paths[0])
    if args.video and frames:
        paths.append(write_video(frames, out / "episode.gif", fps=args.fps))
    try:
        paths.append(_plot_flight(log, env, out / "flight.png"))
    except ImportError:
        print("  (matplotlib not installed: no flight plot; pip install 'coop-aerial-env[plot]')")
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array(log["t"]); pay = np.array(log["payload"]); des = np.array(log["desired"])
    fig = plt.figure(figsize=(12, 4.5))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*des.T, "r--", label="desired")
    ax.plot(*pay.T, "b", label="payload")
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]"); ax.set_zlabel("z [m]"); ax.legend()
    ax.set_title(f"{env.scenario.name}: payload path")
    ax2 = fig.add_subplot(1, 3, 2)
    for k, lab in enumerate("xyz"):
        ax2.plot(t, pay[:, k] - des[:, k], label=f"e_{lab}")
    ax2.axvline(env.scenario.mission.pe_duration, color="k", lw=0.5)
    ax2.set_xlabel("t [s]"); ax2.set_ylabel("payload error [m]"); ax2.legend(); ax2.grid(True)
    ax3 = fig.add_subplot(1, 3, 3)
    ax3.plot(t, log["fz_sum"], label="sum of grasp f_z [N]")
    ax3.axhline(env.scenario.payload.mass * 9.81, color="r", ls="--", label="m_o g")
    ax3.plot(t, log["internal"], label="internal force [N]")
    ax3.set_xlabel("t [s]"); ax3.legend(); ax3.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _bench(args) -> int:
    import platform

    import pybullet as p

    import coop_aerial_env

    rows = []
    for scenario in args.scenarios.split(","):
        for mode in ("thrust", "wrench"):
            env = coop_aerial_env.parallel_env(scenario=scenario, action_mode=mode, noise="paper")
            rng = np.random.default_rng(0)
            env.reset(seed=0)
            step_time, n = 0.0, 0
            while n < args.steps:
                acts = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
                t0 = time.perf_counter()
                env.step(acts)
                step_time += time.perf_counter() - t0
                n += 1
                if not env.agents:
                    env.reset(seed=n)
            # the same scene's raw physics: stepSimulation alone, from the hover start
            env.reset(seed=0)
            c = env.world.client
            k = args.steps * env.world.substeps // 4
            t0 = time.perf_counter()
            for _ in range(k):
                p.stepSimulation(physicsClientId=c)
            phys = (time.perf_counter() - t0) / k
            env_step = step_time / n
            rows.append({"scenario": scenario, "action_mode": mode, "agents": env.n,
                         "env_steps_per_s": 1.0 / env_step, "real_time_factor": env.dt / env_step,
                         "physics_step_us": phys * 1e6, "physics_steps_per_s": 1.0 / phys,
                         "env_step_over_physics": env_step / (phys * env.world.substeps),
                         "physics_hz": env.world.physics_hz, "control_hz": env.world.control_hz})
            env.close()
    machine = {"python": platform.python_version(), "machine": platform.machine(), "processor": platform.processor(),
               "cpus": __import__("os").cpu_count(), "pybullet_api": p.getAPIVersion()}
    if args.json:
        print(json.dumps({"rows": rows, "machine": machine}, indent=2))
        return 0
    print(f"coop-aerial bench: random actions, noise paper, {args.steps} env steps per row; machine {machine}")
    print("| scenario | mode | env steps/s | real-time factor | raw stepSimulation/s | env step / physics time |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scenario']} | {r['action_mode']} | {r['env_steps_per_s']:.0f} | {r['real_time_factor']:.1f}x | "
              f"{r['physics_steps_per_s']:.0f} ({r['physics_step_us']:.1f} us) | {r['env_step_over_physics']:.2f} |")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="coop-aerial", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demo", help="fly a mission, print a summary, write a rendered frame, a GIF and a plot")
    d.add_argument("--scenario", default="two_bar", help="built-in name or TOML file (default two_bar)")
    d.add_argument("--action-mode", default="thrust", choices=["thrust", "wrench"])
    d.add_argument("--noise", default="paper", help="none, paper or a scale factor (default paper)")
    d.add_argument("--frames", default="local", choices=["local", "shared"])
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    d.add_argument("--no-video", dest="video", action="store_false", help="skip the GIF")
    d.add_argument("--fps", type=float, default=10.0, help="GIF frame rate (default 10)")
    d.set_defaults(func=_demo)
    b = sub.add_parser("bench", help="env steps/s and real-time factor vs the raw physics of the same scene")
    b.add_argument("--steps", type=int, default=2000)
    b.add_argument("--scenarios", default="two_bar,three_triangle")
    b.add_argument("--json", action="store_true", help="print JSON instead of a table")
    b.set_defaults(func=_bench)
    args = parser.parse_args(argv)
    if args.command == "demo":
        try:
            args.noise = float(args.noise)
        except ValueError:
            pass
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
