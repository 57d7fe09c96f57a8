"""The appended-slice layout shared by the estimate and the ground-truth wrappers.

Both append, per agent i, with M = the base's padded team size (N for the transport env, the
family's n_max for `scenario="random"`), others j != i in index order (the env's `others` order):

| slice | size | content | frame / unit |
|---|---|---|---|
| `<p>_mass` | 1 | payload mass m_o | kg |
| `<p>_com` | 2 | COM offset (o_x, o_y) from the geometric centroid | payload frame; m |
| `<p>_share` | 1 | own force share c_i = f_iz / sum_j f_jz | - |
| `<p>_centroid` | 3 | r_g, the grasp points' centroid from own gripper | own gripper frame; m |
| `<p>_rho` | 3 (M - 1) | rho^i_j for each other agent j, zeros for padded slots | own gripper frame; m |
| `<p>_heading` | M - 1 | relative heading psi^i_j, zeros for padded slots | rad |
| `<p>_valid` | 5 | flags (1.0 / 0.0): mass, com, share, rho (and centroid), heading | - |

`<p>` is `est` (estimates wrapper) or `true` (privileged wrapper, whose flags are always 1). A
quantity not (yet) valid has its flag 0 and reads as the estimator's current value, or 0 where the
estimator has none (NaN and infinities become 0: never NaN), so that networks can read it; read the
flag, not the value, to know whether it holds. Same layout in both, so that a student can replace
its teacher's `true_*` by `est_*`.
"""

from __future__ import annotations

import numpy as np

VALID_KEYS = ("mass", "com", "shares", "rho", "heading")


def layout(prefix: str, m: int) -> list[tuple[str, int]]:
    return [(f"{prefix}_mass", 1), (f"{prefix}_com", 2), (f"{prefix}_share", 1), (f"{prefix}_centroid", 3),
            (f"{prefix}_rho", 3 * (m - 1)), (f"{prefix}_heading", m - 1), (f"{prefix}_valid", len(VALID_KEYS))]


def pack(i: int, m: int, mass, com, share, centroid, rho, heading, valid: dict) -> np.ndarray:
    """The appended vector of agent i (see the table). rho (N, 3), heading (N,) over the whole team
    (row i, the agent itself, is dropped); valid: quantity -> bool for VALID_KEYS."""
    rho = np.asarray(rho, dtype=float)
    heading = np.asarray(heading, dtype=float)
    n = len(rho)
    others = [j for j in range(n) if j != i]
    rho_pad = np.zeros((m - 1, 3))
    rho_pad[:n - 1] = rho[others]
    head_pad = np.zeros(m - 1)
    head_pad[:n - 1] = heading[others]
    flags = np.array([bool(valid.get(k, False)) for k in VALID_KEYS], dtype=float)
    vals = [np.atleast_1d(np.asarray(mass, dtype=float)), np.asarray(com, dtype=float).reshape(2),
            np.atleast_1d(np.asarray(share, dtype=float)), np.asarray(centroid, dtype=float).reshape(3),
            rho_pad.ravel(), head_pad]
    out = np.concatenate(vals)
    return np.concatenate([np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0), flags])


def zeros(m: int) -> np.ndarray:
    return np.zeros(sum(size for _, size in layout("x", m)))


def pack_batch(mass, com, shares, centroid, rho, heading, valid: dict, m: int | None = None) -> np.ndarray:
    """`pack` for K teams of N agents at once: mass (K, N), com (K, N, 2), shares (K, N, N) (agent
    i's own share is [k, i, i]), centroid (K, N, 3), rho (K, N, N, 3), heading (K, N, N), valid
    {quantity: (K, N) bool} -> (K, N, size) (M = m slots, default N; padded slots zero)."""
    rho = np.asarray(rho, dtype=float)
    k, n = rho.shape[:2]
    m = n if m is None else int(m)
    others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.intp).reshape(n, n - 1)
    ii = np.arange(n)
    rho_pad = np.zeros((k, n, m - 1, 3))
    rho_pad[:, :, :n - 1] = rho[:, ii[:, None], others]
    head_pad = np.zeros((k, n, m - 1))
    head_pad[:, :, :n - 1] = np.asarray(heading, dtype=float)[:, ii[:, None], others]
    vals = np.concatenate([np.asarray(mass, dtype=float).reshape(k, n, 1), np.asarray(com, dtype=float).reshape(k, n, 2),
                           np.asarray(shares, dtype=float)[:, ii, ii].reshape(k, n, 1),
                           np.asarray(centroid, dtype=float).reshape(k, n, 3), rho_pad.reshape(k, n, -1), head_pad],
                          axis=-1)
    flags = np.stack([np.asarray(valid.get(q, np.zeros((k, n), bool)), dtype=bool) for q in VALID_KEYS],
                     axis=-1).astype(float)
    return np.concatenate([np.nan_to_num(vals, nan=0.0, posinf=0.0, neginf=0.0), flags], axis=-1)


def repad_index(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """The gather that moves an appended vector packed for N = n slots into the layout of M = m >= n
    slots (what `pack(i, m, ...)` of the same team gives): (src, dst) with `out[dst] = vec[src]`, the
    padded rho and heading slots zero."""
    if not 1 <= n <= m:
        raise ValueError(f"slots must satisfy 1 <= n <= m, got n={n!r}, m={m!r}")
    src, dst, a, b = [], [], 0, 0
    for (_, size_n), (_, size_m) in zip(layout("x", n), layout("x", m)):
        src.append(np.arange(a, a + size_n))       # rho and heading: the present others first, as pack pads
        dst.append(np.arange(b, b + size_n))
        a, b = a + size_n, b + size_m
    return np.concatenate(src), np.concatenate(dst)
