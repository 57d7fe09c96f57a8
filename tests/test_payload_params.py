"""Payload mass, COM and force shares (coop_aerial_env/estimation/payload_params.py).

Synthetic, physically exact wrenches: a rigid payload of known mass m and COM offset o (from the
grasp-point centroid, payload frame) needs the resultant F = m (a + g e3) and, with negligible
angular acceleration, zero moment about its COM. The grasps share it by the minimum-norm
distribution of the 6N grasp-wrench vector (forces and moments, as a rigid grasp carries both),
or by forces only where stated.
"""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.estimation.payload_params import (
    ComEq33,
    ComFullWrench,
    ComMoment,
    ForceShares,
    MassAccel,
    MassEq29,
    MassRLS,
    MassRef4,
    com_eq33,
    com_moment,
    force_shares,
    geometric_centroid,
    grasp_vectors,
    grasp_yaw,
    mass_eq29,
    to_payload_axes,
    vertical_velocity,
)
from coop_aerial_env.sim.rotations import euler_to_matrix, rot_z, skew
from coop_aerial_env.sim.vehicle import GRAVITY

DT = 1.0 / 48.0
MASS = 0.5
LAYOUTS = {
    2: np.array([[0.4, 0.0, 0.0], [-0.4, 0.0, 0.0]]),
    3: np.array([[-0.2309, -0.4, 0.0], [-0.2309, 0.4, 0.0], [0.4619, 0.0, 0.0]]),
    4: np.array([[0.3, 0.3, 0.0], [-0.3, 0.3, 0.0], [-0.3, -0.3, 0.0], [0.3, -0.3, 0.0]]),
}
COMS = {2: np.array([-0.15, -0.1, 0.0]), 3: np.array([0.1, 0.1, 0.0]), 4: np.array([-0.12, 0.07, 0.0])}
E3 = np.array([0.0, 0.0, 1.0])


def _wrenches(layout, o, force, moment=None, with_moments=True):
    """Minimum-norm grasp wrenches (f_j, m_j), (N, 3) each, with resultant (force, moment) at the COM."""
    lay = np.asarray(layout, dtype=float)
    n = lay.shape[0]
    r = lay - (lay.mean(axis=0) + o)
    cols = 6 if with_moments else 3
    G = np.zeros((6, cols * n))
    for j in range(n):
        G[:3, cols * j:cols * j + 3] = np.eye(3)
        G[3:, cols * j:cols * j + 3] = skew(r[j])
        if with_moments:
            G[3:, cols * j + 3:cols * j + 6] = np.eye(3)
    target = np.r_[force, np.zeros(3) if moment is None else moment]
    w = (np.linalg.pinv(G) @ target).reshape(n, cols)
    assert np.allclose(G @ w.ravel(), target, atol=1e-9), "wrench not realisable"
    f = w[:, :3]
    m = w[:, 3:] if with_moments else np.zeros((n, 3))
    return f, m


def _static(n, with_moments=True):
    return _wrenches(LAYOUTS[n], COMS[n], MASS * GRAVITY * E3, with_moments=with_moments)


def _dynamic(n, T=10.0, vertical=True):
    """Per sample (t, f, m, vel_z, a): payload translating with a 3-D sinusoidal acceleration."""
    out = []
    for t in np.arange(int(round(T / DT))) * DT:
        w1, w2 = 2 * np.pi * 0.5, 2 * np.pi * 0.3
        a = np.array([0.4 * np.sin(w2 * t), -0.3 * np.cos(w2 * t), 0.0])
        vz = 0.0
        if vertical:
            a[2] = -0.1 * w1 * w1 * np.sin(w1 * t)  # z = 0.1 sin(w1 t)
            vz = 0.1 * w1 * np.cos(w1 * t)
        f, m = _wrenches(LAYOUTS[n], COMS[n], MASS * (a + GRAVITY * E3))
        out.append((t, f, m, np.full(n, vz), a))
    return out


# ------------------------------------------------------------------------------ mass
@pytest.mark.parametrize("n", [2, 3, 4])
def test_mass_eq29_static_within_0p1_percent_and_printed_divides_by_n(n):
    f, _ = _static(n)
    est = MassEq29(n)
    est.update(f[:, 2], DT)
    assert est.valid
    assert abs(est.estimate - MASS) < 1e-3 * MASS
    assert mass_eq29(f[:, 2]) == pytest.approx(MASS, rel=1e-9)
    printed = MassEq29(n, printed=True)
    printed.update(f[:, 2], DT)
    assert printed.estimate == pytest.approx(MASS / n, rel=1e-9)  # the seed's eq. 29: m / N


@pytest.mark.parametrize("n", [2, 3])
def test_mass_outside_hover(n):
    """Vertical acceleration of ~1 m/s^2: the hover formula errs by ~10 %; the others do not."""
    data = _dynamic(n)
    hover, known_a = MassEq29(n), MassEq29(n)
    accel = MassAccel(n)
    rls = {"int": MassRLS(n), "int_c": MassRLS(n, intercept=True),
           "inst": MassRLS(n, regressor="instantaneous"),
           "inst_c": MassRLS(n, regressor="instantaneous", intercept=True),
           "forget": MassRLS(n, forgetting=0.99, intercept=True)}
    worst_hover, worst = 0.0, {}
    for k, (t, f, m, vz, a) in enumerate(data):
        hover.update(f[:, 2], DT)
        known_a.update(f[:, 2], DT, accel_z=a[2])
        accel.update(f[:, 2], DT, vel_z=vz)
        for e in rls.values():
            e.update(f[:, 2], DT, vel_z=vz)
        worst_hover = max(worst_hover, abs(hover.estimate - MASS))
        if k >= 48:  # after 1 s
            for name, e in [("known_a", known_a), ("accel", accel), *rls.items()]:
                worst[name] = max(worst.get(name, 0.0), abs(e.estimate - MASS))
    assert worst_hover > 0.05 * MASS
    for name, err in worst.items():
        assert err < 1e-3 * MASS, (name, err)
    assert accel.valid and all(e.valid for e in rls.values())
    assert abs(rls["int_c"].intercept_value) < 1e-3


def test_mass_rls_intercept_absorbs_initial_velocity_error():
    """A wrong first velocity sample biases the integrated fit; the intercept absorbs it."""
    n = 2
    data = _dynamic(n, T=20.0)
    plain, with_c = MassRLS(n), MassRLS(n, intercept=True)
    for k, (t, f, m, vz, a) in enumerate(data):
        vz = vz + (0.3 if k == 0 else 0.0)
        plain.update(f[:, 2], DT, vel_z=vz)
        with_c.update(f[:, 2], DT, vel_z=vz)
    assert abs(with_c.estimate - MASS) < 1e-3 * MASS
    assert abs(plain.estimate - MASS) > 1.5e-3 * MASS


def test_mass_ref4_uniform_share_and_its_bias_with_an_offset_com():
    n = 4
    lay = LAYOUTS[n]
    f_uniform, _ = _wrenches(lay, np.zeros(3), MASS * GRAVITY * E3)
    assert np.allclose(f_uniform[:, 2], MASS * GRAVITY / n)
    f_off, _ = _wrenches(lay, np.array([0.2, 0.15, 0.0]), MASS * GRAVITY * E3, with_moments=False)
    uni, strong, weak = MassRef4(n), MassRef4(n, k_c=2.0), MassRef4(n, k_c=0.05)
    for _ in range(int(15.0 / DT)):
        uni.update(f_uniform[:, 2], DT)
        strong.update(f_off[:, 2], DT)
        weak.update(f_off[:, 2], DT)
    assert uni.valid
    assert np.all(np.abs(uni.estimates - MASS) < 1e-3 * MASS)
    # sum of shares right either way (team average), each agent's own N theta_i biased
    assert np.mean(weak.estimates) == pytest.approx(MASS, rel=1e-3)
    assert abs(weak.estimate - MASS) > 0.1 * MASS
    assert abs(strong.estimate - MASS) < abs(weak.estimate - MASS)


# ------------------------------------------------------------------------------ COM
def test_eq33_returns_zero_offset_off_the_grasp_line_moment_form_finds_it():
    """Two grasps on a bar along x, COM 0.1 m off the bar: only the grasp moments carry it."""
    lay = LAYOUTS[2]
    o = np.array([0.0, -0.1, 0.0])
    f, m = _wrenches(lay, o, MASS * GRAVITY * E3)
    assert np.allclose(f[:, 2], MASS * GRAVITY / 2)  # equal vertical forces
    assert np.abs(m[:, 0]).max() > 0.1  # moments about the bar axis
    eq33, mom, full = ComEq33(lay), ComMoment(lay), ComFullWrench(lay)
    for e in (eq33, mom, full):
        e.update(f, m, DT)
        assert e.valid
    assert np.all(np.abs(eq33.estimate) < 1e-9)
    assert np.all(np.abs(mom.estimate - o[:2]) < 1e-3)
    assert np.all(np.abs(full.estimate - o[:2]) < 1e-3)
    assert np.allclose(com_eq33(f[:, 2], lay), 0.0, atol=1e-9)
    assert np.allclose(com_moment(f[:, 2], m, lay), o[:2], atol=1e-9)


@pytest.mark.parametrize("n", [2, 3, 4])
def test_com_moment_inclusive_and_full_wrench_within_1mm(n):
    lay, o = LAYOUTS[n], COMS[n][:2]
    f, m = _static(n)
    mom, full = ComMoment(lay), ComFullWrench(lay)
    mom.update(f, m, DT)
    full.update(f, m, DT)
    assert np.all(np.abs(mom.estimate - o) < 1e-3)
    assert np.all(np.abs(full.estimate - o) < 1e-3)
    # dynamic: horizontal and vertical accelerations, horizontal grasp forces present
    mom_d, full_d = ComMoment(lay, smoothing=0.2), ComFullWrench(lay, forgetting=0.995)
    for t, f, m, vz, a in _dynamic(n, T=4.0):
        mom_d.update(f, m, DT)
        full_d.update(f, m, DT)
        assert np.all(np.abs(mom_d.estimate - o) < 1e-3)
        assert np.all(np.abs(full_d.estimate - o) < 1e-3)


@pytest.mark.parametrize("n", [3, 4])
def test_eq33_exact_without_grasp_moments(n):
    lay, o = LAYOUTS[n], COMS[n][:2]
    f, m = _static(n, with_moments=False)
    e = ComEq33(lay)
    e.update(f, m, DT)
    assert np.all(np.abs(e.estimate - o) < 1e-3)
    # with the rigid grasp's moments the force-only formula is off
    f2, m2 = _static(n)
    e.reset()
    e.update(f2, m2, DT)
    assert np.abs(e.estimate - o).max() > 5e-3


def test_full_wrench_recovers_o_z_only_when_the_payload_tilts():
    lay = np.array([[0.3, 0.3, 0.0], [-0.3, 0.3, 0.05], [-0.3, -0.3, 0.0], [0.3, -0.3, -0.02]])
    o = np.array([0.05, -0.08, -0.04])
    est = ComFullWrench(lay, estimate_z=True)
    f, m = _wrenches(lay, o, MASS * GRAVITY * E3)
    est.update(f, m, DT)
    assert not est.valid  # vertical F only: o_z unobservable
    for t in np.arange(200) * DT:
        R = euler_to_matrix(np.array([0.2 * np.sin(1.3 * t), 0.2 * np.cos(0.9 * t), 0.0]))
        F = MASS * GRAVITY * R.T @ E3  # gravity seen in the tilted payload frame
        f, m = _wrenches(lay, o, F)
        est.update(f, m, DT)
    assert est.valid
    assert np.all(np.abs(est.offset - o) < 1e-3)


# ------------------------------------------------------------------------------ shares, geometry
@pytest.mark.parametrize("n", [2, 3, 4])
def test_force_shares_within_1e3_and_sum_to_one(n):
    f, _ = _static(n)
    e = ForceShares(n)
    e.update(f[:, 2], DT)
    assert e.valid
    assert np.all(np.abs(e.estimate - f[:, 2] / f[:, 2].sum()) < 1e-3)
    assert e.estimate.sum() == pytest.approx(1.0, abs=1e-12)


def test_force_shares_are_the_barycentric_coordinates_without_moments():
    lay, o = LAYOUTS[3], COMS[3]
    f, _ = _static(3, with_moments=False)
    c = force_shares(f[:, 2])
    r = lay - lay.mean(axis=0)
    bary = np.linalg.solve(np.vstack([r[:, :2].T, np.ones(3)]), np.r_[o[:2], 1.0])
    assert np.all(np.abs(c - bary) < 1e-3)


def test_geometry_from_rho_grasp_yaw_centroid_payload_axes_and_grasp_vectors():
    lay, o = LAYOUTS[3], COMS[3]
    gam = np.array([0.4, -1.1, 2.5])  # R_{P<-e,j} = Rz(gamma_j)
    offsets = np.array([0.0, 1.0, -2.0])  # odometry yaw of each agent
    R_P = euler_to_matrix(np.array([0.03, -0.02, 0.7]))  # payload attitude (world)
    f, m = _static(3)
    f_axes, m_axes = [], []
    for i in range(3):
        rho_i = (rot_z(gam[i]).T @ (lay - lay[i]).T).T
        g_i = grasp_yaw(rho_i, lay, i)
        assert g_i == pytest.approx(gam[i], abs=1e-9)
        R_e = rot_z(offsets[i]) @ R_P @ rot_z(gam[i])  # measured EE attitude (odometry frame)
        odom = R_e @ rot_z(gam[i]).T  # payload axes -> agent i's odometry axes
        f_axes.append(to_payload_axes(odom @ f[i], R_e, g_i))
        m_axes.append(to_payload_axes(odom @ m[i], R_e, g_i))
        assert vertical_velocity(R_e, R_e.T @ np.array([0.1, 0.2, 0.3])) == pytest.approx(0.3)
    f_axes, m_axes = np.array(f_axes), np.array(m_axes)
    assert np.allclose(f_axes, f, atol=1e-12) and np.allclose(m_axes, m, atol=1e-12)
    e = ComMoment(lay)
    e.update(f_axes, m_axes, DT)
    assert np.all(np.abs(e.estimate - o[:2]) < 1e-3)
    rho0 = (rot_z(gam[0]).T @ (lay - lay[0]).T).T
    r_g = geometric_centroid(rho0)  # eq. 19, Sigma_{e,0}
    assert np.allclose(r_g, rot_z(gam[0]).T @ (lay.mean(axis=0) - lay[0]))
    r = grasp_vectors(rho0, e.estimate, gam[0])
    truth = (rot_z(gam[0]).T @ (lay - (lay.mean(axis=0) + o)).T).T
    assert np.all(np.abs(r - truth) < 1e-3)


# ------------------------------------------------------------------------------ noise, validity
def test_every_estimate_finite_under_noise():
    n = 3
    lay = LAYOUTS[n]
    rng = np.random.default_rng(0)
    mass = [MassEq29(n), MassEq29(n, smoothing=0.5), MassAccel(n), MassRLS(n),
            MassRLS(n, intercept=True, forgetting=0.999), MassRef4(n), MassRLS(n, regressor="instantaneous")]
    com = [ComEq33(lay), ComMoment(lay, smoothing=0.5), ComFullWrench(lay)]
    shares = ForceShares(n, smoothing=0.5)
    for t, f, m, vz, a in _dynamic(n, T=5.0):
        f = f + rng.normal(size=f.shape) * 1.0
        m = m + rng.normal(size=m.shape) * 0.2
        vz = vz + rng.normal(size=n) * 0.2
        for e in mass:
            e.update(f[:, 2], DT, vel_z=vz)
            assert np.isfinite(e.estimate)
        for e in com:
            e.update(f, m, DT)
            assert np.all(np.isfinite(e.estimate))
        shares.update(f[:, 2], DT)
        assert np.all(np.isfinite(shares.estimate))
    assert all(isinstance(e.valid, bool) for e in mass + com + [shares])


def test_validity_flags():
    n = 2
    lay = LAYOUTS[n]
    f, m = _static(n)
    rls = MassRLS(n, min_samples=10)
    accel = MassAccel(n)
    ref4 = MassRef4(n)
    shares, eq29, full = ForceShares(n), MassEq29(n), ComFullWrench(lay)
    assert not any(e.valid for e in (rls, accel, ref4, shares, eq29, full))
    shares.update(np.zeros(n), DT)  # nothing carried: no shares
    assert not shares.valid and np.allclose(shares.estimate, 0.5)
    for k in range(11):
        rls.update(f[:, 2], DT, vel_z=np.zeros(n))
        accel.update(f[:, 2], DT, vel_z=np.zeros(n))
        assert rls.valid == (k >= 10)  # the first sample only anchors the integral
    assert accel.valid
    ref4.update(f[:, 2], DT)
    assert not ref4.valid  # needs its settle time (3 time constants)
    for _ in range(int(3.0 / DT) + 1):
        ref4.update(f[:, 2], DT)
    assert ref4.valid
    full.update(np.zeros((n, 3)), np.zeros((n, 3)), DT)
    assert not full.valid  # no force: nothing to solve
    full.update(f, m, DT)
    assert full.valid
    rls.reset()
    assert not rls.valid and rls.estimate == 0.0


def test_bad_inputs_raise_value_error():
    with pytest.raises(ValueError, match="n_agents"):
        MassEq29(1)
    with pytest.raises(ValueError, match="layout"):
        ComEq33(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="f_z"):
        MassEq29(3).update(np.zeros(2), DT)
    with pytest.raises(ValueError, match="dt"):
        MassRLS(2).update(np.zeros(2), -1.0)
    with pytest.raises(ValueError, match="forgetting"):
        MassRLS(2, forgetting=1.5)
    with pytest.raises(ValueError, match="regressor"):
        MassRLS(2, regressor="magic")
    with pytest.raises(ValueError, match="moments"):
        ComMoment(LAYOUTS[2]).update(np.zeros((2, 3)), None, DT)
    with pytest.raises(ValueError, match="forces"):
        ComFullWrench(LAYOUTS[2]).update(np.zeros((3, 3)), np.zeros((2, 3)), DT)
    with pytest.raises(ValueError, match="sum of f_z"):
        force_shares(np.zeros(3))
    with pytest.raises(ValueError, match="vel_z"):
        MassAccel(2).update(np.ones(2), DT, vel_z=np.array([np.nan, np.nan]))
