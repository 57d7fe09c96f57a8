"""The environment step's per-step arithmetic, rewritten for speed (issue 8), against its
written-out formulas (the code before the rewrite): every result must be equal bit for bit
(np.array_equal and equal bytes), not merely close, because seeded episodes must not change.

Each `_ref_*` below is the earlier implementation, kept literally: numpy operations in the same
order and shapes, so the test fails if a rewrite changes a single rounding. The inputs are random
(rotations of every attitude, including the quaternion's negative-trace branches) and, for the
environment's own methods, the states of a flown episode."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.envs.transport import RewardWeights as W
from coop_aerial_env.sim.rotations import (euler_to_matrix_quat_rate_batch, euler_to_matrix_quat_rate_floats,
                                           matrix_to_euler_batch, quat_to_matrix_batch, roll_pitch_batch,
                                           wrap_angle)
from coop_aerial_env.sim.truth import paper_state
from coop_aerial_env.sim.world import Actuation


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


def _ref_paper_state(team):
    R = team.rotation
    n = len(R)
    q, qd = np.empty((n, 8)), np.empty((n, 8))
    q[:, :3], q[:, 6:] = team.position, team.joint_position
    rpy = q[:, 3:6]
    rpy[:] = matrix_to_euler_batch(R)
    omega_body = R.transpose(0, 2, 1) @ team.angular_velocity[:, :, None]
    cs = np.cos(rpy[:, :2]), np.sin(rpy[:, :2])
    (cf, ct), (sf, st) = cs[0].T, cs[1].T
    W = np.zeros((n, 9))
    W[:, 0], W[:, 2], W[:, 4], W[:, 5], W[:, 7], W[:, 8] = 1.0, -st, cf, sf * ct, -sf, cf * ct
    qd[:, :3], qd[:, 6:] = team.linear_velocity, team.joint_velocity
    qd[:, 3:6] = np.linalg.solve(W.reshape(n, 3, 3), omega_body)[:, :, 0]
    return q, qd


def _ref_observe(env, team, paper, rng):
    """The environment's `_observe` before the rewrite (without its side effects), drawing the
    noise from `rng`."""
    q_world, qd_world = paper
    n, sl = env.n, env._slices
    rt = env.offsets.rotations().transpose(0, 2, 1)
    full = np.empty((n, env._obs_dim))
    q, qd = full[:, sl.q], full[:, sl.qdot]
    q[:] = q_world
    qd[:] = qd_world
    q[:, :3] = (rt @ (q_world[:, :3] - env.offsets.translation)[:, :, None])[:, :, 0]
    q[:, 5] = wrap_angle(q_world[:, 5] - env.offsets.yaw)
    qd[:, :3] = (rt @ qd_world[:, :3, None])[:, :, 0]
    nq, nqd = env.noise.sample(rng, n)
    q += nq
    qd += nqd
    q[:, 5] = wrap_angle(q[:, 5])
    qp, vp = _ref_from_paper_batch(q, qd)
    _, r_g, lin, ang = env.model.gripper_pose_twist_batch(qp, vp)
    comm = np.empty((n, 8))
    comm[:, 0:3], comm[:, 3:6], comm[:, 6:8] = lin, ang, roll_pitch_batch(r_g)
    desired, phase = env._reference()[:2]
    full[:, sl.tau_applied] = env._tau_applied
    others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=int)  # every j != i, in order
    full[:, sl.others] = comm[others].reshape(n, -1)
    full[:, sl.payload_desired], full[:, sl.phase] = desired, phase
    return full


def _ref_thrust_actuation(env, a):
    veh = env.vehicle
    rotors = (a[:, :4] + 1.0) * 0.5 * veh.max_thrust
    w = rotors @ veh.allocation.T
    tau = np.zeros((env.n, 8))
    tau[:, 2], tau[:, 3:6], tau[:, 6:8] = w[:, 0], w[:, 1:4], a[:, 4:6] * veh.max_joint_torque
    return tau, Actuation(tau[:, 0:3], tau[:, 3:6], tau[:, 6:8])


# ------------------------------------------------------------------ random inputs
def _random_angles(rng, k):
    """(k, 3) ZYX angles over the whole range (pitch beyond +-pi/2 too), with some exact zeros
    and multiples of pi/2."""
    rpy = rng.uniform(-np.pi, np.pi, (k, 3)) * rng.choice([1e-6, 0.1, 1.0, 2.0], (k, 1))
    special = rng.random((k, 3)) < 0.1
    rpy[special] = rng.choice([0.0, -0.0, np.pi / 2, -np.pi / 2, np.pi], special.sum())
    return rpy


def _random_team(rng, n):
    quat = rng.standard_normal((n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    tilt = rng.random() < 0.5  # near-level attitudes (the flown case) half of the time
    if tilt:
        quat[:, :2] *= 0.05
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return types.SimpleNamespace(
        rotation=quat_to_matrix_batch(quat), position=rng.standard_normal((n, 3)) * 3,
        joint_position=rng.uniform(-3, 3, (n, 2)), linear_velocity=rng.standard_normal((n, 3)),
        angular_velocity=rng.standard_normal((n, 3)) * 2, joint_velocity=rng.standard_normal((n, 2)))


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


def test_paper_state_bitwise():
    rng = np.random.default_rng(3)
    for _ in range(300):
        team = _random_team(rng, int(rng.integers(1, 9)))
        assert all(_same(a, b) for a, b in zip(paper_state(team), _ref_paper_state(team)))


def test_solve_error_state_as_numpy():
    """truth._solve (np.linalg.solve's gufunc under its error state, set directly) raises the same
    LinAlgError on a singular matrix, leaves the caller's error state alone, and gives the same
    values as np.linalg.solve; a non-finite state gives the same result as before."""
    from coop_aerial_env.sim.truth import _solve

    rng = np.random.default_rng(4)
    a, b = rng.standard_normal((3, 3, 3)), rng.standard_normal((3, 3, 1))
    assert _same(_solve(a, b), np.linalg.solve(a, b))
    a[1] = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]]
    before = np.geterr()
    with pytest.raises(np.linalg.LinAlgError, match="Singular"):
        np.linalg.solve(a, b)
    with pytest.raises(np.linalg.LinAlgError, match="Singular"):
        _solve(a, b)
    assert np.geterr() == before
    team = _random_team(rng, 2)
    team.rotation = team.rotation.copy()
    team.rotation[1, 2, 1] = np.nan
    with np.errstate(all="ignore"):
        assert all(_same(x, y) for x, y in zip(paper_state(team), _ref_paper_state(team)))


def test_wrap_in_floats_bitwise():
    """`_observe` wraps the yaws in Python floats: the same values as `wrap_angle`."""
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.uniform(-20, 20, 5000), rng.standard_normal(500) * 1e-9,
                        np.array([0.0, -0.0, np.pi, -np.pi, 3 * np.pi, 2 * np.pi])])
    pi, two_pi = math.pi, 2.0 * math.pi
    assert _same(np.array([-((-a + pi) % two_pi - pi) for a in x.tolist()]), wrap_angle(x))


@pytest.mark.parametrize("scenario, mode, noise", [("two_bar", "thrust", "paper"), ("three_triangle", "wrench", "none"),
                                                   ("three_triangle", "thrust", "paper")])
def test_observe_and_actuation_bitwise_on_a_flown_episode(scenario, mode, noise):
    """On the states of a flown episode (the mission's PE swing), `_observe` equals the earlier
    formula with the same noise draws, and the thrust actuation equals the earlier one."""
    env = coop_aerial_env.parallel_env(scenario, action_mode=mode, noise=noise)
    try:
        env.reset(seed=3)
        tracker = TeamTracker(env)
        rng = np.random.default_rng(7)
        for k in range(40):
            acts = tracker.act()
            if k % 3 == 0:  # random actions too (saturated ones included)
                acts = {ag: rng.uniform(-1.3, 1.3, a.shape).astype(np.float32) for ag, a in acts.items()}
            if mode == "thrust":
                a = env._actions(acts)
                tau_ref, act_ref = _ref_thrust_actuation(env, a)
                act = env._actuation(a)
                assert _same(env._tau_applied, tau_ref)
                assert all(_same(getattr(act, f), getattr(act_ref, f)) for f in ("force", "torque", "joint_torque"))
                assert act.force_in_world is act_ref.force_in_world
            _, _, term, trunc, _ = env.step(acts)
            team = env.world.team_state()
            paper = paper_state(team)
            rng_state = env._rng.bit_generator.state
            ref_rng = np.random.default_rng()
            ref_rng.bit_generator.state = rng_state
            ref = _ref_observe(env, team, paper, ref_rng)
            obs = env._observe(team, paper)
            assert env._rng.bit_generator.state == ref_rng.bit_generator.state
            for i, ag in enumerate(env.possible_agents):
                assert _same(obs[ag], ref[i])
            assert not any(term.values()) and not any(trunc.values())
    finally:
        env.close()


def _ref_reward_terms(env, a, payload, crash):
    if crash == "non_finite":
        pos_err, att_err = 0.0, 0.0
    else:
        ref = env.mission.at(env.world.time)
        d = payload.position - ref.position
        pos_err = math.sqrt(float(d @ d))
        m = (ref.rotation.T @ payload.rotation).tolist()
        c = (m[0][0] + m[1][1] + m[2][2] - 1.0) / 2.0
        att_err = float(np.arccos(min(max(c, -1.0), 1.0)))
    return {"healthy": W.healthy_reward, "position": -W.position * pos_err, "attitude": -W.attitude * att_err,
            "control": -W.control * ((a * a).sum(axis=1) / a.shape[1]),
            "crash": -W.crash_penalty if crash is not None else 0.0}


def test_reward_terms_bitwise_in_both_phases():
    """The reward terms against the earlier formula, at PE and transport times (R_d = I there),
    for random payload attitudes (level, tilted, upside down)."""
    env = coop_aerial_env.parallel_env("two_bar", noise="none")
    try:
        env.reset(seed=0)
        rng = np.random.default_rng(8)
        for t in (0.0, 1.0 / 3.0, 2.4, 4.99, 5.0, 7.5, 24.0):
            env.world.time = t
            for k in range(60):
                quat = rng.standard_normal(4) * ([0.01, 0.01, 1, 1] if k % 2 else 1.0)
                quat /= np.linalg.norm(quat)
                payload = types.SimpleNamespace(position=rng.standard_normal(3),
                                                rotation=quat_to_matrix_batch(quat[None])[0])
                a = rng.uniform(-1, 1, (env.n, 6))
                for crash in (None, "tilt"):
                    new, ref = env._reward_terms(a, payload, crash), _ref_reward_terms(env, a, payload, crash)
                    assert new.keys() == ref.keys() and all(_same(new[key], ref[key]) for key in ref)
            level = env._reference()[5]
            assert level == (t >= 5.0 or t == 0.0)
    finally:
        env.close()
