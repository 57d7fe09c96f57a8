"""The prefiltered least-squares rho (`RhoFilteredLSQ`) and the known-configuration rho
(`RhoLayout`) of coop_aerial_env/estimation/rho.py, on synthetic, physically exact twists.

A rigid flat payload (grasp points l_j, payload frame) swings about the leader's grasp point with
R_P(t) = Rz(yaw(t)) Rx(tilt(t)); end-effector j has R_{e,j} = R_P Rz(gamma_j), i.e.
R_{P<-e,j} = Rz(gamma_j) (the convention of `payload_params.grasp_yaw`). Exact twists in Sigma_{e,j}; true rho^i_j = Rz(-gamma_i)(l_j - l_i),
psi^i_j = gamma_j - gamma_i. Noise: the paper's structure - the gripper pitch rate carries the
joint-rate noise (0.28 rad/s), the other rates 0.02 rad/s, linear rates 0.4 / 0.4 / 0.2 m/s.
"""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.estimation import payload_params as pp
from coop_aerial_env.estimation import registry
from coop_aerial_env.estimation.rho import RhoFilteredLSQ, RhoLayout, RhoLSQ
from coop_aerial_env.sim.rotations import rot_z

DT = 1.0 / 60.0
LAYOUTS = {
    2: np.array([[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]]),
    3: np.array([[-0.2309, -0.4, 0.0], [-0.2309, 0.4, 0.0], [0.4619, 0.0, 0.0]]),
    4: np.array([[0.3, 0.3, 0.0], [-0.3, 0.3, 0.0], [-0.3, -0.3, 0.0], [0.3, -0.3, 0.0]]),
}
GAMMAS = {2: np.array([1.5708, -1.5708]), 3: np.array([0.2, -2.5, 1.0]), 4: np.array([0.0, 1.5, -2.0, 3.0])}
OMEGA_STD = np.array([0.02, 0.28, 0.02])  # rad/s, gripper axes
VEL_STD = np.array([0.4, 0.4, 0.2])  # m/s


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _motion(n, T=10.0, yaw_amp=np.deg2rad(30.0), tilt_amp=0.0):
    """Exact twists v, om (K, N, 3) in each Sigma_{e,j}; true rho (N, N, 3), psi (N, N)."""
    lay, gam = LAYOUTS[n], GAMMAS[n]
    vs, oms = [], []
    for t in np.arange(int(round(T / DT))) * DT:
        a = yaw_amp * np.sin(2 * np.pi * 0.2 * t)
        ad = yaw_amp * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t)
        b = tilt_amp * np.sin(2 * np.pi * 0.25 * t)
        bd = tilt_amp * 2 * np.pi * 0.25 * np.cos(2 * np.pi * 0.25 * t)
        RP = rot_z(a) @ _rot_x(b)
        w = np.array([0.0, 0.0, ad]) + bd * (rot_z(a) @ np.array([1.0, 0.0, 0.0]))
        x0d = -np.cross(w, RP @ lay[0])  # the leader's grasp point holds still
        v_t, om_t = [], []
        for j in range(n):
            Re = RP @ rot_z(gam[j])
            v_t.append(Re.T @ (x0d + np.cross(w, RP @ lay[j])))
            om_t.append(Re.T @ w)
        vs.append(v_t)
        oms.append(om_t)
    rho = np.array([[rot_z(-gam[i]) @ (lay[j] - lay[i]) for j in range(n)] for i in range(n)])
    psi = gam[None, :] - gam[:, None]
    return {"v": np.array(vs), "om": np.array(oms), "rho": rho, "psi": psi, "gamma": gam}


def _noisy(m, seed):
    rng = np.random.default_rng(seed)
    out = dict(m)
    out["v"] = m["v"] + rng.standard_normal(m["v"].shape) * VEL_STD
    out["om"] = m["om"] + rng.standard_normal(m["om"].shape) * OMEGA_STD
    return out


def _run_team(m, make, omega_cov=None):
    """Every agent's estimator on the data, exchanging rho^j_i each step (one step old)."""
    n = m["v"].shape[1]
    ests = [make(n, i) for i in range(n)]
    prev = np.array([e.estimate for e in ests])
    for k in range(m["v"].shape[0]):
        for i, e in enumerate(ests):
            ro = np.array([prev[j][i] if j != i else np.full(3, np.nan) for j in range(n)])
            e.update(m["v"][k, i], m["om"][k, i], m["v"][k], m["om"][k], m["psi"][i], DT,
                     rho_others=ro, omega_cov=omega_cov)
        prev = np.array([e.estimate for e in ests])
    return ests


def _run_teams(ms, make, omega_cov=None):
    """`_run_team` for S noisy copies of one motion at once: each agent's estimator with batch=S, row
    s fed copy s (a row gives the same bits alone or in a batch: tests/test_rho_batch.py). Returns
    the N estimators; `.estimate[s]` is copy s's."""
    S, (K, n) = len(ms), ms[0]["v"].shape[:2]
    v = np.stack([m["v"] for m in ms], axis=1)  # (K, S, N, 3)
    om = np.stack([m["om"] for m in ms], axis=1)
    psi = np.stack([m["psi"] for m in ms])  # (S, N, N)
    ests = [make(n, i, S) for i in range(n)]
    prev = [e.estimate for e in ests]  # (S, N, 3) each
    nan = np.full((S, 3), np.nan)
    for k in range(K):
        for i, e in enumerate(ests):
            ro = np.stack([prev[j][:, i] if j != i else nan for j in range(n)], axis=1)  # (S, N, 3)
            e.update(v[k, :, i], om[k, :, i], v[k], om[k], psi[:, i], DT, rho_others=ro, omega_cov=omega_cov)
        prev = [e.estimate for e in ests]
    return ests


@pytest.mark.parametrize("n", [2, 3, 4])
def test_filtered_lsq_noise_free_exact_with_tilt(n):
    """Noise-free, yaw + tilt swing (full rank): the prefilter keeps the relation exact, < 1 mm
    (5 s, one yaw period, was 10 s: measured 3e-15 m)."""
    m = _motion(n, T=5.0, tilt_amp=np.deg2rad(10.0))
    for e in _run_team(m, lambda n_, i: RhoFilteredLSQ(n_, i)):
        assert e.valid
        np.testing.assert_allclose(e.estimate, m["rho"][e.agent_index], atol=1e-3)


def test_filtered_lsq_yaw_only_keeps_rho_z_at_prior():
    """Yaw only: rho_x, rho_y exact, rho_z (unexcited) stays at the prior, not fitted noise."""
    m = _motion(3)
    for e in _run_team(m, lambda n_, i: RhoFilteredLSQ(n_, i, rho0=np.full((3, 3), 0.05))):
        want = m["rho"][e.agent_index].copy()
        want[:, 2] = 0.05
        want[e.agent_index] = 0.0
        np.testing.assert_allclose(e.estimate, want, atol=1e-3)
        assert np.allclose(e.observed, np.diag([1.0, 1.0, 0.0]), atol=1e-6)


@pytest.mark.slow
def test_weak_swing_divergence_cause_and_fix():
    """The divergence of RhoLSQ under the paper's noise: with a weak swing (8 deg, as the team
    actually flies three_triangle), the compensated normal matrix's unexcited direction (rho_z)
    fluctuates by the rate noise's own scatter, passes RhoLSQ's fixed 0.02 rad^2/s floor and is
    solved for (rho_z errors of metres in some seeds); RhoFilteredLSQ's noise-referenced floor keeps
    it at the prior, and the prefilter shrinks the errors of the excited directions. 15 s (was 25 s):
    measured max rho_z error 0.013 m (new) vs 2.3 m (old), mean x, y error 0.092 vs 0.155 m."""
    n = 2
    clean = _motion(n, T=15.0, yaw_amp=np.deg2rad(8.0))
    cov = np.diag(OMEGA_STD ** 2)
    z_old, z_new, xy_old, xy_new = [], [], [], []
    ms = [_noisy(clean, seed) for seed in range(4)]
    old = _run_teams(ms, lambda n_, i, b: RhoLSQ(n_, i, omega_cov=cov, batch=b), cov)
    new = _run_teams(ms, lambda n_, i, b: RhoFilteredLSQ(n_, i, omega_cov=cov, batch=b), cov)
    for s in range(len(ms)):
        for i, (e_o, e_n) in enumerate(zip(old, new)):
            j = 1 - i
            z_old.append(abs(e_o.estimate[s, j, 2] - clean["rho"][i, j, 2]))
            z_new.append(abs(e_n.estimate[s, j, 2] - clean["rho"][i, j, 2]))
            xy_old.append(np.abs(e_o.estimate[s, j, :2] - clean["rho"][i, j, :2]).max())
            xy_new.append(np.abs(e_n.estimate[s, j, :2] - clean["rho"][i, j, :2]).max())
            assert np.all(np.isfinite(e_n.estimate[s]))
    # the rejected direction is z up to the noise's tilt of the eigenvectors: centimetres at most
    assert max(z_new) < 0.03
    assert max(z_old) > 0.3  # the old floor lets noise in along z
    assert np.mean(xy_new) < np.mean(xy_old)


@pytest.mark.slow
def test_instrument_noise_free_exact_and_noisy_bounded():
    """The instrument variant: noise-free (no covariance given, so no instrument and no
    compensation) exact; with the paper-structured noise and its covariance it stays finite and
    within the plain filtered fit's error scale on the weak swing (15 s, was 25 s: measured mean
    error 0.075 m vs the plain fit's 0.100 m, max 0.14 m)."""
    m = _motion(3, tilt_amp=np.deg2rad(10.0))
    for e in _run_team(m, lambda n_, i: RhoFilteredLSQ(n_, i, tau=0.05, instrument=True)):
        np.testing.assert_allclose(e.estimate, m["rho"][e.agent_index], atol=1e-3)
    clean = _motion(2, T=15.0, yaw_amp=np.deg2rad(8.0))
    cov = np.diag(OMEGA_STD ** 2)
    err_iv, err_f = [], []
    ms = [_noisy(clean, 20 + seed) for seed in range(3)]
    iv = _run_teams(ms, lambda n_, i, b: RhoFilteredLSQ(n_, i, tau=0.05, instrument=True, omega_cov=cov, batch=b), cov)
    f = _run_teams(ms, lambda n_, i, b: RhoFilteredLSQ(n_, i, omega_cov=cov, batch=b), cov)
    for s in range(len(ms)):
        for i, (a, b) in enumerate(zip(iv, f)):
            assert np.all(np.isfinite(a.estimate[s]))
            err_iv.append(np.abs(a.estimate[s] - clean["rho"][i]).max())
            err_f.append(np.abs(b.estimate[s] - clean["rho"][i]).max())
    assert np.mean(err_iv) < 1.5 * np.mean(err_f) and max(err_iv) < 0.5


@pytest.mark.parametrize("n", [2, 3, 4])
@pytest.mark.parametrize("fuse", [False, True])
def test_layout_noise_free_exact(n, fuse):
    """Known configuration, noise-free: gamma_i and every rho^i_j exact (< 1e-6 m), rho_z = 0 (5 s,
    one yaw period, was 10 s: measured 2e-16 m)."""
    m = _motion(n, T=5.0)
    ests = _run_team(m, lambda n_, i: RhoLayout(n_, i, layout=LAYOUTS[n], fuse=fuse))
    for e in ests:
        i = e.agent_index
        assert e.valid
        np.testing.assert_allclose(e.estimate, m["rho"][i], atol=1e-6)
        assert abs(np.angle(np.exp(1j * (e.gamma - m["gamma"][i])))) < 1e-6
        assert abs(e.gamma - pp.grasp_yaw(e.estimate, LAYOUTS[n], i)) < 1e-9


@pytest.mark.slow
def test_layout_under_noise_beats_the_free_fit():
    """Paper-structured noise (60 Hz here), the weak 8 deg swing, 25 s: the known-configuration fit
    holds each rho component within 0.12 m (|rho| = 0.8 m), under half the measurement-only fit's
    error."""
    n = 3
    clean = _motion(n, T=25.0, yaw_amp=np.deg2rad(8.0))
    cov = np.diag(OMEGA_STD ** 2)
    lay_err, free_err = [], []
    ms = [_noisy(clean, 10 + seed) for seed in range(3)]
    lay = _run_teams(ms, lambda n_, i, b: RhoLayout(n_, i, layout=LAYOUTS[n], omega_cov=cov, batch=b), cov)
    free = _run_teams(ms, lambda n_, i, b: RhoFilteredLSQ(n_, i, omega_cov=cov, batch=b), cov)
    for s in range(len(ms)):
        for i, (a, b) in enumerate(zip(lay, free)):
            assert a.valid[s]
            lay_err.append(np.abs(a.estimate[s] - clean["rho"][i]).max())
            free_err.append(np.abs(b.estimate[s] - clean["rho"][i]).max())
    assert max(lay_err) < 0.12
    assert np.mean(lay_err) < 0.5 * np.mean(free_err)


def test_valid_false_before_excitation_and_bad_inputs():
    m = _motion(2, T=0.5, yaw_amp=0.0)  # hover: no excitation
    for e in _run_team(m, lambda n_, i: RhoLayout(n_, i, layout=LAYOUTS[2])):
        assert not e.valid
        np.testing.assert_allclose(e.estimate[1 - e.agent_index], LAYOUTS[2][1 - e.agent_index]
                                   - LAYOUTS[2][e.agent_index], atol=1e-12)  # the prior (gamma0 = 0)
    for e in _run_team(m, lambda n_, i: RhoFilteredLSQ(n_, i)):
        assert not e.valid
    with pytest.raises(ValueError, match="layout"):
        RhoLayout(2, 0)
    with pytest.raises(ValueError, match="layout"):
        RhoLayout(3, 0, layout=LAYOUTS[2])
    with pytest.raises(ValueError, match="tau"):
        RhoFilteredLSQ(2, 0, tau=-1.0)
    with pytest.raises(ValueError, match="row_std"):
        RhoFilteredLSQ(2, 0, row_std=(1.0, 0.0, 1.0))


def test_registry_names_and_known_configuration_label():
    ctx = registry.EstimatorContext(n_agents=3, agent_index=1, layout=LAYOUTS[3])
    assert isinstance(registry.create("rho_lsq_filtered", ctx), RhoFilteredLSQ)
    e = registry.create("rho_layout", ctx)
    assert isinstance(e, RhoLayout) and e.fuse
    assert registry.get("rho_layout").origin == "ours (known configuration)"
    assert registry.get("rho_lsq_filtered").origin == "ours"
    with pytest.raises(ValueError, match="layout"):
        registry.create("rho_layout", registry.EstimatorContext(n_agents=3, agent_index=1))
