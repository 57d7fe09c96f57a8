"""Small helpers of the batch axis (issue 16) shared by the batched controller's modules:
the `batch` argument's check, the row mask of a partial reset (the cross product over the last
axis: `sim.rotations.cross3`), and `load_team`: one team's rows of a batched object set from a
one-team object of the same class (a new draw of the randomised family, `wrappers/family_teams.py`)."""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["check_batch", "row_mask", "load_team"]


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



def load_team(dst, k: int, src, n_teams: int, n_agents: int, packages=("coop_aerial_env", "baselines")) -> None:
    """Set team k of `dst`, a batched object of K = n_teams teams of N = n_agents agents (row
    b = k N + i), to what `src` - the same class built for one team - holds: its constants (a
    team's layout and the arrays derived from it) and its state as built. Reset the team after it:
    a load does not restart what is counted from the batch's own history (ring buffers, caches).

    The two objects are walked together, attribute by attribute (objects of `packages`, dicts on
    their common keys, lists and tuples). An array whose shapes differ on one axis only, where it
    has N entries in `src` and K N in `dst` (per row) or 1 and K (per team), has team k's entries
    set along that axis; the batch size decides, so a constant (the same shape in both) is never
    taken for a row, and with K > 1 a per-row array always differs in shape. Only inexact (float,
    complex) arrays are loaded: an integer or bool array is an index (`arange(B)`, a row's team), a
    mask or a counter, which the position decides or the reset restarts. Everything else is shared
    by the batch's teams and left as it is: arrays of one shape (constants, shared caches), arrays
    differing in another way (time-major buffers grown by the steps), numbers and strings.
    So a per-team value must be stored per row or per team to be loaded: `BatchBaselinePolicy`
    and `BatchEstimationPipeline` built with per-team `grasp_points` (K, N, 3) are
    (`tests/test_vector_wrappers_family.py` checks the loaded teams against one-team objects)."""
    if not 0 <= k < n_teams:
        raise ValueError(f"k must be a team in [0, {n_teams}), got {k!r}")
    if type(src) is not type(dst):
        raise TypeError(f"load_team needs two objects of one class, got {type(src).__name__} and {type(dst).__name__}")
    _load(dst, src, int(k), int(n_teams), int(n_agents), tuple(packages), set())


def _walkable(obj, packages) -> bool:
    return hasattr(obj, "__dict__") and type(obj).__module__.split(".")[0] in packages


def _load_array(d: np.ndarray, s: np.ndarray, k: int, kk: int, n: int):
    """The array to store (d itself when set in place, or left shared)."""
    if d.ndim != s.ndim or not np.issubdtype(d.dtype, np.inexact):
        return d
    axes = [a for a in range(d.ndim) if d.shape[a] != s.shape[a]]
    if len(axes) != 1:
        return d
    a = axes[0]
    if (s.shape[a], d.shape[a]) == (n, kk * n):
        sel = slice(k * n, (k + 1) * n)
    elif (s.shape[a], d.shape[a]) == (1, kk):
        sel = slice(k, k + 1)
    else:
        return d
    out = d if d.flags.writeable else d.copy()
    out[(slice(None),) * a + (sel,)] = s
    return out


def _load(dst, src, k, kk, n, packages, seen) -> None:
    if id(dst) in seen:
        return
    seen.add(id(dst))
    if isinstance(dst, dict):
        items = [(key, dst[key], src[key]) for key in dst if key in src]
    elif isinstance(dst, (list, tuple)):
        items = list(zip(range(len(dst)), dst, src)) if len(dst) == len(src) else []
    else:
        items = [(name, val, getattr(src, name, None)) for name, val in vars(dst).items()]
    for key, d, s in items:
        if d is None or s is None:
            continue
        if isinstance(d, np.ndarray) and isinstance(s, np.ndarray):
            new = _load_array(d, s, k, kk, n)
            if new is not d:
                if isinstance(dst, tuple):
                    raise ValueError(f"{type(dst).__name__} item {key}: a read-only per-row array in a tuple cannot be loaded")
                if isinstance(dst, (dict, list)):
                    dst[key] = new
                else:
                    object.__setattr__(dst, key, new)  # frozen dataclasses too
        elif isinstance(d, (dict, list, tuple)) and type(d) is type(s):
            _load(d, s, k, kk, n, packages, seen)
        elif _walkable(d, packages) and type(d) is type(s):
            _load(d, s, k, kk, n, packages, seen)
