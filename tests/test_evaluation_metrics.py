"""Metric functions of the evaluation on hand-made series (baselines/evaluation/metrics.py)."""

import math

import numpy as np
import pytest

from baselines.evaluation import metrics
from baselines.evaluation.results import validate_results


def test_window_errors_known_series():
    t = np.arange(0.0, 20.0, 1.0)                  # s
    err = np.where(t < 10.0, 5.0, 0.0)             # transient before the window: ignored
    err[t >= 10.0] = [0.1, -0.2, 0.3, -0.1, 0.0, 0.2, -0.3, 0.1, 0.0, -0.2]
    w = metrics.window_errors(t, err, t_eval=10.0)
    assert w.E_ae == pytest.approx(np.mean(np.abs(err[10:])))   # divides by the number of samples
    assert w.E_me == pytest.approx(0.3)
    assert w.samples == 10 and w.coverage == 1.0


def test_window_errors_pools_values_and_skips_invalid():
    t = np.array([9.0, 10.0, 11.0, 12.0])
    err = np.array([[9.0, 9.0], [0.1, np.nan], [-0.4, 0.2], [np.nan, np.nan]])   # (K, pairs)
    w = metrics.window_errors(t, err, 10.0)
    assert w.samples == 3 and w.coverage == pytest.approx(3 / 6)
    assert w.E_ae == pytest.approx((0.1 + 0.4 + 0.2) / 3)
    assert w.E_me == pytest.approx(0.4)
    empty = metrics.window_errors(t, np.full((4, 2), np.nan), 10.0)
    assert math.isnan(empty.E_ae) and empty.samples == 0


def test_max_error_never_below_mean_error():
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 25.0, 3001)
    runs = [metrics.window_errors(t, rng.normal(0.05, 0.2, (3001, 2, 3))) for _ in range(20)]
    assert all(r.E_me >= r.E_ae for r in runs)
    ae = metrics.summarize(r.E_ae for r in runs)
    me = metrics.summarize(r.E_me for r in runs)
    assert me.mean >= ae.mean and ae.n == me.n == 20
    # a Gaussian error of std 0.2 and mean 0.05: E|e| is about 0.165 (folded normal)
    assert ae.mean == pytest.approx(0.165, abs=0.01)


def test_summarize_drops_missing_runs():
    s = metrics.summarize([1.0, None, float("nan"), 3.0])
    assert (s.mean, s.std, s.n) == (2.0, 1.0, 2)
    assert metrics.summarize([]).as_dict() == {"mean": None, "std": None, "n": 0}


def test_iqm_and_bootstrap():
    assert metrics.iqm(np.arange(1.0, 9.0)) == pytest.approx(4.5)        # mean of 3, 4, 5, 6
    assert metrics.iqm([1.0, 2.0, 3.0, 1000.0]) == pytest.approx(2.5)      # robust to the outlier
    x = np.random.default_rng(0).normal(10.0, 1.0, 40)
    lo, hi = metrics.bootstrap_ci(x, metrics.iqm, seed=1)
    assert lo < metrics.iqm(x) < hi and hi - lo < 1.5
    assert metrics.bootstrap_ci(x, metrics.iqm, seed=1) == (lo, hi)        # seeded: reproducible


def test_tracking_rmse_and_success():
    p = np.zeros((4, 3))
    d = np.array([[0.0, 0.0, 0.0], [0.3, 0.4, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert metrics.tracking_rmse(p, d) == pytest.approx(np.sqrt(0.25 / 4))
    assert metrics.is_success([1.0, 1.0, 0.6], [1.05, 1.0, 0.6], crashed=False)
    assert not metrics.is_success([1.0, 1.0, 0.6], [1.05, 1.0, 0.6], crashed=True)
    assert not metrics.is_success([1.0, 1.2, 0.6], [1.0, 1.0, 0.6], crashed=False)


def _results(**over):
    row = {"E_ae": {"mean": 0.1, "std": 0.01}, "E_me": {"mean": 0.3, "std": 0.02}}
    res = {"scenario": "two_bar", "policy": "paper", "action_mode": "thrust", "noise": "paper", "episodes": 30,
           "seed": 0, "estimators": {"mass_paper": {"mass": row}}, "tracking_rmse": {"mean": 0.1, "std": 0.0},
           "success_rate": 1.0, "return": {"mean": 1.0, "std": 0.0}}
    res.update(over)
    return res


def test_validator_accepts_spec_example_and_rejects_bad_values():
    validate_results(_results())
    with pytest.raises(ValueError, match="missing key"):
        validate_results({k: v for k, v in _results().items() if k != "success_rate"})
    bad = {"E_ae": {"mean": 0.3, "std": 0.0}, "E_me": {"mean": 0.1, "std": 0.0}}
    with pytest.raises(ValueError, match="E_me mean"):
        validate_results(_results(estimators={"mass_paper": {"mass": bad}}))
    with pytest.raises(ValueError, match="unknown component"):
        validate_results(_results(estimators={"mass_paper": {"weight": _results()["estimators"]["mass_paper"]["mass"]}}))
    with pytest.raises(ValueError, match="success_rate"):
        validate_results(_results(success_rate=1.5))


def test_pair_errors_pool_only_pairs_i_ne_j():
    from baselines.evaluation.episode import component_errors, signed_error

    n = 3
    true = np.random.default_rng(0).normal(size=(n, n, 3))
    est = true + 0.1
    est[1, 2, 0] = np.nan                                   # one pair not valid at one step
    e = np.array([signed_error(true + 0.1, true, "rho"), signed_error(est, true, "rho")])
    out = component_errors(np.array([10.0, 11.0]), e, "rho", 10.0)
    assert out["rho_x"]["samples"] == 2 * n * (n - 1) - 1 and out["rho_x"]["coverage"] == pytest.approx(11 / 12)
    assert out["rho_y"]["E_ae"] == pytest.approx(0.1) and out["rho_y"]["coverage"] == 1.0
    # headings wrap: an estimate 2 pi - 0.05 off the truth errs by 0.05 rad
    h = signed_error(np.full((2, 2), 2 * np.pi - 0.05), np.zeros((2, 2)), "heading")
    assert np.nanmax(np.abs(h)) == pytest.approx(0.05)
