"""Small helpers of the batch axis (issue 16) shared by the batched controller's modules:
the `batch` argument's check and the row mask of a partial reset (the cross product over the last
axis: `sim.rotations.cross3`)."""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["check_batch", "row_mask"]


def check_batch(batch) -> int | None:
    """`batch` as None or an int >= 1, or a ValueError quoting it."""
    if batch is None:
        return None
    if isinstance(batch, bool) or not isinstance(batch, numbers.Integral) or batch < 1:
        raise ValueError(f"batch must be None or an integer >= 1, currently {batch!r}")
    return int(batch)


def row_mask(rows, n: int, name: str = "rows") -> np.ndarray:
    """A partial reset's `rows` argument as a (n,) bool mask (None: every row), or a ValueError
    naming it: a mask of another shape or dtype (an index list is not a mask) is refused."""
    if rows is None:
        return np.ones(n, dtype=bool)
    mask = np.asarray(rows)
    if mask.shape != (n,) or mask.dtype != bool:
        raise ValueError(f"{name} must be None or a ({n},) bool mask, currently {mask.dtype} of shape {mask.shape}")
    return mask

