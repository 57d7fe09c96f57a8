"""The persistent-excitation monitor of eq. 18 (`PEMonitor`) and the sliding-window sums it keeps.

P = sum over the last `window` s of dt (S(omega)^T S(omega) - B), rad^2/s, in the own end-effector
frame Sigma_{e,i} (omega rad/s; B the rate noise's expected contribution, `rate_noise.py`).
`_WindowSum` is also the window of `RhoLSQ(mode="window")`. Both carry a leading batch axis of B
rows (`batching.py`); a row's window restarts on its own (`reset(rows)`).
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.batching import _Batched
from coop_aerial_env.estimation.rho.linalg3 import _sts, eigvalsh3
from coop_aerial_env.estimation.rho.rate_noise import _as_cov, _cov_rows, rate_noise_bias

_RESUM_EVERY = 4096  # pushes between exact re-summations of a sliding window (float drift)


class _WindowSum:
    """Running sums of per-sample terms over the last `window` seconds, B rows (sliding window).

    `push(terms, dt)` adds a tuple of (B, ...) arrays (summed in place into `sums`, one per term)
    held for dt s (one dt for every row) and drops, row by row, the oldest samples while the
    row's span exceeds the window (the newest always stays); every _RESUM_EVERY pushes of a row
    its sums (and span) are re-added exactly, oldest first, against float drift.

    The samples live in one ring buffer per term, (capacity, B, ...), grown on demand; row b's
    window is the last `count[b]` samples, so rows reset at different times hold windows of
    different lengths. Per-row state: sums, span (B,) s, count (B,), and the push at which the
    row's window restarted.
    """

    def __init__(self, window: float, shapes: tuple, batch: int) -> None:
        self.window = float(window)
        self._limit = self.window * (1.0 + 1e-9)
        self._shapes = tuple(tuple(s) for s in shapes)
        self._B = int(batch)
        self._cap = 0
        self._bufs = [np.empty((0, self._B) + s) for s in self._shapes]
        self._dts = np.empty(0)
        self._n = 0  # pushes into the ring since it was created or fully reset
        self._all = np.arange(self._B)
        self.reset()

    def reset(self, rows: np.ndarray | None = None) -> None:
        """Empty the windows of the rows (None: all)."""
        if rows is None:
            self.sums = [np.zeros((self._B,) + s) for s in self._shapes]
            self.span = np.zeros(self._B)
            self.count = np.zeros(self._B, dtype=np.intp)
            self._n = 0
            self._start = np.zeros(self._B, dtype=np.int64)
        else:
            for acc in self.sums:
                acc[rows] = 0.0
            self.span[rows] = 0.0
            self.count[rows] = 0
            self._start[rows] = self._n
        self._bound = int(self.count.max())  # an upper bound of count.max()
        self._next_resum()

    def _next_resum(self) -> None:
        """The next push (global index) at which some row is due for its exact re-summation."""
        k = (self._n - self._start) // _RESUM_EVERY + 1
        self._due = int((self._start + k * _RESUM_EVERY).min())

    def _grow(self, need: int) -> None:
        cap = max(need + need // 4, 16)  # grows during the first window only
        keep = min(self._n, self._cap)
        g = np.arange(self._n - keep, self._n)
        old, new = g % max(self._cap, 1), g % cap
        bufs = []
        for buf, s in zip(self._bufs, self._shapes):
            nb = np.empty((cap, self._B) + s)
            nb[new] = buf[old]
            bufs.append(nb)
        dts = np.empty(cap)
        dts[new] = self._dts[old]
        self._bufs, self._dts, self._cap = bufs, dts, cap

    def push(self, terms: tuple, dt: float) -> None:
        if self._bound + 1 > self._cap:
            self._bound = int(self.count.max())
            if self._bound + 1 > self._cap:
                self._grow(self._bound + 1)
        cap = self._cap
        slot = self._n % cap
        for buf, t in zip(self._bufs, terms):
            buf[slot] = t
        self._dts[slot] = dt
        self._n += 1
        self._bound += 1
        for acc, t in zip(self.sums, terms):
            acc += t
        span, count = self.span, self.count
        span += dt
        count += 1
        drop = (span > self._limit) & (count > 1)
        while drop.any():
            pos = (self._n - count) % cap  # each row's oldest sample
            for acc, buf in zip(self.sums, self._bufs):
                np.subtract(acc, buf[pos, self._all], out=acc, where=drop.reshape((-1,) + (1,) * (acc.ndim - 1)))
            np.subtract(span, self._dts[pos], out=span, where=drop)
            count -= drop
            drop = (span > self._limit) & (count > 1)
        if self._n >= self._due:
            self._resum((self._n - self._start) % _RESUM_EVERY == 0)
            self._next_resum()

    def _resum(self, due: np.ndarray) -> None:
        """Re-add the windows of the rows `due` exactly, oldest sample first."""
        L = int(self.count[due].max())
        idx = np.arange(self._n - L, self._n) % self._cap
        sums = [np.zeros_like(acc) for acc in self.sums]
        span = np.zeros(self._B)
        for k in range(L):  # a loop over the window's samples (every _RESUM_EVERY pushes)
            inside = k >= L - self.count
            for acc, buf in zip(sums, self._bufs):
                np.add(acc, buf[idx[k]], out=acc, where=inside.reshape((-1,) + (1,) * (acc.ndim - 1)))
            span = np.where(inside, span + self._dts[idx[k]], span)
        for acc, new in zip(self.sums, sums):
            acc[due] = new[due]
        self.span[due] = span[due]


class PEMonitor(_Batched):
    """Persistent-excitation monitor of eq. 18: the windowed sum of S(omega)^T S(omega).

    Holds P = sum_{k in window} dt_k [S(omega_k)^T S(omega_k) - B_k] (rad^2/s) over the last
    `window` seconds, with B_k = tr(Sigma_k) I - Sigma_k the expected contribution of the rate
    noise (Sigma_k = the omega noise covariance, 0 if unknown), so that noise alone does not pass
    for excitation. omega in the own end-effector frame Sigma_{e,i}, rad/s.

    Args:
        window: s, length of the sliding window (eq. 18's T), > 0.
        threshold: rad^2/s, lambda_min(P) >= threshold counts as excited. The default 0.02 is
            ~5 % of what the paper's +-30 deg, 0.2 Hz yaw swing puts on its excited axes in 5 s
            (~0.5 rad^2/s each); under the paper's noise P fluctuates by several 0.01 rad^2/s,
            so raise it there.
        omega_cov: default angular-rate noise covariance (variance, (3,) or (3, 3), rad^2/s^2,
            the same for every row), used when `update` gets none.
        batch: None (one monitor, unbatched API) or B (B monitors, rows; see `batching.py`).

    `update(omega, dt, omega_cov=None)` -> `excited` (omega (3,) or (B, 3) rad/s; omega_cov as
    the constructor's, or with batch a (B, 3, 3) stack). `push(M_dt, dt)` takes an already formed
    dt (S^T S - B), (3, 3) or (B, 3, 3). Read-outs (with batch: a leading B axis): `matrix`
    (3, 3), `eigenvalues` (3,) ascending, `lambda_min`, `lambda_max`, `excited` (lambda_min >=
    threshold in the current window), `partially_excited` (lambda_max >= threshold), `estimate`
    (= lambda_min), `valid` (= `reached`: excited at least once since the row's reset; latched,
    because the information gathered stays in the estimators' memory). `reset(rows=None)`.
    """

    def __init__(self, window: float = 5.0, threshold: float = 0.02, omega_cov=None,
                 batch: int | None = None) -> None:
        if not window > 0.0:
            raise ValueError(f"window must be > 0 s, got {window!r}")
        if not threshold > 0.0:
            raise ValueError(f"threshold must be > 0 rad^2/s, got {threshold!r}")
        self._init_batch(batch)
        self.window = float(window)
        self.threshold = float(threshold)
        self._bias = None if omega_cov is None else rate_noise_bias(_as_cov(omega_cov, "omega_cov"))
        self._win = _WindowSum(self.window, ((3, 3),), self._B)
        self._last_term = None
        self.reset()

    def _fresh_state(self) -> dict:
        return {"_eig": np.zeros((self._B, 3)), "_reached": np.zeros(self._B, dtype=bool)}

    def reset(self, rows=None) -> None:
        """Empty the window and clear the latch of the rows (None: every row)."""
        m = self._reset_state(rows)
        self._win.reset(m)
        self._last_term = None

    def update(self, omega, dt: float, omega_cov=None):
        """Push one angular-rate sample omega ((3,) or (B, 3), rad/s) held for dt s; returns
        `excited`."""
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        M = _sts(self._lead(omega, (3,), "omega"))
        bias = self._bias if omega_cov is None else rate_noise_bias(_cov_rows(omega_cov, self.batch))
        if bias is not None:
            M = M - bias
        self._push(M * dt, dt)
        return self.excited

    def _push_once(self, M_dt: np.ndarray, dt: float) -> None:
        """`_push`, unless this very array was the last one pushed: the rho methods' `_step`
        path, so that a monitor shared by several methods (which all get one `RhoStep.pe_term`
        array per step) takes each sample once."""
        if M_dt is self._last_term:
            return
        self._last_term = M_dt
        self._push(M_dt, dt)

    def push(self, M_dt: np.ndarray, dt: float):
        """Push an already formed dt * (S^T S - B) ((3, 3), or (B, 3, 3) with batch, rad^2/s);
        returns `excited`."""
        self._push(self._lead(M_dt, (3, 3), "M_dt"), dt)
        return self.excited

    def _push(self, M_dt: np.ndarray, dt: float) -> None:
        """`push` of a (B, 3, 3) array (unchecked)."""
        self._win.push((M_dt,), dt)
        self._eig = eigvalsh3(self._win.sums[0])
        self._reached = self._reached | (self._eig[:, 0] >= self.threshold)

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) windowed sum of dt (S^T S - B), rad^2/s, in Sigma_{e,i} ((B, 3, 3) with batch)."""
        return self._out(self._win.sums[0].copy())

    @property
    def eigenvalues(self) -> np.ndarray:
        """(3,) eigenvalues of `matrix`, ascending, rad^2/s ((B, 3) with batch)."""
        return self._out(self._eig.copy())

    @property
    def lambda_min(self):
        """rad^2/s, the smallest eigenvalue of `matrix` (float; (B,) with batch)."""
        return self._out(self._eig[:, 0].copy())

    @property
    def lambda_max(self):
        """rad^2/s, the largest eigenvalue of `matrix` (float; (B,) with batch)."""
        return self._out(self._eig[:, 2].copy())

    @property
    def excited(self):
        """Eq. 18 holds in the current window: lambda_min >= threshold (bool; (B,) with batch)."""
        return self._out(self._eig[:, 0] >= self.threshold)

    @property
    def partially_excited(self):
        """At least one direction excited in the current window: lambda_max >= threshold."""
        return self._out(self._eig[:, 2] >= self.threshold)

    @property
    def reached(self):
        """Eq. 18 held at some step since the row's reset (latched)."""
        return self._out(self._reached.copy())

    @property
    def estimate(self):
        return self.lambda_min

    @property
    def valid(self):
        return self.reached
