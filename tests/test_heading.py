"""Relative heading from end-effector tilt (coop_aerial_env/estimation/heading.py).

Synthetic, physically exact data: a rigid flat payload whose attitude is R_P(t) = Rz(yaw(t))
Rx(tilt(t)); end-effector j is yawed by gamma_j in the payload frame (R_{e,j} = R_P Rz(gamma_j),
z axes parallel), and agent j reports it in its own odometry frame, yawed by offset_j from the
world (R_meas = Rz(offset_j) R_{e,j}). The true relative heading is psi^i_j = gamma_j - gamma_i.
"""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.estimation.heading import HeadingLSQ, HeadingPaper, tilt_direction
from coop_aerial_env.sim.rotations import euler_to_matrix, matrix_to_euler, rot_z, wrap_angle

DT = 1.0 / 48.0


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _attitudes(gammas, T=10.0, tilt0=0.05, tilt_amp=0.1, yaw_amp=np.deg2rad(30), offsets=None):
    """(K, N, 3, 3) measured end-effector attitudes (odometry frames) of a swinging payload."""
    gammas = np.asarray(gammas, dtype=float)
    n = gammas.size
    offsets = np.linspace(0.0, 2.5, n) if offsets is None else np.asarray(offsets)
    out = []
    for t in np.arange(int(round(T / DT))) * DT:
        RP = rot_z(0.4 + yaw_amp * np.sin(2 * np.pi * 0.2 * t)) @ _rot_x(
            tilt0 + tilt_amp * np.sin(2 * np.pi * 0.13 * t))
        out.append([rot_z(offsets[j]) @ RP @ rot_z(gammas[j]) for j in range(n)])
    return np.array(out)


def _tilts(Rs: np.ndarray) -> np.ndarray:
    return np.array([matrix_to_euler(R)[:2] for R in Rs])


def _run(est, Rs_all, i):
    for Rs in Rs_all:
        est.update(Rs[i], _tilts(Rs))
    return est


GAMMAS = {
    2: [0.0, np.deg2rad(160.0)],
    3: [0.3, -1.2, 2.9],
    4: [0.0, np.pi / 2, np.deg2rad(-170.0), 1.0],
}


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("cls", [HeadingPaper, HeadingLSQ])
def test_noise_free_within_0p1_deg(n, cls):
    gam = np.array(GAMMAS[n])
    Rs_all = _attitudes(gam, T=5.0)
    for i in range(n):
        est = _run(cls(n, i), Rs_all, i)
        err = wrap_angle(est.estimate - (gam - gam[i]))
        assert np.all(np.abs(np.rad2deg(err)) < 0.1), (cls.__name__, i, np.rad2deg(err))
        assert est.valid
        assert est.estimate[i] == 0.0
        # R_ij = Rz(psi^i_j) = R_ei^T R_ej (true, world-frame attitudes)
        for j in range(n):
            assert np.allclose(est.rotations[j], rot_z(gam[j] - gam[i]), atol=1e-5)


def test_tilt_direction_is_horizontal_gravity():
    rpy = np.array([0.2, -0.1, 1.3])
    R = euler_to_matrix(rpy)
    assert np.allclose(tilt_direction(rpy[0], rpy[1]), R[2, :2])
    assert tilt_direction(np.zeros(5), np.zeros(5)).shape == (5, 2)


def test_printed_eq12_is_wrong_near_180_deg_while_corrected_is_right():
    gam = np.array(GAMMAS[2])  # true psi^0_1 = 160 deg
    Rs_all = _attitudes(gam, T=5.0)
    printed = _run(HeadingPaper(2, 0, printed=True), Rs_all, 0)
    fixed = _run(HeadingPaper(2, 0), Rs_all, 0)
    err_printed = np.rad2deg(abs(wrap_angle(printed.estimate[1] - gam[1])))
    err_fixed = np.rad2deg(abs(wrap_angle(fixed.estimate[1] - gam[1])))
    assert err_fixed < 0.1
    assert err_printed > 10.0


def test_samples_below_tilt_floor_are_skipped_and_valid_only_after_enough():
    gam = np.array([0.0, 1.0])
    est = HeadingLSQ(2, 0, attitude_noise=0.01, k_tilt=3.0, min_samples=20)
    level = _attitudes(gam, T=1.0, tilt0=0.0, tilt_amp=0.0)  # no tilt: direction undefined
    _run(est, level, 0)
    assert est.counts[1] == 0 and not est.valid and est.estimate[1] == 0.0
    tilted = _attitudes(gam, T=19 * DT, tilt0=0.1, tilt_amp=0.0)
    _run(est, tilted, 0)
    assert est.counts[1] == 19 and not est.valid
    _run(est, tilted[:1], 0)
    assert est.valid and est.valid_pairs.all()
    assert abs(est.estimate[1] - 1.0) < 1e-9
    est.reset()
    assert not est.valid and est.counts.sum() == 0


def test_missing_tilt_rows_are_skipped():
    gam = np.array([0.0, 0.5, -0.5])
    est = HeadingLSQ(3, 0, min_samples=5)
    for Rs in _attitudes(gam, T=1.0):
        tl = _tilts(Rs)
        tl[2] = np.nan
        est.update(Rs[0], tl)
    assert est.valid_pairs[1] and not est.valid_pairs[2] and not est.valid
    assert abs(est.estimate[1] - 0.5) < 1e-6 and est.estimate[2] == 0.0


def test_under_paper_noise_lsq_beats_circular_mean():
    """Attitude noise 0.01 rad (the paper's), payload tilt ~0.05 rad, true psi = 160 deg."""
    psi = np.deg2rad(160.0)
    errs = {"paper": [], "lsq": []}
    for seed in range(8):
        rng = np.random.default_rng(seed)
        hp, hl = HeadingPaper(2, 0), HeadingLSQ(2, 0)
        for _ in range(1000):
            tilt = rng.normal(size=2) * 0.05
            Ri = euler_to_matrix(np.array([tilt[0], tilt[1], rng.uniform(-3, 3)]))
            ei = matrix_to_euler(Ri) + rng.normal(size=3) * 0.01
            ej = matrix_to_euler(Ri @ rot_z(psi)) + rng.normal(size=3) * 0.01
            tl = np.array([ei[:2], ej[:2]])
            R_meas = euler_to_matrix(ei)
            hp.update(R_meas, tl)
            hl.update(R_meas, tl)
        for key, h in (("paper", hp), ("lsq", hl)):
            assert np.all(np.isfinite(h.estimate))
            errs[key].append(np.rad2deg(wrap_angle(h.estimate[1] - psi)))
    rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errs.items()}
    assert rms["lsq"] < 1.0 and rms["paper"] < 1.5, rms
    assert rms["lsq"] < rms["paper"], rms


def test_bad_inputs_raise_value_error():
    with pytest.raises(ValueError, match="n_agents"):
        HeadingLSQ(1)
    with pytest.raises(ValueError, match="agent_index"):
        HeadingLSQ(2, 2)
    with pytest.raises(ValueError, match="forgetting"):
        HeadingPaper(2, 0, forgetting=0.0)
    est = HeadingLSQ(3, 0)
    with pytest.raises(ValueError, match="tilts"):
        est.update(np.eye(3), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="R_e"):
        est.update(np.eye(2), np.zeros((3, 2)))
