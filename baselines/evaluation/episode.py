"""One evaluation episode: fly a policy, run the named estimators side by side, score them.

The policy drives the team (with its own estimator, if it has one). Beside it, one
`EstimationPipeline` (coop_aerial_env/estimation/pipeline.py) runs every named registry method on
the SAME observations the policy receives - so all methods see the same measurements of the same
episode - and the estimates are compared, every step, with the simulator's ground truth of that
step (`infos[agent]["ground_truth"]`, coop_aerial_env/sim/truth.py):

| quantity | estimate (agent i) | truth | error components (pooled values) |
|---|---|---|---|
| mass | kg | `payload_mass` | `mass` (every agent) |
| com | (2,) m, payload frame, from the geometric centroid | `payload_com_offset[:2]` | `com_x`, `com_y` (every agent) |
| rho | (N, 3) m, row j = rho^i_j in gripper frame i | `rho[i]` | `rho_x`, `rho_y`, `rho_z` (every pair i != j) |
| heading | (N,) rad, psi^i_j | `heading[i]`, error wrapped to (-pi, pi] | `heading` (every pair i != j) |
| shares | (N,) c_j | `force_share` | `shares` (every agent x share) |

A value whose `valid` flag is False at a step counts as missing (NaN) there; `metrics.window_errors`
leaves it out and reports the coverage.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Sequence

import numpy as np

from baselines.evaluation import metrics

__all__ = ["COMPONENTS", "EpisodeRecord", "EpisodeSettings", "component_errors", "run_episode"]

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
    payload to goal at the end; max_internal_force: N; wall_time: s.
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


def run_episode(env, policy, pipeline, methods: Sequence[str], quantities: dict, index: int, seed: int,
                settings: EpisodeSettings = EpisodeSettings(), shared: bool = False) -> EpisodeRecord:
    """Fly one seeded episode. `pipeline` is an EstimationPipeline running at least `methods`
    (None when no method is named); `quantities[name]` the registry quantity of each method.
    shared: the policy has adopted `pipeline` as its own estimator (`BaselinePolicy.adopt_pipeline`):
    it is then updated once per step, by `policy.estimate`, and the policy acts by `policy.control`
    - the same estimates and actions as two separate pipelines, computed once."""
    t0 = time.perf_counter()
    n = env.n
    agents = list(env.possible_agents)
    obs, infos = env.reset(seed=seed)
    policy.reset(seed)
    if shared:
        policy.estimate(obs)
    elif pipeline is not None:
        pipeline.reset(obs)
    stride = max(1, int(round(1.0 / (env.dt * settings.record_hz))))
    times, pay, des, internal = [], [], [], []
    errs = {m: [] for m in methods}
    est_series = {m: [] for m in methods}
    true_series = {q: [] for q in set(quantities[m] for m in methods)}
    ret, steps, crash = 0.0, 0, None
    while env.agents:
        actions = policy.control(obs) if shared else policy.act(obs)
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        ret += float(np.mean([rewards[a] for a in agents]))
        info = infos[agents[0]]
        crash = info.get("crash", crash)
        gt = info.get("ground_truth")
        if gt is None:   # a non-finite state: nothing more to compare
            break
        t = float(info["time"])
        times.append(t)
        pay.append(np.asarray(gt.payload_position, dtype=float))
        des.append(env.mission.at(t).position)
        internal.append(float(gt.internal_force))
        keep = (steps - 1) % stride == 0
        if pipeline is not None:
            if shared:
                policy.estimate(obs)
                team = policy.estimates
            else:
                team = pipeline.update(obs)
            truths = {q: truth_of(gt, q, n) for q in true_series}
            for m in methods:
                q = quantities[m]
                v = method_values(team.methods[m], q, n)
                errs[m].append(signed_error(v, truths[q], q))
                if keep:
                    est_series[m].append(v)
            if keep:
                for q in true_series:
                    true_series[q].append(truths[q])
    t_arr = np.asarray(times)
    pay_arr = np.asarray(pay).reshape(-1, 3)
    des_arr = np.asarray(des).reshape(-1, 3)
    errors = {}
    for m in methods:
        e = np.asarray(errs[m], dtype=float) if errs[m] else np.zeros((len(t_arr),))
        errors[m] = component_errors(t_arr, e, quantities[m], settings.t_eval)
    final = env.world.payload_state().position
    final_error = float(np.linalg.norm(final - env.mission.goal))
    sel = slice(0, len(t_arr), stride)
    series = {"t": t_arr[sel], "payload": pay_arr[sel], "desired": des_arr[sel]}
    for m in methods:
        series[f"est/{m}"] = np.asarray(est_series[m])
    for q, v in true_series.items():
        series[f"true/{q}"] = np.asarray(v)
    return EpisodeRecord(
        index=index, seed=seed, steps=steps, sim_time=float(times[-1]) if times else 0.0, crash=crash,
        success=metrics.is_success(final, env.mission.goal, crash is not None), return_=ret,
        tracking_rmse=metrics.tracking_rmse(pay_arr, des_arr), final_error=final_error,
        max_internal_force=float(max(internal)) if internal else math.nan,
        wall_time=time.perf_counter() - t0, errors=errors, series=series)
