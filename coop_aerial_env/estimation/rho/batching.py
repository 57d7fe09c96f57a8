"""The leading batch axis of the rho methods, the PE monitor and the heading estimators.

Convention (`/work/notes/issue16_design.md`): a constructor takes `batch: int | None = None`.
`batch=None` is the single-agent API (inputs and outputs without a leading axis); it runs as
batch 1 - the state arrays always carry a leading axis of B rows and the unbatched methods add it
on the way in and strip it on the way out. `batch=B`: every input and output has the leading
axis B; row b is one agent (`agent_index` an int or a (B,) int array). `reset(rows=None)`:
None = every row, else a (B,) bool mask of the rows that restart.

`_Batched` is the mixin holding that bookkeeping: `_fresh_state()` (the per-row state of a
fresh start, a dict of (B, ...) arrays set as attributes) and `reset(rows)`.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.batching import row_mask


def _batch_size(batch) -> int:
    """B of a `batch` argument (None -> 1); ValueError unless None or an integer >= 1."""
    if batch is None:
        return 1
    if isinstance(batch, bool) or int(batch) != batch or batch < 1:
        raise ValueError(f"batch must be None or an integer >= 1, got {batch!r}")
    return int(batch)


def _agent_rows(agent_index, n_agents: int, batch) -> np.ndarray:
    """(B,) intp agent indices: an int (every row) or, with batch, a (B,) int array."""
    if batch is None:
        if isinstance(agent_index, (bool, np.bool_)) or np.ndim(agent_index) != 0 \
                or not 0 <= agent_index < n_agents or int(agent_index) != agent_index:
            raise ValueError(f"agent_index must be in [0, {n_agents}), got {agent_index!r}")
        return np.array([int(agent_index)], dtype=np.intp)
    idx = np.asarray(agent_index)
    if idx.ndim == 0:
        idx = np.full(batch, idx)
    if idx.shape != (batch,) or not np.issubdtype(idx.dtype, np.integer) \
            or np.any((idx < 0) | (idx >= n_agents)):
        raise ValueError(f"agent_index must be an int or ({batch},) ints in [0, {n_agents}), got {agent_index!r}")
    return idx.astype(np.intp)


def _per_row(x, shape: tuple, batch, name: str) -> np.ndarray:
    """A per-row parameter as a (B,) + shape float array (a copy): `shape`, or (B,) + shape with
    batch."""
    B = _batch_size(batch)
    a = np.array(x, dtype=float)
    if a.shape == shape:
        return np.repeat(a[None], B, axis=0)
    if batch is not None and a.shape == (B,) + shape:
        return a
    want = shape if batch is None else f"{shape} or {(B,) + shape}"
    raise ValueError(f"{name} must be shape {want}, currently {a.shape}")


def _shape_str(prefix: tuple, shape: tuple) -> str:
    return str(prefix + shape)


class _Batched:
    """Leading-axis bookkeeping (see the module docstring). Subclasses set `self.batch` and
    `self._B` (`_init_batch`) and define `_fresh_state()`."""

    batch: int | None
    _B: int

    def _init_batch(self, batch) -> None:
        self._B = _batch_size(batch)
        self.batch = None if batch is None else self._B
        self._prefix = () if batch is None else (self._B,)  # leading shape of the public inputs
        self._every = np.ones(self._B, dtype=bool)  # (B,) all True, read-only (never changed in place)
        self._every.setflags(write=False)

    def _fresh_state(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def _rows_mask(self, rows) -> np.ndarray | None:
        """None (every row) or a (B,) bool mask."""
        return None if rows is None else row_mask(rows, self._B)

    def _reset_state(self, rows) -> np.ndarray | None:
        """Set `_fresh_state()` on the rows (None: all); returns the mask (None: all)."""
        m = self._rows_mask(rows)
        fresh = self._fresh_state()
        if m is None:
            for k, v in fresh.items():
                setattr(self, k, v)
        else:
            for k, v in fresh.items():
                setattr(self, k, np.where(m.reshape((-1,) + (1,) * (v.ndim - 1)), v, getattr(self, k)))
        return m

    def _lead(self, x, shape: tuple, name: str) -> np.ndarray:
        """A public input checked against prefix + shape, returned with the leading axis."""
        x = np.asarray(x, dtype=float)
        if x.shape != self._prefix + shape:
            raise ValueError(f"{name} must be shape {self._prefix + shape}, currently {x.shape}")
        return x if self.batch is not None else x[None]

    def _out(self, x: np.ndarray):
        """An output (B, ...) as the API gives it: row 0 without batch (0-d: a Python scalar)."""
        if self.batch is not None:
            return x
        x = x[0]
        return x.item() if np.ndim(x) == 0 else x


def _sum_n(x: np.ndarray) -> np.ndarray:
    """Sum over the last, small axis (N agents or 3 components) in index order - an explicit chain
    of additions, so that a row's sum does not depend on the batch's shape (numpy's reductions may
    pick another order for another layout)."""
    out = x[..., 0].copy()
    for k in range(1, x.shape[-1]):
        out += x[..., k]
    return out
