"""The batched rho methods, PE monitor and heading estimators (`batch=B`) against B separate
`batch=None` instances fed the same inputs.

Data: two teams of N = 3 agents (B = 6 rows, b = k N + i), each a rigid flat payload with its own
layout, grasp yaws, odometry offsets and a smooth multi-axis swing with drift, so that every row
sees a different motion: exact end-effector twists v_j = R_{e,j}^T (x0' + w x R_P (l_j - l_0)),
omega_j = R_{e,j}^T w, plus noise of the paper's structure from a time-varying joint-rate
Jacobian (so each row has its own omega_cov and omega_vel_cov every step), noisy psi, noisy
attitudes and tilts. The team members exchange their rho estimates (one step old, as the
pipeline does). Halfway, two rows restart (`reset(rows)`), and some communicated rows are NaN
(rho_others, tilts) on some steps. Every estimate, validity, PE eigenvalue and method-specific
read-out must agree within 1e-12 relative at every step (they agree bit for bit here); the
uncertainty read-outs `std`, `converged` (and `reference_estimate` of the gradient laws), solved
on demand from the state, on every UNC_EVERY-th step and the steps around the restart and at the
end (`_unc_step`). Measured 73-99 s wall for this file on the loaded 2-core machine (105-131 s
reading them at every step, in the same two back-to-back pairs), the 12 rho methods 3.5-7 s each.
"""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.estimation.heading import HeadingLSQ, HeadingPaper
from coop_aerial_env.estimation.rho import (PEMonitor, RhoFilteredLSQ, RhoGradient, RhoLayout, RhoLSQ,
                                            RhoRef10, RhoStep)
from coop_aerial_env.estimation.rho import pe_monitor
from coop_aerial_env.sim.rotations import euler_to_matrix, matrix_to_euler, rot_z

N, K = 3, 2
B = N * K
DT = 1.0 / 60.0
STEPS = 400
RESET_AT = 200
RESET_ROWS = np.array([False, True, False, False, False, True])
RTOL = 1e-12
LAYOUTS = np.array([[[-0.2309, -0.4, 0.0], [-0.2309, 0.4, 0.0], [0.4619, 0.0, 0.0]],
                    [[0.5, 0.1, 0.0], [-0.3, 0.35, 0.0], [-0.2, -0.45, 0.0]]])
GAMMAS = np.array([[0.2, -2.5, 1.0], [1.3, 0.4, -1.9]])


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _team_data(k: int, rng) -> dict:
    """(STEPS, N, ...) exact and noisy measurements of team k."""
    lay, gam = LAYOUTS[k], GAMMAS[k]
    offsets = rng.uniform(-np.pi, np.pi, N)
    yaw_amp, tilt_amp, f_yaw, f_tilt = rng.uniform(0.3, 0.6), rng.uniform(0.08, 0.2), rng.uniform(0.15, 0.3), \
        rng.uniform(0.2, 0.4)
    drift = rng.normal(size=3) * 0.05
    out = {key: [] for key in ("v", "om", "R", "cov", "cross")}
    for t in np.arange(STEPS) * DT:
        a = 0.3 + yaw_amp * np.sin(2 * np.pi * f_yaw * t)
        ad = yaw_amp * 2 * np.pi * f_yaw * np.cos(2 * np.pi * f_yaw * t)
        b = 0.05 + tilt_amp * np.sin(2 * np.pi * f_tilt * t)
        bd = tilt_amp * 2 * np.pi * f_tilt * np.cos(2 * np.pi * f_tilt * t)
        RP = rot_z(a) @ _rot_x(b)
        w = np.array([0.0, 0.0, ad]) + bd * (rot_z(a) @ np.array([1.0, 0.0, 0.0]))
        x0d = drift - np.cross(w, RP @ lay[0])
        v_t, om_t, R_t, cov_t, cross_t = [], [], [], [], []
        for j in range(N):
            Re = RP @ rot_z(gam[j])
            # joint-rate noise through a time-varying "Jacobian": n_w = J_w q, n_v = J_v q
            s = 0.2 * np.sin(0.7 * t + j + k)
            J_w = np.array([[0.1, 1.4, 0.0], [1.4 + s, 0.0, 0.1], [0.0, 0.2, 0.1]]) * 0.1
            J_w[1, 1] = 1.4
            J_v = np.array([[0.0, 0.1, 0.0], [0.0, 0.0, -1.2], [0.0, 1.2 + s, 0.0]])
            q = rng.normal(size=3) * 0.2
            v_t.append(Re.T @ (x0d + np.cross(w, RP @ (lay[j] - lay[0]))) + J_v @ q + rng.normal(size=3) * 0.05)
            om_t.append(Re.T @ w + J_w @ q)
            R_t.append(rot_z(offsets[j]) @ Re)
            cov_t.append(0.04 * J_w @ J_w.T)
            cross_t.append(0.04 * J_w @ J_v.T)
        for key, val in zip(("v", "om", "R", "cov", "cross"), (v_t, om_t, R_t, cov_t, cross_t)):
            out[key].append(val)
    out = {key: np.array(val) for key, val in out.items()}
    euler = np.array([[matrix_to_euler(R) for R in Rs] for Rs in out["R"]]) + rng.normal(size=(STEPS, N, 3)) * 0.01
    out["tilts"] = euler[..., :2]
    out["R_meas"] = np.array([[euler_to_matrix(e) for e in es] for es in euler])
    out["psi"] = (gam[None, :] - gam[:, None])[None] + rng.normal(size=(STEPS, N, N)) * 0.02
    return out


@pytest.fixture(scope="module")
def data() -> dict:
    """Per step, per row b = k N + i: what row b's agent i measures and receives."""
    rng = np.random.default_rng(16)
    teams = [_team_data(k, rng) for k in range(K)]
    rows = {key: [] for key in ("v", "om", "v_others", "om_others", "psi", "cov", "cross", "R_e", "tilts")}
    for k, d in enumerate(teams):
        for i in range(N):
            rows["v"].append(d["v"][:, i])
            rows["om"].append(d["om"][:, i])
            rows["v_others"].append(d["v"])
            rows["om_others"].append(d["om"])
            rows["psi"].append(d["psi"][:, i] * (np.arange(N) != i))
            rows["cov"].append(d["cov"][:, i])
            rows["cross"].append(d["cross"][:, i])
            rows["R_e"].append(d["R_meas"][:, i])
            rows["tilts"].append(d["tilts"].copy())
    out = {key: np.stack(val, axis=1) for key, val in rows.items()}  # (STEPS, B, ...)
    # not received: some tilts rows and some rho_others rows (the latter applied in _run)
    drop = rng.random((STEPS, B, N)) < 0.05
    out["tilts"][drop] = np.nan
    out["ro_drop"] = rng.random((STEPS, B, N)) < 0.1
    out["index"] = np.tile(np.arange(N), K)
    out["layout"] = np.repeat(LAYOUTS, N, axis=0)  # (B, N, 3)
    return out


def _close(name, k, got, want) -> None:
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert got.shape == want.shape, (name, k, got.shape, want.shape)
    assert np.array_equal(np.isnan(got), np.isnan(want)), (name, k)
    assert np.array_equal(np.isinf(got), np.isinf(want)), (name, k)
    fin = np.isfinite(want)
    scale = max(float(np.max(np.abs(want[fin]), initial=0.0)), 1e-300)
    err = np.abs(got[fin] - want[fin])
    assert np.all(err <= RTOL * np.maximum(np.abs(want[fin]), scale * 1e-3)), (name, k, float(err.max()))


_ABSENT = object()
# the read-outs derived from the state on demand (a least-squares solve and a sandwich covariance
# per read, the gradient laws' reference fit three times per step with hasattr + getattr) were ~2/3
# of this file's time when read at every step; so they are compared on every UNC_EVERY-th step, at
# the restart and at the end (`_unc_step`). They are pure functions of the per-row state, sums kept
# over seconds (the whole run, a forgetting factor or a 1.5 s window), so a row mixed up in that
# state at one step is still off UNC_EVERY - 1 steps later (checked: a masked reset that keeps the
# restarting rows' uncertainty sum fails 11 of the 12 methods; a 1e-9 error on one row's residual
# sum fails lsq_window and layout_local, the other two)
UNC_EVERY = 4  # the read-outs std, converged and reference_estimate (gradient laws)


def _unc_step(k: int) -> bool:
    return k % UNC_EVERY == 0 or k in (RESET_AT - 1, RESET_AT, RESET_AT + 1, STEPS - 1)


def _readouts(est, uncertainty: bool = True) -> dict:
    out = {"estimate": est.estimate, "valid": est.valid, "pe_eig": est.pe.eigenvalues,
           "pe_reached": est.pe.reached}
    if uncertainty:
        out["std"], out["converged"] = est.std, est.converged
    for attr in ("steps", "rotation", "observed", "floor", "gamma", "gamma_local", "information") + \
            (("reference_estimate",) if uncertainty else ()):
        val = getattr(est, attr, _ABSENT)  # one read: a hasattr on a property evaluates it as well
        if val is not _ABSENT:
            out[attr] = val
    return out


def _exchange(estimates: np.ndarray, drop: np.ndarray, index: np.ndarray) -> np.ndarray:
    """(B, N, 3) rho_others of every row: row b, entry j = rho^j_i sent by its teammate j (NaN:
    own entry, or not received)."""
    ro = np.full((B, N, 3), np.nan)
    for b in range(B):
        k, i = divmod(b, N)
        for j in range(N):
            if j != i and not drop[b, j]:
                ro[b, j] = estimates[k * N + j][i]
    return ro


def _run(make, data, via_step: bool):
    """Feed one batched instance and B separate ones; compare every read-out at every step."""
    idx = data["index"]
    batched = make(idx, B, data)
    single = [make(int(idx[b]), None, data, b) for b in range(B)]
    uses_vel = hasattr(batched, "omega_vel_cov")
    for k in range(STEPS):
        if k == RESET_AT:
            batched.reset(rows=RESET_ROWS)
            for b in np.flatnonzero(RESET_ROWS):
                single[b].reset()
        ro_b = _exchange(batched.estimate, data["ro_drop"][k], idx)
        ro_s = _exchange(np.array([e.estimate for e in single]), data["ro_drop"][k], idx)
        args = (data["v"][k], data["om"][k], data["v_others"][k], data["om_others"][k], data["psi"][k], DT)
        kw = {"omega_vel_cov": data["cross"][k]} if uses_vel else {}
        if via_step:
            x = RhoStep(*args, omega_cov=data["cov"][k], omega_vel_cov=data["cross"][k] if uses_vel else None)
            batched._step(x, ro_b)
        else:
            batched.update(*args, rho_others=ro_b, omega_cov=data["cov"][k], **kw)
        for b, e in enumerate(single):
            kw = {"omega_vel_cov": data["cross"][k, b]} if uses_vel else {}
            e.update(*(a[b] for a in args[:5]), DT, rho_others=ro_s[b], omega_cov=data["cov"][k, b], **kw)
        unc = _unc_step(k)
        got = _readouts(batched, unc)
        want = [_readouts(e, unc) for e in single]
        for name, val in got.items():
            _close(name, k, val, np.array([w[name] for w in want]))
    return batched, single


def _layout(b, data):
    return data["layout"] if b is None else data["layout"][b]


RHO_METHODS = {  # every branch: gates, consensus, printed form, modes, compensation, prefilter variants
    "gradient_full": lambda i, bt, d, b=None: RhoGradient(N, i, gate="full", pe_threshold=0.005, batch=bt),
    "gradient_partial": lambda i, bt, d, b=None: RhoGradient(N, i, gate="partial", omega_cov=0.01, batch=bt),
    "gradient_printed": lambda i, bt, d, b=None: RhoGradient(N, i, gate="none", printed=True, batch=bt),
    "ref10": lambda i, bt, d, b=None: RhoRef10(N, i, batch=bt),
    "lsq": lambda i, bt, d, b=None: RhoLSQ(N, i, batch=bt),
    "lsq_window": lambda i, bt, d, b=None: RhoLSQ(N, i, mode="window", window=1.5, eig_floor=0.05, batch=bt),
    "lsq_plain_forget": lambda i, bt, d, b=None: RhoLSQ(N, i, compensate=False, forgetting=0.995, batch=bt),
    "filtered": lambda i, bt, d, b=None: RhoFilteredLSQ(N, i, batch=bt),
    "filtered_iv": lambda i, bt, d, b=None: RhoFilteredLSQ(N, i, tau=0.05, instrument=True, batch=bt),
    "filtered_rows": lambda i, bt, d, b=None: RhoFilteredLSQ(N, i, row_std=(0.5, 1.0, 2.0), forgetting=0.998,
                                                             kappa=1.0, batch=bt),
    "layout_fuse": lambda i, bt, d, b=None: RhoLayout(N, i, layout=_layout(b, d), tau=0.05, batch=bt),
    "layout_local": lambda i, bt, d, b=None: RhoLayout(N, i, layout=LAYOUTS[0], fuse=False, gamma0=0.3,
                                                       batch=bt),
}


@pytest.mark.parametrize("name", list(RHO_METHODS))
def test_rho_batch_equals_separate_instances(name, data):
    batched, single = _run(RHO_METHODS[name], data, via_step=name.endswith(("full", "iv", "fuse")))
    # not vacuous: the rows moved off their priors and differ from each other
    est = batched.estimate
    assert np.all(np.isfinite(est))
    assert len({est[b].tobytes() for b in range(B)}) == B
    if name in ("gradient_full", "ref10"):
        assert np.all(batched.steps > 0)
    if name.startswith("layout"):
        assert batched.valid.all()


def test_rho_step_shared_by_every_method_equals_their_updates(data):
    """One `RhoStep` per step for several methods (the pipeline's path) = each method's update."""
    idx = data["index"]
    names = ("gradient_partial", "ref10", "lsq", "lsq_plain_forget", "filtered_iv", "layout_fuse")
    via = {n: RHO_METHODS[n](idx, B, data) for n in names}
    ref = {n: RHO_METHODS[n](idx, B, data) for n in names}
    for k in range(120):
        args = (data["v"][k], data["om"][k], data["v_others"][k], data["om_others"][k], data["psi"][k], DT)
        x = RhoStep(*args, omega_cov=data["cov"][k], omega_vel_cov=data["cross"][k])
        for n in names:
            ro = _exchange(via[n].estimate, data["ro_drop"][k], idx)
            takes_vel = hasattr(ref[n], "omega_vel_cov")
            x.omega_vel_cov = data["cross"][k] if takes_vel else None  # as the pipeline passes it
            via[n]._step(x, ro if via[n].uses_rho_others else None)
            kw = {"omega_vel_cov": data["cross"][k]} if takes_vel else {}
            ref[n].update(*args, rho_others=_exchange(ref[n].estimate, data["ro_drop"][k], idx),
                          omega_cov=data["cov"][k], **kw)
            assert np.array_equal(via[n].estimate, ref[n].estimate), (n, k)
            assert np.array_equal(via[n].pe.eigenvalues, ref[n].pe.eigenvalues), (n, k)


@pytest.mark.parametrize("cls,kw", [(HeadingPaper, {}), (HeadingLSQ, {}), (HeadingPaper, {"printed": True}),
                                    (HeadingLSQ, {"forgetting": 0.99, "min_samples": 30})])
def test_heading_batch_equals_separate_instances(cls, kw, data):
    idx = data["index"]
    batched = cls(N, idx, batch=B, **kw)
    single = [cls(N, int(idx[b]), **kw) for b in range(B)]
    for k in range(STEPS):
        if k == RESET_AT:
            batched.reset(rows=RESET_ROWS)
            for b in np.flatnonzero(RESET_ROWS):
                single[b].reset()
        batched.update(data["R_e"][k], data["tilts"][k])
        for b, e in enumerate(single):
            e.update(data["R_e"][k, b], data["tilts"][k, b])
        for attr in ("estimate", "valid", "counts", "valid_pairs", "rotations", "std", "converged"):
            _close(attr, k, getattr(batched, attr), np.array([getattr(e, attr) for e in single]))
    assert batched.valid.all() and np.all(batched.estimate[np.arange(B), (idx + 1) % N] != 0.0)


def test_pe_monitor_batch_equals_separate_instances(data, monkeypatch):
    """Row resets and the exact re-summation of the window (made frequent here) per row."""
    monkeypatch.setattr(pe_monitor, "_RESUM_EVERY", 37)
    batched = PEMonitor(window=1.0, threshold=0.05, omega_cov=0.01, batch=B)
    single = [PEMonitor(window=1.0, threshold=0.05, omega_cov=0.01) for _ in range(B)]
    for k in range(STEPS):
        if k in (RESET_AT, RESET_AT + 50):
            rows = RESET_ROWS if k == RESET_AT else ~RESET_ROWS
            batched.reset(rows=rows)
            for b in np.flatnonzero(rows):
                single[b].reset()
        cov = None if k % 3 else data["cov"][k]
        batched.update(data["om"][k], DT, omega_cov=cov)
        for b, e in enumerate(single):
            e.update(data["om"][k, b], DT, omega_cov=None if cov is None else cov[b])
        for attr in ("matrix", "eigenvalues", "lambda_min", "lambda_max", "excited", "partially_excited",
                     "reached"):
            _close(attr, k, getattr(batched, attr), np.array([getattr(e, attr) for e in single]))
    assert batched.reached.all() and not np.array_equal(batched.matrix[0], batched.matrix[3])


def test_batch_arguments_checked():
    with pytest.raises(ValueError, match="agent_index"):
        RhoLSQ(3, np.array([0, 1]), batch=3)
    with pytest.raises(ValueError, match="batch"):
        RhoLSQ(3, 0, batch=0)
    with pytest.raises(ValueError, match="layout"):
        RhoLayout(3, 0, layout=np.zeros((2, 3, 3)), batch=3)
    e = RhoGradient(3, np.array([0, 1, 2, 0]), batch=4)
    assert e.a_r.tolist() == [0.0, 0.1, 0.1, 0.0]
    with pytest.raises(ValueError, match=r"v_others must be shape \(4, 3, 3\)"):
        e.update(np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((3, 3)), None, np.zeros((4, 3)), DT)
    with pytest.raises(ValueError, match="rows"):
        e.reset(rows=np.array([True, False]))
    with pytest.raises(ValueError, match="tilts"):
        HeadingLSQ(3, 0, batch=2).update(np.zeros((2, 3, 3)), np.zeros((3, 2)))
