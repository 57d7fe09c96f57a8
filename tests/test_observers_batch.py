"""The momentum observers and the baseline's Kalman state filter on a batch axis (`batch=B`) equal
B unbatched ones.

Six rows (vehicles of different teams) follow different smooth flights - hover with position,
attitude, yaw and arm sinusoids, their phases and frequencies per row - measured with the paper's
noise (SPEC "Measurement noise": q 0.2 m / 0.01 rad / 0.1 rad, qdot twice that) and driven by a
noisy hover input tau = B u. Per row: restarts at different steps (rows 1 and 3), a non-finite
measurement followed by a restart (row 5: a crash and its autoreset). Every output of the batched
object must equal the stack of the unbatched ones bit for bit (NaN where they are NaN): both run
the same code, the unbatched one on one row.

The observers' model terms come from a stand-in that loops `RobotModel` over the rows with the
unbatched observers' own formula (exact), and from `BatchRobotModel` (checked against the
unbatched observers fed the same terms, bitwise, and against the `RobotModel` path, to the
batched model's accuracy).
"""

from __future__ import annotations

import numpy as np
import pytest

from baselines.state_filter import AgentStateFilter
from coop_aerial_env.dynamics import RobotModel
from coop_aerial_env.dynamics.batch_model import BatchRobotModel
from coop_aerial_env.estimation import MomentumObserver, SuperTwistingGains, SuperTwistingObserver
from coop_aerial_env.sim.noise import NoiseModel
from coop_aerial_env.sim.vehicle import GRAVITY

B = 6
T = 400
DT = 1.0 / 48.0
RESETS = {123: 1, 200: 3, 261: 5}  # step -> row restarted at that step
NAN_STEP = (250, 5)                # (step, row) with a non-finite measurement
NOISE_Q = np.array([0.2, 0.2, 0.1, 0.01, 0.01, 0.01, 0.1, 0.1])
NOISE_QDOT = 2.0 * NOISE_Q


def _paper_flight(T: int, dt: float, seed: int, noisy: bool = True):
    """Measured (noisy=False: true) paper-form q, qdot (T, B, 8) and the applied tau (T, B, 8) of B
    smooth flights."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None] * dt
    ph = np.arange(B)[None] * 0.9
    w = 2 * np.pi * (0.3 + 0.05 * np.arange(B))[None]
    q = np.stack([0.3 * np.sin(w * t + ph), 0.2 * np.cos(w * t), 1.5 + 0.1 * np.sin(2 * w * t), 0.08 * np.sin(3 * w * t + ph),
                  0.08 * np.cos(3 * w * t), ph + 0.5 * np.sin(w * t), -1.5 + 0.3 * np.sin(1.5 * w * t), 0.2 * np.sin(2.5 * w * t)],
                 axis=2)
    qd = np.stack([0.3 * w * np.cos(w * t + ph), -0.2 * w * np.sin(w * t), 0.2 * w * np.cos(2 * w * t),
                   0.24 * w * np.cos(3 * w * t + ph), -0.24 * w * np.sin(3 * w * t), 0.5 * w * np.cos(w * t),
                   0.45 * w * np.cos(1.5 * w * t), 0.5 * w * np.cos(2.5 * w * t)], axis=2)
    q = q + rng.normal(size=q.shape) * NOISE_Q * noisy
    qd = qd + rng.normal(size=qd.shape) * NOISE_QDOT * noisy
    u = np.concatenate([1.9 * GRAVITY + rng.normal(0.0, 1.0, (T, B, 1)), rng.normal(0.0, 0.05, (T, B, 3)),
                        rng.normal(0.0, 0.2, (T, B, 2))], axis=2)
    tau = u @ RobotModel().B.T
    return q, qd, tau


class _LoopModel:
    """`observer_terms` over rows by `RobotModel`, with the unbatched observers' formula (exact)."""

    def __init__(self):
        self.model = RobotModel()

    def observer_terms(self, q, v):
        p = np.array([self.model.momentum(qi, vi) for qi, vi in zip(q, v)])
        beta = np.array([self.model.coriolis(qi, vi).T @ vi - self.model.gravity(qi) for qi, vi in zip(q, v)])
        return p, beta


@pytest.fixture(scope="module")
def flight():
    """Pinocchio (q (T, B, 9), v (T, B, 8)) of the measured flight, tau (T, B, 8); row 5 non-finite at NAN_STEP."""
    model = RobotModel()
    qp, qdp, tau = _paper_flight(T, DT, seed=0)
    q, v = np.empty((T, B, 9)), np.empty((T, B, 8))
    for k in range(T):
        for b in range(B):
            q[k, b], v[k, b] = model.from_paper(qp[k, b], qdp[k, b])
    v[NAN_STEP[0], NAN_STEP[1], 2] = np.nan
    return q, v, tau


def _mask(row):
    return np.arange(B) == row


OBSERVERS = [
    (MomentumObserver, {}),
    (MomentumObserver, {"gain": [3.0, 3.0, 3.0, 1.0, 1.0, 1.0, 2.0, 2.0]}),
    (SuperTwistingObserver, {}),
    (SuperTwistingObserver, {"substeps": 3}),
    (SuperTwistingObserver, {"boundary_width": [1e-3] * 3 + [1e-4] * 5}),
    (SuperTwistingObserver, {"gains": SuperTwistingGains.from_derivative_bound(4.0)}),
]


@pytest.mark.parametrize("cls,kw", OBSERVERS, ids=[f"{c.__name__}-{'-'.join(k) or 'default'}" for c, k in OBSERVERS])
def test_observers_batched_equal_unbatched(flight, cls, kw):
    q, v, tau = flight
    model = RobotModel()
    batched = cls(_LoopModel(), batch=B, **kw)
    singles = [cls(model, **kw) for _ in range(B)]
    batched.reset(q[0], v[0])
    for b, s in enumerate(singles):
        s.reset(q[0, b], v[0, b])
    mismatches, out = [], []
    for k in range(1, T):
        if k in RESETS:
            row = RESETS[k]
            batched.reset(q[k], v[k], rows=_mask(row))
            singles[row].reset(q[k, row], v[k, row])
        got = batched.update(q[k], v[k], tau[k - 1], DT)
        want = np.array([s.update(q[k, b], v[k, b], tau[k - 1, b], DT) for b, s in enumerate(singles)])
        if not (np.array_equal(got, want, equal_nan=True) and np.array_equal(batched.tau_ext_hat, got, equal_nan=True)):
            mismatches.append(k)
        out.append(got)
    assert mismatches == [], mismatches[:10]
    out = np.array(out)
    # the NaN stayed in its row until that row's restart; the rows differ; the estimates are real forces
    nan_rows = slice(NAN_STEP[0] - 1, 261 - 1)  # out[k - 1] is step k; row 5 restarts at step 261
    assert np.all(np.isnan(out[nan_rows, 5])) and np.all(np.isfinite(out[nan_rows.stop:, 5]))
    assert np.all(np.isfinite(np.delete(out, 5, axis=1)))
    assert len(np.unique(out[-1, :, 2])) == B and np.all(np.abs(out[-1, :, 2]) < 20.0)


def test_observers_with_terms_and_the_batch_model(flight):
    """BatchRobotModel's terms: the batched observer equals unbatched ones fed the same terms
    (`terms=`) bit for bit, with the model or the terms passed in; against RobotModel's terms
    (the unbatched default) it agrees to the batched model's rounding."""
    q, v, tau = flight
    bm, model = BatchRobotModel(), RobotModel()
    for cls in (MomentumObserver, SuperTwistingObserver):
        with_model, with_terms, no_model = cls(bm, batch=B), cls(bm, batch=B), cls(None, batch=B)
        singles = [cls(model) for _ in range(B)]
        reference = [cls(model) for _ in range(B)]  # RobotModel's own terms
        terms = bm.observer_terms(q[0], v[0])
        with_model.reset(q[0], v[0])
        with_terms.reset(q[0], v[0], terms=terms)
        no_model.reset(None, None, terms=terms)
        for b in range(B):
            singles[b].reset(q[0, b], v[0, b], terms=(terms[0][b], terms[1][b]))
            reference[b].reset(q[0, b], v[0, b])
        worst = 0.0
        for k in range(1, NAN_STEP[0]):
            terms = bm.observer_terms(q[k], v[k])
            if k in RESETS:  # the model forms only the restarted rows' terms
                with_model.reset(q[k], v[k], rows=_mask(RESETS[k]))
                with_terms.reset(q[k], v[k], rows=_mask(RESETS[k]), terms=terms)
                no_model.reset(None, None, rows=_mask(RESETS[k]), terms=terms)
                row = RESETS[k]
                singles[row].reset(q[k, row], v[k, row], terms=(terms[0][row], terms[1][row]))
                reference[row].reset(q[k, row], v[k, row])
            a = with_model.update(q[k], v[k], tau[k - 1], DT)
            assert np.array_equal(a, with_terms.update(q[k], v[k], tau[k - 1], DT, terms=terms))
            assert np.array_equal(a, no_model.update(None, None, tau[k - 1], DT, terms=terms))
            one = [s.update(q[k, b], v[k, b], tau[k - 1, b], DT, terms=(terms[0][b], terms[1][b]))
                   for b, s in enumerate(singles)]
            assert np.array_equal(a, np.array(one))
            ref = np.array([s.update(q[k, b], v[k, b], tau[k - 1, b], DT) for b, s in enumerate(reference)])
            worst = max(worst, float(np.max(np.abs(a - ref))))
        assert worst < 1e-9, worst  # N, N m (measured 2e-15 first-order, 1e-12 super-twisting)


def test_observer_batch_errors(flight):
    q, v, tau = flight
    bm = BatchRobotModel()
    ob = SuperTwistingObserver(bm, batch=B)
    ob.reset(q[0], v[0], rows=_mask(2))
    with pytest.raises(RuntimeError, match=r"before reset\(q, v\) \(rows \[0, 1, 3, 4, 5\]\)"):
        ob.update(q[1], v[1], tau[0], DT)
    ob.reset(q[0], v[0])
    with pytest.raises(ValueError, match=r"tau_applied must be shape \(6, 8\)"):
        ob.update(q[1], v[1], tau[0, 0], DT)
    with pytest.raises(ValueError, match=r"p must be shape \(6, 8\)"):
        ob.update(q[1], v[1], tau[0], DT, terms=(np.zeros(8), np.zeros(8)))
    with pytest.raises(ValueError, match="rows must be"):
        ob.reset(q[0], v[0], rows=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="rows is for a batched"):
        MomentumObserver(RobotModel()).reset(q[0, 0], v[0, 0], rows=np.ones(1, dtype=bool))
    with pytest.raises(TypeError, match="observer_terms"):
        MomentumObserver(RobotModel(), batch=B)
    with pytest.raises(TypeError, match="RobotModel"):
        MomentumObserver(bm)  # unbatched: a RobotModel, as before
    with pytest.raises(ValueError, match="pass terms"):
        MomentumObserver(None, batch=B).reset(q[0], v[0])
    with pytest.raises(ValueError, match="batch must be"):
        MomentumObserver(bm, batch=0)


# ------------------------------------------------------------------ the baseline's state filter
@pytest.mark.parametrize("noise", ["paper", "none"])
def test_state_filter_batched_equals_unbatched(noise):
    """1300 steps at 120 Hz, past the gain recursion's fixed point (~1000 steps), with rows restarted
    before and after the others reach it: each row's gains follow its own step count."""
    nm = NoiseModel.from_option(noise)
    dt, steps = 1.0 / 120.0, 1300
    resets = {400: 2, 1100: 4, 901: 5}
    qp, qdp, tau = _paper_flight(steps, dt, seed=1)
    qp[900, 5, 0] = np.nan
    batched = AgentStateFilter(nm.q_std, nm.qdot_std, 1.9, dt, batch=B)
    singles = [AgentStateFilter(nm.q_std, nm.qdot_std, 1.9, dt) for _ in range(B)]
    first = batched.reset(qp[0], qdp[0])
    assert all(np.array_equal(getattr(first, f)[b], getattr(s.reset(qp[0, b], qdp[0, b]), f))
               for f in ("q", "qdot", "disturbance") for b, s in enumerate(singles))
    mismatches, dist, pos = [], [], []
    for k in range(1, steps):
        if k in resets:
            row = resets[k]
            batched.reset(qp[k], qdp[k], rows=_mask(row))
            singles[row].reset(qp[k, row], qdp[k, row])
        got = batched.update(qp[k], qdp[k], tau[k - 1])
        want = [s.update(qp[k, b], qdp[k, b], tau[k - 1, b]) for b, s in enumerate(singles)]
        for f in ("q", "qdot", "disturbance"):
            if not np.array_equal(getattr(got, f), np.array([getattr(w, f) for w in want]), equal_nan=True):
                mismatches.append((k, f))
        dist.append(got.disturbance)
        pos.append(got.q[:, :3])
    assert mismatches == [], mismatches[:10]
    dist, pos = np.array(dist), np.array(pos)
    if noise == "paper":
        assert batched._base._steady and batched._base._len < steps
        assert np.isnan(dist[899, 5, 0]) and np.all(np.isfinite(dist[899, 5, 1:]))  # x only: channels independent
        assert np.all(np.isfinite(np.delete(dist[899], 5, axis=0))) and np.all(np.isfinite(dist[-1]))
        assert len(np.unique(dist[-1, :, 2])) == B
        # it filters: over the last 2 s the positions are far closer to the flight than the measurements
        true = _paper_flight(steps, dt, seed=1, noisy=False)[0][-240:, :, :3]
        rms = lambda x: float(np.sqrt(np.mean(np.square(x - true))))  # noqa: E731
        assert rms(pos[-240:]) < 0.5 * rms(qp[-240:, :, :3]), (rms(pos[-240:]), rms(qp[-240:, :, :3]))
    else:
        assert np.array_equal(got.q, qp[-1], equal_nan=True)  # passthrough


def test_state_filter_batch_errors():
    nm = NoiseModel.from_option("paper")
    f = AgentStateFilter(nm.q_std, nm.qdot_std, 1.9, 1 / 120, batch=B)
    with pytest.raises(RuntimeError, match="before reset"):
        f.update(np.zeros((B, 8)), np.zeros((B, 8)), np.zeros((B, 8)))
    f.reset(np.zeros((B, 8)), np.zeros((B, 8)), rows=_mask(0))
    with pytest.raises(RuntimeError, match="before reset"):
        f.update(np.zeros((B, 8)), np.zeros((B, 8)), np.zeros((B, 8)))
    with pytest.raises(ValueError, match=r"q_meas must be shape \(6, 8\)"):
        f.reset(np.zeros(8), np.zeros(8))
    with pytest.raises(ValueError, match="rows must be"):
        f.reset(np.zeros((B, 8)), np.zeros((B, 8)), rows=np.ones(2, dtype=bool))
    with pytest.raises(ValueError, match="rows is for a batched"):
        AgentStateFilter(nm.q_std, nm.qdot_std, 1.9, 1 / 120).reset(np.zeros(8), np.zeros(8), rows=[True])
    with pytest.raises(ValueError, match="batch must be"):
        AgentStateFilter(nm.q_std, nm.qdot_std, 1.9, 1 / 120, batch=-2)
