"""The soak benchmark's short form (issue 14, "Invariants"): 100 create/step cycles through
`coop_aerial_env.soak` - 50 envs closed, 50 dropped without close() and garbage-collected - over
two_bar, three_triangle and the random family with both grasp models. Memory growth and live
PyBullet clients must stay bounded. (Before the env's finaliser and the removal of the
lru_cache'd spaces, every dropped env kept its PyBullet server: ~30 MB and one client each.)
The full run is `python -m coop_aerial_env.soak` (docs/soak.md)."""

from __future__ import annotations

import pytest

from coop_aerial_env import soak

CYCLES = 50          # of each kind
STEPS = 5            # per cycle
RSS_BOUND_MB = 40.0  # growth after the first 10 cycles (measured: 0-1 MB; one leaked env is ~30 MB)


def _check(phase, clients_before: int) -> None:
    first = next(s for s in phase.samples if s.index >= 10)
    last = phase.samples[-1]
    growth = last.rss_mb - first.rss_mb
    assert growth < RSS_BOUND_MB, (
        f"{phase.name}: RSS grew {growth:.1f} MB from cycle {first.index} to {last.index} "
        f"({[round(s.rss_mb) for s in phase.samples]})")
    peak = max(s.clients for s in phase.samples)
    assert last.clients <= clients_before and peak <= clients_before + 1, (
        f"{phase.name}: live PyBullet clients {[s.clients for s in phase.samples]} (before: {clients_before})")


@pytest.mark.slow
def test_soak_closed_and_dropped_envs_are_freed():
    before = soak.live_clients()
    closed = soak.run_cycles(CYCLES, close=True, steps=STEPS, samples=5)
    _check(closed, before)
    dropped = soak.run_cycles(CYCLES, close=False, steps=STEPS, samples=5, seed=1)
    _check(dropped, before)
    assert closed.samples[-1].index == dropped.samples[-1].index == CYCLES
    assert closed.episodes >= CYCLES and dropped.episodes >= CYCLES


def test_long_phase_and_table():
    phase = soak.run_long(300, samples=3)
    assert [s.index for s in phase.samples] == [0, 100, 200, 300]
    assert phase.samples[-1].clients == phase.samples[0].clients
    summary = phase.summary()
    assert summary["count"] == 300 and summary["unit"] == "step"
    assert "long" in soak._table([phase])
