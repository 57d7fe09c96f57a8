"""The estimators on flown missions (issue 4): the estimation pipeline (`PipelineConfig.improved()`)
fed only with what each agent has, the team flown by TeamTracker from the true state (estimators
open-loop), local odometry frames, checked against the simulator's ground truth.

Episodes (each flown once per module): the paper's mission (yaw swing, then transport) for two_bar
and three_triangle; the same with the horizontal-axis PE manoeuvre (`pe_tilt_amplitude` 10 deg,
which makes rho_z observable) for both and for the 4-point file tests/data/four_point_flown.toml;
all noise-free, FLIGHT_S s long. Tolerances (issue 4), checked at every step of the last
CHECK_S s of the flight (after the PE phase and the start-of-transport transient: mass and COM are
static balances, and the measured errors right after the swing ends are up to ~10 %):
heading 1 deg, rho 5 mm per axis (rho_z on the tilted missions), mass 1 %, COM 5 mm (moment-
inclusive form), force shares 0.01. The paper's rho law, the ref. [10] reconstruction and eq. 33 run
beside them (issue 17 item 4): their tolerances are stated where they are tested. With the paper's noise (three_triangle, tilted swing): every
estimate of every method stays finite; the validity flags are all false at the first step, mass
and COM false during the PE phase, and all true at the end (NOISY_S = 6 s).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.estimation import registry
from coop_aerial_env.estimation.payload_params import ComFullWrench
from coop_aerial_env.estimation.pipeline import EstimationPipeline, PipelineConfig
from coop_aerial_env.sim.rotations import wrap_angle
from coop_aerial_env.sim.scenario import load_scenario

# missions flown per scenario in module fixtures: ~100 s wall on the loaded 2-core machine (measured
# 99 s, 118 s before the paper-noise flight was shortened to NOISY_S); each 10 s flight ~15 s. In the
# default run (not the slow tier): every estimator against the simulator's truth in flight.

FLIGHT_S = 10.0
CHECK_S = 1.0
NOISY_S = 6.0  # the paper-noise flight (`noisy`)
TILT = math.radians(10.0)
FOUR_POINT = Path(__file__).parent / "data" / "four_point_flown.toml"
HEADING_TOL_DEG, RHO_TOL, MASS_TOL, COM_TOL, SHARE_TOL = 1.0, 0.005, 0.01, 0.005, 0.01
# run beside the improved preset: the prefiltered measurement-only fit and the known-configuration
# fit (rho.py); same 5 mm tolerance (rho_z: the layout's 0 always, the free fit's only when tilted)
NEW_RHO = ("rho_lsq_filtered", "rho_layout")
# the paper's methods, run beside them on the same flights (issue 17 item 4; tolerances below)
PAPER = ("rho_paper", "rho_ref10", "com_eq33")

EPISODES = {
    "two_bar-paper": ("two_bar", 0.0),
    "three_triangle-paper": ("three_triangle", 0.0),
    "two_bar-tilt": ("two_bar", TILT),
    "three_triangle-tilt": ("three_triangle", TILT),
    "four_point-tilt": (str(FOUR_POINT), None),  # the file's own 10 deg tilt
}
TILTED = [k for k in EPISODES if k.endswith("tilt")]

# two_bar on the paper's (yaw-only) mission is the hardest case for the heading: the swing tilts
# the grippers only ~0.05 rad, so any relative tilt the grasp constraints allow shows up directly.
# With PyBullet's default 50 solver iterations that compliance (~5 mrad) put the heading 1.04 deg
# off; world.SOLVER_ITERATIONS = 200 removes it (0.15 mrad).


def _scenario(name, tilt):
    sc = load_scenario(name)
    return sc if tilt is None else sc.with_mission(pe_tilt_amplitude=tilt)


def _fly(scenario, noise="none", seed=1, flight_s=FLIGHT_S, extra=()):
    """Fly once; per step (from the first) the pipeline's estimates and the ground truth."""
    env = coop_aerial_env.parallel_env(scenario, noise=noise, frames="local")
    try:
        obs, _ = env.reset(seed=seed)
        tracker = TeamTracker(env)
        pipe = EstimationPipeline(env, PipelineConfig.improved(extra=extra))
        pipe.reset(obs)
        # the full-wrench COM fit fed with the TRUE grasp wrenches (payload axes) on the very steps
        # the pipeline feeds its own (transport phase, every agent's payload axes valid, observer
        # settled): it separates the estimator from the observer's wrench error
        true_fit = ComFullWrench(env.grasp_points)
        steps, true_com = [], []
        for _ in range(int(round(flight_s / env.dt))):
            obs, _, term, _, infos = env.step(tracker.act())
            assert not any(term.values()), f"crash: {infos['drone_0'].get('crash')!r}"
            est = pipe.update(obs)
            gt = infos["drone_0"]["ground_truth"]
            fed = (obs["drone_0"][env.obs_slices["phase"]][1] > 0.5 and est.time >= 1.0
                   and all(m.axes_valid for m in pipe.messages))
            if fed:
                R, w = gt.payload_rotation, gt.grasp_wrench  # world axes -> payload axes: w @ R
                true_fit.update(w[:, :3] @ R, w[:, 3:] @ R, env.dt)
            true_com.append(true_fit.estimate)
            steps.append((est, gt))
        return {"steps": steps, "n": env.n, "dt": env.dt, "pe": env.scenario.mission.pe_duration,
                "true_com": true_com, "layout": np.asarray(env.grasp_points, dtype=float)}
    finally:
        env.close()


@pytest.fixture(scope="module", params=list(EPISODES))
def flown(request):
    """One noise-free flight per episode; errors of every agent over the last CHECK_S s."""
    name, tilt = EPISODES[request.param]
    rec = _fly(_scenario(name, tilt), extra=NEW_RHO + ("com_full_wrench",) + PAPER)
    k0 = len(rec["steps"]) - int(round(CHECK_S / rec["dt"]))
    est_end, gt_end = rec["steps"][-1]
    err = {"heading": [], "rho": [], "mass": [], "com": [], "shares": [], "valid": []}
    for m in NEW_RHO:
        err[m] = []
        err[m + "/valid"] = []
    err["com_full_wrench"], err["com_full_wrench/valid"] = [], []
    err["com_full_wrench/true_wrench"] = [np.abs(c - gt.payload_com_offset[:2]).max()
                                          for c, (_, gt) in zip(rec["true_com"][k0:], rec["steps"][k0:])]
    for m in ("rho_paper", "rho_ref10"):  # (N, N, 3): agent i's |rho^i_j - true| at the last step
        err[m + "/final"] = np.array([np.abs(est_end.methods[m].values[i] - gt_end.rho[i]) for i in range(rec["n"])])
    err["com_eq33/formula"], err["com_eq33/explained"] = [], []
    for est, gt in rec["steps"][k0:]:
        # eq. 33 computed here from the simulator's grasp wrenches (payload axes) and the layout's
        # arms r_j = l_j - mean l; and the part of the balance it drops, the grasp moments' gap
        # (-sum m_jy, sum m_jx) / sum f_jz, which the complete static balance adds back
        R, w = gt.payload_rotation, gt.grasp_wrench
        f, mo = w[:, :3] @ R, w[:, 3:] @ R
        r = rec["layout"] - rec["layout"].mean(axis=0)
        fz = f[:, 2].sum()
        eq33 = (f[:, 2] @ r[:, :2]) / fz
        gap = np.array([-mo[:, 1].sum(), mo[:, 0].sum()]) / fz
        for i in range(rec["n"]):
            o = est.methods["com_eq33"].values[i]
            err["com_eq33/formula"].append(np.abs(o - eq33).max())
            err["com_eq33/explained"].append(np.abs(o + gap - gt.payload_com_offset[:2]).max())
        for i in range(rec["n"]):
            cf = est.methods["com_full_wrench"]
            err["com_full_wrench"].append(np.abs(cf.values[i] - gt.payload_com_offset[:2]).max())
            err["com_full_wrench/valid"].append(bool(cf.valid[i]))
        for m in NEW_RHO:
            for i in range(rec["n"]):
                err[m].append(np.abs(est.methods[m].values[i] - gt.rho[i]).max(axis=0))
                err[m + "/valid"].append(bool(est.methods[m].valid[i]))
        for i, a in enumerate(est.agents):
            err["heading"].append(np.degrees(np.abs(wrap_angle(a.heading - gt.heading[i]))).max())
            err["rho"].append(np.abs(a.rho - gt.rho[i]).max(axis=0))
            err["mass"].append(abs(a.mass - gt.payload_mass) / gt.payload_mass)
            err["com"].append(np.abs(a.com - gt.payload_com_offset[:2]).max())
            err["shares"].append(np.abs(a.shares - gt.force_share).max())
            err["valid"].append(all(a.valid.values()))
    out = {k: np.array(v) for k, v in err.items()}
    out["episode"] = request.param
    return out


def test_flags_valid_after_pe(flown):
    assert flown["valid"].all()


def test_heading_within_1_deg(flown):
    assert flown["heading"].max() < HEADING_TOL_DEG, f"{flown['episode']}: {flown['heading'].max():.3f} deg"


def test_rho_xy_within_5_mm(flown):
    worst = flown["rho"][:, :2].max(axis=0)
    assert np.all(worst < RHO_TOL), f"{flown['episode']}: rho x, y error {worst * 1e3} mm"


def test_rho_z_within_5_mm_with_tilt(flown):
    if flown["episode"] not in TILTED:
        pytest.skip("rho_z is observable only with the horizontal-axis manoeuvre")
    worst = flown["rho"][:, 2].max()
    assert worst < RHO_TOL, f"{flown['episode']}: rho_z error {worst * 1e3:.2f} mm"


@pytest.mark.parametrize("method", NEW_RHO)
def test_new_rho_methods_within_5_mm(flown, method):
    assert np.all(flown[method + "/valid"]), f"{flown['episode']}: {method} not valid at the end"
    worst = flown[method].max(axis=0)
    axes = 3 if (method == "rho_layout" or flown["episode"] in TILTED) else 2
    assert np.all(worst[:axes] < RHO_TOL), f"{flown['episode']}: {method} error {worst * 1e3} mm"


def test_full_wrench_com_within_5_mm(flown):
    """The full-wrench COM fit as the pipeline feeds it (the super-twisting observer's grasp wrenches
    from the start of transport, payload axes from the improved preset's rho), noise-free. On
    three_triangle and four_point it misses 5 mm (measured on the tree grasp: 5.0 mm three_triangle,
    5.9 mm three_triangle with the tilt swing, 37.7 mm four_point, last second of 10 s). The cause
    is the observer, not the fit (docs/fidelity.md, "com_full_wrench"): during the PE swing the
    grasp forces change at up to 10-50 N/s, beyond the observer's slew rate S1 = 1.1 L = 2.2 N/s
    (observers.py, DEFAULT_DERIVATIVE_BOUND), so it enters transport 0.5-6.5 N off and needs ~3 s
    to catch up, and the fit's growing window keeps those first samples; the same fit fed with the
    true grasp wrenches on the same steps is within 1 mm (next test). Expected to fail there
    (strict: a pass fails the test, so that a fix shows up)."""
    assert np.all(flown["com_full_wrench/valid"]), f"{flown['episode']}: com_full_wrench not valid"
    worst = flown["com_full_wrench"].max()
    if not flown["episode"].startswith("two_bar"):
        if worst < COM_TOL:
            pytest.fail(f"{flown['episode']}: now within {1e3 * worst:.2f} mm - remove this xfail")
        pytest.xfail(f"the observer's post-swing lag kept by the growing window: {1e3 * worst:.1f} mm")
    assert worst < COM_TOL, f"{flown['episode']}: {1e3 * worst:.2f} mm"


def test_full_wrench_com_fit_within_5_mm_on_the_true_grasp_wrench(flown):
    """The estimator alone: fed with the simulator's grasp wrenches on the steps the pipeline feeds
    (quasi-static: the balance omits the payload's angular acceleration), within 5 mm in every
    episode (measured 0.06 / 0.04 / 0.31 / 0.73 mm on two_bar, three_triangle, three_triangle with
    the tilt swing, four_point)."""
    worst = max(flown["com_full_wrench/true_wrench"])
    assert worst < COM_TOL, f"{flown['episode']}: {1e3 * worst:.2f} mm"


# The paper's rho law (eqs. 15-17, `rho_paper`: gated by the PE check in this preset) and the
# ref. [10] reconstruction noise-free on the same flights: worst |rho^i_j - true| over agents and
# rows at the end of the 10 s flight (x, y on the yaw-only swing, where rho_z is unobservable;
# x, y, z with the tilt swing). Both converge slowly from errors of 0.4-0.8 m, so the tolerances
# are the measured values (commit of this test) with ~20 % margin, not the 5 mm of our methods:
# rho_paper 0.018 / 0.060 m (two_bar, three_triangle, yaw), 0.000 / 0.043 / 0.013 m (tilted
# two_bar, three_triangle, four_point); rho_ref10 0.13 m on three_triangle's yaw swing (x, y), 0.008 /
# 0.099 / 0.19 m tilted. They catch a law that stalls or diverges (a flipped or missing S(omega)^T
# factor), not one that is merely slower.
RHO_PAPER_TOL = {"two_bar-paper": 0.025, "three_triangle-paper": 0.075, "two_bar-tilt": 0.005,
                 "three_triangle-tilt": 0.055, "four_point-tilt": 0.02}
REF10_TOL = {"three_triangle-paper": 0.16, "two_bar-tilt": 0.012, "three_triangle-tilt": 0.125,
             "four_point-tilt": 0.23}


def _rho_axes(episode):
    return 3 if episode in TILTED else 2


def test_paper_rho_law_converges_on_its_own_manoeuvre(flown):
    ep = flown["episode"]
    worst = flown["rho_paper/final"].max(axis=(0, 1))[:_rho_axes(ep)]
    assert np.all(worst < RHO_PAPER_TOL[ep]), f"{ep}: rho_paper error {worst} m, tolerance {RHO_PAPER_TOL[ep]} m"


def test_rho_ref10_in_flight(flown):
    ep = flown["episode"]
    if ep not in REF10_TOL:
        # measured 0.33 / 0.13 / 1.20 m (x, y, z) for agent 1 at 10 s: with a yaw-only swing of a
        # two-point team R_hat's tilt and rho trade off (RhoRef10's docstring), and the law drifts
        # along that family instead of converging
        pytest.skip("ref. [10]'s 6-DOF reconstruction has no unique solution on two_bar's yaw-only swing")
    worst = flown["rho_ref10/final"].max(axis=(0, 1))[:_rho_axes(ep)]
    assert np.all(worst < REF10_TOL[ep]), f"{ep}: rho_ref10 error {worst} m, tolerance {REF10_TOL[ep]} m"


def test_com_eq33_is_eq33_and_misses_by_the_grasp_moments(flown):
    """Eq. 33 in flight, against the simulator: the pipeline's `com_eq33` (fed the super-twisting
    observer's wrenches in its payload axes) equals eq. 33 computed here from the true grasp forces
    and the layout's arms, and its error against the true COM is exactly the part of the static
    balance eq. 33 drops, the grasp moments' (-sum m_jy, sum m_jx) / sum f_jz: so its bias on a
    rigid grasp (up to 0.16 m on these flights) is the method's, not the code's. Measured worst over
    the last second: 0.3 mm (formula), 0.6 mm (explained); tolerance 1 mm."""
    ep = flown["episode"]
    assert flown["com_eq33/formula"].max() < 1e-3, f"{ep}: {1e3 * flown['com_eq33/formula'].max():.2f} mm"
    assert flown["com_eq33/explained"].max() < 1e-3, f"{ep}: {1e3 * flown['com_eq33/explained'].max():.2f} mm"


def test_mass_within_1_percent(flown):
    assert flown["mass"].max() < MASS_TOL, f"{flown['episode']}: {100 * flown['mass'].max():.2f} %"


def test_com_within_5_mm(flown):
    assert flown["com"].max() < COM_TOL, f"{flown['episode']}: {1e3 * flown['com'].max():.2f} mm"


def test_force_shares_within_001(flown):
    assert flown["shares"].max() < SHARE_TOL, f"{flown['episode']}: {flown['shares'].max():.4f}"


@pytest.fixture(scope="module")
def noisy():
    """three_triangle with the tilt swing (with the yaw-only swing, the paper's noise keeps the PE
    monitor's compensated lambda_min below its threshold through the PE phase: no excitation of
    rho_z), paper noise, every registry method side by side. NOISY_S = 6 s: the PE phase (5 s) and
    1 s of transport; every flag of every agent is true from t = 5.0 s on (measured: mass and COM
    the last, at the PE phase's end; rho and heading at 2.15 s), so the flags' end state is reached
    with a second to spare (was 8 s: 2 s more flight, ~25 % of this fixture)."""
    return _fly(_scenario("three_triangle", TILT), noise="paper", seed=2, flight_s=NOISY_S,
                extra=tuple(registry.available()))


def test_paper_noise_every_estimate_finite(noisy):
    for k, (est, _) in enumerate(noisy["steps"]):
        for a in est.agents:
            for field in ("mass", "com", "rho", "heading", "shares", "centroid", "grasp_force", "grasp_moment"):
                assert np.all(np.isfinite(getattr(a, field))), (k, field)
        for name, m in est.methods.items():
            assert all(np.all(np.isfinite(v)) for v in m.values), (k, name)


def test_paper_noise_validity_flags(noisy):
    steps, pe = noisy["steps"], noisy["pe"]
    assert not any(any(a.valid.values()) for a in steps[0][0].agents), "a flag is true at the first step"
    during_pe = [est for est, _ in steps if est.time < pe - 1e-9]
    assert during_pe and not any(a.valid["mass"] or a.valid["com"] for est in during_pe for a in est.agents)
    last = steps[-1][0]
    assert all(all(a.valid.values()) for a in last.agents), [a.valid for a in last.agents]
