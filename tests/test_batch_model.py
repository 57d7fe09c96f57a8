"""BatchRobotModel against Pinocchio (RobotModel and pin calls), row by row, and its batch axis.

Random states: positions within +-3 m, attitudes over the whole rotation group (random unit
quaternions, either sign of w; paper-form Euler angles with |theta| up to 1.5 rad), joint angles
within +-2 rad, velocities within +-3 m/s, rad/s. Every output equals Pinocchio's to 1e-10 relative
to max(1, |value|) (reached: ~1e-13); one row evaluated alone equals the same row of a batch of 128
bit for bit; `terms` equals the single-purpose methods; a NaN row stays in its row.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from coop_aerial_env.dynamics import BatchRobotModel, RobotModel

N_STATES = 300
TOL = 1e-10


def _close(actual, expected, name):
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape, name
    err = np.abs(actual - expected) / np.maximum(1.0, np.abs(expected))
    assert np.all(err <= TOL), f"{name}: max scaled error {err.max():.3e}"


def _random_paper(rng, n):
    """(q_paper (n, 8), qdot_paper (n, 8)) with large attitudes."""
    qp = np.concatenate([
        rng.uniform(-3.0, 3.0, (n, 3)),
        rng.uniform(-np.pi, np.pi, (n, 1)),  # roll
        rng.uniform(-1.5, 1.5, (n, 1)),  # pitch, off the ZYX singularity
        rng.uniform(-np.pi, np.pi, (n, 1)),  # yaw
        rng.uniform(-2.0, 2.0, (n, 2)),
    ], axis=1)
    return qp, rng.uniform(-3.0, 3.0, (n, 8))


def _random_qv(rng, n):
    """Pinocchio (q (n, 9), v (n, 8)), unit quaternions uniform on the sphere (w of either sign)."""
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    q = np.concatenate([rng.uniform(-3.0, 3.0, (n, 3)), quat, rng.uniform(-2.0, 2.0, (n, 2))], axis=1)
    return q, rng.uniform(-3.0, 3.0, (n, 8))


@pytest.fixture(scope="module")
def models():
    return BatchRobotModel(), RobotModel()


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(16)
    qp, qdp = _random_paper(rng, N_STATES)
    q, v = _random_qv(rng, N_STATES)
    return qp, qdp, q, v


@pytest.fixture(scope="module")
def reference(models, states):
    """Pinocchio's terms at each state (q, v) of `states`, the calls the controller and the
    estimation pipeline make."""
    _, ref = models
    m, d, gid = ref._model, ref._data, ref._gripper_id
    _, _, q, v = states
    out = {k: [] for k in ("M", "C", "g", "nle", "J", "J_local", "dJ", "pos", "rot", "base_rot", "twist")}
    for qi, vi in zip(q, v):
        pin.computeAllTerms(m, d, qi, vi)
        M = np.triu(d.M) + np.triu(d.M, 1).T
        out["M"].append(M)
        out["g"].append(np.array(d.g))
        out["C"].append(pin.computeCoriolisMatrix(m, d, qi, vi).copy())
        pin.updateFramePlacements(m, d)
        out["J"].append(pin.getFrameJacobian(m, d, gid, pin.LOCAL_WORLD_ALIGNED).copy())
        out["J_local"].append(pin.getFrameJacobian(m, d, gid, pin.LOCAL).copy())
        out["dJ"].append(pin.getFrameJacobianTimeVariation(m, d, gid, pin.LOCAL_WORLD_ALIGNED).copy())
        out["pos"].append(d.oMf[gid].translation.copy())
        out["rot"].append(d.oMf[gid].rotation.copy())
        out["base_rot"].append(d.oMi[1].rotation.copy())
        out["nle"].append(pin.nonLinearEffects(m, d, qi, vi).copy())
        pin.forwardKinematics(m, d, qi, vi)
        out["twist"].append(pin.getFrameVelocity(m, d, gid, pin.LOCAL).vector.copy())
    return {k: np.array(x) for k, x in out.items()}


def test_from_paper_matches_robot_model(models, states):
    batch, ref = models
    qp, qdp, _, _ = states
    q, v = batch.from_paper(qp, qdp)
    expected = [ref.from_paper(a, b) for a, b in zip(qp, qdp)]
    _close(q, np.array([e[0] for e in expected]), "q")
    _close(v, np.array([e[1] for e in expected]), "v")


def test_communicated_matches_robot_model(models, states):
    batch, ref = models
    qp, qdp, _, _ = states
    _close(batch.communicated(qp, qdp), ref.communicated(qp, qdp), "communicated")


def test_dynamics_match_pinocchio(models, states, reference):
    batch, _ = models
    _, _, q, v = states
    M, C, g = batch.dynamics(q, v)
    _close(M, reference["M"], "M")
    _close(C, reference["C"], "C")
    _close(g, reference["g"], "g")
    _close(batch.mass_matrix(q), reference["M"], "mass_matrix")
    _close(batch.coriolis_matrix(q, v), reference["C"], "coriolis_matrix")
    _close(batch.gravity(q), reference["g"], "gravity")
    _close(batch.nonlinear(q, v), reference["nle"], "nonlinear")
    p, beta = batch.observer_terms(q, v)
    _close(p, (reference["M"] @ v[:, :, None])[..., 0], "p")
    beta_ref = (reference["C"].transpose(0, 2, 1) @ v[:, :, None])[..., 0] - reference["g"]
    _close(beta, beta_ref, "beta")
    assert np.array_equal(M, M.transpose(0, 2, 1))


def test_coriolis_convention_dM_dt(models, states):
    """Pinocchio's factorisation: dM/dt = C + C^T (central difference along v)."""
    batch, ref = models
    _, _, q, v = states
    q, v = q[:20], v[:20]
    h = 1e-6
    plus = np.array([pin.integrate(ref._model, a, h * b) for a, b in zip(q, v)])
    minus = np.array([pin.integrate(ref._model, a, -h * b) for a, b in zip(q, v)])
    dM = (batch.mass_matrix(plus) - batch.mass_matrix(minus)) / (2 * h)
    C = batch.coriolis_matrix(q, v)
    np.testing.assert_allclose(C + C.transpose(0, 2, 1), dM, atol=1e-7)


def test_kinematics_match_pinocchio(models, states, reference):
    batch, _ = models
    _, _, q, v = states
    kin = batch.kinematics(q, v)
    _close(kin.position, reference["pos"], "position")
    _close(kin.rotation, reference["rot"], "rotation")
    _close(kin.base_rotation, reference["base_rot"], "base_rotation")
    _close(kin.jacobian, reference["J"], "jacobian")
    _close(kin.jacobian_local, reference["J_local"], "jacobian_local")
    _close(kin.jacobian_dot, reference["dJ"], "jacobian_dot")
    _close(kin.twist_local, reference["twist"], "twist_local")


_KIN_FIELDS = ("position", "rotation", "base_rotation", "jacobian", "jacobian_local", "twist_local", "jacobian_dot")


def _outputs(batch, qp, qdp, q, v):
    kin, t = batch.kinematics(q, v), batch.terms(q, v)
    return [*batch.from_paper(qp, qdp), batch.communicated(qp, qdp), *batch.dynamics(q, v),
            batch.mass_matrix(q), batch.gravity(q), batch.coriolis_matrix(q, v), batch.nonlinear(q, v),
            *batch.observer_terms(q, v), *(getattr(kin, f) for f in _KIN_FIELDS),
            t.mass_matrix, t.coriolis, t.gravity, t.momentum, t.beta, *(getattr(t.kinematics, f) for f in _KIN_FIELDS)]


def test_batch_one_equals_row_of_batch_bitwise(models, states):
    batch, _ = models
    qp, qdp, q, v = (x[:128] for x in states)
    full = _outputs(batch, qp, qdp, q, v)
    for b in (0, 37, 127):
        rows = _outputs(batch, qp[b:b + 1], qdp[b:b + 1], q[b:b + 1], v[b:b + 1])
        for k, (one, many) in enumerate(zip(rows, full)):
            assert one.shape == (1,) + many.shape[1:]
            assert np.array_equal(one[0], many[b]), f"output {k}, row {b}"


def test_terms_equal_single_methods(models, states):
    """One pass (`terms`) gives what the single-purpose methods give, to rounding."""
    batch, _ = models
    qp, qdp, q, v = states
    t, kin = batch.terms(q, v), batch.kinematics(q, v)
    M, C, g = batch.dynamics(q, v)
    p, beta = batch.observer_terms(q, v)
    for name, one, other in [("M", t.mass_matrix, M), ("C", t.coriolis, C), ("g", t.gravity, g), ("p", t.momentum, p),
                             ("beta", t.beta, beta)] + [(f, getattr(t.kinematics, f), getattr(kin, f)) for f in _KIN_FIELDS]:
        np.testing.assert_allclose(one, other, rtol=0, atol=1e-14, err_msg=name)
    # communicated = the twist and the gripper's roll and pitch of kinematics(from_paper(...))
    kin_p = batch.kinematics(*batch.from_paper(qp, qdp))
    comm = batch.communicated(qp, qdp)
    np.testing.assert_allclose(comm[:, :6], kin_p.twist_local, rtol=0, atol=1e-14)
    R = kin_p.rotation
    np.testing.assert_allclose(comm[:, 6], np.arctan2(R[:, 2, 1], R[:, 2, 2]), rtol=0, atol=1e-14)


def test_nan_row_stays_in_its_row(models, states):
    """A NaN in one row's input leaves the other rows' outputs bit for bit unchanged."""
    batch, _ = models
    qp, qdp, q, v = (x[:40].copy() for x in states)
    clean = _outputs(batch, qp, qdp, q, v)
    qp[7, 4], qdp[7, 0], q[7, 8], v[7, 2] = np.nan, np.nan, np.nan, np.nan
    with np.errstate(all="raise"):  # no floating-point warnings from the other rows either
        dirty = _outputs(batch, qp, qdp, q, v)
    others = np.arange(40) != 7
    for k, (a, b) in enumerate(zip(clean, dirty)):
        assert np.array_equal(a[others], b[others]), f"output {k}"
    finite = [bool(np.all(np.isfinite(b[7]))) for b in dirty]
    assert finite.index(True) == 14 and finite.count(True) == 2  # only base_rotation (twice) misses the NaN


def test_bad_shapes_raise(models):
    batch, _ = models
    q, v = np.zeros((4, 9)), np.zeros((4, 8))
    q[:, 6] = 1.0
    with pytest.raises(ValueError, match=r"q must be shape \(B, 9\), currently \(9,\)"):
        batch.dynamics(q[0], v[0])
    with pytest.raises(ValueError, match=r"q must be shape \(B, 9\), currently \(4, 8\)"):
        batch.mass_matrix(v)
    with pytest.raises(ValueError, match=r"v must be shape \(4, 8\), currently \(3, 8\)"):
        batch.kinematics(q, v[:3])
    with pytest.raises(ValueError, match=r"v must be shape \(4, 8\), currently \(4, 9\)"):
        batch.observer_terms(q, q)
    with pytest.raises(ValueError, match=r"q_paper must be shape \(B, 8\), currently \(4, 7\)"):
        batch.from_paper(v[:, :7], v)
    with pytest.raises(ValueError, match=r"qdot_paper must be shape \(4, 8\), currently \(8,\)"):
        batch.communicated(v, v[0])
