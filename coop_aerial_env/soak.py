"""Soak benchmark: memory and live PyBullet clients over many create/step/close cycles.

    python -m coop_aerial_env.soak --cycles 2000 --dropped 200 --steps 100000 --out docs/soak.json
    coop-aerial soak --cycles 200 --dropped 50 --steps 10000     # a quick one

Three phases, each sampled at regular intervals (after `gc.collect()`, so that a sample counts
what is really kept, not garbage waiting for the collector):

- `closed`: `--cycles` times: build an env, reset it, step it `--cycle-steps` times with random
  actions, `close()` it. The scenarios `two_bar`, `three_triangle` and `random` (the randomised
  family) and both grasp models (`constraint`, `tree`) take turns.
- `dropped`: `--dropped` envs built, reset and stepped the same way, then dropped WITHOUT `close()`
  (garbage-collected): their finaliser must free their PyBullet client and memory.
- `long`: `--steps` steps of one env (`--long-scenario`, `--long-grasp`), small random actions
  about hover, `reset()` whenever the episode ends.

Recorded per sample: the process's resident memory (VmRSS of /proc/self/status, MB) and the number
of live PyBullet clients (ids 0..`MAX_CLIENT_ID` - 1 whose `getConnectionInfo` says connected).
Prints a short table and writes the samples and a summary as JSON (`--out`). Linux only (/proc).
Not a test: `tests/test_soak.py` runs `run_cycles` for 100 cycles.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["rss_mb", "live_clients", "Sample", "Phase", "run_cycles", "run_long", "main"]

MAX_CLIENT_ID = 1024  # PyBullet's client table holds at most this many ids
SCENARIOS = ("two_bar", "three_triangle", "random")
GRASPS = ("constraint", "tree")


def rss_mb() -> float:
    """Resident memory of this process, MB (VmRSS of /proc/self/status)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS line in /proc/self/status")


def live_clients(max_id: int = MAX_CLIENT_ID) -> int:
    """Number of connected PyBullet clients among ids 0..max_id - 1 (in this process)."""
    import pybullet as p

    return sum(1 for c in range(max_id) if p.getConnectionInfo(c)["isConnected"])


@dataclasses.dataclass
class Sample:
    """One measurement: `index` cycles (or steps) done, rss_mb (MB), clients, elapsed_s (s)."""

    index: int
    rss_mb: float
    clients: int
    elapsed_s: float


@dataclasses.dataclass
class Phase:
    """One phase's samples (the first taken before any work) and its counters."""

    name: str
    unit: str  # "cycle" or "step"
    samples: list = dataclasses.field(default_factory=list)
    episodes: int = 0

    def sample(self, index: int, t0: float) -> Sample:
        gc.collect()
        s = Sample(index, rss_mb(), live_clients(), time.perf_counter() - t0)
        self.samples.append(s)
        return s

    def summary(self, warmup: int = 1) -> dict:
        """Growth from sample `warmup` (after the first caches have filled) to the last."""
        first, ref, last = self.samples[0], self.samples[min(warmup, len(self.samples) - 1)], self.samples[-1]
        done = max(last.index - ref.index, 1)
        return {"unit": self.unit, "count": last.index, "episodes": self.episodes,
                "rss_start_mb": round(first.rss_mb, 1), "rss_end_mb": round(last.rss_mb, 1),
                "rss_peak_mb": round(max(s.rss_mb for s in self.samples), 1),
                "rss_growth_after_warmup_mb": round(last.rss_mb - ref.rss_mb, 1),
                "rss_growth_per_1000_after_warmup_mb": round(1000.0 * (last.rss_mb - ref.rss_mb) / done, 2),
                "clients_start": first.clients, "clients_end": last.clients,
                "clients_peak": max(s.clients for s in self.samples),
                "elapsed_s": round(last.elapsed_s, 1),
                "per_unit_ms": round(1000.0 * last.elapsed_s / max(last.index, 1), 3)}

    def to_dict(self) -> dict:
        return {"summary": self.summary(), "samples": [dataclasses.asdict(s) for s in self.samples]}


def _make(scenario: str, grasp: str, noise="paper"):
    import coop_aerial_env

    return coop_aerial_env.parallel_env(scenario=scenario, grasp=grasp, noise=noise)


def _random_actions(env, rng: np.random.Generator, scale: float) -> dict:
    return {a: np.clip(scale * rng.standard_normal(env.action_space(a).shape), -1, 1).astype(np.float32)
            for a in env.agents}


def _cycle(k: int, scenarios, grasps, steps: int, rng: np.random.Generator, close: bool) -> int:
    """One create/reset/step(/close) cycle; returns the number of episodes begun (resets)."""
    env = _make(scenarios[k % len(scenarios)], grasps[(k // len(scenarios)) % len(grasps)])
    env.reset(seed=k)
    resets = 1
    for _ in range(steps):
        if not env.agents:
            env.reset()
            resets += 1
        env.step(_random_actions(env, rng, 0.3))
    if close:
        env.close()
    return resets


def run_cycles(cycles: int, close: bool = True, steps: int = 20, scenarios=SCENARIOS, grasps=GRASPS,
               samples: int = 20, seed: int = 0, progress=None) -> Phase:
    """`cycles` create/reset/step cycles, each env closed (`close=True`) or dropped without
    close(); about `samples` samples (plus one before the first cycle)."""
    if cycles < 1 or steps < 0:
        raise ValueError(f"cycles must be >= 1 and steps >= 0, currently {cycles} and {steps}")
    phase = Phase("closed" if close else "dropped", "cycle")
    rng = np.random.default_rng(seed)
    every = max(1, cycles // max(samples, 1))
    t0 = time.perf_counter()
    phase.sample(0, t0)
    for k in range(cycles):
        phase.episodes += _cycle(k, tuple(scenarios), tuple(grasps), steps, rng, close)
        if (k + 1) % every == 0 or k + 1 == cycles:
            s = phase.sample(k + 1, t0)
            if progress:
                progress(phase, s)
    return phase


def run_long(steps: int, scenario: str = "two_bar", grasp: str = "constraint", samples: int = 20, seed: int = 0,
             progress=None) -> Phase:
    """`steps` steps of one env with small random actions about hover, reset when an episode ends."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, currently {steps}")
    phase = Phase("long", "step")
    rng = np.random.default_rng(seed)
    every = max(1, steps // max(samples, 1))
    t0 = time.perf_counter()
    env = _make(scenario, grasp)
    try:
        phase.sample(0, t0)
        env.reset(seed=seed)
        phase.episodes = 1
        for k in range(steps):
            if not env.agents:
                env.reset()
                phase.episodes += 1
            env.step(_random_actions(env, rng, 0.05))
            if (k + 1) % every == 0 or k + 1 == steps:
                s = phase.sample(k + 1, t0)
                if progress:
                    progress(phase, s)
    finally:
        env.close()
    return phase


def _machine() -> dict:
    commit = None
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                                cwd=Path(__file__).resolve().parent).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        pass
    import pybullet  # noqa: F401  (its version is not exposed; the build date is printed at import)

    return {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
            "numpy": np.__version__, "commit": commit}


def _table(phases: list[Phase]) -> str:
    head = (f"{'phase':8} {'count':>8} {'unit':5} {'RSS start':>10} {'end':>8} {'peak':>8} {'growth*':>8} "
            f"{'clients':>12} {'time':>8} {'per unit':>9}")
    rows = [head, "-" * len(head)]
    for ph in phases:
        s = ph.summary()
        rows.append(f"{ph.name:8} {s['count']:>8} {ph.unit:5} {s['rss_start_mb']:>8.0f}MB {s['rss_end_mb']:>6.0f}MB "
                    f"{s['rss_peak_mb']:>6.0f}MB {s['rss_growth_after_warmup_mb']:>6.0f}MB "
                    f"{s['clients_start']:>3} -> {s['clients_end']:<3}({s['clients_peak']:>3}) "
                    f"{s['elapsed_s']:>7.0f}s {s['per_unit_ms']:>7.1f}ms")
    rows.append("* growth from the first sample after the start (caches filled) to the end; clients: start -> end (peak)")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="coop-aerial soak", description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=2000, help="closed create/step/close cycles (default 2000)")
    ap.add_argument("--dropped", type=int, default=200, help="envs dropped without close() (default 200)")
    ap.add_argument("--steps", type=int, default=100_000, help="steps of the long single-env phase (default 1e5)")
    ap.add_argument("--cycle-steps", type=int, default=20, help="steps per cycle (default 20)")
    ap.add_argument("--long-scenario", default="two_bar", choices=SCENARIOS)
    ap.add_argument("--long-grasp", default="tree", choices=GRASPS)
    ap.add_argument("--samples", type=int, default=20, help="samples per phase (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/soak.json"), help="JSON output (default docs/soak.json)")
    ap.add_argument("--quiet", action="store_true", help="no progress lines")
    args = ap.parse_args(argv)
    for name in ("cycles", "dropped", "steps", "cycle_steps", "samples"):
        if getattr(args, name) < 0 or (name == "samples" and args.samples < 1):
            ap.error(f"--{name.replace('_', '-')} must be >= {1 if name == 'samples' else 0}, "
                     f"currently {getattr(args, name)}")
    if not Path("/proc/self/status").is_file():
        ap.error("the soak reads /proc/self/status (Linux only)")
    if args.out.parent.exists() and not args.out.parent.is_dir():
        ap.error(f"--out {args.out}: its parent is not a directory")

    def progress(phase, s):
        if not args.quiet:
            print(f"  {phase.name:8} {s.index:>8} {phase.unit}s  RSS {s.rss_mb:7.1f} MB  clients {s.clients:4d}  "
                  f"{s.elapsed_s:7.1f} s", file=sys.stderr, flush=True)

    started = time.time()
    phases = []
    if args.cycles:
        phases.append(run_cycles(args.cycles, True, args.cycle_steps, samples=args.samples, seed=args.seed,
                                 progress=progress))
    if args.dropped:
        phases.append(run_cycles(args.dropped, False, args.cycle_steps, samples=args.samples, seed=args.seed,
                                 progress=progress))
    if args.steps:
        phases.append(run_long(args.steps, args.long_scenario, args.long_grasp, samples=args.samples, seed=args.seed,
                               progress=progress))
    out = {"command": "python -m coop_aerial_env.soak " + " ".join(argv if argv is not None else sys.argv[1:]),
           "started": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(started)),
           "wall_s": round(time.time() - started, 1), "machine": _machine(),
           "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
           "phases": {ph.name: ph.to_dict() for ph in phases}}
    print(_table(phases))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(out, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
