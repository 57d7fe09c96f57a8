"""The estimators' own uncertainty (`std`) and the flags that mean converged (issue 17 item 6).

Fast checks on synthetic data with a known truth (unmarked):
- every rho method's standard error covers its true error (|error| < 3 std for most components)
  under noise of the paper's structure, on a multi-axis swing of a rigid payload;
- the paper's gradient law with a slow gain is `valid` (eq. 18 held) while far off, and its std
  says so: `converged` is False there, True once it has caught up with its data;
- the mass, COM and heading estimators' std against Monte Carlo spreads of their true errors;
- the estimates wrappers: the uncertainty slices are opt-in (the default observation is not
  touched), at their caps before the first step, the same per team and batched.
Flown checks (`slow`, short TeamTracker flights as tests/test_estimators_flown.py): noise-free and
paper-noise std against the simulator's ground truth, and the paper's rho law in Table 2's setting
(paper noise, eq. 17 ungated) not flagged converged where its error is large.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from coop_aerial_env.estimation import payload_params as pp
from coop_aerial_env.estimation.heading import HeadingLSQ, HeadingPaper
from coop_aerial_env.estimation.rho import RhoFilteredLSQ, RhoGradient, RhoLayout, RhoLSQ, RhoRef10
from coop_aerial_env.sim.rotations import rot_z
from coop_aerial_env.sim.vehicle import GRAVITY

DT = 1.0 / 60.0
LAYOUT = np.array([[-0.2309, -0.4, 0.0], [-0.2309, 0.4, 0.0], [0.4619, 0.0, 0.0]])
GAMMA = np.array([0.2, -2.5, 1.0])  # the payload frame's yaw in each gripper frame
N = 3


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _swing(seconds: float, rng, sigma_w=0.1, sigma_v=0.05):
    """(steps, N, 3) end-effector twists v, omega of a rigid flat payload swinging in yaw (0.5 rad,
    0.2 Hz) and about a horizontal axis (0.15 rad, 0.3 Hz), with white noise of std sigma_w
    (rad/s) on omega and sigma_v (m/s) on v, and the omega noise covariance."""
    v, om = [], []
    for t in np.arange(int(round(seconds / DT))) * DT:
        a, ad = 0.5 * np.sin(2 * np.pi * 0.2 * t), 0.5 * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t)
        b, bd = 0.15 * np.sin(2 * np.pi * 0.3 * t), 0.15 * 2 * np.pi * 0.3 * np.cos(2 * np.pi * 0.3 * t)
        RP = rot_z(a) @ _rot_x(b)
        w = np.array([0.0, 0.0, ad]) + bd * (rot_z(a) @ np.array([1.0, 0.0, 0.0]))
        x0d = -np.cross(w, RP @ LAYOUT[0])
        vs, ws = [], []
        for j in range(N):
            Re = RP @ rot_z(GAMMA[j])
            vs.append(Re.T @ (x0d + np.cross(w, RP @ (LAYOUT[j] - LAYOUT[0]))))
            ws.append(Re.T @ w)
        v.append(vs)
        om.append(ws)
    v, om = np.array(v), np.array(om)
    return v + rng.normal(size=v.shape) * sigma_v, om + rng.normal(size=om.shape) * sigma_w, sigma_w ** 2 * np.eye(3)


def _true_rho(i):
    return (rot_z(GAMMA[i]).T @ (LAYOUT - LAYOUT[i]).T).T


def _psi(i):
    return GAMMA - GAMMA[i]


def _run_rho(make, v, om, cov, exchange=False):
    ests = [make(i) for i in range(N)]
    for k in range(len(v)):
        sent = [e.estimate for e in ests] if exchange else None
        for i, e in enumerate(ests):
            ro = None if sent is None else np.array([sent[j][i] if j != i else np.full(3, np.nan) for j in range(N)])
            kw = {"omega_vel_cov": np.zeros((3, 3))} if hasattr(e, "omega_vel_cov") else {}
            e.update(v[k, i], om[k, i], v[k], om[k], _psi(i), DT, rho_others=ro, omega_cov=cov, **kw)
    return ests


def _run_rho_swings(make, swings):
    """`_run_rho` (no exchange) of every swing at once: agent i's estimator with batch=S, row s fed
    swing s (a row gives the same bits alone or in a batch: tests/test_rho_batch.py). Returns the
    N estimators; `.estimate[s]`, `.std[s]` are swing s's."""
    S = len(swings)
    v = np.stack([sw[0] for sw in swings], axis=1)  # (K, S, N, 3)
    om = np.stack([sw[1] for sw in swings], axis=1)
    cov = swings[0][2]
    assert all(np.array_equal(sw[2], cov) for sw in swings)
    ests = [make(i, S) for i in range(N)]
    for k in range(v.shape[0]):
        for i, e in enumerate(ests):
            kw = {"omega_vel_cov": np.zeros((3, 3))} if hasattr(e, "omega_vel_cov") else {}
            e.update(v[k, :, i], om[k, :, i], v[k], om[k], np.tile(_psi(i), (S, 1)), DT, omega_cov=cov, **kw)
    return ests


RHO_MAKERS = {  # (agent index, batch=None)
    "lsq": lambda i, b=None: RhoLSQ(N, i, batch=b),
    "lsq_window": lambda i, b=None: RhoLSQ(N, i, mode="window", window=8.0, batch=b),
    "filtered": lambda i, b=None: RhoFilteredLSQ(N, i, tau=0.05, batch=b),
    "filtered_iv": lambda i, b=None: RhoFilteredLSQ(N, i, tau=0.05, instrument=True, batch=b),
    "gradient": lambda i, b=None: RhoGradient(N, i, gate="partial", gain=40.0, batch=b),
    "ref10": lambda i, b=None: RhoRef10(N, i, batch=b),
    "layout": lambda i, b=None: RhoLayout(N, i, layout=LAYOUT, fuse=False, tau=0.05, batch=b),
}


@pytest.fixture(scope="module")
def swings():
    """Two independent noisy 8 s swings (seeds 0-1)."""
    return [_swing(8.0, np.random.default_rng(s)) for s in range(2)]


@pytest.mark.parametrize("name", [n if n in ("lsq", "filtered", "gradient", "layout") else
                                  pytest.param(n, marks=pytest.mark.slow) for n in RHO_MAKERS])
def test_rho_std_covers_the_true_error(name, swings):
    """|error| < 3 std for >= 90 % of the solved components over two seeds x three agents, and
    the std is informative (its median within a factor 10 of the median error)."""
    z, errs, stds = [], [], []
    ests = _run_rho_swings(RHO_MAKERS[name], swings)  # the two seeds as two rows of one batch
    for row in range(len(swings)):
        for i, e in enumerate(ests):
            err = np.abs(e.estimate[row] - _true_rho(i))
            s = e.std[row]
            keep = (np.arange(N) != i)[:, None] & np.isfinite(s) & (s > 0)
            z.append(err[keep] / s[keep])
            errs.append(err[keep])
            stds.append(s[keep])
    z, errs, stds = np.concatenate(z), np.concatenate(errs), np.concatenate(stds)
    assert len(z) >= 2 * N * 2 * 2, len(z)
    assert np.mean(z < 3.0) >= 0.9, (name, np.mean(z < 3.0), np.median(errs), np.median(stds))
    assert np.median(stds) < 10 * np.median(errs), (np.median(stds), np.median(errs))


def test_rho_std_without_noise_is_small_and_converged():
    v, om, cov = _swing(10.0, np.random.default_rng(0), sigma_w=0.0, sigma_v=0.0)
    for name in ("lsq", "filtered"):
        for i, e in enumerate(_run_rho(RHO_MAKERS[name], v, om, None)):
            assert np.max(np.abs(e.estimate - _true_rho(i))) < 1e-6
            assert np.max(e.std) < 1e-4, (name, e.std)
            assert e.valid and e.converged


def test_gradient_law_valid_but_far_off_is_not_converged():
    """The paper's law with a slow gain: eq. 18 has held (valid), the estimate is still far from
    the truth; its std (the gap to the data's least-squares fit) is large, so converged is False.
    With the default gain the same data bring it to its fit and converged becomes True."""
    v, om, cov = _swing(10.0, np.random.default_rng(1), sigma_w=0.02, sigma_v=0.01)
    slow = _run_rho(lambda i: RhoGradient(N, i, gate="partial", gain=0.5), v, om, cov)
    for i, e in enumerate(slow):
        err = np.abs(e.estimate - _true_rho(i)).max()
        assert e.valid and err > 0.2, (i, err)
        assert not e.converged
        assert np.max(e.std) > err / 3  # the std covers the error
        assert np.max(np.abs(e.reference_estimate - _true_rho(i))) < 0.05  # the data knew better
    fast = _run_rho(lambda i: RhoGradient(N, i, gate="partial", gain=40.0), v, om, cov)
    for i, e in enumerate(fast):
        assert e.converged, (i, e.std)
        assert np.abs(e.estimate - _true_rho(i)).max() < 3 * np.max(e.std)


def test_rho_std_inf_on_unexcited_directions():
    """A yaw-only swing: rho_z is never excited, the LSQ keeps the prior there and says inf;
    converged stays False (its threshold is on every component)."""
    rng = np.random.default_rng(2)
    e = RhoLSQ(2, 0)
    for t in np.arange(600) * DT:
        w = np.array([0.0, 0.0, 0.4 * np.cos(t)])
        rho = np.array([0.0, 0.8, 0.0])
        v_own = rng.normal(size=3) * 0.01
        v_oth = np.array([v_own, v_own + np.cross(w, rho)])
        e.update(v_own, w, v_oth, np.array([w, w]), np.zeros(2), DT)
    s = e.std
    assert np.isinf(s[1, 2]) and np.all(np.isfinite(s[1, :2])) and np.all(s[0] == 0.0)
    assert not e.converged


# ---------------------------------------------------------------------------------------------
# mass, COM, shares, heading
# ---------------------------------------------------------------------------------------------
def _mass_flight(est, seed, seconds=8.0, force_std=0.3, vel_std=0.02, mass=0.5):
    """Hover with a slow vertical oscillation; f_z noisy (white, force_std N per agent), vel_z noisy."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / 48.0
    for t in np.arange(int(round(seconds / dt))) * dt:
        vz = 0.05 * np.sin(1.5 * t)
        az = 0.05 * 1.5 * np.cos(1.5 * t)
        f = mass * (GRAVITY + az) * np.array([0.6, 0.4]) + rng.normal(size=2) * force_std
        est.update(f, dt, vel_z=vz + rng.normal(size=2) * vel_std)
    return est


# The Monte Carlo checks below fly their 20 seeds as the 20 rows of one batched estimator (batch=20,
# row s fed seed s's draws in the single flight's order): the same numbers bit for bit as 20
# separate flights (checked for every estimator here; batching: tests/test_payload_batch.py), ~20x
# faster.
MC_SEEDS = range(20)


def _mass_flights(make, seeds=MC_SEEDS, seconds=8.0, force_std=0.3, vel_std=0.02, mass=0.5):
    """`_mass_flight` of every seed at once (see above): one estimator `make(batch)`."""
    dt = 1.0 / 48.0
    ts = np.arange(int(round(seconds / dt))) * dt
    # per seed and step: 2 force draws, then 2 velocity draws (`_mass_flight`'s order)
    noise = np.stack([np.random.default_rng(s).normal(size=(len(ts), 2, 2)) for s in seeds], axis=1)
    est = make(len(seeds))
    for k, t in enumerate(ts):
        vz = 0.05 * np.sin(1.5 * t)
        az = 0.05 * 1.5 * np.cos(1.5 * t)
        f = mass * (GRAVITY + az) * np.array([0.6, 0.4]) + noise[k, :, 0] * force_std
        est.update(f, dt, vel_z=vz + noise[k, :, 1] * vel_std)
    return est


@pytest.mark.parametrize("make", [
    lambda b: pp.MassEq29(2, batch=b), lambda b: pp.MassAccel(2, smoothing=0.2, batch=b),
    lambda b: pp.MassRLS(2, batch=b), lambda b: pp.MassRLS(2, intercept=True, batch=b),
    lambda b: pp.MassRLS(2, regressor="instantaneous", batch=b),
], ids=["eq29", "accel", "rls", "rls_intercept", "rls_instantaneous"])
def test_mass_std_matches_the_monte_carlo_spread(make):
    """Over 20 seeds: the true errors' rms and the reported std agree within a factor 2, and
    |error| < 3 std in >= 90 % of the episodes."""
    e = _mass_flights(make)
    errs, stds = np.asarray(e.estimate) - 0.5, np.asarray(e.std)
    assert errs.shape == stds.shape == (len(MC_SEEDS),)
    rms = float(np.sqrt(np.mean(errs ** 2)))
    assert 0.5 < np.median(stds) / rms < 2.0, (np.median(stds), rms)
    assert np.mean(np.abs(errs) < 3 * stds) >= 0.9


def test_mass_converged_follows_the_threshold():
    quiet = _mass_flight(pp.MassEq29(2), 0, force_std=0.05)
    loud = _mass_flight(pp.MassEq29(2), 0, force_std=2.0)
    assert quiet.valid and loud.valid
    assert quiet.std < pp.MASS_STD_THRESHOLD < loud.std
    assert quiet.converged and not loud.converged
    fresh = pp.MassEq29(2)
    fresh.update(np.array([2.0, 2.0]), 0.02)
    assert fresh.valid and math.isinf(fresh.std) and not fresh.converged  # one sample: nothing known


def _com_flights(make, seeds=MC_SEEDS, seconds=6.0, noise=0.2):
    """Two agents on a bar along y, COM at (0.02, -0.1) from the centroid; minimum-norm wrenches
    with white noise (noise N, noise / 10 N m); every seed at once (see above): one estimator
    `make(layout, batch)`."""
    lay = np.array([[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]])
    o = np.array([0.02, -0.1, 0.0])
    dt = 1.0 / 48.0
    r = lay - o
    W = np.zeros((6, 12))
    for j in range(2):
        W[:3, 6 * j:6 * j + 3] = np.eye(3)
        W[3:, 6 * j:6 * j + 3] = np.array([[0, -r[j, 2], r[j, 1]], [r[j, 2], 0, -r[j, 0]], [-r[j, 1], r[j, 0], 0]])
        W[3:, 6 * j + 3:6 * j + 6] = np.eye(3)
    ts = np.arange(int(round(seconds / dt))) * dt
    # per seed and step: (2, 3) force draws, then (2, 3) moment draws
    dn = np.stack([np.random.default_rng(s).normal(size=(len(ts), 2, 2, 3)) for s in seeds], axis=1)
    est = make(lay, len(seeds))
    for k, t in enumerate(ts):
        F = 0.5 * np.array([0.3 * np.sin(t), 0.3 * np.cos(0.7 * t), GRAVITY])
        w = (np.linalg.pinv(W) @ np.r_[F, np.zeros(3)]).reshape(2, 6)
        est.update(w[:, :3] + dn[k, :, 0] * noise, w[:, 3:] + dn[k, :, 1] * noise / 10, dt)
    return est, o[:2]


@pytest.mark.parametrize("make", [lambda lay, b: pp.ComMoment(lay, batch=b),
                                  lambda lay, b: pp.ComFullWrench(lay, batch=b)], ids=["moment", "full_wrench"])
def test_com_std_matches_the_monte_carlo_spread(make):
    e, o = _com_flights(make)
    errs, stds = np.asarray(e.estimate) - o, np.asarray(e.std)
    assert errs.shape == stds.shape == (len(MC_SEEDS), 2)
    rms = np.sqrt(np.mean(errs ** 2, axis=0))
    ratio = np.median(stds, axis=0) / rms
    # the full-wrench fit pools one residual variance over its three moment rows, which this bar
    # loads unequally: its std is ~4x too large across the bar (ComFullWrench docstring)
    hi = 5.0 if e.__class__ is pp.ComFullWrench else 2.0
    assert np.all((ratio > 0.5) & (ratio < hi)), ratio
    assert np.all(np.mean(np.abs(errs) < 3 * stds, axis=0) >= 0.9)


def test_force_shares_std():
    e = pp.ForceShares(2)
    rng = np.random.default_rng(0)
    for _ in range(200):
        e.update(np.array([3.0, 2.0]) + rng.normal(size=2) * 0.2, 0.02)
    # c_0 = f_0 / (f_0 + f_1): d c_0 = (f_1 d f_0 - f_0 d f_1) / F^2 -> std 0.2 sqrt(13) / 25
    want = 0.2 * math.sqrt(13.0) / 25.0
    assert np.all(np.abs(e.std / want - 1.0) < 0.3), (e.std, want)
    assert e.converged


@pytest.mark.parametrize("cls", [HeadingPaper, HeadingLSQ])
def test_heading_std_matches_the_monte_carlo_spread(cls):
    """Tilted grippers (0.1 rad, direction rotating), true psi = 1.2 rad, attitude noise 0.01 rad:
    over 20 seeds the std and the errors' rms agree within a factor 2."""
    S = len(MC_SEEDS)
    ts = np.arange(300) * 0.02
    # the seeds as the rows of one batched estimator (see above); per seed and step 4 draws
    dn = np.stack([np.random.default_rng(s).normal(size=(len(ts), 4)) for s in MC_SEEDS], axis=1) * 0.01
    est = cls(2, 0, attitude_noise=0.01, batch=S)
    for t, n in zip(ts, dn):
        a = 0.5 * t
        tilt = 0.1
        # gripper 0's gravity direction tilted towards alpha_0 = a, gripper 1's towards a - psi
        phi0, th0 = tilt * math.sin(a), -tilt * math.cos(a)
        phi1, th1 = tilt * math.sin(a - 1.2), -tilt * math.cos(a - 1.2)
        R0 = np.array([_euler_R(phi0 + n[s, 0], th0 + n[s, 1]) for s in range(S)])
        tilts = np.stack([np.stack([phi0 + n[:, 0], th0 + n[:, 1]], axis=1),
                          np.stack([phi1 + n[:, 2], th1 + n[:, 3]], axis=1)], axis=1)  # (S, 2 agents, 2)
        est.update(R0, tilts)
    errs = np.array([math.remainder(x - 1.2, 2 * math.pi) for x in est.estimate[:, 1]])
    stds = np.asarray(est.std)[:, 1]
    rms = float(np.sqrt(np.mean(errs ** 2)))
    assert 0.5 < np.median(stds) / rms < 2.0, (np.median(stds), rms)
    assert np.all(est.converged) and np.all(np.asarray(est.std)[:, 0] == 0.0)


def _euler_R(phi, theta):
    from coop_aerial_env.sim.rotations import euler_to_matrix
    return euler_to_matrix(np.array([phi, theta, 0.3]))


def test_std_threshold_arguments_checked():
    for make in (lambda: RhoLSQ(2, 0, std_threshold=0.0), lambda: pp.MassEq29(2, std_threshold=-1.0),
                 lambda: HeadingLSQ(2, 0, std_threshold=0.0), lambda: pp.ComMoment(LAYOUT, std_window=0.0)):
        with pytest.raises(ValueError, match="std_"):
            make()


# ---------------------------------------------------------------------------------------------
# the estimates wrappers
# ---------------------------------------------------------------------------------------------
WRAP_STEPS = 130  # control steps: the force shares are fed from 1 s on (the observer's settling)
PLAIN_STEPS = 40


def test_wrappers_uncertainty_opt_in_per_team_equals_batched():
    """uncertainty=True appends the std slices after the default ones, which stay bit for bit
    what the default wrapper gives; before the first step every std reads its cap and every
    converged flag 0; team k of the batched wrapper equals the per-team wrapper with seed s + k."""
    import coop_aerial_env
    from baselines.policy import BaselinePolicy
    from coop_aerial_env.wrappers import EstimatesWrapper
    from coop_aerial_env.wrappers._base import core_env
    from coop_aerial_env.wrappers.estimates import STD_CAP, unknown_uncertainty, uncertainty_layout
    from coop_aerial_env.wrappers.vector import VectorEstimatesWrapper

    seed, k_teams = 3, 2
    venv = VectorEstimatesWrapper(coop_aerial_env.vector_env("two_bar", num_envs=k_teams, noise="paper"),
                                  "paper", uncertainty=True)
    singles = [EstimatesWrapper(coop_aerial_env.parallel_env("two_bar", noise="paper"), "paper", uncertainty=True)
               for _ in range(k_teams)]
    plain = EstimatesWrapper(coop_aerial_env.parallel_env("two_bar", noise="paper"), "paper")
    pilots = [BaselinePolicy(core_env(s), "nominal") for s in singles]
    try:
        names = singles[0].possible_agents
        d_plain = plain.observation_space(names[0]).shape[0]
        extra = sum(size for _, size in uncertainty_layout("est", 2))
        assert singles[0].observation_space(names[0]).shape[0] == d_plain + extra
        assert venv.obs_slices == singles[0].obs_slices
        assert list(singles[0].obs_slices)[-7:] == [n for n, _ in uncertainty_layout("est", 2)]
        obs, _ = venv.reset(seed=seed)
        sobs = [s.reset(seed=seed + k)[0] for k, s in enumerate(singles)]
        pobs = plain.reset(seed=seed)[0]
        for p in pilots:
            p.reset(0)
        for k in range(k_teams):
            for i, a in enumerate(names):
                assert np.array_equal(sobs[k][a][d_plain:], unknown_uncertainty(2).astype(sobs[k][a].dtype))
                assert np.array_equal(obs[k, i, d_plain:], unknown_uncertainty(2).astype(obs.dtype))
        assert sobs[0]["drone_0"][venv.obs_slices["est_rho_std"]][0] == STD_CAP["rho"]
        worst, finite_std, converged = 0.0, 0, 0
        for step in range(WRAP_STEPS):
            for k in range(k_teams):
                ref = np.stack([sobs[k][a] for a in names])
                worst = max(worst, float(np.max(np.abs(obs[k] - ref) / np.maximum(1.0, np.abs(ref)))))
                finite_std += int(np.count_nonzero(ref[:, venv.obs_slices["est_share_std"]] < STD_CAP["shares"]))
                converged += int(np.count_nonzero(ref[:, venv.obs_slices["est_converged"]]))
            for a in names if step < PLAIN_STEPS else ():  # the default slices: the plain wrapper's, bit for bit
                assert np.array_equal(sobs[0][a][:d_plain], pobs[a])
            acts = np.stack([np.stack(list(p.act(core_env(s).core_observations()).values()))
                             for p, s in zip(pilots, singles)]).astype(np.float32)
            obs, *_ = venv.step(acts)
            sobs = [s.step({n: acts[k, i] for i, n in enumerate(names)})[0] for k, s in enumerate(singles)]
            if step < PLAIN_STEPS:
                pobs = plain.step({n: acts[0, i] for i, n in enumerate(names)})[0]
        assert worst <= 1e-9, worst
        assert finite_std > 0 and converged > 0  # the slices held numbers and flags
    finally:
        venv.close()
        plain.close()
        for s in singles:
            s.close()


# ---------------------------------------------------------------------------------------------
# flown (slow): std against the simulator's ground truth
# ---------------------------------------------------------------------------------------------
# s: the steps from the PE phase's end + 1 s (6 s) to FLOWN_S are checked. 8 s (was 10 s) keeps 2 s of
# them: measured on these flights, every coverage below is >= 0.96 over 6-8 s (rho_paper with paper
# noise the lowest: 0.961 at 8 s, 0.981 at 10 s; all others 1.000) and the paper's law is valid while
# far off on 240 agent-steps (480 over 6-10 s), never converged there
FLOWN_S = 8.0
FLOWN_RHO = ("rho_paper", "rho_lsq_filtered", "rho_layout")
FLOWN_OTHERS = ("heading_paper", "heading_lsq", "mass_paper", "mass_rls", "shares_paper", "com_eq33", "com_moment")


def _fly_record(scenario, noise, config, tilt=None, seed=1):
    """A TeamTracker flight (true state; the estimators open loop, local frames) of FLOWN_S s: per
    step after the PE phase + 1 s and per method, (error (N, ...), std (N, ...), valid (N,),
    converged (N,)) against the ground truth."""
    import coop_aerial_env
    from coop_aerial_env.control.tracking import TeamTracker
    from coop_aerial_env.estimation.pipeline import EstimationPipeline
    from coop_aerial_env.sim.rotations import wrap_angle
    from coop_aerial_env.sim.scenario import load_scenario

    sc = load_scenario(scenario)
    if tilt is not None:
        sc = sc.with_mission(pe_tilt_amplitude=tilt)
    env = coop_aerial_env.parallel_env(sc, noise=noise, frames="local")
    try:
        obs, _ = env.reset(seed=seed)
        tracker = TeamTracker(env)
        pipe = EstimationPipeline(env, config)
        pipe.reset(obs)
        methods, quantity = pipe.batch.agents.methods, pipe.batch.quantity
        t0 = env.scenario.mission.pe_duration + 1.0
        rec = {name: [] for name in methods}
        for _ in range(int(round(FLOWN_S / env.dt))):
            obs, _, term, _, infos = env.step(tracker.act())
            assert not any(term.values()), infos["drone_0"].get("crash")
            est = pipe.update(obs)
            if est.time < t0:
                continue
            gt = infos["drone_0"]["ground_truth"]
            truth = {"rho": gt.rho, "heading": gt.heading, "mass": gt.payload_mass,
                     "com": np.asarray(gt.payload_com_offset[:2]), "shares": np.asarray(gt.force_share)[None]}
            for name, m in methods.items():
                q = quantity[name]
                err = np.array(est.methods[name].values) - truth[q]
                if q == "heading":
                    err = wrap_angle(err)
                rec[name].append((np.abs(err), np.array(m.std, dtype=float), np.array(est.methods[name].valid),
                                  np.array(m.converged)))
        return rec
    finally:
        env.close()


def _coverage(rows):
    """Fraction of the components with a finite std whose |error| < 3 std + 1e-9 (the own rows,
    error and std exactly 0, left out)."""
    e = np.concatenate([r[0].ravel() for r in rows])
    s = np.concatenate([r[1].ravel() for r in rows])
    keep = np.isfinite(s) & ((s > 0) | (e > 0))
    return float(np.mean(e[keep] < 3 * s[keep] + 1e-9)), int(keep.sum())


def _print_summary(title, rec):
    print(f"\n{title}: method, coverage (|err| < 3 std), median |err|, median std, valid, converged, "
          "max |err| while converged")
    for name, rows in rec.items():
        cov, n = _coverage(rows)
        e = np.concatenate([r[0].ravel() for r in rows])
        s = np.concatenate([r[1].ravel() for r in rows])
        fin = np.isfinite(s) & (s > 0)
        conv = np.concatenate([r[3].ravel() for r in rows])
        worst = [r[0].reshape(len(r[3]), -1).max(axis=1)[r[3]] for r in rows]
        worst = np.concatenate(worst)
        print(f"  {name:18s} {cov:5.3f} (n={n:5d}) {np.median(e[e > 0]) if (e > 0).any() else 0.0:8.4f} "
              f"{np.median(s[fin]) if fin.any() else float('inf'):8.4f} "
              f"{np.mean(np.concatenate([r[2].ravel() for r in rows])):5.2f} {conv.mean():5.2f} "
              f"{worst.max() if worst.size else float('nan'):8.4f}")


@pytest.fixture(scope="module")
def paper_noise_flight():
    """Table 2's setting for the paper's rho law: two_bar, the paper's mission (yaw swing), paper
    noise, eq. 17 ungated (stepping at every sample, as the paper), beside our methods."""
    from coop_aerial_env.estimation.pipeline import PipelineConfig

    cfg = PipelineConfig.paper(extra=FLOWN_RHO[1:] + FLOWN_OTHERS[1:], options={"rho_paper": {"gate": "none"}})
    rec = _fly_record("two_bar", "paper", cfg)
    _print_summary("two_bar, paper noise, eq. 17 ungated", rec)
    return rec


@pytest.fixture(scope="module")
def noise_free_flight():
    """two_bar with the horizontal-axis PE manoeuvre (10 deg tilt), noise-free, the improved preset
    and the paper's methods beside it."""
    from coop_aerial_env.estimation.pipeline import PipelineConfig

    cfg = PipelineConfig.improved(extra=FLOWN_RHO[:2] + FLOWN_OTHERS[:2] + FLOWN_OTHERS[3:5] + ("com_eq33",))
    rec = _fly_record("two_bar", "none", cfg, tilt=math.radians(10.0))
    _print_summary("two_bar, noise-free, tilted swing", rec)
    return rec


@pytest.mark.slow
def test_flown_paper_rho_law_far_off_is_not_converged(paper_noise_flight):
    """Where the paper's rho law is more than its 0.1 m threshold off, the new flag is False at
    every step and agent (while the old flag, `valid`, is True there: the case item 6 is about)."""
    rows = paper_noise_flight["rho_paper"]
    far = np.array([r[0].reshape(len(r[3]), -1).max(axis=1) > 0.1 for r in rows])
    valid = np.array([r[2] for r in rows])
    conv = np.array([r[3] for r in rows])
    assert (far & valid).any(), "not vacuous: the law is valid while far off somewhere"
    assert not (far & conv).any()


@pytest.mark.slow
@pytest.mark.parametrize("name", FLOWN_RHO + ("heading_paper", "heading_lsq", "mass_paper", "mass_rls", "shares_paper"))
def test_flown_paper_noise_std_covers_the_true_error(paper_noise_flight, name):
    cov, n = _coverage(paper_noise_flight[name])
    assert n > 0 and cov >= 0.9, (name, cov, n)


@pytest.mark.slow
@pytest.mark.parametrize("name", FLOWN_RHO[:2] + ("heading_paper", "heading_lsq", "mass_paper", "mass_rls",
                                                  "shares_paper", "com_moment"))
def test_flown_noise_free_std_covers_the_true_error(noise_free_flight, name):
    cov, n = _coverage(noise_free_flight[name])
    assert n > 0 and cov >= 0.9, (name, cov, n)
