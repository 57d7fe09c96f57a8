"""Evaluation episodes: fly a policy, run the named estimators side by side, score them.

The policy drives the team (with its own estimator, if it has one). Beside it, one estimation
pipeline (coop_aerial_env/estimation/pipeline.py) runs every named registry method on the SAME
observations the policy receives - so all methods see the same measurements of the same episode -
and the estimates are compared, every step, with the simulator's ground truth of that step
(`GroundTruth`, coop_aerial_env/sim/truth.py):

| quantity | estimate (agent i) | truth | error components (pooled values) |
|---|---|---|---|
| mass | kg | `payload_mass` | `mass` (every agent) |
| com | (2,) m, payload frame, from the geometric centroid | `payload_com_offset[:2]` | `com_x`, `com_y` (every agent) |
| rho | (N, 3) m, row j = rho^i_j in gripper frame i | `rho[i]` | `rho_x`, `rho_y`, `rho_z` (every pair i != j) |
| heading | (N,) rad, psi^i_j | `heading[i]`, error wrapped to (-pi, pi] | `heading` (every pair i != j) |
| shares | (N,) c_j | `force_share` | `shares` (every agent x share) |

A value whose `valid` flag is False at a step counts as missing (NaN) there; the window errors
leave it out and report the coverage (`metrics.window_errors`'s definitions).

`run_episodes(venv, ...)` flies many seeded episodes at once on a vector env of K team slots
(`coop_aerial_env.vector_env`, autoreset "disabled", infos "full"): every slot flies one episode,
and a slot whose episode ends (a crash, the mission's end) is reset at once with the next episode's
seed (or, when none is left, flies an unrecorded stand-in episode until the others end). Team k of
a vector env reset with seed s flies bit for bit as the single env reset with s, so every episode's
record equals the one it gets flown alone. `run_episode(env, ...)` is the single env's form for the
policies that act on one team's observation dict (the SB3 agents, the privileged trackers, a
`module:callable`): the same loop and scoring (`_Slots`) over a one-team view of that env.

Per step and slot, over the K slots at once: the return, the crash, the payload position (true)
and the mission's desired position at the step's time, the internal force, and for each method its
signed errors, pooled per component and accumulated over the metric window t >= t_eval as the sum
and the maximum of |error| and the counts of finite values and of all slots (so E_ae = sum / count,
E_me = max, coverage = count / slots: `metrics.window_errors`'s values, the mean summed step by step
instead of numpy's pairwise sum over the whole window: ~1e-16 relative).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from typing import Callable, Sequence

import numpy as np

from baselines.evaluation import metrics

__all__ = ["COMPONENTS", "EpisodeRecord", "EpisodeSettings", "component_errors", "core_observations", "run_episode",
           "run_episodes", "BatchPolicy"]

# error components of each quantity: name -> index into the error's last axis (None: scalar)
COMPONENTS = {
    "mass": (("mass", None),),
    "com": (("com_x", 0), ("com_y", 1)),
    "rho": (("rho_x", 0), ("rho_y", 1), ("rho_z", 2)),
    "heading": (("heading", None),),
    "shares": (("shares", None),),
}


@dataclasses.dataclass(frozen=True)
class EpisodeSettings:
    """t_eval: s, start of the metric window. record_hz: rate of the stored time series (figures);
    the metrics use every control step."""

    t_eval: float = metrics.DEFAULT_T_EVAL
    record_hz: float = 20.0


@dataclasses.dataclass
class EpisodeRecord:
    """The outcome of one episode.

    index, seed; steps; sim_time: s; crash: the env's crash reason or None; success; return_:
    team return (sum over steps of the mean of the agents' rewards); tracking_rmse: m, payload
    position vs the mission's desired position over the whole episode (world); final_error: m,
    payload to goal at the end; max_internal_force: N; wall_time: s, the wall time of the stretch it
    flew divided by the K slots of the vector env that flew it (an episode flown alone: its own;
    in a batch the slots share the time, so the sum over a batch's episodes is the batch's wall time).
    errors: {method: {component: metrics.WindowErrors as dict}}.
    series: {key: array} downsampled to EpisodeSettings.record_hz (t, payload, desired,
    est/<method>, true/<quantity>), for the figures.
    """

    index: int
    seed: int
    steps: int
    sim_time: float
    crash: str | None
    success: bool
    return_: float
    tracking_rmse: float
    final_error: float
    max_internal_force: float
    wall_time: float
    errors: dict
    series: dict = dataclasses.field(repr=False, default_factory=dict)

    def summary(self) -> dict:
        """JSON-ready (no series)."""
        d = {k: getattr(self, k) for k in ("index", "seed", "steps", "sim_time", "crash", "success",
                                          "tracking_rmse", "final_error", "max_internal_force", "wall_time")}
        d["return"] = self.return_
        d["errors"] = self.errors
        return _jsonable(d)


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def method_values(method_estimates, quantity: str, n: int) -> np.ndarray:
    """Stack a `MethodEstimates` over agents, NaN where not valid: mass (N,), com (N, 2),
    rho (N, N, 3), heading (N, N), shares (N, N)."""
    shape = {"mass": (), "com": (2,), "rho": (n, 3), "heading": (n,), "shares": (n,)}[quantity]
    out = np.full((n,) + shape, np.nan)
    valid = np.asarray(method_estimates.valid, dtype=bool).reshape(-1)
    for i in range(n):
        if valid[i]:
            v = np.asarray(method_estimates.values[i], dtype=float)
            if v.shape != shape:
                raise ValueError(f"{method_estimates.name}: agent {i}'s value has shape {v.shape}, expected {shape}")
            out[i] = v
    return out


def truth_of(gt, quantity: str, n: int) -> np.ndarray:
    """The ground truth matching `method_values`'s layout."""
    if quantity == "mass":
        return np.full(n, float(gt.payload_mass))
    if quantity == "com":
        return np.tile(np.asarray(gt.payload_com_offset, dtype=float)[:2], (n, 1))
    if quantity == "rho":
        return np.asarray(gt.rho, dtype=float)
    if quantity == "heading":
        return np.asarray(gt.heading, dtype=float)
    if quantity == "shares":
        return np.tile(np.asarray(gt.force_share, dtype=float), (n, 1))
    raise ValueError(f"unknown quantity {quantity!r}")


def signed_error(est: np.ndarray, true: np.ndarray, quantity: str) -> np.ndarray:
    """est - true, with the heading wrapped and the self pairs (i, i) of rho/heading set to NaN."""
    err = est - true
    if quantity == "heading":
        err = _wrap(err)
    if quantity in ("rho", "heading"):
        n = err.shape[0]
        err = err.copy()
        err[np.arange(n), np.arange(n)] = np.nan
    return err


def component_errors(t, errors: np.ndarray, quantity: str, t_eval: float) -> dict:
    """{component: WindowErrors dict} of one method's (K, ...) signed error series."""
    out = {}
    errors = np.asarray(errors, dtype=float)
    if quantity in ("rho", "heading") and errors.ndim >= 3:   # (K, N, N, ...): only the pairs i != j
        n = errors.shape[1]
        errors = errors[:, ~np.eye(n, dtype=bool)]
    for comp, axis in COMPONENTS[quantity]:
        e = errors if axis is None else errors[..., axis]
        out[comp] = dataclasses.asdict(metrics.window_errors(t, e, t_eval))
    return out


class BatchPolicy:
    """What `run_episodes` flies (a protocol; `policies.make_batch_policy` builds them): K teams'
    actions at once.

    reset(seeds (K,) int, teams (K,) bool): those teams start an episode (seed: the env's and the
    policy's seed of that episode). act(obs (K, N, D), estimates) -> (K, N, A) actions in [-1, 1]:
    `estimates` is the batched pipeline's output of this step's observations (`BatchEstimates`:
    `methods[name] = (values (K, N, ...), valid (K, N))`, main fields, `valid`) or None; a team's
    estimates on its first step after `reset` are stale and must be ignored. privileged: bool."""

    privileged = False

    def reset(self, seeds: np.ndarray, teams: np.ndarray) -> None:  # pragma: no cover - protocol
        raise NotImplementedError

    def act(self, obs: np.ndarray, estimates=None) -> np.ndarray:  # pragma: no cover - protocol
        raise NotImplementedError


_SHAPES = {"mass": lambda n: (), "com": lambda n: (2,), "rho": lambda n: (n, 3), "heading": lambda n: (n,),
           "shares": lambda n: (n,)}


class _Slots:
    """The records of K concurrent episodes, one per slot, accumulated over the slots at once.

    Per slot: steps, return, crash, the recorded steps' time, payload and desired position (every
    step, for the tracking RMSE), the largest internal force, the window accumulators of every
    (method, component) (`_groups`, one flat row of pooled errors per slot), and the series at
    `record_hz` (figures). `begin(rows)` starts those slots' episodes, `step(...)` adds one env step,
    `finish(k, ...)` returns slot k's `EpisodeRecord`."""

    def __init__(self, k: int, n: int, methods: Sequence[str], quantities: dict, settings: EpisodeSettings,
                 dt: float, max_steps: int, mission):
        self.k, self.n = k, n
        self.methods = tuple(methods)
        self.quantities = {m: quantities[m] for m in self.methods}
        self.truth_q = tuple(dict.fromkeys(self.quantities[m] for m in self.methods))
        self.settings, self.mission = settings, mission
        self.stride = max(1, int(round(1.0 / (dt * settings.record_hz))))
        length = int(max_steps) + 1
        kept = length // self.stride + 1
        self.t = np.full((length, k), np.nan)
        self.pay = np.full((length, k, 3), np.nan)
        self.des = np.full((length, k, 3), np.nan)
        self.est = {m: np.full((kept, k, n) + _SHAPES[self.quantities[m]](n), np.nan) for m in self.methods}
        self.true = {q: np.full((kept, k, n) + _SHAPES[q](n), np.nan) for q in self.truth_q}
        # the pooled error values of every (method, component), contiguous in one flat row
        self._off = ~np.eye(n, dtype=bool)
        self.groups, starts, pos = [], [], 0
        for m in self.methods:
            q = self.quantities[m]
            size = {"mass": n, "com": n, "rho": n * (n - 1), "heading": n * (n - 1), "shares": n * n}[q]
            for comp, _ in COMPONENTS[q]:
                self.groups.append((m, comp, size))
                starts.append(pos)
                pos += size
        self.starts = np.array(starts, dtype=np.intp)
        g = len(self.groups)
        self.sum, self.max = np.zeros((k, g)), np.full((k, g), -np.inf)
        self.count = np.zeros((k, g), dtype=np.int64)
        self.window_steps = np.zeros(k, dtype=np.int64)
        self.steps = np.zeros(k, dtype=np.int64)
        self.recorded = np.zeros(k, dtype=np.int64)   # steps with a ground truth (the series' length)
        self.ret = np.zeros(k)
        self.internal = np.full(k, -np.inf)
        self.crash: list = [None] * k
        self.t0 = np.zeros(k)
        self._desired: dict = {}

    def begin(self, rows: np.ndarray, clock: float) -> None:
        """Slots `rows` ((K,) bool) start an episode now (`clock`: time.perf_counter())."""
        for a in (self.sum, self.count, self.window_steps, self.steps, self.recorded, self.ret):
            a[rows] = 0
        self.max[rows] = -np.inf
        self.internal[rows] = -np.inf
        self.t[:, rows] = np.nan
        for k in np.flatnonzero(rows):
            self.crash[k] = None
        self.t0[rows] = clock

    def _desired_at(self, t: float) -> np.ndarray:
        pos = self._desired.get(t)
        if pos is None:
            if len(self._desired) > 64:
                self._desired.clear()
            pos = self._desired[t] = np.asarray(self.mission.at(t).position, dtype=float)
        return pos

    def step(self, live: np.ndarray, rewards: np.ndarray, crash_codes: np.ndarray, truths, times: np.ndarray,
             estimates) -> np.ndarray:
        """One env step of the slots `live` ((K,) bool; the others' data ignored): rewards (K, N),
        crash codes (K,) (`envs.core.CRASH_CODES`), truths (K,) `GroundTruth` or None (a non-finite
        state: nothing to compare, the episode ends), times (K,) s, estimates: this step's batched
        pipeline output or None. Returns the (K,) bool slots that recorded a ground truth."""
        from coop_aerial_env.envs.core import CRASH_NAMES

        self.steps[live] += 1
        self.ret[live] += np.mean(rewards[live], axis=1)
        for k in np.flatnonzero(live & (crash_codes != 0)):
            self.crash[k] = CRASH_NAMES[int(crash_codes[k])]
        has = live & np.array([g is not None for g in truths], dtype=bool)
        rows = np.flatnonzero(has)
        if not len(rows):
            return has
        idx = self.recorded[rows]
        gts = [truths[k] for k in rows]
        tr = np.asarray(times, dtype=float)[rows]
        self.t[idx, rows] = tr
        self.pay[idx, rows] = [g.payload_position for g in gts]
        self.des[idx, rows] = [self._desired_at(float(t)) for t in tr]
        self.internal[rows] = np.maximum(self.internal[rows], [float(g.internal_force) for g in gts])
        keep = idx % self.stride == 0
        if self.methods:
            n = self.n
            truth = {q: np.stack([truth_of(g, q, n) for g in gts]) for q in self.truth_q}
            parts, values = [], {}
            for m in self.methods:
                q = self.quantities[m]
                vals, ok = estimates.methods[m]
                vals = np.asarray(vals, dtype=float)[rows]
                shape = (len(rows), n) + _SHAPES[q](n)
                if vals.shape != shape:
                    raise ValueError(f"{m}: the pipeline's values have shape {vals.shape[1:]} per team, "
                                     f"expected {shape[1:]}")
                ok = np.asarray(ok, dtype=bool)[rows].reshape((len(rows), n) + (1,) * (vals.ndim - 2))
                v = values[m] = np.where(ok, vals, np.nan)
                err = v - truth[q]
                if q == "heading":
                    err = _wrap(err)
                if q in ("rho", "heading"):
                    err = err[:, self._off]
                for _, axis in COMPONENTS[q]:
                    parts.append((err if axis is None else err[..., axis]).reshape(len(rows), -1))
            flat = np.abs(np.concatenate(parts, axis=1))
            win = tr >= self.settings.t_eval
            if win.any():
                w = rows[win]
                a = flat[win]
                finite = np.isfinite(a)
                self.window_steps[w] += 1
                self.sum[w] += np.add.reduceat(np.where(finite, a, 0.0), self.starts, axis=1)
                self.count[w] += np.add.reduceat(finite, self.starts, axis=1, dtype=np.int64)
                self.max[w] = np.maximum(self.max[w], np.maximum.reduceat(np.where(finite, a, -np.inf),
                                                                          self.starts, axis=1))
            if keep.any():
                kr, kidx = rows[keep], idx[keep] // self.stride
                for m in self.methods:
                    self.est[m][kidx, kr] = values[m][keep]
                for q in self.truth_q:
                    self.true[q][kidx, kr] = truth[q][keep]
        self.recorded[rows] += 1
        return has

    def finish(self, k: int, index: int, seed: int, final_position: np.ndarray, clock: float) -> EpisodeRecord:
        """Slot k's finished episode as an `EpisodeRecord`; final_position (3,) m: the payload's at
        its end (world); its wall time = (clock - its start) / K."""
        r = int(self.recorded[k])
        t = self.t[:r, k].copy()
        pay, des = self.pay[:r, k].copy(), self.des[:r, k].copy()
        errors = {m: {} for m in self.methods}
        for j, (m, comp, size) in enumerate(self.groups):
            cnt = int(self.count[k, j])
            slots = int(self.window_steps[k]) * size
            if cnt == 0:
                w = metrics.WindowErrors(math.nan, math.nan, 0, 0.0)
            else:
                w = metrics.WindowErrors(float(self.sum[k, j] / cnt), float(self.max[k, j]), cnt, cnt / slots)
            errors[m][comp] = dataclasses.asdict(w)
        goal = self.mission.goal
        final = np.asarray(final_position, dtype=float)
        crash = self.crash[k]
        kept = len(range(0, r, self.stride))
        series = {"t": t[::self.stride], "payload": pay[::self.stride], "desired": des[::self.stride]}
        for m in self.methods:
            series[f"est/{m}"] = self.est[m][:kept, k].copy()
        for q in self.truth_q:
            series[f"true/{q}"] = self.true[q][:kept, k].copy()
        return EpisodeRecord(
            index=int(index), seed=int(seed), steps=int(self.steps[k]), sim_time=float(t[-1]) if r else 0.0,
            crash=crash, success=metrics.is_success(final, goal, crash is not None), return_=float(self.ret[k]),
            tracking_rmse=metrics.tracking_rmse(pay, des), final_error=float(np.linalg.norm(final - goal)),
            max_internal_force=float(self.internal[k]) if r else math.nan,
            wall_time=(clock - float(self.t0[k])) / self.k, errors=errors, series=series)


def core_observations(venv, obs: np.ndarray) -> np.ndarray:
    """The vector env's own (K, N, D) observations behind `obs`, the last reset's or step's of `venv`:
    `obs` itself for a bare vector env, the core ones under observation wrappers
    (`coop_aerial_env/wrappers/vector.py`), which the estimators are fed."""
    return venv.core_observations() if hasattr(venv, "core_observations") else obs


def run_episodes(venv, policy: BatchPolicy, pipeline, methods: Sequence[str], quantities: dict,
                 indices: Sequence[int], seeds: Sequence[int], settings: EpisodeSettings = EpisodeSettings(),
                 shared: bool = False, policy_pipeline=None,
                 on_record: "Callable[[EpisodeRecord], None] | None" = None) -> list[EpisodeRecord]:
    """Fly the seeded episodes (indices[j], seeds[j]) on the K team slots of `venv` (a vector env
    built with autoreset_mode="disabled" and infos="full"; K may differ from the number of episodes:
    a slot whose episode ends takes the next one; idle slots fly unrecorded stand-in episodes).

    policy: a `BatchPolicy` for K teams. pipeline: a batched estimation pipeline for K teams
    (`BatchEstimationPipeline`: `reset(obs, teams)`, `update(obs) -> BatchEstimates`) running at
    least `methods` (None when no method is named); quantities[name]: the registry quantity of
    each method. shared: the policy acts on `pipeline`'s estimates (its own estimator is that
    pipeline's main configuration: one update per step for both). policy_pipeline: the policy's own
    pipeline when it is not shared (None: the policy acts without estimates unless shared).

    Each finished episode's `EpisodeRecord` (the same as `run_episode` gives it flown alone; its
    wall_time is the wall time of its stretch / K) is passed to `on_record` as it ends; all are
    returned, in the order they ended."""
    indices, seeds = [int(i) for i in indices], [int(s) for s in seeds]
    if len(indices) != len(seeds):
        raise ValueError(f"indices and seeds must have the same length, currently {len(indices)} and {len(seeds)}")
    from coop_aerial_env.sim.mission import Mission

    k_slots = int(venv.num_envs)
    queue = deque(zip(indices, seeds))
    slots: list = [queue.popleft() if queue else None for _ in range(k_slots)]
    stand_in = seeds[-1] if seeds else 0
    seed_row = np.array([s[1] if s is not None else stand_in for s in slots], dtype=np.int64)
    worlds = venv.core.batch.worlds
    rec = _Slots(k_slots, int(venv.n_agents), methods, quantities, settings, float(venv.dt),
                 int(np.max(venv.core.max_steps)), Mission(venv.scenario))
    pipes = [p for p in (pipeline, policy_pipeline) if p is not None]
    out: list[EpisodeRecord] = []
    everyone = np.ones(k_slots, dtype=bool)
    obs, _ = venv.reset(seed=seed_row.tolist())
    policy.reset(seed_row.copy(), everyone)
    core = core_observations(venv, obs)
    for p in pipes:
        p.reset(core)
    rec.begin(everyone, time.perf_counter())
    est = own = None
    while any(s is not None for s in slots):
        actions = policy.act(obs, est if shared else own)
        last = core
        obs, rewards, terms, truncs, infos = venv.step(actions)
        core = core_observations(venv, obs)
        truths = infos["ground_truth"]
        broken = ~np.asarray(infos["_ground_truth"], dtype=bool)
        feed = core if not broken.any() else np.where(broken[:, None, None], last, core)   # zero rows: not fed
        if pipeline is not None:
            est = pipeline.update(feed)
        if policy_pipeline is not None:
            own = policy_pipeline.update(feed)
        live = np.array([s is not None for s in slots], dtype=bool)
        rec.step(live, rewards, infos["crash_code"], truths, infos["time"], est)
        done = np.asarray(terms, dtype=bool).any(axis=1) | np.asarray(truncs, dtype=bool).any(axis=1) | broken
        if not done.any():
            continue
        clock = time.perf_counter()
        for k in np.flatnonzero(done):
            if slots[k] is not None:
                r = rec.finish(k, *slots[k], worlds[k].payload_state().position, clock)
                out.append(r)
                if on_record is not None:
                    on_record(r)
            slots[k] = queue.popleft() if queue else None
            if slots[k] is not None:
                seed_row[k] = slots[k][1]
        if not any(s is not None for s in slots):
            break
        obs, _ = venv.reset(seed=seed_row.tolist(), options={"reset_mask": done})
        policy.reset(seed_row.copy(), done)
        core = core_observations(venv, obs)
        for p in pipes:
            p.reset(core, teams=done)
        rec.begin(done, time.perf_counter())
    return out


class _OneTeam:
    """A single `CoopAerialParallelEnv` as a one-slot vector env for `run_episodes` (the subset it
    uses: num_envs, n_agents, dt, scenario, core, reset(seed=[s], options), step(actions) with the
    arrays and infos of `vector_env(..., autoreset_mode="disabled", infos="full")`); the actions
    are passed to the env as the policy returned them ({agent: action})."""

    num_envs = 1

    def __init__(self, env):
        from coop_aerial_env.envs.core import CRASH_CODES

        self.env, self._codes = env, CRASH_CODES
        self.agents = list(env.possible_agents)
        self.n_agents, self.dt, self.scenario = len(self.agents), env.dt, env.scenario
        self.core = env._core

    def _stack(self, obs: dict) -> np.ndarray:
        return np.stack([obs[a] for a in self.agents])[None]

    def reset(self, seed, options=None):
        obs, infos = self.env.reset(seed=int(seed[0]))
        return self._stack(obs), infos

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        info = infos[self.agents[0]]
        gt = info.get("ground_truth")
        out = {"time": np.array([float(info["time"])]), "crash_code": np.array([self._codes[info.get("crash")]]),
               "ground_truth": np.array([gt], dtype=object), "_ground_truth": np.array([gt is not None])}
        a0 = self.agents[0]
        return (self._stack(obs), np.array([[rewards[a] for a in self.agents]]), np.array([[terms[a0]]]),
                np.array([[truncs[a0]]]), out)


class _DictPolicy(BatchPolicy):
    """A policy of one team's observation dict ({agent: obs (D,)} -> {agent: action}, `policies.py`'s
    protocol) as a one-team `BatchPolicy` (its actions passed through as the dict it returns)."""

    def __init__(self, policy, agents):
        self.policy, self.agents = policy, list(agents)
        self.privileged = bool(getattr(policy, "privileged", False))

    def reset(self, seeds, teams) -> None:
        self.policy.reset(int(seeds[0]))

    def act(self, obs, estimates=None):
        return self.policy.act({a: obs[0, i] for i, a in enumerate(self.agents)})


def run_episode(env, policy, pipeline, methods: Sequence[str], quantities: dict, index: int, seed: int,
                settings: EpisodeSettings = EpisodeSettings()) -> EpisodeRecord:
    """Fly one seeded episode of a policy of one team's observation dict (`policies.py`'s protocol:
    `reset(seed)`, `act({agent: obs}) -> {agent: action}`) on the single env `env` (infos="full"),
    with `pipeline` - a batched estimation pipeline for one team (`BatchEstimationPipeline`, K = 1)
    running at least `methods`, or None when no method is named - beside it: `run_episodes` over
    the env as one slot."""
    return run_episodes(_OneTeam(env), _DictPolicy(policy, env.possible_agents), pipeline, methods, quantities,
                        [index], [seed], settings)[0]
