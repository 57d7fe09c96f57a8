"""The persistent-excitation monitor of eq. 18 (`PEMonitor`) and the sliding-window sums it keeps.

P = sum over the last `window` s of dt (S(omega)^T S(omega) - B), rad^2/s, in the own end-effector
frame Sigma_{e,i} (omega rad/s; B the rate noise's expected contribution, `rate_noise.py`).
`_WindowSum` is also the window of `RhoLSQ(mode="window")`.
"""

from __future__ import annotations

import collections

import numpy as np

from coop_aerial_env.estimation.rho.linalg3 import _sts, eigvalsh3
from coop_aerial_env.estimation.rho.rate_noise import _as_cov, _BiasCache, rate_noise_bias

_RESUM_EVERY = 4096  # pushes between exact re-summations of a sliding window (float drift)


class _WindowSum:
    """Running sums of per-sample terms over the last `window` seconds (sliding window).

    `push(terms, dt)` adds a tuple of arrays (summed in place into `sums`, one per term) held for
    dt s and drops the oldest samples while the span exceeds the window (the newest always stays);
    every _RESUM_EVERY pushes the sums (and the span) are re-added exactly, against float drift.
    Shared by `PEMonitor` and `RhoLSQ(mode="window")`.
    """

    def __init__(self, window: float, zeros: tuple) -> None:
        self.window = float(window)
        self._zeros = tuple(np.array(z, dtype=float) for z in zeros)
        self.reset()

    def reset(self) -> None:
        self._buf: collections.deque = collections.deque()
        self.sums = [z.copy() for z in self._zeros]
        self.span = 0.0
        self._pushes = 0

    def push(self, terms: tuple, dt: float) -> None:
        self._buf.append((terms, dt))
        for acc, t in zip(self.sums, terms):
            acc += t
        self.span += dt
        while self.span > self.window * (1.0 + 1e-9) and len(self._buf) > 1:
            old, old_dt = self._buf.popleft()
            for acc, t in zip(self.sums, old):
                acc -= t
            self.span -= old_dt
        self._pushes += 1
        if self._pushes % _RESUM_EVERY == 0:
            self.sums = [np.sum([t[k] for t, _ in self._buf], axis=0) for k in range(len(self.sums))]
            self.span = float(sum(d for _, d in self._buf))


class PEMonitor:
    """Persistent-excitation monitor of eq. 18: the windowed sum of S(omega)^T S(omega).

    Holds P = sum_{k in window} dt_k [S(omega_k)^T S(omega_k) - B_k] (rad^2/s) over the last
    `window` seconds, with B_k = tr(Sigma_k) I - Sigma_k the expected contribution of the rate
    noise (Sigma_k = the omega noise covariance, 0 if unknown), so that noise alone does not pass
    for excitation.

    Args:
        window: s, length of the sliding window (eq. 18's T), > 0.
        threshold: rad^2/s, lambda_min(P) >= threshold counts as excited. The default 0.02 is
            ~5 % of what the paper's +-30 deg, 0.2 Hz yaw swing puts on its excited axes in 5 s
            (~0.5 rad^2/s each); under the paper's noise P fluctuates by several 0.01 rad^2/s,
            so raise it there.
        omega_cov: default angular-rate noise covariance (variance, (3,) or (3, 3), rad^2/s^2),
            used when `update` gets none.

    `update(omega, dt, omega_cov=None) -> bool` (excited now). Read-outs: `matrix` (3, 3),
    `eigenvalues` (3,) ascending, `lambda_min`, `lambda_max`, `excited` (lambda_min >= threshold
    in the current window), `partially_excited` (lambda_max >= threshold), `estimate`
    (= lambda_min), `valid` (= `reached`: excited at least once since reset; latched, because
    the information gathered stays in the estimators' memory).
    """

    def __init__(self, window: float = 5.0, threshold: float = 0.02, omega_cov=None) -> None:
        if not window > 0.0:
            raise ValueError(f"window must be > 0 s, got {window!r}")
        if not threshold > 0.0:
            raise ValueError(f"threshold must be > 0 rad^2/s, got {threshold!r}")
        self.window = float(window)
        self.threshold = float(threshold)
        self._bias = None if omega_cov is None else rate_noise_bias(_as_cov(omega_cov, "omega_cov"))
        self._cache = _BiasCache()
        self._win = _WindowSum(self.window, (np.zeros((3, 3)),))
        self.reset()

    def reset(self) -> None:
        """Empty the window and clear the latch."""
        self._win.reset()
        self._eig = (0.0, 0.0, 0.0)
        self._reached = False
        self._last_term = None

    def update(self, omega: np.ndarray, dt: float, omega_cov=None) -> bool:
        """Push one angular-rate sample omega (3,) rad/s held for dt s; returns `excited`."""
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        M = _sts(np.asarray(omega, dtype=float))
        bias = self._bias if omega_cov is None else self._cache(omega_cov)
        if bias is not None:
            M = M - bias
        return self.push(M * dt, dt)

    def _push_once(self, M_dt: np.ndarray, dt: float) -> None:
        """`push`, unless this very array was the last one pushed: the rho methods' `_step`
        path, so that one monitor shared by several methods of an agent (the pipeline shares
        those that would see the same samples, `_Step.pe_term` being one array per step) takes
        each sample once."""
        if M_dt is self._last_term:
            return
        self._last_term = M_dt
        self.push(M_dt, dt)

    def push(self, M_dt: np.ndarray, dt: float) -> bool:
        """Push an already formed dt * (S^T S - B) (3, 3); used by estimators that build it."""
        self._win.push((M_dt,), dt)
        self._eig = eigvalsh3(self._win.sums[0])
        if self._eig[0] >= self.threshold:
            self._reached = True
        return self._eig[0] >= self.threshold

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) windowed sum of dt (S^T S - B), rad^2/s, in Sigma_{e,i}."""
        return self._win.sums[0].copy()

    @property
    def eigenvalues(self) -> np.ndarray:
        """(3,) eigenvalues of `matrix`, ascending, rad^2/s."""
        return np.array(self._eig)

    @property
    def lambda_min(self) -> float:
        return self._eig[0]

    @property
    def lambda_max(self) -> float:
        return self._eig[2]

    @property
    def excited(self) -> bool:
        """Eq. 18 holds in the current window: lambda_min >= threshold."""
        return self._eig[0] >= self.threshold

    @property
    def partially_excited(self) -> bool:
        """At least one direction excited in the current window: lambda_max >= threshold."""
        return self._eig[2] >= self.threshold

    @property
    def reached(self) -> bool:
        """Eq. 18 held at some step since reset (latched)."""
        return self._reached

    @property
    def estimate(self) -> float:
        return self._eig[0]

    @property
    def valid(self) -> bool:
        return self._reached
