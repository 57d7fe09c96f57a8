"""Fidelity of the consensus term of the paper's rho law (eqs. 16-17 corrected, `RhoGradient`).

J = a_e/2 |e|^2 + a_r/2 (|rho^i_j| - |rho^j_i|)^2 (eq. 16, with rho^j_i the estimate robot j sends),
so the step along -dJ/drho moves |rho^i_j| toward |rho^j_i|:

    rho^i_j <- rho^i_j - alpha a_r (|rho^i_j| - |rho^j_i|) rho^i_j / |rho^i_j|.

With no rotation (omega = 0, equal velocities) the residual term vanishes (its gradient is
a_e S(omega)^T e), so only the consensus acts: the estimate keeps its direction and the norm gap to
what the other robot sends shrinks by the factor (1 - alpha a_r) per step (two followers pulling
on each other: (1 - 2 alpha a_r) for their mutual gap). Agents that start inconsistent must become
consistent; the flipped sign (the ascent of J) makes every test here fail.

a_r is 0 for the leader in every team, N = 2 included: the paper sets it so for its three-robot
scenario only (Section 5.2) - a deviation listed in docs/fidelity.md, pinned by the last test.
"""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.estimation.rho import RhoGradient

DT = 1.0 / 120.0  # s, the env's default control period
GAIN, A_R = 20.0, 0.1  # RhoGradient's defaults: alpha = GAIN * DT, a_r in 1/s^2


def _still(n):
    """One control step's inputs of a team that does not move: v, omega (3,), v_others (N, 3)."""
    return np.zeros(3), np.zeros(3), np.zeros((n, 3))


def _step(est, rho_others):
    v, w, v_others = _still(est.n_agents)
    est.update(v, w, v_others, None, np.zeros(est.n_agents), DT, rho_others=rho_others)


def test_follower_norm_converges_to_what_the_leader_sends_at_the_rate_of_eq17():
    n = 2
    u = np.array([0.6, -0.8, 0.0])
    leader_rho = np.array([[0.0, 0.0, 0.0], [0.0, 0.8, 0.0]])        # rho^0_1, |.| = 0.8 m
    follower = RhoGradient(n, 1, gate="none", rho0=np.array([1.2 * u, np.zeros(3)]))
    rho_others = np.array([leader_rho[1], [np.nan] * 3])           # row j = rho^j_1 (row 1 own: not used)
    alpha = GAIN * DT
    gaps = []
    for _ in range(240):
        _step(follower, rho_others)
        r = follower.estimate[0]
        gaps.append(np.linalg.norm(r) - 0.8)
        np.testing.assert_allclose(r / np.linalg.norm(r), u, atol=1e-12)  # direction kept
    gaps = np.array(gaps)
    assert follower.steps == 240
    # the gap shrinks geometrically, by (1 - alpha a_r) per step, toward consistency
    np.testing.assert_allclose(gaps, 0.4 * (1.0 - alpha * A_R) ** np.arange(1, 241), rtol=1e-9, atol=1e-12)
    assert gaps[-1] < 0.01


def test_two_followers_agree_on_their_mutual_distance():
    """N = 3: followers 1 and 2 start at |rho^1_2| = 0.6 m and |rho^2_1| = 1.0 m; each pulls toward
    the other's (their mean, 0.8 m, is kept), and the leader (a_r = 0) does not move."""
    n = 3
    d12 = np.array([0.0, 1.0, 0.0])
    f1 = RhoGradient(n, 1, gate="none", rho0=np.array([[-0.5, 0.0, 0.0], [0.0, 0.0, 0.0], 0.6 * d12]))
    f2 = RhoGradient(n, 2, gate="none", rho0=np.array([[0.3, 0.3, 0.0], -1.0 * d12, [0.0, 0.0, 0.0]]))
    lead = RhoGradient(n, 0, gate="none", rho0=np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.3, -0.3, 0.0]]))
    start = lead.estimate.copy()
    gap0 = abs(0.6 - 1.0)
    alpha = GAIN * DT
    prev = gap0
    for k in range(1, 181):
        e0, e1, e2 = lead.estimate, f1.estimate, f2.estimate  # the step's messages (one step old)
        _step(lead, np.array([[np.nan] * 3, e1[0], e2[0]]))
        _step(f1, np.array([e0[1], [np.nan] * 3, e2[1]]))
        _step(f2, np.array([e0[2], e1[2], [np.nan] * 3]))
        n12, n21 = np.linalg.norm(f1.estimate[2]), np.linalg.norm(f2.estimate[1])
        gap = abs(n12 - n21)
        assert gap < prev  # monotonically more consistent
        prev = gap
        assert n12 + n21 == pytest.approx(1.6, abs=1e-9)  # symmetric pull: the mean stays
    np.testing.assert_allclose(prev, gap0 * (1.0 - 2.0 * alpha * A_R) ** 180, rtol=1e-9)
    assert prev < 1e-3
    np.testing.assert_array_equal(lead.estimate, start)


def test_consensus_reads_the_other_robots_estimate_not_its_own():
    """The seed's eq. 17 compares |rho^i_j| with itself (a term that is always 0): with the other
    robot's estimate equal to its own the step is 0, with a different one it is not."""
    n = 2
    rho0 = np.array([[0.0, 0.9, 0.0], [0.0, 0.0, 0.0]])
    same = RhoGradient(n, 1, gate="none", rho0=rho0)
    _step(same, np.array([rho0[0], [np.nan] * 3]))
    np.testing.assert_array_equal(same.estimate, rho0)
    other = RhoGradient(n, 1, gate="none", rho0=rho0)
    _step(other, np.array([[0.0, -0.8, 0.0], [np.nan] * 3]))   # |rho^0_1| = 0.8 m, another direction
    assert np.linalg.norm(other.estimate[0]) == pytest.approx(0.9 - GAIN * DT * A_R * 0.1, rel=1e-12)
    # a message not received (NaN) gives no consensus step
    lost = RhoGradient(n, 1, gate="none", rho0=rho0)
    _step(lost, np.array([[np.nan] * 3, [np.nan] * 3]))
    np.testing.assert_array_equal(lost.estimate, rho0)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_leader_consensus_weight_is_zero_for_every_team_size(n):
    """The deviation for N = 2 (docs/fidelity.md): the leader never takes a consensus step."""
    ests = [RhoGradient(n, i) for i in range(n)]
    assert ests[0].a_r == 0.0 and all(e.a_r == A_R for e in ests[1:])
