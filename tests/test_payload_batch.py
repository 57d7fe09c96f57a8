"""The payload estimators on a batch axis (payload_params.py, `batch=B`) equal B unbatched ones.

Six rows - agents of three teams of N = 3 with different layouts, payload masses and COM offsets -
are fed 400 steps of different realistic inputs: each team's payload (rigid, translating with a
vertical and horizontal sinusoid) needs the resultant m (a + g e3), shared by the minimum-norm
grasp wrenches (forces and moments, as test_payload_params.py), plus per-row measurement noise
(0.3 N, 0.03 N m, 0.1 m/s). On top, per row: a reset halfway (rows 2 and 4, at different steps),
a NaN f_z followed by a reset (row 1, a crash and its autoreset), a stretch without load (row 3:
sum f_z under min_force), free fall in the accel_z samples (row 5), NaN entries in vel_z and in
the received shares. vel_z and accel_z are given on different steps (mixed feeds).

Every property of the batched estimator must equal the stack of the unbatched ones bit for bit
(NaN where they are NaN): both are the same code, the unbatched one on one row. That includes the
uncertainty read-outs `std` and `converged` (issue 17 item 6).
"""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.estimation import payload_params as pp
from coop_aerial_env.sim.rotations import skew
from coop_aerial_env.sim.vehicle import GRAVITY

N = 3
B = 6
T = 400
DT = 1.0 / 48.0
TEAM = np.array([0, 0, 1, 1, 2, 2])          # team of each row
AGENT = np.array([0, 1, 2, 0, 1, 2])         # agent of each row (MassRef4Agent, MassRef4)
RESETS = {122: 4, 200: 2, 301: 1}            # step -> row restarted at that step (122: without vel_z)
NAN_FZ = (300, 1)                            # (step, row): a non-finite f_z (the row crashed)
UNLOADED = (3, range(50, 90))                # row, steps: nothing carried (sum f_z < min_force)
FREE_FALL = (5, range(140, 170))             # row, steps: accel_z = -g
LAYOUTS = np.array([
    [[-0.2309, -0.4, 0.0], [-0.2309, 0.4, 0.0], [0.4619, 0.0, 0.0]],
    [[0.35, 0.0, 0.0], [-0.2, 0.3, 0.0], [-0.2, -0.35, 0.0]],
    [[0.0, 0.5, 0.0], [0.45, -0.25, 0.0], [-0.4, -0.2, 0.0]],
])
MASSES = np.array([0.5, 0.8, 0.35])          # kg
COMS = np.array([[0.1, 0.1, 0.0], [-0.08, 0.05, 0.0], [0.02, -0.12, 0.0]])  # m, from the centroid


def _wrenches(layout, o, force):
    """Minimum-norm grasp wrenches (f_j, m_j) (N, 3) each with resultant `force` at the COM, no moment."""
    r = layout - (layout.mean(axis=0) + o)
    G = np.zeros((6, 6 * N))
    for j in range(N):
        G[:3, 6 * j:6 * j + 3] = np.eye(3)
        G[3:, 6 * j:6 * j + 3] = skew(r[j])
        G[3:, 6 * j + 3:6 * j + 6] = np.eye(3)
    w = (np.linalg.pinv(G) @ np.r_[force, np.zeros(3)]).reshape(N, 6)
    return w[:, :3], w[:, 3:]


def _data(seed=0):
    """Per step k: f (B, N, 3) N, m (B, N, 3) N m (payload axes), vel_z (B, N) m/s, accel_z (B,) m/s^2,
    theta (B, N) kg (shares received by a MassRef4Agent)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    f = np.empty((T, B, N, 3))
    m = np.empty((T, B, N, 3))
    vz = np.empty((T, B, N))
    az = np.empty((T, B))
    for b in range(B):
        k_team = TEAM[b]
        w1, w2, ph = 2 * np.pi * (0.4 + 0.1 * k_team), 2 * np.pi * 0.3, 0.7 * b
        for k in range(T):
            a = np.array([0.4 * np.sin(w2 * t[k] + ph), -0.3 * np.cos(w2 * t[k]), -0.12 * w1 ** 2 * np.sin(w1 * t[k] + ph)])
            f[k, b], m[k, b] = _wrenches(LAYOUTS[k_team], COMS[k_team], MASSES[k_team] * (a + GRAVITY * np.array([0, 0, 1.0])))
            vz[k, b] = 0.12 * w1 * np.cos(w1 * t[k] + ph)
            az[k, b] = a[2]
    f += rng.normal(0.0, 0.3, f.shape)
    m += rng.normal(0.0, 0.03, m.shape)
    vz += rng.normal(0.0, 0.1, vz.shape)
    az += rng.normal(0.0, 0.2, az.shape)
    row, steps = UNLOADED
    f[list(steps), row] = rng.normal(0.0, 1e-5, (len(steps), N, 3))
    m[list(steps), row] = 0.0
    row, steps = FREE_FALL
    az[list(steps), row] = -GRAVITY
    f[NAN_FZ[0], NAN_FZ[1], 1, 2] = np.nan
    vz[rng.random(vz.shape) < 0.05] = np.nan  # missing velocities (never a whole row: rng below 0.05^3)
    vz[np.isnan(vz).all(axis=2)] = 0.1
    theta = MASSES[TEAM][None, :, None] / N + rng.normal(0.0, 0.02, (T, B, N))
    theta[rng.random(theta.shape) < 0.1] = np.nan  # not received
    return f, m, vz, az, theta


DATA = _data()


def _feed(k):
    """(vel_z, accel_z) given on step k: vel_z only, accel_z only, both, none (mixed feeds)."""
    _, _, vz, az, _ = DATA
    return [(vz[k], None), (vz[k], None), (None, az[k]), (vz[k], az[k]), (None, None)][k % 5]


def _same(a, b) -> bool:
    return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float), equal_nan=True)


def _worst(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = np.abs(a - b) / np.maximum(np.abs(b), 1e-300)
    return float(np.nanmax(np.where(np.isnan(a) == np.isnan(b), d, np.inf)))


def _run(make, props, call):
    """Feed a batched estimator, make(B, None), and B unbatched ones, make(None, b), step by step;
    every property compared."""
    batched = make(B, None)
    singles = [make(None, b) for b in range(B)]
    mismatches, values = [], []
    for k in range(T):
        if k in RESETS:
            rows = np.zeros(B, dtype=bool)
            rows[RESETS[k]] = True
            batched.reset(rows=rows)
            singles[RESETS[k]].reset()
        call(batched, k, None)
        for b, s in enumerate(singles):
            call(s, k, b)
        for p in props:
            got, want = getattr(batched, p), np.array([getattr(s, p) for s in singles])
            if not _same(got, want) or np.asarray(got).dtype != want.dtype:
                mismatches.append((k, p, _worst(got, want)))
        values.append(np.array(batched.estimate, dtype=float))
    return mismatches, np.array(values), batched


def _rows_of(x, b):
    return x if b is None else x[b]


MASS_CASES = [
    ("MassEq29", {}), ("MassEq29", {"smoothing": 0.3}), ("MassEq29", {"printed": True, "min_samples": 5}),
    ("MassAccel", {}), ("MassAccel", {"smoothing": 0.0, "min_samples": 10}),
    ("MassRLS", {}), ("MassRLS", {"intercept": True}), ("MassRLS", {"intercept": True, "forgetting": 0.99}),
    ("MassRLS", {"regressor": "instantaneous"}), ("MassRLS", {"regressor": "instantaneous", "intercept": True}),
    ("MassRef4", {}), ("MassRef4", {"k_c": 0.2, "theta0": 0.1}),
]


@pytest.mark.parametrize("name,kw", MASS_CASES, ids=[f"{n}-{'-'.join(map(str, k.values())) or 'default'}" for n, k in MASS_CASES])
def test_mass_estimators_batched_equal_unbatched(name, kw):
    cls = getattr(pp, name)
    f = DATA[0]
    extra = {"MassRLS": ("samples", "intercept_value"), "MassRef4": ("estimates",)}.get(name, ())
    if name in ("MassEq29", "MassAccel"):
        extra = ("samples",)

    def make(batch, b):
        if name == "MassRef4":  # each row reports its own agent's estimate
            return cls(N, AGENT if batch else int(AGENT[b]), batch=batch, **kw)
        return cls(N, batch=batch, **kw)

    def call(est, k, b):
        vel_z, accel_z = _feed(k)
        est.update(_rows_of(f[k, :, :, 2], b), DT, vel_z=None if vel_z is None else _rows_of(vel_z, b),
                   accel_z=None if accel_z is None else _rows_of(accel_z, b))

    mismatches, values, est = _run(make, ("estimate", "valid", "std", "converged") + extra, call)
    assert mismatches == [], mismatches[:5]
    # not vacuous: finite, different rows, the reset row behind the others
    assert np.all(np.isfinite(values[-1])) and len(np.unique(values[-1])) == B
    if name != "MassRef4" and kw.get("regressor") != "instantaneous":  # the rows found their own
        # team's mass (the printed form: m / N; the instantaneous regressor's noisy g + a_z biases it)
        truth = MASSES[TEAM] / (N if kw.get("printed") else 1)
        ok = [0, 2, 3, 4, 5]
        assert np.all(np.abs(values[-1][ok] / truth[ok] - 1.0) < 0.5), values[-1]


def test_mass_ref4_agent_batched_equal_unbatched():
    f, theta = DATA[0], DATA[4]

    def make(batch, b):
        return pp.MassRef4Agent(N, AGENT if batch else int(AGENT[b]), k_c=1.0, batch=batch)

    def call(est, k, b):
        accel_z = _feed(k)[1]
        own = f[k, np.arange(B), AGENT, 2]
        est.update(_rows_of(own, b), _rows_of(theta[k], b), DT, accel_z=None if accel_z is None else _rows_of(accel_z, b))

    mismatches, values, est = _run(make, ("estimate", "valid", "std", "converged", "theta", "elapsed"), call)
    assert mismatches == [], mismatches[:5]
    assert np.all(np.isfinite(values[-1])) and len(np.unique(values[-1])) == B
    assert est.valid.tolist() == [True, False, True, True, True, True]  # row 1: 2 s since its reset


@pytest.mark.parametrize("smoothing", [0.0, 0.4])
def test_force_shares_batched_equal_unbatched(smoothing):
    f = DATA[0]

    def call(est, k, b):
        est.update(_rows_of(f[k, :, :, 2], b), DT)

    mismatches, values, est = _run(lambda batch, b: pp.ForceShares(N, smoothing=smoothing, batch=batch),
                                   ("estimate", "valid", "std", "converged"), call)
    assert mismatches == [], mismatches[:5]
    assert np.allclose(values[-1].sum(axis=1), 1.0)


COM_CASES = [("ComEq33", {}), ("ComEq33", {"smoothing": 0.3}), ("ComMoment", {}), ("ComMoment", {"smoothing": 0.3}),
             ("ComFullWrench", {}), ("ComFullWrench", {"forgetting": 0.99}),
             ("ComFullWrench", {"estimate_z": True, "min_samples": 5})]


@pytest.mark.parametrize("name,kw,per_row_layout", [c + (True,) for c in COM_CASES] + [
    ("ComMoment", {"smoothing": 0.3}, False), ("ComFullWrench", {}, False)],
    ids=[f"{n}-{'-'.join(map(str, k.values())) or 'default'}" for n, k in COM_CASES] + ["ComMoment-layout_N3",
                                                                                       "ComFullWrench-layout_N3"])
def test_com_estimators_batched_equal_unbatched(name, kw, per_row_layout):
    cls = getattr(pp, name)
    f, m = DATA[0], DATA[1]
    layouts = LAYOUTS[TEAM] if per_row_layout else np.repeat(LAYOUTS[:1], B, axis=0)

    def make(batch, b):
        if batch is None:
            return cls(layouts[b], **kw)
        return cls(layouts if per_row_layout else LAYOUTS[0], batch=batch, **kw)

    def call(est, k, b):
        est.update(_rows_of(f[k], b), _rows_of(m[k], b), DT)

    props = ("estimate", "valid", "std", "converged") + (("offset", "samples") if name == "ComFullWrench" else ())
    mismatches, values, est = _run(make, props, call)
    assert mismatches == [], mismatches[:5]
    assert len(np.unique(values[-1][:, 0])) == B
    if per_row_layout and name != "ComEq33":  # the rows found their own team's COM (last 1.5 s)
        assert np.all(np.abs(values[-72:].mean(axis=0) - COMS[TEAM][:, :2]) < 0.03), values[-72:].mean(axis=0)


def test_min_force_free_fall_and_nan_rows_stay_in_their_rows():
    """Row 3 carries nothing for a while: its shares and COM hold their last value and are not valid,
    while every other row's are; row 5's free fall: its mass holds; row 1's NaN f_z: only row 1's
    mass is NaN and its shares not valid (held), until its reset."""
    f, m = DATA[0], DATA[1]
    shares, com, mass = pp.ForceShares(N, batch=B), pp.ComMoment(LAYOUTS[TEAM], batch=B), pp.MassEq29(N, batch=B)
    for k in range(T):
        if k in RESETS:
            rows = np.arange(B) == RESETS[k]
            for e in (shares, com, mass):
                e.reset(rows)
        shares.update(f[k, :, :, 2], DT)
        com.update(f[k], m[k], DT)
        mass.update(f[k, :, :, 2], DT, accel_z=DATA[3][k])
        if k == UNLOADED[1][-1]:
            assert shares.valid.tolist() == [True, True, True, False, True, True]
            assert com.valid.tolist() == [True, True, True, False, True, True]
            held = shares.estimate[3]
        if k == FREE_FALL[1][-1]:
            assert mass.valid.tolist() == [True] * B  # sum f_z > 0 ...
            assert mass.estimate[5] == mass_before_fall  # ... but the free-fall ratio is not taken
        if k == FREE_FALL[1][0] - 1:
            mass_before_fall = mass.estimate[5]
        if k == NAN_FZ[0]:
            assert np.isnan(mass.estimate[1]) and np.all(np.isfinite(np.delete(mass.estimate, 1)))
            assert shares.valid.tolist() == [True, False, True, True, True, True]
            assert np.all(np.isfinite(shares.estimate))
    assert np.all(np.isfinite(mass.estimate)) and np.all(np.isfinite(shares.estimate))
    assert np.all(np.abs(held - 1.0 / N) < 0.5)


def test_batched_vel_z_without_finite_entry_makes_only_its_row_nan():
    """Unbatched, a vel_z without a finite entry is a ValueError (as before); batched, it spoils
    only its row (NaN in its filtered g + a_z: its estimate held and not valid until the row's
    reset) and the other rows are those of the unbatched estimators."""
    f, vz = DATA[0], DATA[2].copy()
    vz[10, 2] = np.nan
    est = pp.MassAccel(N, batch=B)
    singles = [pp.MassAccel(N) for _ in range(B)]
    for k in range(20):
        est.update(f[k, :, :, 2], DT, vel_z=vz[k])
        for b, s in enumerate(singles):
            if b == 2 and k == 10:
                with pytest.raises(ValueError, match="vel_z has no finite entry"):
                    s.update(f[k, b, :, 2], DT, vel_z=vz[k, b])
                continue
            s.update(f[k, b, :, 2], DT, vel_z=vz[k, b])
    got = est.estimate
    assert est.valid.tolist() == [True, True, False, True, True, True]
    assert _same(np.delete(got, 2), np.delete([s.estimate for s in singles], 2))
    est.reset(np.arange(B) == 2)
    for k in range(20, 25):
        est.update(f[k, :, :, 2], DT, vel_z=vz[k])
    assert est.valid.tolist() == [True] * B


def test_batch_arguments_and_errors():
    est = pp.MassEq29(N, batch=B)
    with pytest.raises(ValueError, match=r"f_z must be shape \(6, 3\), currently \(3,\)"):
        est.update(np.ones(N), DT)
    with pytest.raises(ValueError, match=r"f_z must be shape \(3,\), currently \(6, 3\)"):
        pp.MassEq29(N).update(np.ones((B, N)), DT)
    with pytest.raises(ValueError, match="rows must be None or a"):
        est.reset(rows=np.ones(B - 1, dtype=bool))
    with pytest.raises(ValueError, match="rows is for a batched"):
        pp.MassEq29(N).reset(rows=np.ones(1, dtype=bool))
    with pytest.raises(ValueError, match="accel_z"):
        est.update(np.ones((B, N)), DT, accel_z=np.zeros(B + 1))
    est.update(np.ones((B, N)), DT, accel_z=0.5)  # one number for every row
    assert est.estimate.shape == (B,) and est.valid.dtype == bool and est.samples.tolist() == [1] * B
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="batch must be"):
            pp.ForceShares(N, batch=bad)
    with pytest.raises(ValueError, match="agent_index"):
        pp.MassRef4Agent(N, np.array([0, 1, 3, 0, 1, 2]), batch=B)
    with pytest.raises(ValueError, match="agent_index"):
        pp.MassRef4(N, np.array([0, 1]), batch=B)
    with pytest.raises(ValueError, match="agent_index"):
        pp.MassRef4(N, np.array([0, 1, 2]))  # an array needs batch=B
    with pytest.raises(ValueError, match="layout"):
        pp.ComEq33(LAYOUTS, batch=B)  # (3, N, 3) for B = 6 rows
    with pytest.raises(ValueError, match="layout"):
        pp.ComEq33(LAYOUTS[TEAM])  # a (B, N, 3) layout needs batch=B
    with pytest.raises(ValueError, match="moments"):
        pp.ComMoment(LAYOUTS[0], batch=B).update(np.zeros((B, N, 3)), None, DT)
    # unbatched outputs keep their types
    e = pp.MassRLS(N)
    e.update(np.ones(N), DT)
    assert type(e.estimate) is float and type(e.valid) is bool and type(e.samples) is int
    s = pp.ForceShares(N)
    s.update(np.ones(N), DT)
    assert s.estimate.shape == (N,) and type(s.valid) is bool
