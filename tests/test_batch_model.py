"""BatchRobotModel against Pinocchio (RobotModel and pin calls), row by row, and its batch axis.

Random states: positions within +-3 m, attitudes over the whole rotation group (random unit
quaternions, either sign of w; paper-form Euler angles with |theta| up to 1.5 rad), joint angles
within +-2 rad, velocities within +-3 m/s, rad/s. Every output equals Pinocchio's to 1e-10 relative
to max(1, |value|); one row evaluated alone equals the same row of a batch of 128 bit for bit.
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


def _outputs(batch, qp, qdp, q, v):
    kin = batch.kinematics(q, v)
    return [*batch.from_paper(qp, qdp), batch.communicated(qp, qdp), *batch.dynamics(q, v),
            batch.mass_matrix(q), batch.gravity(q), batch.nonlinear(q, v), *batch.observer_terms(q, v),
            kin.position, kin.rotation, kin.base_rotation, kin.jacobian, kin.jacobian_local,
            kin.twist_local, kin.jacobian_dot]


def test_batch_one_equals_row_of_batch_bitwise(models, states):
    batch, _ = models
    qp, qdp, q, v = (x[:128] for x in states)
    full = _outputs(batch, qp, qdp, q, v)
    for b in (0, 37, 127):
        rows = _outputs(batch, qp[b:b + 1], qdp[b:b + 1], q[b:b + 1], v[b:b + 1])
        for k, (one, many) in enumerate(zip(rows, full)):
            assert one.shape == (1,) + many.shape[1:]
            assert np.array_equal(one[0], many[b]), f"output {k}, row {b}"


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
