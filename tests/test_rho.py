"""Relative grasp vectors rho^i_j from twists (coop_aerial_env/estimation/rho.py).

Synthetic, physically exact data: a rigid payload with grasp points l_j (payload frame, at
different heights so that rho_z matters) swings about the leader's grasp point with
R_P(t) = Rz(yaw(t)) Rx(tilt(t)) (yaw swing as eq. 38, plus an optional horizontal-axis swing),
optionally drifting. End-effector j: R_{e,j} = R_P Rz(gamma_j). Exact end-effector twists in
Sigma_{e,j}; true rho^i_j = Rz(gamma_i)^T (l_j - l_i), psi^i_j = gamma_j - gamma_i.
"""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.estimation.heading import HeadingLSQ
from coop_aerial_env.estimation.rho import PEMonitor, RhoGradient, RhoLSQ, RhoRef10, eigvalsh3
from coop_aerial_env.sim.rotations import matrix_to_euler, rot_z

DT = 1.0 / 48.0
LAYOUTS = {
    2: np.array([[0.0, 0.4, 0.02], [0.0, -0.4, -0.03]]),
    3: np.array([[-0.2309, -0.4, 0.03], [-0.2309, 0.4, -0.02], [0.4619, 0.0, 0.0]]),
    4: np.array([[0.3, 0.3, 0.0], [-0.3, 0.3, 0.04], [-0.3, -0.3, -0.03], [0.3, -0.3, 0.02]]),
}
GAMMAS = {2: np.array([0.0, 0.6]), 3: np.array([0.2, -0.5, 1.0]), 4: np.array([0.0, 1.5, -2.0, 3.0])}
SIGMA_W = 0.28  # rad/s: the paper's 0.2 rad/s joint-rate noise through the gripper Jacobian
SIGMA_V = np.array([0.4, 0.4, 0.2])  # m/s: twice the paper's position noise


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _motion(n, T=20.0, yaw_amp=np.deg2rad(30.0), tilt_amp=np.deg2rad(10.0), tilt0=0.0,
            drift=(0.0, 0.0, 0.0), still=0.0):
    """Exact twists: dict of v, om (K, N, 3) in each Sigma_{e,j}, R (K, N, 3, 3) measured attitudes."""
    lay, gam = LAYOUTS[n], GAMMAS[n]
    offsets = np.linspace(0.0, 2.0, n)  # odometry-frame yaw of each agent
    vs, oms, Rs = [], [], []
    for t in np.arange(int(round(T / DT))) * DT:
        tm = max(t - still, 0.0)
        on = 1.0 if t >= still else 0.0
        a = 0.3 + on * yaw_amp * np.sin(2 * np.pi * 0.2 * tm)
        ad = on * yaw_amp * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * tm)
        b = tilt0 + on * tilt_amp * np.sin(2 * np.pi * 0.25 * tm)
        bd = on * tilt_amp * 2 * np.pi * 0.25 * np.cos(2 * np.pi * 0.25 * tm)
        RP = rot_z(a) @ _rot_x(b)
        w = np.array([0.0, 0.0, ad]) + bd * (rot_z(a) @ np.array([1.0, 0.0, 0.0]))
        x0d = on * np.asarray(drift) - np.cross(w, RP @ lay[0])  # leader's grasp fixed (+ drift)
        v_t, om_t, R_t = [], [], []
        for j in range(n):
            Re = RP @ rot_z(gam[j])
            v_t.append(Re.T @ (x0d + np.cross(w, RP @ lay[j])))
            om_t.append(Re.T @ w)
            R_t.append(rot_z(offsets[j]) @ Re)
        vs.append(v_t)
        oms.append(om_t)
        Rs.append(R_t)
    return {"v": np.array(vs), "om": np.array(oms), "R": np.array(Rs)}


def _true_rho(n, i):
    lay, gam = LAYOUTS[n], GAMMAS[n]
    return (rot_z(gam[i]).T @ (lay - lay[i]).T).T


def _true_psi(n, i):
    return GAMMAS[n] - GAMMAS[n][i]


def _run_team(ests, data, noise=None, rng=None, exchange=True):
    """Feed every agent's estimator, exchanging rho^j_i for the consensus term."""
    n = len(ests)
    psi = [_true_psi(n, i) for i in range(n)]
    for v, om in zip(data["v"], data["om"]):
        if noise is not None:
            v = v + rng.normal(size=v.shape) * noise[0]
            om = om + rng.normal(size=om.shape) * noise[1]
        estimates = [e.estimate for e in ests] if exchange else None
        for i, e in enumerate(ests):
            rho_others = None if estimates is None else np.array([estimates[j][i] for j in range(n)])
            e.update(v[i], om[i], v, om, psi[i], DT, rho_others=rho_others)
    return ests


@pytest.mark.parametrize("n", [2, 3, 4])
def test_lsq_noise_free_within_1mm_with_estimated_heading(n):
    """Heading from tilt (heading_lsq) feeding rho_lsq: rho within 1 mm per axis, all agents."""
    data = _motion(n, T=10.0, tilt0=0.05)
    for i in range(n):
        head, est = HeadingLSQ(n, i), RhoLSQ(n, i)
        for v, om, R in zip(data["v"], data["om"], data["R"]):
            head.update(R[i], np.array([matrix_to_euler(Rj)[:2] for Rj in R]))
            est.update(v[i], om[i], v, om, head.estimate, DT)
        assert est.valid
        err = np.abs(est.estimate - _true_rho(n, i))
        assert np.all(err < 1e-3), (i, err)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_gradient_team_noise_free_within_1mm(n):
    """The corrected eq. 17 (with consensus on rho^j_i, a_r = 0 for the leader) converges: 20 s
    (was 25 s; measured worst error at 20 s 0.13 / 0.32 / 0.28 mm for n = 2 / 3 / 4, within 1 mm
    from 15 / 17.5 / 17.5 s on)."""
    data = _motion(n, T=20.0)
    ests = _run_team([RhoGradient(n, i) for i in range(n)], data)
    assert ests[0].a_r == 0.0 and all(e.a_r > 0.0 for e in ests[1:])
    for i, e in enumerate(ests):
        assert e.valid
        err = np.abs(e.estimate - _true_rho(n, i))
        assert np.all(err < 1e-3), (i, err)


def test_yaw_only_leaves_rho_z_unobservable():
    """Eq. 38's yaw-only swing: S^T S has omega (= z) in its null space; rho_z stays at the prior."""
    n = 2
    data = _motion(n, T=15.0, tilt_amp=0.0)
    truth = _true_rho(n, 1)
    assert abs(truth[0, 2]) > 0.04
    lsq = RhoLSQ(n, 1)
    grad = RhoGradient(n, 1, gate="partial")
    grad_full = RhoGradient(n, 1, gate="full")
    for v, om in zip(data["v"], data["om"]):
        for e in (lsq, grad, grad_full):
            e.update(v[1], om[1], v, om, _true_psi(n, 1), DT)
    for e in (lsq, grad):
        err = np.abs(e.estimate[0] - truth[0])
        assert np.all(err[:2] < 1e-3), err  # rho_x, rho_y found
        assert e.estimate[0, 2] == pytest.approx(0.0, abs=1e-12)  # rho_z never moved
        assert not e.valid  # eq. 18 never holds
    assert lsq.pe.lambda_min == pytest.approx(0.0, abs=1e-9) and lsq.pe.lambda_max > 0.1
    assert np.allclose(lsq.observed, np.diag([1.0, 1.0, 0.0]), atol=1e-9)
    assert grad_full.steps == 0  # the full eq. 18 gate never opens
    # with the horizontal-axis swing added, rho_z is found (test above) and eq. 18 holds
    data2 = _motion(n, T=10.0)
    lsq2 = RhoLSQ(n, 1)
    for v, om in zip(data2["v"], data2["om"]):
        lsq2.update(v[1], om[1], v, om, _true_psi(n, 1), DT)
    assert lsq2.valid and abs(lsq2.estimate[0, 2] - truth[0, 2]) < 1e-3


def test_printed_eq17_diverges_while_corrected_converges():
    n = 2
    data = _motion(n, T=20.0)
    truth = _true_rho(n, 1)
    printed = RhoGradient(n, 1, printed=True, gate="none")
    fixed = RhoGradient(n, 1, gate="none")
    err0 = np.linalg.norm(printed.estimate - truth)
    for v, om in zip(data["v"], data["om"]):
        for e in (printed, fixed):
            e.update(v[1], om[1], v, om, _true_psi(n, 1), DT)
    assert np.linalg.norm(printed.estimate - truth) > 10.0 * err0
    assert np.all(np.abs(fixed.estimate - truth) < 1e-3)


def test_step_condition_is_enforced():
    """A huge gain is clipped to alpha a_e |omega|^2 <= step_limit (< 2): still converges."""
    n = 2
    data = _motion(n, T=10.0)
    e = RhoGradient(n, 1, gain=1e6, gate="none", step_limit=1.0)
    for v, om in zip(data["v"], data["om"]):
        e.update(v[1], om[1], v, om, _true_psi(n, 1), DT)
        assert np.all(np.isfinite(e.estimate))
    assert np.all(np.abs(e.estimate - _true_rho(n, 1)) < 1e-3)
    with pytest.raises(ValueError, match="step_limit"):
        RhoGradient(n, 1, step_limit=2.0)


def test_ref10_comparator_converges_noise_free():
    """The 6-DOF comparator finds R_ij and rho from identity with multi-axis motion and drift."""
    n = 3
    data = _motion(n, T=40.0, drift=(0.1, 0.1, 0.0))
    for i in (0, 2):
        e = RhoRef10(n, i)
        for v, om in zip(data["v"], data["om"]):
            e.update(v[i], om[i], v, om, np.zeros(n), DT)
        assert e.valid
        assert np.all(np.abs(e.estimate - _true_rho(n, i)) < 1e-3)
        psi = _true_psi(n, i)
        assert np.allclose(e.rotation, np.array([rot_z(p) for p in psi]), atol=1e-3)
        assert np.allclose(e.heading, psi, atol=1e-3)


def test_errors_in_variables_bias_and_its_compensation():
    """Paper noise with the angular-rate noise pushed in (0.28 rad/s per axis).

    Plain least squares shrinks rho along the bar (the rate noise reads as excitation); the
    covariance-compensated fit removes most of that bias. 30 s (was 60 s): measured bias along
    the bar -0.29 m plain, compensated 0.073 of it and 0.035 m off (at 60 s: -0.29, 0.10, 0.04 m).
    """
    n = 2
    data = _motion(n, T=30.0)
    truth = _true_rho(n, 1)[0]
    rng = np.random.default_rng(0)
    plain = RhoLSQ(n, 1, compensate=False, omega_cov=SIGMA_W ** 2)
    comp = RhoLSQ(n, 1, omega_cov=np.diag([SIGMA_W ** 2] * 3))
    grad = RhoGradient(n, 1, omega_cov=SIGMA_W ** 2, pe_threshold=0.2)
    for v, om in zip(data["v"], data["om"]):
        v = v + rng.normal(size=v.shape) * SIGMA_V
        om = om + rng.normal(size=om.shape) * SIGMA_W
        plain.update(v[1], om[1], v, om, _true_psi(n, 1), DT)
        comp.update(v[1], om[1], v, om, _true_psi(n, 1), DT, omega_cov=SIGMA_W ** 2)
        grad.update(v[1], om[1], v, om, _true_psi(n, 1), DT)
    along = truth[:2] / np.linalg.norm(truth[:2])  # unit vector along the bar (horizontal)
    bias_plain = (plain.estimate[0, :2] - truth[:2]) @ along
    bias_comp = (comp.estimate[0, :2] - truth[:2]) @ along
    assert bias_plain < -0.2  # |rho| shrunk by > 25 %
    assert abs(bias_comp) < 0.25 * abs(bias_plain)
    assert np.linalg.norm(comp.estimate[0, :2] - truth[:2]) < 0.08
    assert comp.valid and np.all(np.isfinite(grad.estimate))


def test_correlated_twist_noise_cross_covariance_compensated():
    """Noise on v_i and omega_i from the same joint-rate noise (n_v = J_v n, n_w = J_w n). 40 s
    (was 60 s): measured error with the cross term 0.011 m, 0.024 of the error without (at 60 s:
    0.021 m, 0.048)."""
    n = 2
    data = _motion(n, T=40.0)
    truth = _true_rho(n, 1)[0]
    J_w = np.array([[0.0, 1.4, 0.0], [1.4, 0.0, 0.0], [0.0, 0.0, 1.4]])
    J_v = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.2], [0.0, 1.2, 0.0]])
    cov_w = 0.2 ** 2 * J_w @ J_w.T
    cross = 0.2 ** 2 * J_w @ J_v.T  # E[n_w n_v^T]
    rng = np.random.default_rng(1)
    no_cross = RhoLSQ(n, 1, omega_cov=cov_w)
    with_cross = RhoLSQ(n, 1, omega_cov=cov_w, omega_vel_cov=cross)
    for v, om in zip(data["v"], data["om"]):
        q = rng.normal(size=3) * 0.2
        v, om = v.copy(), om.copy()
        v[1] += J_v @ q
        om[1] += J_w @ q
        for e in (no_cross, with_cross):
            e.update(v[1], om[1], v, om, _true_psi(n, 1), DT)
    err_no = np.linalg.norm(no_cross.estimate[0, :2] - truth[:2])
    err_with = np.linalg.norm(with_cross.estimate[0, :2] - truth[:2])
    assert err_with < 0.05 and err_with < 0.5 * err_no, (err_with, err_no)


def test_every_estimate_finite_under_noise():
    n = 3
    data = _motion(n, T=8.0)
    rng = np.random.default_rng(2)
    for make in (lambda i: RhoGradient(n, i, omega_cov=SIGMA_W ** 2),
                 lambda i: RhoRef10(n, i, omega_cov=SIGMA_W ** 2),
                 lambda i: RhoLSQ(n, i, omega_cov=SIGMA_W ** 2),
                 lambda i: RhoLSQ(n, i, mode="window", window=5.0, omega_cov=SIGMA_W ** 2)):
        ests = _run_team([make(i) for i in range(n)], data, noise=(SIGMA_V, SIGMA_W), rng=rng)
        for e in ests:
            assert np.all(np.isfinite(e.estimate))
            assert np.isfinite(e.pe.lambda_min)


def test_valid_false_before_pe_and_true_after():
    n = 2
    data = _motion(n, T=12.0, still=4.0)  # 4 s still, then the multi-axis swing
    ests = [RhoGradient(n, 1), RhoLSQ(n, 1), RhoRef10(n, 1)]
    flags = []
    for k, (v, om) in enumerate(zip(data["v"], data["om"])):
        for e in ests:
            e.update(v[1], om[1], v, om, _true_psi(n, 1), DT)
        flags.append([e.valid for e in ests])
    flags = np.array(flags)
    k_still = int(4.0 / DT)
    assert not flags[:k_still].any()
    assert flags[-1].all()
    # once reached, valid stays (the PE latch), although eq. 18 is evaluated on a window
    first = np.argmax(flags[:, 0])
    assert flags[first:, 0].all()
    assert ests[1].estimate[0] == pytest.approx(_true_rho(n, 1)[0], abs=1e-3)


def test_pe_monitor_window_latch_and_noise_compensation():
    pe = PEMonitor(window=1.0, threshold=0.05)
    w = np.array([0.3, -0.2, 0.5])
    for _ in range(48):
        pe.update(np.array([0.6, 0.0, 0.0]), DT)
        pe.update(np.array([0.0, 0.6, 0.0]), DT)
    assert pe.excited and pe.reached
    M = np.dot(w, w) * np.eye(3) - np.outer(w, w)
    assert np.allclose(eigvalsh3(M), np.linalg.eigvalsh(M), atol=1e-9)
    for _ in range(60):  # > window of zero rate: the window empties, the latch holds
        pe.update(np.zeros(3), DT)
    assert not pe.excited and pe.reached and pe.valid
    assert pe.lambda_max == pytest.approx(0.0, abs=1e-9)
    # pure rate noise looks like excitation unless its covariance is subtracted
    rng = np.random.default_rng(3)
    plain, comp = PEMonitor(5.0, 0.05), PEMonitor(5.0, 0.05, omega_cov=SIGMA_W ** 2)
    for _ in range(int(5.0 / DT)):
        n_w = rng.normal(size=3) * SIGMA_W
        plain.update(n_w, DT)
        comp.update(n_w, DT)
    assert plain.excited and plain.lambda_min > 0.5
    assert abs(comp.lambda_min) < 0.1 and abs(comp.lambda_max) < 0.15
    pe.reset()
    assert not pe.reached and pe.lambda_max == 0.0


def test_window_and_forgetting_modes_agree_noise_free():
    n = 3
    data = _motion(n, T=12.0)
    ests = [RhoLSQ(n, 2, mode="window", window=6.0), RhoLSQ(n, 2, forgetting=0.99)]
    for v, om in zip(data["v"], data["om"]):
        for e in ests:
            e.update(v[2], om[2], v, om, _true_psi(n, 2), DT)
    for e in ests:
        assert np.all(np.abs(e.estimate - _true_rho(n, 2)) < 1e-6)


def test_bad_inputs_raise_value_error():
    with pytest.raises(ValueError, match="agent_index"):
        RhoLSQ(2, 5)
    with pytest.raises(ValueError, match="gate"):
        RhoGradient(2, 1, gate="sometimes")
    with pytest.raises(ValueError, match="mode"):
        RhoLSQ(2, 1, mode="batch")
    with pytest.raises(ValueError, match="omega_cov"):
        RhoLSQ(2, 1, omega_cov=np.ones((2, 2)))
    with pytest.raises(ValueError, match="rho0"):
        RhoGradient(2, 1, rho0=np.zeros(3))
    e = RhoLSQ(3, 0)
    with pytest.raises(ValueError, match="v_others"):
        e.update(np.zeros(3), np.zeros(3), np.zeros((2, 3)), None, np.zeros(3), DT)
    with pytest.raises(ValueError, match="psi"):
        e.update(np.zeros(3), np.zeros(3), np.zeros((3, 3)), None, np.zeros(2), DT)
    with pytest.raises(ValueError, match="dt"):
        e.update(np.zeros(3), np.zeros(3), np.zeros((3, 3)), None, np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="omega_others"):
        RhoRef10(3, 0).update(np.zeros(3), np.zeros(3), np.zeros((3, 3)), None, np.zeros(3), DT)
    with pytest.raises(ValueError, match="window"):
        PEMonitor(window=0.0)
