"""Both momentum observers on the env's own observations (thrust mode, local odometry frames).

Each agent's observation (`q`, `qdot` -> RobotModel.from_paper; `tau_applied`, the input held over the
step that just ended) is fed to the observers, reset from the first observation; the estimated grasp
force (`grasp_wrench`, on the payload, odometry axes) is compared with
`ground_truth.grasp_wrench_odom[i, 2]`. Episodes are recorded once and replayed through each observer
(`baselines.observer_study`), so both observers see identical measurements.

Tolerance: 2 % of the agent's share of the payload weight, taken as the mean true f_z of that agent
over the checked window, from t = 2 s on (the observers start at 0 N).

First-order observer: with the default gain K = 1 1/s (time constant 1 s) the estimate is still
e^-2 = 14 % short after 2 s and lags the PE swing by ~|df/dt| / K ~ 1 N (measured 8-40 % of the
share), so 2 % is impossible with the default; these checks use K = FO_FAST_GAIN = 100 1/s (measured
during the three_triangle swing: K = 20 -> 6 %, 40 -> 2.8 %).

Super-twisting observer: the defaults meet 2 % while hovering (both scenarios) and during the
two_bar swing. During the three_triangle swing they do NOT (measured 9.6 % for the leader,
drone_0, near t = 4.5 s, the grasp force changing at up to 2 N/s while the force rows' default bound
is L = 2 N/s): that case is an xfail (strict) documenting the finding, and twice the default bound
(ST_SWING_SCALE) meets it (0.4 %).

The tuning study's pieces (`baselines/observer_study.py`) are checked at the end: its fast replay
equals the step-by-step `grasp_wrench` path, its convergence time on known signals and, on a settled
noise-free hover, the first-order observer's exact first-order lag (t_conv = ln(1/band) / K_o); its
eq. 29 mass error; its equal-convergence-time interpolation on exact power laws; and a shortened
end-to-end run (the full run is a benchmark: `docs/observer_study.md`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from baselines import observer_study as study
from baselines.observer_study import record_episode, replay, run_study
from coop_aerial_env.estimation.payload_params import mass_eq29

SCENARIOS = ("two_bar", "three_triangle")
TOL = 0.02
T_CHECK = (2.0, 5.0)  # s: 2 s of convergence, then to the end of the PE phase
FO_FAST_GAIN = 100.0  # 1/s, see the module docstring
ST_SWING_SCALE = 2.0  # x DEFAULT_DERIVATIVE_BOUND, see the module docstring

_CACHE: dict = {}
# the noise-free two_bar hover is flown once, for the longest duration a test asks of it (the
# first-order lag test's 8 s); the 5 s checks read its first 5 s (a recording is causal: the first
# k steps of a longer flight are bit for bit the shorter flight's, measured)
_FLOWN_FOR = {("two_bar", True, "none", 0): 8.0}


def _truncated(rec, duration):
    k = int(round(duration / rec.dt)) + 1  # the reset observation, then one row per step
    assert len(rec.t) >= k, (len(rec.t), k)
    return dataclasses.replace(rec, t=rec.t[:k].copy(), q=rec.q[:k].copy(), qdot=rec.qdot[:k].copy(),
                               tau=rec.tau[:k].copy(), fz_true=rec.fz_true[:k].copy())


def _recording(scenario, hold, noise="none", duration=5.0, seed=0):
    key = (scenario, hold, noise, seed)
    flown = max(duration, _FLOWN_FOR.get(key, duration))
    if (key, flown) not in _CACHE:
        _CACHE[key, flown] = record_episode(scenario, noise, seed, flown, hold=hold)
    rec = _CACHE[key, flown]
    return rec if flown == duration or rec.crashed is not None else _truncated(rec, duration)


def _relative_error(rec, kind, gain):
    m = (rec.t >= T_CHECK[0]) & (rec.t <= T_CHECK[1])
    share = np.mean(rec.fz_true[m], axis=0)
    assert np.all(share > 0.5), f"implausible true grasp force share {share}"
    est = replay(rec, kind, gain)
    return np.max(np.abs(est[m] - rec.fz_true[m]), axis=0) / share


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("hold", [True, False], ids=["hover", "pe_swing"])
def test_first_order_tracks_grasp_force_with_fast_gain(scenario, hold):
    rec = _recording(scenario, hold)
    assert rec.crashed is None
    err = _relative_error(rec, "fo", FO_FAST_GAIN)
    assert np.all(err < TOL), f"first-order K={FO_FAST_GAIN}: relative f_z error {err}"


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_first_order_default_gain_is_too_slow_for_2_percent(scenario):
    """Documents why the check above needs a higher gain: K = 1 cannot reach 2 % within 2 s."""
    err = _relative_error(_recording(scenario, True), "fo", 1.0)
    assert np.max(err) > TOL


@pytest.mark.parametrize(
    "scenario,hold",
    [
        ("two_bar", True),
        ("three_triangle", True),
        ("two_bar", False),
        pytest.param("three_triangle", False, marks=pytest.mark.xfail(
            strict=True, reason="ST defaults: 9.6 % error for drone_0 during the three_triangle swing "
                                "(force changes faster than the default bound allows); see module docstring")),
    ],
    ids=["two_bar-hover", "three_triangle-hover", "two_bar-pe_swing", "three_triangle-pe_swing"],
)
def test_super_twisting_defaults_track_grasp_force(scenario, hold):
    rec = _recording(scenario, hold)
    assert rec.crashed is None
    err = _relative_error(rec, "st", 1.0)
    assert np.all(err < TOL), f"super-twisting defaults: relative f_z error {err}"


def test_super_twisting_doubled_bound_tracks_three_triangle_swing():
    err = _relative_error(_recording("three_triangle", False), "st", ST_SWING_SCALE)
    assert np.all(err < TOL), f"super-twisting L x {ST_SWING_SCALE}: relative f_z error {err}"


@pytest.mark.slow
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_estimates_bounded_with_paper_noise(scenario):
    # the swing, then 7 s of transport (12 s, was 16 s: measured mean errors after 10 s <= 0.03 N,
    # max |f_z| 3.9 N, the same as over 16 s)
    rec = record_episode(scenario, "paper", seed=0, duration=12.0)
    assert rec.crashed is None
    assert len(rec.t) >= int(11.9 / rec.dt)
    for kind in ("fo", "st"):
        est = replay(rec, kind, 1.0)
        assert np.all(np.isfinite(est)), kind
        assert np.max(np.abs(est)) < 100.0, f"{kind}: max |f_z| {np.max(np.abs(est))}"
        # and they are estimating something: the mean after 10 s is near the true mean
        m = rec.t >= 10.0
        assert np.all(np.abs(est[m].mean(axis=0) - rec.fz_true[m].mean(axis=0)) < 0.5), kind


# --------------------------------------------------------------------------------------------------
# the tuning study's pieces (baselines/observer_study.py)
# --------------------------------------------------------------------------------------------------
def test_prepared_replay_matches_grasp_wrench_path():
    """The study's precomputed per-step force map gives the same f_z as grasp_wrench step by step."""
    rec = _recording("two_bar", False)
    prep = study.prepare(rec)
    for kind, gain in (("fo", 4.0), ("st", 1.0)):
        direct = replay(rec, kind, gain)
        fast = replay(prep, kind, gain, start=0)
        assert np.allclose(fast, direct, rtol=0.0, atol=1e-9), kind
    late = replay(prep, "fo", 4.0, start=120)
    assert np.all(np.isnan(late[:120])) and np.all(late[120] == 0.0) and np.all(np.isfinite(late[121:]))


def test_convergence_time_of_known_signals():
    t = np.arange(0.0, 10.0, 0.01)
    true = np.full_like(t, 2.0)
    K = 2.0
    est = true * (1.0 - np.exp(-K * t))  # first-order step response: |err| = 2 exp(-K t)
    band = 0.02 * 2.0
    assert study.convergence_time(t, est, true, band) == pytest.approx(math.log(50.0) / K, abs=1e-4)
    # the worst column counts; a late exit from the band counts; too little time left -> inf
    est2 = np.column_stack([est, true * (1.0 - np.exp(-4.0 * t))])
    assert study.convergence_time(t, est2, np.column_stack([true, true]), band) == pytest.approx(
        math.log(50.0) / K, abs=1e-4)
    bump = est.copy()
    bump[(t > 6.0) & (t < 6.5)] += 0.1
    assert 6.49 <= study.convergence_time(t, bump, true, band) <= 6.5
    assert study.convergence_time(t, bump, true, band, min_hold=3.6) == math.inf
    with pytest.raises(ValueError, match="band"):
        study.convergence_time(t, est, true, 0.0)


@pytest.mark.slow
def test_first_order_hover_step_is_a_first_order_lag():
    """Switched on in a settled noise-free hover, the first-order observer's f_z error decays as
    exp(-K t) from the full grasp load: t_conv = ln(max share / band) / K_o per agent and ln(50) / K_o
    for the team's sum to 2 %, checked on the simulator's grasp reaction. The super-twisting observer converges (finite t_conv) and faster with
    a larger derivative bound."""
    rec = _recording("two_bar", True, duration=8.0)
    assert rec.crashed is None
    k0 = int(np.searchsorted(rec.t, 5.0))
    prep = study.prepare(rec)
    win = slice(k0, None)
    share = np.mean(np.abs(rec.fz_true[win]), axis=0)
    band = 0.02 * float(np.mean(share))
    assert np.max(np.ptp(rec.fz_true[win], axis=0)) < 0.5 * band, "hover not settled"
    for K in (4.0, 8.0):  # t_conv ~ 1 s and 0.5 s: inside the 3 s window with 1 s to spare
        est = replay(prep, "fo", K, start=k0)[win]
        tc = study.convergence_time(rec.t[win], est, rec.fz_true[win], band)
        assert tc - rec.t[k0] == pytest.approx(math.log(np.max(share) / band) / K, rel=0.05), K
        # the team's sum (the eq. 29 mass) to within 2 % of m_o g: ln(50) / K
        total = rec.fz_true[win].sum(axis=1)
        tc = study.convergence_time(rec.t[win], est.sum(axis=1), total, 0.02 * np.mean(total))
        assert tc - rec.t[k0] == pytest.approx(math.log(50.0) / K, rel=0.05), K
    tcs = [study.convergence_time(rec.t[win], replay(prep, "st", s, start=k0)[win], rec.fz_true[win], band)
           - rec.t[k0] for s in (0.5, 2.0)]
    assert np.all(np.isfinite(tcs)) and tcs[1] < tcs[0] < 2.5, tcs


def test_mass_errors_is_eq29():
    rec = _recording("two_bar", True)
    m = rec.t >= 2.0
    m_eq29 = np.array([mass_eq29(f) for f in rec.fz_true[m]])
    eae, eme = study.mass_errors(rec.t, rec.fz_true, rec.payload_mass, settle=2.0)
    err = np.abs(m_eq29 - rec.payload_mass)
    assert eae == pytest.approx(np.mean(err)) and eme == pytest.approx(np.max(err))
    # the true grasp forces of a hover carry the payload: m_o g within 2 %
    assert rec.payload_mass == 0.5 and eme < 0.01


def _row(kind, gain, t_conv, err, noise="paper"):
    return study.StudyRow(scenario="s", noise=noise, observer=kind, gain=gain, fz_rms_N=err, mass_eae_kg=err,
                          mass_eae_std_kg=0.0, mass_eme_kg=err, t_conv_s=t_conv, t_conv_agent_s=t_conv, fz_share_N=2.0,
                          n_episodes=1, crashed=0)


def test_compare_at_equal_convergence_interpolates_in_log_log():
    # FO: err = 0.4 / t, K = 4 / t; ST: err = 0.02 / t^0.5, L scale = 1 / t^2 (exact power laws)
    ts = (0.1, 0.3, 1.0, 3.0)
    rows = [_row("fo", 4.0 / t, t, 0.4 / t) for t in ts] + [_row("st", 1.0 / t ** 2, t, 0.02 / t ** 0.5)
                                                          for t in ts[:3]]
    rows.append(_row("st", 0.01, math.inf, 0.001))  # not converged: ignored
    comps = study.compare_at_equal_convergence(rows, times=(0.05, 0.2, 0.5, 2.0))
    got = {(c.metric, c.t_conv_s): c for c in comps}
    assert {t for _, t in got} == {0.2, 0.5}  # 0.05 and 2.0 lie outside the ST curve's range
    c = got[("mass_eae_kg", 0.5)]
    assert c.fo_error == pytest.approx(0.8) and c.st_error == pytest.approx(0.02 / 0.5 ** 0.5)
    assert c.ratio == pytest.approx(c.st_error / c.fo_error)
    assert c.fo_gain == pytest.approx(8.0) and c.st_scale == pytest.approx(4.0)


@pytest.mark.slow
def test_study_smoke(tmp_path):
    """The study end to end on a shortened setting (the full run is a benchmark: docs/observer_study.md)."""
    settings = study.StudySettings(scenarios=("two_bar",), noises=("none", "paper"), seeds=(0,),
                                   fo_gains=(4.0, 16.0), st_scales=(1.0, 4.0), mission_duration=6.0, settle=3.0,
                                   hover_duration=5.0, hover_start=3.0, compare_times=(0.5, 1.0))
    result = run_study(settings, out_dir=tmp_path)
    rows = result.rows
    assert len(rows) == 2 * 2 * 2
    by = {(r.noise, r.observer, r.gain): r for r in rows}
    for r in rows:
        assert r.scenario == "two_bar" and r.n_episodes == 1 and r.crashed == 0
        assert 1.0 < r.fz_share_N < 5.0, r
        assert np.isfinite(r.t_conv_s) and 0.0 < r.t_conv_s < 1.9, r
        # noise-free, over a window in the PE swing, the grasp force is tracked to 5 % of the share
        # (the first-order observer's lag) and the mass to 1 %
        if r.noise == "none":
            assert r.fz_rms_N < 0.05 * r.fz_share_N and r.mass_eae_kg < 0.005, r
        else:  # noise raises every error, the t_conv is the gain's noise-free one
            assert r.fz_rms_N > by[("none", r.observer, r.gain)].fz_rms_N, r
            assert r.t_conv_s == by[("none", r.observer, r.gain)].t_conv_s
            assert np.isfinite(r.mass_eae_kg) and r.mass_eae_kg < 2.0, r
    # a larger gain converges faster and, with the paper's noise, errs more
    for kind, lo, hi in (("fo", 4.0, 16.0), ("st", 1.0, 4.0)):
        assert by[("none", kind, hi)].t_conv_s < by[("none", kind, lo)].t_conv_s
        assert by[("paper", kind, hi)].mass_eae_kg > by[("paper", kind, lo)].mass_eae_kg
    h = result.hover["two_bar"]
    assert h["drift_total_N"] < h["band_total_N"] and h["drift_agent_N"] < h["band_agent_N"]
    assert result.mass_floor_kg[("two_bar", "none")] < 0.005
    assert {c.metric for c in result.comparisons} <= {"mass_eae_kg", "fz_rms_N"}
    assert all(np.isfinite(c.ratio) and c.ratio > 0 for c in result.comparisons)
    table = study.format_table(result)
    assert "| two_bar | paper | first-order K_o (1/s) | 16 |" in table
    assert (tmp_path / "observer_study.png").stat().st_size > 10_000
