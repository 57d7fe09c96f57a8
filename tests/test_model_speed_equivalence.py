"""The dynamics model's and the rotations' fast paths (rewritten for speed in issue 8) against their
written-out formulas: every result must be equal bit for bit (np.array_equal and equal bytes). (The
env step's own arithmetic is now the batched core's, `envs/core.py`; tests/test_vector_env.py
checks it against the single env bit for bit and tests/test_env_observation_formulas.py against
the written-out formulas.)

Each `_ref_*` below is the earlier implementation, kept literally: numpy operations in the same
order and shapes, so the test fails if a rewrite changes a single rounding. The inputs are random
(rotations of every attitude, including the quaternion's negative-trace branches) and, for the
environment's own methods, the states of a flown episode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.sim.rotations import euler_to_matrix_quat_rate_batch, euler_to_matrix_quat_rate_floats


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


# ------------------------------------------------------------------ the formulas as written before
def _ref_euler_to_matrix_quat_rate_batch(rpy):
    rots, quats, rates = [], [], []
    sqrt = math.sqrt
    for (cf, ct, cp), (sf, st, sp) in zip(np.cos(rpy).tolist(), np.sin(rpy).tolist()):
        m00, m01, m02 = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
        m10, m11, m12 = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
        m20, m21, m22 = -st, ct * sf, ct * cf
        tr = m00 + m11 + m22
        if tr > 0:
            s = 2.0 * sqrt(tr + 1.0)
            qx, qy, qz, qw = (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
        else:
            m = ((m00, m01, m02), (m10, m11, m12), (m20, m21, m22))
            i = 0 if (m00 >= m11 and m00 >= m22) else (1 if m11 >= m22 else 2)
            j, k = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * sqrt(1.0 + m[i][i] - m[j][j] - m[k][k])
            q = [0.0, 0.0, 0.0, (m[k][j] - m[j][k]) / s]
            q[i], q[j], q[k] = 0.25 * s, (m[j][i] + m[i][j]) / s, (m[k][i] + m[i][k]) / s
            qx, qy, qz, qw = q
        if not qw >= 0:
            qx, qy, qz, qw = -qx, -qy, -qz, -qw
        rots.append(((m00, m01, m02), (m10, m11, m12), (m20, m21, m22)))
        quats.append((qx, qy, qz, qw))
        rates.append(((1.0, 0.0, -st), (0.0, cf, sf * ct), (0.0, -sf, cf * ct)))
    k = len(quats)
    return (np.array(rots, dtype=float).reshape(k, 3, 3), np.array(quats, dtype=float).reshape(k, 4),
            np.array(rates, dtype=float).reshape(k, 3, 3))


def _ref_from_paper(q_paper, qdot_paper):
    q_paper, qdot_paper = np.asarray(q_paper, dtype=float), np.asarray(qdot_paper, dtype=float)
    R, quat, W = _ref_euler_to_matrix_quat_rate_batch(q_paper[None, 3:6])
    q = np.concatenate([q_paper[:3], quat[0], q_paper[6:]])
    v = np.concatenate([R[0].T @ qdot_paper[:3], W[0] @ qdot_paper[3:6], qdot_paper[6:]])
    return q, v


def _ref_from_paper_batch(q_paper, qdot_paper):
    qp, qdp = np.asarray(q_paper, dtype=float), np.asarray(qdot_paper, dtype=float)
    k = len(qp)
    R, quat, W = _ref_euler_to_matrix_quat_rate_batch(qp[:, 3:6])
    q = np.empty((k, 9))
    q[:, :3], q[:, 3:7], q[:, 7:] = qp[:, :3], quat, qp[:, 6:]
    v = np.empty((k, 8))
    v[:, :3] = (R.transpose(0, 2, 1) @ qdp[:, :3, None])[:, :, 0]
    v[:, 3:6] = (W @ qdp[:, 3:6, None])[:, :, 0]
    v[:, 6:] = qdp[:, 6:]
    return q, v


# ------------------------------------------------------------------ random inputs
def _random_angles(rng, k):
    """(k, 3) ZYX angles over the whole range (pitch beyond +-pi/2 too), with some exact zeros
    and multiples of pi/2."""
    rpy = rng.uniform(-np.pi, np.pi, (k, 3)) * rng.choice([1e-6, 0.1, 1.0, 2.0], (k, 1))
    special = rng.random((k, 3)) < 0.1
    rpy[special] = rng.choice([0.0, -0.0, np.pi / 2, -np.pi / 2, np.pi], special.sum())
    return rpy


# ------------------------------------------------------------------ tests
def test_euler_to_matrix_quat_rate_bitwise():
    rng = np.random.default_rng(0)
    for _ in range(300):
        rpy = _random_angles(rng, int(rng.integers(1, 9)))
        new, ref = euler_to_matrix_quat_rate_batch(rpy), _ref_euler_to_matrix_quat_rate_batch(rpy)
        assert all(_same(a, b) for a, b in zip(new, ref))
        rots, quats, rates = euler_to_matrix_quat_rate_floats(rpy.tolist())
        assert _same(np.array(rots).reshape(-1, 3, 3), ref[0]) and _same(np.array(quats).reshape(-1, 4), ref[1])
    assert all(a.shape == (0,) + s for a, s in zip(euler_to_matrix_quat_rate_batch(np.zeros((0, 3))),
                                                    ((3, 3), (4,), (3, 3))))


def test_euler_quaternion_branches_covered():
    """The random angles reach every branch of the quaternion (trace > 0 and each largest diagonal)."""
    rng = np.random.default_rng(0)
    R = euler_to_matrix_quat_rate_batch(_random_angles(rng, 2000))[0]
    tr = np.trace(R, axis1=1, axis2=2)
    largest = np.argmax(np.diagonal(R, axis1=1, axis2=2)[tr <= 0], axis=1)
    assert (tr > 0).any() and set(largest.tolist()) == {0, 1, 2}


def test_from_paper_bitwise():
    model = RobotModel()
    rng = np.random.default_rng(1)
    for _ in range(200):
        k = int(rng.integers(1, 9))
        qp = np.concatenate([rng.standard_normal((k, 3)), _random_angles(rng, k), rng.uniform(-3, 3, (k, 2))], axis=1)
        qdp = rng.standard_normal((k, 8)) * rng.choice([1e-3, 1.0, 10.0])
        for i in range(k):
            assert all(_same(a, b) for a, b in zip(model.from_paper(qp[i], qdp[i]), _ref_from_paper(qp[i], qdp[i])))
            assert all(_same(a, b) for a, b in zip(model.from_paper(list(qp[i]), tuple(qdp[i])),
                                                   _ref_from_paper(qp[i], qdp[i])))
        # the batch from strided views too (the environment passes column blocks of its observations)
        big = np.concatenate([qp, qdp, rng.standard_normal((k, 5))], axis=1)
        for a, b in ((qp, qdp), (big[:, :8], big[:, 8:16])):
            assert all(_same(x, y) for x, y in zip(model.from_paper_batch(a, b), _ref_from_paper_batch(a, b)))
    with pytest.raises(ValueError, match="q_paper"):
        model.from_paper(np.zeros(7), np.zeros(8))


def test_gripper_twist_tilt_rows_bitwise():
    model = RobotModel()
    rng = np.random.default_rng(2)
    for _ in range(50):
        k = int(rng.integers(1, 9))
        qp = np.concatenate([rng.standard_normal((k, 3)), _random_angles(rng, k), rng.uniform(-3, 3, (k, 2))], axis=1)
        q, v = model.from_paper_batch(qp, rng.standard_normal((k, 8)))
        _, rot, lin, ang = model.gripper_pose_twist_batch(q, v)
        rows = model._gripper_twist_tilt_rows(q, v)
        assert _same(np.array([r[0] for r in rows]), lin) and _same(np.array([r[1] for r in rows]), ang)
        assert _same(np.array([r[2] for r in rows]), rot[:, 2, :])

