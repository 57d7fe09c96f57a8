"""Metrics of the evaluation and the leaderboard (SPEC.md, "Metrics").

Parameter-estimation errors (the paper's eq. 37, corrected - ALGORITHM-NOTES section 3, "(37)" and
"Table 2"): for one Monte Carlo run, an estimate e_k of a quantity with true value e, over the
evaluation window t_k >= t_eval (default 10 s = the 5 s PE phase + 5 s),

    E_ae = mean_k |e_k - e|      (divided by the number of samples, not by the number of robots)
    E_me = max_k  |e_k - e|

both computed per run on the same window, then reported as mean and std over the runs. Where a
method estimates several values of one component at a step (rho_x of every pair (i, j) an agent
estimates, the mass of every agent, ...), the absolute errors of all of them are pooled: E_ae is
the mean over samples x values, E_me their maximum. Non-finite errors (an estimate not yet valid)
are left out and counted (`coverage`). So E_me >= E_ae in every run, and in the averages.

Units are those of the quantity (kg, m, rad, -). Also here: the payload tracking RMSE (m), the
success test, the interquartile mean and a percentile bootstrap confidence interval.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Iterable

import numpy as np

__all__ = ["WindowErrors", "window_errors", "Summary", "summarize", "tracking_rmse", "is_success",
           "iqm", "bootstrap_ci", "circular_mean", "circular_std", "SUCCESS_RADIUS", "DEFAULT_T_EVAL"]

DEFAULT_T_EVAL = 10.0   # s
SUCCESS_RADIUS = 0.1    # m, payload distance to the goal at the episode's end


@dataclasses.dataclass(frozen=True)
class WindowErrors:
    """One run's errors of one quantity component over the window.

    E_ae, E_me: mean and max absolute error (the quantity's unit), NaN if no finite sample.
    samples: number of finite (step, value) errors pooled; coverage: their fraction of all
    (step, value) slots in the window (1.0 = the estimate was valid throughout).
    """

    E_ae: float
    E_me: float
    samples: int
    coverage: float


def window_errors(t, errors, t_eval: float = DEFAULT_T_EVAL) -> WindowErrors:
    """E_ae and E_me of one run.

    t: (K,) step times, s. errors: (K,) or (K, ...) signed errors e_k - e (every trailing entry is
    one pooled value: a pair, an agent); entries that are NaN are not counted.
    """
    t = np.asarray(t, dtype=float)
    err = np.asarray(errors, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"t must be shape (K,), currently {t.shape}")
    if err.shape[:1] != t.shape:
        raise ValueError(f"errors must be shape ({len(t)}, ...), currently {err.shape}")
    if not math.isfinite(t_eval):
        raise ValueError(f"t_eval must be finite, got {t_eval!r}")
    window = np.abs(err[t >= t_eval]).reshape(-1)
    slots = window.size
    window = window[np.isfinite(window)]
    if window.size == 0:
        return WindowErrors(math.nan, math.nan, 0, 0.0)
    return WindowErrors(float(window.mean()), float(window.max()), int(window.size), window.size / slots)


@dataclasses.dataclass(frozen=True)
class Summary:
    """mean and std (population, ddof=0) over the runs that have a finite value; n: how many."""

    mean: float
    std: float
    n: int

    def as_dict(self) -> dict:
        f = (lambda v: None if not math.isfinite(v) else float(v))
        return {"mean": f(self.mean), "std": f(self.std), "n": int(self.n)}


def summarize(values: Iterable[float]) -> Summary:
    """Mean and std over the finite values (NaN/None left out)."""
    x = np.array([np.nan if v is None else float(v) for v in values], dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return Summary(math.nan, math.nan, 0)
    return Summary(float(x.mean()), float(x.std()), int(x.size))


def circular_mean(angles, axis=None) -> "np.ndarray | float":
    """Mean direction of angles (rad) along `axis`, in (-pi, pi]: atan2 of the mean sine and cosine
    (+pi - e and -pi + e average to pi, not 0). NaN entries are left out; NaN where none is left."""
    a = np.asarray(angles, dtype=float)
    with np.errstate(invalid="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            s, c = np.nanmean(np.sin(a), axis=axis), np.nanmean(np.cos(a), axis=axis)
    out = np.arctan2(s, c)
    out = np.where(out <= -np.pi, np.pi, out)   # (-pi, pi]
    return float(out) if np.ndim(out) == 0 else out


def circular_std(angles, axis=None) -> "np.ndarray | float":
    """Circular standard deviation (rad) sqrt(-2 ln R), R the mean resultant length; NaN entries left out."""
    a = np.asarray(angles, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            r = np.hypot(np.nanmean(np.sin(a), axis=axis), np.nanmean(np.cos(a), axis=axis))
            out = np.sqrt(np.maximum(-2.0 * np.log(np.minimum(r, 1.0)), 0.0))
    return float(out) if np.ndim(out) == 0 else out


def tracking_rmse(payload_position, desired_position) -> float:
    """RMS over steps of the payload position error |p_o - p_d| (world, m); (K, 3) each. `evaluate`
    and the leaderboard take it over the whole flown episode ("tracking RMSE, whole episode");
    `mission-check` over t >= the PE phase's end ("tracking RMSE after PE"); `demo` prints both."""
    p = np.asarray(payload_position, dtype=float)
    d = np.asarray(desired_position, dtype=float)
    if p.shape != d.shape or p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must both be shape (K, 3), currently {p.shape} and {d.shape}")
    if p.shape[0] == 0:
        return math.nan
    return float(np.sqrt(np.mean(np.sum((p - d) ** 2, axis=1))))


def is_success(final_payload_position, goal, crashed: bool, radius: float = SUCCESS_RADIUS) -> bool:
    """Payload within `radius` m of the goal (world) at the episode's end, and no crash."""
    if crashed:
        return False
    err = np.asarray(final_payload_position, dtype=float) - np.asarray(goal, dtype=float)
    return bool(np.all(np.isfinite(err)) and np.linalg.norm(err) <= radius)


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50 % of the sorted values (Agarwal et al. 2021),
    with fractional weights at the quartile boundaries so that it is defined for any count."""
    x = np.sort(np.asarray(values, dtype=float).reshape(-1))
    n = x.size
    if n == 0:
        return math.nan
    lo, hi = 0.25 * n, 0.75 * n
    edges = np.arange(n + 1)
    weights = np.clip(np.minimum(edges[1:], hi) - np.maximum(edges[:-1], lo), 0.0, None)
    return float(np.dot(weights, x) / weights.sum())


def bootstrap_ci(values, statistic: Callable[[np.ndarray], float] = iqm, confidence: float = 0.95,
                 n_resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` over resamples (with replacement) of `values`.
    Seeded, so that the leaderboard is reproducible. (nan, nan) for no values."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    x = np.asarray(values, dtype=float).reshape(-1)
    if x.size == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, size=(int(n_resamples), x.size))
    stats = np.array([statistic(x[row]) for row in idx])
    a = (1.0 - confidence) / 2.0
    return float(np.quantile(stats, a)), float(np.quantile(stats, 1.0 - a))
