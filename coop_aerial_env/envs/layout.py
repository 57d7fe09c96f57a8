"""Named slices of the per-agent observation vectors (the tables in `envs/transport.py` and
`envs/random_family.py`)."""

from __future__ import annotations


def slice_layout(sizes) -> dict[str, slice]:
    """Consecutive named slices of a flat vector from (name, size) pairs."""
    out, k = {}, 0
    for name, size in sizes:
        out[name] = slice(k, k + size)
        k += size
    return out


def transport_slices(n: int) -> dict[str, slice]:
    """The transport env's observation slices for N = n agents."""
    return slice_layout([("q", 8), ("qdot", 8), ("tau_applied", 8), ("others", 8 * (n - 1)),
                         ("payload_desired", 12), ("phase", 3)])


def family_slices(m: int) -> dict[str, slice]:
    """The randomised family's per-agent observation slices for M = m slots."""
    return slice_layout([("q", 8), ("qdot", 8), ("tau_applied", 8), ("others", 8 * (m - 1)),
                         ("payload_desired", 12), ("phase", 3), ("others_mask", m - 1), ("grasp_layout", 3 * m)])
