"""Tuning study: first-order momentum observer vs super-twisting observer, on the env's own data.

Question: at the same speed of convergence, which observer estimates the vertical grasp force (and
the payload mass built from it) with the smaller error, and by how much?

Method
------
1. Record each episode ONCE (`record_episode`): the env (`thrust` mode, `frames="local"`, grasp model
   `StudySettings.grasp`, default "tree" - the env's; `--grasp constraint`: the SPEC's reference model) flown by
   `TeamTracker` from the true state; per step and agent the observation slices `q`, `qdot` (paper
   form, own odometry frame, noisy if noise="paper") and `tau_applied`, and the ground-truth vertical
   grasp force `grasp_wrench_odom[:, 2]` (the force each gripper applies ON the payload, odometry
   axes, whose z is the world's vertical). Two kinds of episode per scenario:
   - mission episodes (5 s PE yaw swing, then transport), noise `none` and `paper`: the ERROR metrics;
   - one noise-free hover episode (`TeamTracker(hold=True)`, `HOVER_DURATION` s): the CONVERGENCE
     metric.
2. Replay the same recording through every observer and gain (`replay`), so all of them see exactly
   the same measurements. The observers are reset from one observation and then updated with
   (q_k, v_k, tau_applied_k, env.dt), tau_applied_k the input held over the step that ended at k;
   the estimate is mapped to the grasp force by `grasp_wrench` (odometry axes; `prepare` evaluates its
   (J J^T)^-1 J row once per step, so every gain reuses it).

Metrics (per scenario, noise, observer, gain):
- `fz_rms_N`: RMS of (estimated - true) f_z over the mission's t >= `settle` (10 s: the paper's
  evaluation window, PE phase + 5 s), pooled over agents and seeds.
- `mass_eae_kg` (std over seeds: `mass_eae_std_kg`), `mass_eme_kg`: the paper's mass estimate, eq. 29
  corrected (`payload_params.mass_eq29`: m^ = sum_i f^_iz / g, no division by N, the instantaneous
  value as in the paper), E_ae = mean_k |m^_k - m_o| and E_me = max_k over t >= `settle`, against the
  true m_o (0.5 kg): the quantity of the paper's "60 %" claim. `mass_floor_kg` is the same E_ae with
  the TRUE grasp forces (the quasi-static eq. 29's own error during transport).
- `t_conv_s`: the step response to the grasp load, noise-free. The observers start from 0 N, so the
  payload's weight is felt as a step when they are switched on. They are switched on (reset) at
  `hover_start` = 10 s into the hover episode, once the team has settled: from the env's reset the
  team's own load transient (sum f_z / g from 0.59 to 0.43 kg and back within 3 s) would otherwise
  be counted as the observer's lag. t_conv = the first time after switch-on from which the error
  stays within the band to the end of the window, the crossing interpolated linearly between
  samples; the window must leave at least `MIN_HOLD` = 1 s inside the band, else t_conv is inf.
  It is taken on the TEAM's vertical force, sum_i f^_iz against the true sum (i.e. on the eq. 29
  mass), band `BAND_FRACTION` = 2 % of m_o g (= 2 % of the mean share on the mean per-agent force;
  a mass within 0.01 kg): the true sum is a clean constant step (drift over the window well under
  the band, `StudyResult.hover`). Per agent it is not: in `three_triangle` the agents keep
  exchanging load in a lightly damped oscillation of the hovering team (~0.08 N peak to peak over
  10-20 s, against a per-agent band of 0.033 N), which a slow observer cannot follow to within the
  band, so a per-agent t_conv partly times the oscillation's decay. That per-agent figure (worst
  agent, band 2 % of the mean true |f_z| share) is reported too, `t_conv_agent_s`. The noisy rows
  use the gain's noise-free t_conv: the lag is a property of the gain. (The previous metric, the
  last exit from a 5 % band over the whole mission, picked up late transients of the mission
  itself: ~20 s for three_triangle, the PE -> transport switch at 5 s for two_bar.)
- Comparison at equal convergence time (`compare_at_equal_convergence`): each observer's points are
  interpolated, log(error) and log(gain) against log(t_conv), and at common convergence times inside
  both curves' ranges the ratio ST / FO of each error is reported (< 1: super-twisting better), with
  the gain each observer needs there.

Gains. First-order: K_o (1/s, every component). Super-twisting: a scale s of the observer's default
derivative bound, L = DEFAULT_DERIVATIVE_BOUND * s (S1 = 1.1 L, T1 = 1.5 sqrt(L)), with the default
linear part S2 = 10 1/s^2, T2 = 2 sqrt(S2) (so the ST's slowest convergence, L -> 0, is that of its
linear part, ~2 s to 2 %).

Seeds. Noise-free, the seed changes only the odometry frames' offsets, to which the observers are
invariant (the env is otherwise deterministic and TeamTracker flies from the true state): the
noise-free episodes (mission and hover) are recorded once per scenario, with the first seed; the
noisy missions once per seed (`--batch K`: K seeds' missions flown at once, as the teams of a vector
env - `record_episodes`, the same recordings as one at a time).

    PYTHONPATH=/work/main /work/venv/bin/python -m baselines.observer_study --out-dir docs [--grasp tree] [--batch K]

prints the tables and writes docs/observer_study.png; the measured results, the command's wall time
and the reading are in docs/observer_study.md (`--quick`: a short two_bar check).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from coop_aerial_env.cli import GRASP_MODELS, ArgumentParser, add_grasp_option
import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.estimation.grasp_wrench import grasp_wrench
from coop_aerial_env.estimation.observers import (
    DEFAULT_DERIVATIVE_BOUND,
    MomentumObserver,
    SuperTwistingGains,
    SuperTwistingObserver,
)
from coop_aerial_env.sim.vehicle import GRAVITY, load_vehicle

__all__ = [
    "OBSERVERS",
    "Recording",
    "PreparedRecording",
    "StudySettings",
    "StudyRow",
    "Comparison",
    "StudyResult",
    "record_episode",
    "record_episodes",
    "prepare",
    "make_observer",
    "replay",
    "convergence_time",
    "mass_errors",
    "compare_at_equal_convergence",
    "run_study",
    "format_table",
    "plot",
    "main",
]

OBSERVERS = ("fo", "st")  # first-order (gain K_o, 1/s); super-twisting (scale of the default bound L)
OBSERVER_LABELS = {"fo": "first-order K_o (1/s)", "st": "super-twisting L scale"}

# Default sweeps: log-spaced, dense enough for smooth curves (FO: t_conv = ln(50) / K_o, 7.8 .. 0.06 s).
# Both include the observers' defaults (K_o = 1, L x 1). FO: 2^(k/2), 0.5 .. 64 1/s. ST: 2^(2k/3),
# 0.1 .. 25: below L x 0.1 the convergence and the error no longer change (the linear part S2 rules).
DEFAULT_FO_GAINS = tuple(float(f"{2.0 ** (k / 2):.4g}") for k in range(-2, 13))
DEFAULT_ST_SCALES = tuple(float(f"{2.0 ** (2 * k / 3):.4g}") for k in range(-5, 8))
QUICK_FO_GAINS = (1.0, 4.0, 16.0)
QUICK_ST_SCALES = (0.25, 1.0, 4.0)

BAND_FRACTION = 0.02  # convergence band, fraction of the mean true |f_z| share
MIN_HOLD = 1.0  # s inside the band the hover window must leave after t_conv
SETTLE = 10.0  # s, start of the error window on the missions (the paper's evaluation window)
HOVER_START = 10.0  # s into the hover episode at which the observers are switched on
HOVER_DURATION = 20.0  # s, length of the hover episode
MISSION_DURATION = 25.0  # s
DEFAULT_COMPARE_TIMES = (0.1, 0.2, 0.5, 1.0, 1.5)  # s


# --------------------------------------------------------------------------------------------------
# recording and replay
# --------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Recording:
    """One episode, K steps. t (K+1,) s: 0 for the reset observation, then the time at the end of each
    step; q, qdot (K+1, N, 8) paper form, each agent's odometry frame; tau (K+1, N, 8) the generalized
    input held over the step that ended there (zeros at index 0), Pinocchio coordinates; fz_true
    (K+1, N) N, true vertical force each gripper applies on the payload (index 0 from reset's truth,
    before any step: 0); payload_mass kg (true); grasp: the env's grasp model."""

    scenario: str
    noise: str
    seed: int
    hold: bool
    dt: float
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    tau: np.ndarray
    fz_true: np.ndarray
    payload_mass: float
    crashed: str | None = None
    grasp: str = "tree"


class _MemoModel(RobotModel):
    """A `RobotModel` that memoises the observers' model terms - momentum(q, v), coriolis(q, v),
    gravity(q) - keyed on the exact bytes of (q, v): replaying one recording through many gains
    evaluates Pinocchio once per step and agent. Values are returned read-only (an observer that
    wrote into one would raise, not corrupt the cache); every other method is RobotModel's."""

    def __init__(self, urdf_path: str):
        super().__init__(urdf_path)
        self._memo: dict = {}

    def _cached(self, key, compute) -> np.ndarray:
        val = self._memo.get(key)
        if val is None:
            val = compute()
            val.setflags(write=False)
            self._memo[key] = val
        return val

    def momentum(self, q, v) -> np.ndarray:
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        return self._cached((b"p", q.tobytes(), v.tobytes()), lambda: RobotModel.momentum(self, q, v))

    def coriolis(self, q, v) -> np.ndarray:
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        return self._cached((b"C", q.tobytes(), v.tobytes()), lambda: RobotModel.coriolis(self, q, v))

    def gravity(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        return self._cached((b"g", q.tobytes()), lambda: RobotModel.gravity(self, q))


@dataclasses.dataclass
class PreparedRecording:
    """A `Recording` with its gain-independent terms evaluated once: q_pin (K+1, N, 9), v_pin
    (K+1, N, 8) Pinocchio coordinates (odometry frame; `RobotModel.from_paper`); fz_row (K+1, N, 8):
    the row of -(J J^T)^-1 J (J the gripper Jacobian, LOCAL_WORLD_ALIGNED) that gives the vertical
    grasp force on the payload (N) from tau_ext_hat (`grasp_wrench`'s map); model: a RobotModel
    that memoises M v, C and g over this recording's states (filled by the first replay)."""

    rec: Recording
    q_pin: np.ndarray
    v_pin: np.ndarray
    fz_row: np.ndarray
    model: RobotModel


def _default_model() -> RobotModel:
    return RobotModel(load_vehicle().urdf_path)


def record_episodes(scenario: str, noise: str = "none", seeds=(0,), duration: float | None = None,
                    hold: bool = False, grasp: str = "tree") -> list[Recording]:
    """Fly the seeded episodes `seeds` at once - team k of a vector env (autoreset disabled) reset
    with seeds[k], each flown by its own TeamTracker (the mission, or hovering at the start pose with
    hold=True; `policies.BatchTrackerPolicy`) - for `duration` s (None: the scenario's full episode)
    with the env's grasp model `grasp`, and record every agent's observations and true grasp f_z.
    Team k's recording is that of the episode flown alone (`record_episode`). A crash ends a team's
    recording early (`crashed` names it); an ended team flies on unrecorded until the others end."""
    from baselines.evaluation.policies import BatchTrackerPolicy
    from coop_aerial_env.envs.core import CRASH_NAMES

    seeds = [int(x) for x in seeds]
    k = len(seeds)
    env = coop_aerial_env.vector_env(scenario, num_envs=k, action_mode="thrust", noise=noise, frames="local",
                                     grasp=grasp, autoreset_mode="disabled", infos="full")
    try:
        obs, infos = env.reset(seed=seeds)
        tracker = BatchTrackerPolicy(env, hold=hold)
        everyone = np.ones(k, dtype=bool)
        tracker.reset(seeds, everyone)
        sl = env.obs_slices
        max_steps = int(env.core.max_steps[0])
        n_steps = max_steps if duration is None else min(max_steps, int(round(duration / env.dt)))
        gts = infos["ground_truth"]
        rows = [{"q": [], "qdot": [], "tau": [], "fz": [], "t": [0.0]} for _ in range(k)]
        masses = [float(g.payload_mass) for g in gts]

        def _store(j, o, gt):
            r = rows[j]
            r["q"].append(np.array(o[j][:, sl["q"]], dtype=float))
            r["qdot"].append(np.array(o[j][:, sl["qdot"]], dtype=float))
            r["tau"].append(np.array(o[j][:, sl["tau_applied"]], dtype=float))
            r["fz"].append(np.asarray(gt.grasp_wrench_odom)[:, 2].copy())

        for j in range(k):
            _store(j, obs, gts[j])
        crashed = [None] * k
        live = everyone.copy()
        for _ in range(n_steps):
            obs, _, term, trunc, infos = env.step(tracker.act())
            ended = np.zeros(k, dtype=bool)
            for j in np.flatnonzero(live):
                gt = infos["ground_truth"][j]
                code = int(infos["crash_code"][j])
                if gt is None:
                    crashed[j], ended[j] = CRASH_NAMES.get(code) or "unknown", True
                    continue
                _store(j, obs, gt)
                rows[j]["t"].append(float(infos["time"][j]))
                if term[j].any():
                    crashed[j], ended[j] = CRASH_NAMES.get(code) or "unknown", True
                elif trunc[j].any():
                    ended[j] = True
            live &= ~ended
            if not live.any():
                break
            done = term.any(axis=1) | trunc.any(axis=1)
            if done.any():   # the ended teams fly on unrecorded (disabled autoreset)
                env.reset(seed=seeds, options={"reset_mask": done})
                tracker.reset(seeds, done)
        dt = float(env.dt)
        return [Recording(scenario, noise, seeds[j], hold, dt, np.array(r["t"]), np.array(r["q"]), np.array(r["qdot"]),
                          np.array(r["tau"]), np.array(r["fz"]), masses[j], crashed[j], grasp)
                for j, r in enumerate(rows)]
    finally:
        env.close()


def record_episode(scenario: str, noise: str = "none", seed: int = 0, duration: float | None = None,
                   hold: bool = False, grasp: str = "tree") -> Recording:
    """Fly one episode with TeamTracker (the mission, or hovering at the start pose with hold=True) for
    `duration` s (None: the scenario's full episode) with the env's grasp model `grasp`, and record
    every agent's observations and true grasp f_z. A crash ends the recording early (`crashed` names
    it). `record_episodes` of one seed."""
    return record_episodes(scenario, noise, [seed], duration, hold, grasp)[0]


def prepare(rec: Recording, model: RobotModel | None = None) -> PreparedRecording:
    """Evaluate the gain-independent terms of `rec` once (see `PreparedRecording`)."""
    model = _default_model() if model is None else model
    n_k, n = rec.fz_true.shape
    q_pin = np.empty((n_k, n, model.nq))
    v_pin = np.empty((n_k, n, model.nv))
    fz_row = np.empty((n_k, n, model.nv))
    for k in range(n_k):
        for i in range(n):
            q, v = model.from_paper(rec.q[k, i], rec.qdot[k, i])
            q_pin[k, i], v_pin[k, i] = q, v
            J = model.gripper_jacobian(q, "world_aligned")
            fz_row[k, i] = -np.linalg.solve(J @ J.T, J)[2]
    return PreparedRecording(rec, q_pin, v_pin, fz_row, _MemoModel(model.urdf_path))


def make_observer(model: RobotModel, kind: str, gain: float):
    """kind "fo": MomentumObserver with K_o = gain (1/s); "st": SuperTwistingObserver with
    L = DEFAULT_DERIVATIVE_BOUND * gain (S1 = 1.1 L, T1 = 1.5 sqrt(L), S2 = 10, T2 = 2 sqrt(S2))."""
    if kind == "fo":
        return MomentumObserver(model, gain)
    if kind == "st":
        L = np.asarray(DEFAULT_DERIVATIVE_BOUND, dtype=float) * gain
        return SuperTwistingObserver(model, SuperTwistingGains.from_derivative_bound(L))
    raise ValueError(f"unknown observer kind {kind!r}; expected one of {OBSERVERS}")


def replay(rec: Recording | PreparedRecording, kind: str, gain: float, model: RobotModel | None = None,
           start: int = 0) -> np.ndarray:
    """Estimated f_z (K+1, N) N (on the payload, odometry axes) from replaying `rec` through a fresh
    observer per agent, reset from the observation at index `start` (estimate 0 there, NaN before).
    A `PreparedRecording` replays with its own memoising model (`model` is then unused)."""
    prep = rec if isinstance(rec, PreparedRecording) else None
    rec = prep.rec if prep is not None else rec
    n_k, n = rec.fz_true.shape
    if not 0 <= start < n_k - 1:
        raise ValueError(f"start must be in [0, {n_k - 1}), currently {start}")
    if prep is not None:
        model = prep.model
    elif model is None:
        model = _default_model()
    out = np.full((n_k, n), np.nan)
    out[start] = 0.0
    for i in range(n):
        obs = make_observer(model, kind, gain)
        if prep is not None:
            obs.reset(prep.q_pin[start, i], prep.v_pin[start, i])
            tau_hat = np.empty((n_k - start - 1, model.nv))
            for j, k in enumerate(range(start + 1, n_k)):
                tau_hat[j] = obs.update(prep.q_pin[k, i], prep.v_pin[k, i], rec.tau[k, i], rec.dt)
            out[start + 1:, i] = np.einsum("kj,kj->k", prep.fz_row[start + 1:, i], tau_hat)
        else:
            obs.reset(*model.from_paper(rec.q[start, i], rec.qdot[start, i]))
            for k in range(start + 1, n_k):
                q, v = model.from_paper(rec.q[k, i], rec.qdot[k, i])
                f, _ = grasp_wrench(model, q, obs.update(q, v, rec.tau[k, i], rec.dt))
                out[k, i] = f[2]
    return out


# --------------------------------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------------------------------
def convergence_time(t: np.ndarray, est: np.ndarray, true: np.ndarray, band: float,
                     min_hold: float = MIN_HOLD) -> float:
    """Time (s, on t's clock) from which |est - true| <= band (N, absolute) holds to the end of the
    window, worst column; the crossing is interpolated linearly between the last sample outside the
    band and the next one. inf if any column leaves less than `min_hold` s inside the band.

    t (K,) s; est, true (K,) or (K, N) N, finite."""
    t = np.asarray(t, dtype=float)
    err = np.abs(np.asarray(est, dtype=float) - np.asarray(true, dtype=float))
    err = err[:, None] if err.ndim == 1 else err
    if err.shape[0] != t.shape[0] or not np.all(np.isfinite(err)):
        raise ValueError(f"est/true must be finite with {t.shape[0]} rows, currently shape {err.shape}")
    if not band > 0.0:
        raise ValueError(f"band must be > 0 N, currently {band!r}")
    worst = float(t[0])
    for e in err.T:
        bad = np.nonzero(e > band)[0]
        if bad.size == 0:
            continue
        k = int(bad[-1])
        if k == len(t) - 1:
            return math.inf
        frac = (e[k] - band) / (e[k] - e[k + 1]) if e[k] > e[k + 1] else 1.0
        worst = max(worst, float(t[k] + frac * (t[k + 1] - t[k])))
    return worst if t[-1] - worst >= min_hold else math.inf


def mass_errors(t: np.ndarray, fz: np.ndarray, mass_true: float, settle: float = SETTLE) -> tuple[float, float]:
    """(E_ae, E_me) kg of the eq. 29 mass m^_k = sum_i fz[k, i] / g (`mass_eq29`) over t >= settle:
    mean and max of |m^_k - mass_true|. t (K,) s, fz (K, N) N."""
    m = np.asarray(t) >= settle
    if not m.any():
        raise ValueError(f"no sample at t >= settle = {settle} s (last t = {t[-1]})")
    m_hat = np.sum(fz[m], axis=1) / GRAVITY  # = payload_params.mass_eq29(fz[k]) per sample, vectorised
    err = np.abs(m_hat - mass_true)
    return float(np.mean(err)), float(np.max(err))


# --------------------------------------------------------------------------------------------------
# the study
# --------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class StudySettings:
    """What a run used. Gains: `fo_gains` K_o (1/s); `st_scales` x DEFAULT_DERIVATIVE_BOUND. Times in s.
    grasp: the env's grasp model of every recorded episode ("tree", the env's default, or "constraint")."""

    scenarios: tuple[str, ...] = ("two_bar", "three_triangle")
    noises: tuple[str, ...] = ("none", "paper")
    seeds: tuple[int, ...] = (0, 1, 2)
    fo_gains: tuple[float, ...] = DEFAULT_FO_GAINS
    st_scales: tuple[float, ...] = DEFAULT_ST_SCALES
    mission_duration: float = MISSION_DURATION
    settle: float = SETTLE
    hover_duration: float = HOVER_DURATION
    hover_start: float = HOVER_START
    band_fraction: float = BAND_FRACTION
    min_hold: float = MIN_HOLD
    compare_times: tuple[float, ...] = DEFAULT_COMPARE_TIMES
    grasp: str = "tree"

    def __post_init__(self):
        from coop_aerial_env.sim.scenario import load_scenario

        if self.grasp not in GRASP_MODELS:
            raise ValueError(f"grasp must be one of {GRASP_MODELS}, currently {self.grasp!r}")
        if not self.scenarios:
            raise ValueError("scenarios must not be empty")
        for scen in self.scenarios:
            load_scenario(scen)   # ScenarioError (a ValueError) naming it, before any episode is flown
        if not self.seeds:
            raise ValueError("seeds must not be empty")
        bad = [s for s in self.seeds if isinstance(s, bool) or not isinstance(s, int) or s < 0]
        if bad:
            raise ValueError(f"seeds must be integers >= 0, currently {bad}")
        bad = [n for n in self.noises if n not in ("none", "paper")]
        if bad:
            raise ValueError(f"noises must be 'none' or 'paper', currently {bad}")
        if not 0.0 < self.settle < self.mission_duration:
            raise ValueError(f"settle must be in (0, mission_duration={self.mission_duration}), currently {self.settle}")
        if not 0.0 < self.hover_start < self.hover_duration - self.min_hold:
            raise ValueError(f"hover_start must be in (0, hover_duration - min_hold = "
                             f"{self.hover_duration - self.min_hold}), currently {self.hover_start}")
        if not 0.0 < self.band_fraction < 1.0:
            raise ValueError(f"band_fraction must be in (0, 1), currently {self.band_fraction}")
        for name in ("fo_gains", "st_scales"):
            g = getattr(self, name)
            if not g or any(not x > 0.0 for x in g):
                raise ValueError(f"{name} must be non-empty and positive, currently {g}")


@dataclasses.dataclass(frozen=True)
class StudyRow:
    """One (scenario, noise, observer, gain). Errors over the missions' t >= settle: fz_rms_N (N,
    pooled over agents and seeds); mass_eae_kg (mean over seeds of each episode's E_ae), its std over
    seeds, mass_eme_kg (max over seeds of E_me). Noise-free hover step response (s after switch-on,
    inf if not converged): t_conv_s of the team's sum f_z (= of the eq. 29 mass), t_conv_agent_s of
    each agent's f_z (worst agent). fz_share_N: mean true |f_z| on the missions' window."""

    scenario: str
    noise: str
    observer: str
    gain: float
    fz_rms_N: float
    mass_eae_kg: float
    mass_eae_std_kg: float
    mass_eme_kg: float
    t_conv_s: float
    t_conv_agent_s: float
    fz_share_N: float
    n_episodes: int
    crashed: int


@dataclasses.dataclass(frozen=True)
class Comparison:
    """At convergence time t_conv_s: per observer the interpolated error and the gain giving that
    t_conv (fo: K_o 1/s; st: L scale); ratio = ST / FO (< 1: super-twisting better). metric is
    "fz_rms_N" or "mass_eae_kg"."""

    scenario: str
    noise: str
    metric: str
    t_conv_s: float
    fo_gain: float
    st_scale: float
    fo_error: float
    st_error: float
    ratio: float


@dataclasses.dataclass
class StudyResult:
    """rows (StudyRow), comparisons (Comparison), settings, elapsed_s (wall time of the run),
    mass_floor_kg[(scenario, noise)] (E_ae kg of eq. 29 with the true forces, mean over seeds),
    hover[scenario] = {start_s (switch-on time), band_total_N, band_agent_N (the bands on the sum and
    on each agent's f_z), drift_total_N, drift_agent_N (max - min of the true sum / of the true f_z of
    the worst agent over the switched-on window)}."""

    rows: list
    comparisons: list
    settings: StudySettings
    elapsed_s: float
    mass_floor_kg: dict
    hover: dict


def _gains(settings: StudySettings):
    return (("fo", settings.fo_gains), ("st", settings.st_scales))


def _missions(scenario: str, noise: str, seeds, s: StudySettings, batch: int):
    """The recorded missions of `seeds`, in seed order, flown `batch` at once (`record_episodes`)."""
    from baselines.evaluation.runner import chunks

    for chunk in chunks(list(seeds), batch, 1):
        yield from record_episodes(scenario, noise, chunk, s.mission_duration, grasp=s.grasp)


def run_study(settings: StudySettings | None = None, out_dir=None, verbose: bool = False,
              batch: int | None = None) -> StudyResult:
    """Run the study (see the module docstring). With out_dir, write the plot there as
    `observer_study.png` (`format_table(result)` gives the table). batch: noisy missions recorded at
    once (teams of a vector env, `record_episodes`; default `runner.DEFAULT_BATCH`; the recordings
    are those of the missions flown one at a time)."""
    from baselines.evaluation.runner import check_batch

    batch = check_batch(batch)
    s = StudySettings() if settings is None else settings
    model = _default_model()
    t0 = time.perf_counter()

    def log(msg):
        if verbose:
            print(f"[{time.perf_counter() - t0:6.1f} s] {msg}", file=sys.stderr)

    tconv: dict = {}
    hover: dict = {}
    acc: dict = {}  # (sc, nz, kind, gain) -> list of (sum sq err, count, E_ae, E_me, share)
    floor: dict = {}
    crashes: dict = {}
    for sc in s.scenarios:
        # convergence: noise-free hover, observers switched on at hover_start
        rec = record_episode(sc, "none", s.seeds[0], s.hover_duration, hold=True, grasp=s.grasp)
        if rec.crashed:
            raise RuntimeError(f"{sc}: the hover episode crashed ({rec.crashed}); no convergence metric")
        k0 = int(np.searchsorted(rec.t, s.hover_start - 1e-9))
        prep = prepare(rec, model)
        win = slice(k0, None)
        tw, true_w = rec.t[win] - rec.t[k0], rec.fz_true[win]
        total = np.sum(true_w, axis=1)
        band_total = s.band_fraction * float(np.mean(np.abs(total)))
        band_agent = band_total / true_w.shape[1]
        hover[sc] = {"start_s": float(rec.t[k0]), "band_total_N": band_total, "band_agent_N": band_agent,
                     "drift_total_N": float(np.ptp(total)),
                     "drift_agent_N": float(np.max(np.ptp(true_w, axis=0)))}
        log(f"{sc}: hover recorded; band {band_total:.4f} N on sum f_z (drift {hover[sc]['drift_total_N']:.4f}"
            f" N), {band_agent:.4f} N per agent (drift {hover[sc]['drift_agent_N']:.4f} N)")
        for kind, gains in _gains(s):
            for g in gains:
                est = replay(prep, kind, float(g), model, start=k0)[win]
                tconv[(sc, kind, float(g))] = (
                    convergence_time(tw, np.sum(est, axis=1), total, band_total, s.min_hold),
                    convergence_time(tw, est, true_w, band_agent, s.min_hold))
        # errors: the missions
        for nz in s.noises:
            for rec in _missions(sc, nz, s.seeds[:1] if nz == "none" else s.seeds, s, batch):
                seed = rec.seed
                log(f"{sc}: mission noise={nz} seed={seed} recorded ({len(rec.t) - 1} steps"
                    f"{', crash ' + str(rec.crashed) if rec.crashed else ''})")
                if rec.crashed:
                    crashes[(sc, nz)] = crashes.get((sc, nz), 0) + 1
                if rec.t[-1] < s.settle:
                    continue
                prep = prepare(rec, model)
                m = rec.t >= s.settle
                share = float(np.mean(np.abs(rec.fz_true[m])))
                floor.setdefault((sc, nz), []).append(mass_errors(rec.t, rec.fz_true, rec.payload_mass, s.settle)[0])
                for kind, gains in _gains(s):
                    for g in gains:
                        est = replay(prep, kind, float(g), model)
                        err = est[m] - rec.fz_true[m]
                        eae, eme = mass_errors(rec.t, est, rec.payload_mass, s.settle)
                        acc.setdefault((sc, nz, kind, float(g)), []).append(
                            (float(np.sum(err ** 2)), err.size, eae, eme, share))
    rows = []
    for sc in s.scenarios:
        for nz in s.noises:
            for kind, gains in _gains(s):
                for g in gains:
                    items = acc.get((sc, nz, kind, float(g)), [])
                    cnt = sum(x[1] for x in items)
                    eae = [x[2] for x in items]
                    rows.append(StudyRow(
                        scenario=sc, noise=nz, observer=kind, gain=float(g),
                        fz_rms_N=math.sqrt(sum(x[0] for x in items) / cnt) if cnt else math.nan,
                        mass_eae_kg=float(np.mean(eae)) if eae else math.nan,
                        mass_eae_std_kg=float(np.std(eae)) if eae else math.nan,
                        mass_eme_kg=max((x[3] for x in items), default=math.nan),
                        t_conv_s=tconv[(sc, kind, float(g))][0],
                        t_conv_agent_s=tconv[(sc, kind, float(g))][1],
                        fz_share_N=float(np.mean([x[4] for x in items])) if items else math.nan,
                        n_episodes=len(items), crashed=crashes.get((sc, nz), 0)))
    comparisons = compare_at_equal_convergence(rows, s.compare_times)
    result = StudyResult(rows, comparisons, s, time.perf_counter() - t0,
                         {k: float(np.mean(v)) for k, v in floor.items()}, hover)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        plot(result, out / "observer_study.png")
    return result


def _curve(rows, sc, nz, kind, metric):
    """(log t_conv, log error, log gain) of one observer's finite points, sorted by t_conv, with
    repeated t_conv values dropped (the faster-converging duplicate's neighbour kept)."""
    pts = sorted((r.t_conv_s, getattr(r, metric), r.gain) for r in rows
                 if r.scenario == sc and r.noise == nz and r.observer == kind
                 and np.isfinite(r.t_conv_s) and r.t_conv_s > 0 and np.isfinite(getattr(r, metric))
                 and getattr(r, metric) > 0)
    if len(pts) < 2:
        return None
    tc, e, g = np.log(np.array(pts)).T
    tc, idx = np.unique(tc, return_index=True)
    return (tc, e[idx], g[idx]) if tc.size >= 2 else None


def compare_at_equal_convergence(rows, times=DEFAULT_COMPARE_TIMES,
                                 metrics=("mass_eae_kg", "fz_rms_N")) -> list:
    """Per (scenario, noise, metric): each observer's log(error) and log(gain) interpolated linearly
    against log(t_conv); at each of `times` (s) inside both curves' t_conv ranges a `Comparison`."""
    out = []
    for sc, nz in sorted({(r.scenario, r.noise) for r in rows}, key=lambda k: (k[0], k[1] != "none", k[1])):
        for metric in metrics:
            fo, st = (_curve(rows, sc, nz, k, metric) for k in OBSERVERS)
            if fo is None or st is None:
                continue
            lo, hi = max(fo[0][0], st[0][0]), min(fo[0][-1], st[0][-1])
            for tq in times:
                x = math.log(tq)
                if not lo <= x <= hi:
                    continue
                e_fo, e_st = (math.exp(np.interp(x, c[0], c[1])) for c in (fo, st))
                g_fo, g_st = (math.exp(np.interp(x, c[0], c[2])) for c in (fo, st))
                out.append(Comparison(sc, nz, metric, float(tq), g_fo, g_st, e_fo, e_st, e_st / e_fo))
    return out


# --------------------------------------------------------------------------------------------------
# output
# --------------------------------------------------------------------------------------------------
def format_table(result: StudyResult) -> str:
    """Markdown: the equal-convergence-time comparison, then every (scenario, noise, observer, gain)."""
    s = result.settings
    lines = [
        f"Grasp model `{s.grasp}`. Convergence: noise-free hover step of the team's sum f_z (the eq. 29 mass) to within "
        f"{100 * s.band_fraction:g} % of m_o g, "
        f"observers switched on at t = {s.hover_start:g} s of the hover; errors over the missions' "
        f"t >= {s.settle:g} s; seeds {', '.join(map(str, s.seeds))} (noise-free: first seed only).",
        "",
        "At equal convergence time (log-log interpolation between swept gains; ratio < 1: super-twisting better):",
        "",
        "| scenario | noise | t_conv (s) | K_o (1/s) | ST L scale | mass E_ae FO (kg) | mass E_ae ST (kg) "
        "| ST / FO mass (cut) | f_z RMS FO (N) | f_z RMS ST (N) | ST / FO f_z |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    by = {(c.scenario, c.noise, c.t_conv_s, c.metric): c for c in result.comparisons}
    for (sc, nz, tq, metric), c in by.items():
        if metric != "mass_eae_kg":
            continue
        f = by.get((sc, nz, tq, "fz_rms_N"))
        fz = (f"{f.fo_error:.4f} | {f.st_error:.4f} | {f.ratio:.2f}" if f else "- | - | -")
        lines.append(f"| {sc} | {nz} | {tq:g} | {c.fo_gain:.3g} | {c.st_scale:.3g} | {c.fo_error:.4f} | "
                     f"{c.st_error:.4f} | {c.ratio:.2f} ({100 * (1 - c.ratio):.0f} %) | {fz} |")
    defaults = [(r, q) for r in result.rows for q in result.rows
                if r.observer == "fo" and r.gain == 1.0 and q.observer == "st" and q.gain == 1.0
                and (r.scenario, r.noise) == (q.scenario, q.noise)]
    if defaults:
        lines += ["", "The observers' defaults (K_o = 1 1/s; L x 1), NOT at equal convergence time:", "",
                  "| scenario | noise | t_conv FO (s) | t_conv ST (s) | mass E_ae FO (kg) | mass E_ae ST (kg) "
                  "| ST / FO mass (cut) |", "|---|---|---|---|---|---|---|"]
        for r, q in defaults:
            ratio = q.mass_eae_kg / r.mass_eae_kg
            lines.append(f"| {r.scenario} | {r.noise} | {r.t_conv_s:.2f} | {q.t_conv_s:.2f} | {r.mass_eae_kg:.4f} | "
                         f"{q.mass_eae_kg:.4f} | {ratio:.2f} ({100 * (1 - ratio):.0f} %) |")
    if result.mass_floor_kg:
        lines += ["", "Mass E_ae with the TRUE grasp forces (eq. 29's own quasi-static error): " + ", ".join(
            f"{sc} {nz} {v:.4f} kg" for (sc, nz), v in sorted(result.mass_floor_kg.items())) + "."]
    if result.hover:
        lines += ["", "Hover step (true values over the switched-on window): " + "; ".join(
            f"{sc}: band {h['band_total_N']:.4f} N on sum f_z (its drift {h['drift_total_N']:.4f} N), "
            f"{h['band_agent_N']:.4f} N per agent (drift {h['drift_agent_N']:.4f} N)"
            for sc, h in result.hover.items()) + "."]
    lines += ["", "Every point:", "",
              "| scenario | noise | observer | gain | t_conv (s) | t_conv per agent (s) | mass E_ae (kg) (std) "
              "| mass E_me (kg) | f_z RMS (N) | mean true f_z (N) | episodes |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result.rows:
        lines.append(f"| {r.scenario} | {r.noise} | {OBSERVER_LABELS[r.observer]} | {r.gain:g} | {r.t_conv_s:.3f} | "
                     f"{r.t_conv_agent_s:.3f} | "
                     f"{r.mass_eae_kg:.4f} ({r.mass_eae_std_kg:.4f}) | {r.mass_eme_kg:.4f} | {r.fz_rms_N:.4f} | "
                     f"{r.fz_share_N:.3f} | {r.n_episodes}{' (crash ' + str(r.crashed) + ')' if r.crashed else ''} |")
    return "\n".join(lines) + "\n"


def plot(result: StudyResult, path) -> None:
    """Error vs convergence time, log-log: rows = mass E_ae (kg), f_z RMS (N); columns = scenarios;
    one curve per observer and noise (paper solid, none dashed); gains labelled on the noisy curves."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result.rows
    scenarios = list(dict.fromkeys(r.scenario for r in rows))
    metrics = (("mass_eae_kg", "mass error E_ae (kg), t >= %g s"), ("fz_rms_N", "f_z RMS error (N), t >= %g s"))
    fig, axes = plt.subplots(len(metrics), len(scenarios), figsize=(6.2 * len(scenarios), 9.0),
                             squeeze=False)
    style = {"fo": ("tab:blue", "o", "first-order, K_o"), "st": ("tab:red", "s", "super-twisting, L x")}
    for col, sc in enumerate(scenarios):
        for row, (metric, ylabel) in enumerate(metrics):
            ax = axes[row][col]
            for nz, ls in (("paper", "-"), ("none", "--")):
                for kind in OBSERVERS:
                    color, marker, label = style[kind]
                    pts = sorted((r.t_conv_s, getattr(r, metric), r.gain) for r in rows
                                 if r.scenario == sc and r.noise == nz and r.observer == kind
                                 and np.isfinite(r.t_conv_s) and getattr(r, metric) > 0)
                    if not pts:
                        continue
                    tc, e, g = zip(*pts)
                    ax.plot(tc, e, ls, marker=marker, ms=4, color=color,
                            mfc=color if nz == "paper" else "white", label=f"{label}, noise {nz}")
                    if nz == "paper":  # label the gains, skipping points crowded along t_conv
                        last = -math.inf
                        for j, (x, y, gg) in enumerate(pts):
                            if math.log10(x) - last >= 0.3 or j == len(pts) - 1 and math.log10(x) - last >= 0.1:
                                ax.annotate(f"{gg:.3g}", (x, y), fontsize=7, color=color,
                                            textcoords="offset points", xytext=(4, 4 if kind == "fo" else -10))
                                last = math.log10(x)
            if metric == "mass_eae_kg" and (sc, "none") in result.mass_floor_kg:
                ax.axhline(result.mass_floor_kg[(sc, "none")], color="gray", lw=0.8, ls=":",
                           label="eq. 29 with true forces")
            for tq in result.settings.compare_times:
                ax.axvline(tq, color="0.85", lw=0.6, zorder=0)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("convergence time (s): noise-free hover step of sum f_z to within "
                          f"{100 * result.settings.band_fraction:g} % of m_o g")
            ax.set_ylabel(ylabel % result.settings.settle)
            ax.set_title(f"{sc}: {'payload mass (eq. 29)' if metric == 'mass_eae_kg' else 'vertical grasp force'}")
            ax.grid(True, which="both", alpha=0.3)
            if row == 0 and col == 0:
                ax.legend(fontsize=7, loc="best")
    fig.suptitle(f"Momentum observers: error vs convergence time ({len(result.settings.seeds)} noisy seeds, "
                 f"grasp {result.settings.grasp}); labels: K_o (blue), L scale (red)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    from baselines.evaluation.cli import positive_int
    from baselines.evaluation.runner import DEFAULT_BATCH

    ap = ArgumentParser(prog="coop-aerial observer-study", description=__doc__.split("\n")[0])
    ap.add_argument("--out-dir", default=None, help="write the plot here as observer_study.png (the table goes to stdout)")
    ap.add_argument("--seeds", nargs="+", type=int, default=None, help="seeds of the noisy missions (default 0 1 2)")
    ap.add_argument("--quick", action="store_true",
                    help="a short check: two_bar only, 3 gains each, one seed, 12 s mission, 8 s hover")
    ap.add_argument("--scenarios", nargs="+", default=None)
    ap.add_argument("--noises", nargs="+", default=None)
    ap.add_argument("--fo-gains", nargs="+", type=float, default=None, help="K_o values, 1/s")
    ap.add_argument("--st-scales", nargs="+", type=float, default=None, help="scales of DEFAULT_DERIVATIVE_BOUND")
    add_grasp_option(ap)
    ap.add_argument("--batch", type=positive_int, default=None, metavar="K",
                    help=f"noisy missions recorded at once on a vector env (default {DEFAULT_BATCH}; the same "
                         "recordings as one at a time)")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    base = (StudySettings(scenarios=("two_bar",), seeds=(0,), fo_gains=QUICK_FO_GAINS, st_scales=QUICK_ST_SCALES,
                          mission_duration=12.0, settle=8.0, hover_duration=8.0, hover_start=5.0)
            if a.quick else StudySettings())
    over = {k: tuple(v) for k, v in (("seeds", a.seeds), ("scenarios", a.scenarios), ("noises", a.noises),
                                     ("fo_gains", a.fo_gains), ("st_scales", a.st_scales)) if v is not None}
    over["grasp"] = a.grasp
    settings = dataclasses.replace(base, **over)   # ValueError naming a bad value (one line: coop_aerial_env.cli)
    if a.out_dir is not None:
        from coop_aerial_env.cli import check_writable_dir, require_extra

        check_writable_dir(a.out_dir, "--out-dir")
        require_extra("plot", ("matplotlib",), "the study's plot (--out-dir)")
    result = run_study(settings, a.out_dir, verbose=not a.quiet, batch=a.batch)
    print(format_table(result))
    print(f"elapsed {result.elapsed_s:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
