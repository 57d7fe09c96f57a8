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
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from baselines.observer_study import record_episode, replay, run_study

SCENARIOS = ("two_bar", "three_triangle")
TOL = 0.02
T_CHECK = (2.0, 5.0)  # s: 2 s of convergence, then to the end of the PE phase
FO_FAST_GAIN = 100.0  # 1/s, see the module docstring
ST_SWING_SCALE = 2.0  # x DEFAULT_DERIVATIVE_BOUND, see the module docstring

_CACHE: dict = {}


def _recording(scenario, hold, noise="none", duration=5.0, seed=0):
    key = (scenario, hold, noise, duration, seed)
    if key not in _CACHE:
        _CACHE[key] = record_episode(scenario, noise, seed, duration, hold=hold)
    return _CACHE[key]


def _relative_error(rec, kind, gain):
    m = (rec.t >= T_CHECK[0]) & (rec.t <= T_CHECK[1])
    share = np.mean(rec.fz_true[m], axis=0)
    assert np.all(share > 0.5), f"implausible true grasp force share {share}"
    est = replay(rec, kind, gain)
    return np.max(np.abs(est[m] - rec.fz_true[m]), axis=0) / share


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


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_estimates_bounded_with_paper_noise(scenario):
    rec = record_episode(scenario, "paper", seed=0, duration=25.0)
    assert rec.crashed is None
    assert len(rec.t) >= int(24.9 / rec.dt)
    for kind in ("fo", "st"):
        est = replay(rec, kind, 1.0)
        assert np.all(np.isfinite(est)), kind
        assert np.max(np.abs(est)) < 100.0, f"{kind}: max |f_z| {np.max(np.abs(est))}"
        # and they are estimating something: the mean after 10 s is near the true mean
        m = rec.t >= 10.0
        assert np.all(np.abs(est[m].mean(axis=0) - rec.fz_true[m].mean(axis=0)) < 0.5), kind


def test_study_smoke(tmp_path):
    rows = run_study(scenarios=("two_bar",), noises=("none", "paper"), fo_gains=(1.0, 8.0), st_bounds=(1.0, 2.0),
                     seeds=(0,), duration=6.0, out_dir=tmp_path, settle=3.0)
    assert len(rows) == 2 * 2 * 2
    for r in rows:
        assert r["scenario"] == "two_bar" and r["observer"] in ("fo", "st") and r["n_episodes"] == 1
        # noise-free errors are well under 1 N; at the paper noise the first-order error grows ~ K (K = 8: ~3 N)
        assert np.isfinite(r["rms_N"]) and 0.0 <= r["rms_N"] < (1.0 if r["noise"] == "none" else 10.0), r
        assert 1.0 < r["fz_share_N"] < 5.0, r
        assert math.isnan(r["t_conv_s"]) or 0.0 <= r["t_conv_s"] <= 6.0 or math.isinf(r["t_conv_s"]), r
    by = {(r["noise"], r["observer"], r["gain"]): r for r in rows}
    # noise-free: a faster first-order gain has a smaller error; noise raises every error
    assert by[("none", "fo", 8.0)]["rms_N"] < by[("none", "fo", 1.0)]["rms_N"]
    for k in (("fo", 1.0), ("fo", 8.0), ("st", 1.0), ("st", 2.0)):
        assert by[("paper",) + k]["rms_N"] > by[("none",) + k]["rms_N"]
        assert by[("paper",) + k]["t_conv_s"] == by[("none",) + k]["t_conv_s"] or (
            math.isinf(by[("none",) + k]["t_conv_s"]))
    assert (tmp_path / "study.md").exists() and (tmp_path / "error_vs_convergence.png").exists()
