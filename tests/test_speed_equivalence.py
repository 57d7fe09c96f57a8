"""The env's fast paths give exactly what the plain computations give (issue 8, speed work).

- the batched rotation helpers (`sim/rotations.py`) equal the single-row functions bit for bit,
  for team sizes on both sides of `quat_to_matrix_batch`'s float / numpy switch;
- `World.step_and_read` equals `step` followed by `team_state()` and `payload_state()`;
- the lazily computed `GroundTruth` fields equal an eager computation from the same step, and
  survive copying and pickling.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle

import numpy as np
import pytest

from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.sim import rotations as rot
from coop_aerial_env.sim.truth import GroundTruth, paper_state
from coop_aerial_env.sim.world import Actuation


def _unit_quats(rng, k):
    q = rng.normal(size=(k, 4))
    return q / np.linalg.norm(q, axis=1)[:, None]


@pytest.mark.parametrize("k", [1, 2, 3, 6, 7, 16])
def test_quat_to_matrix_batch_is_row_by_row(k):
    rng = np.random.default_rng(k)
    q = _unit_quats(rng, k)
    batch = rot.quat_to_matrix_batch(q)
    assert batch.shape == (k, 3, 3) and batch.flags.c_contiguous
    np.testing.assert_array_equal(batch, np.array([rot.quat_to_matrix(row) for row in q]))


@pytest.mark.parametrize("k", [1, 3, 8])
def test_euler_batches_are_row_by_row(k):
    rng = np.random.default_rng(10 + k)
    # wide angles: every quaternion branch of matrix_to_quat (trace > 0 and each largest diagonal)
    rpy = rng.uniform([-np.pi, -1.4, -np.pi], [np.pi, 1.4, np.pi], size=(256 * k, 3))
    R, quat, W = rot.euler_to_matrix_quat_rate_batch(rpy)
    R1 = np.array([rot.euler_to_matrix(a) for a in rpy])
    np.testing.assert_array_equal(R, R1)
    np.testing.assert_array_equal(quat, np.array([rot.matrix_to_quat(m) for m in R1]))
    np.testing.assert_array_equal(W, np.array([rot.euler_rate_matrix(a) for a in rpy]))
    traces = np.trace(R1, axis1=1, axis2=2)
    assert (traces > 0).any() and (traces <= 0).any()
    assert len(set(np.argmax(np.diagonal(R1, axis1=1, axis2=2)[traces <= 0], axis=1))) == 3
    euler = rot.matrix_to_euler_batch(R)
    np.testing.assert_array_equal(euler, np.array([rot.matrix_to_euler(m) for m in R]))
    np.testing.assert_array_equal(rot.roll_pitch_batch(R), euler[:, :2])
    np.testing.assert_allclose(euler, rpy, atol=1e-9)  # and they are what they say they are


@pytest.fixture
def flown(make_env):
    def fly(scenario, action_mode, steps=40):
        env = make_env(scenario=scenario, action_mode=action_mode, noise="paper")
        env.reset(seed=3)
        tracker = TeamTracker(env)
        out = None
        for _ in range(steps):
            out = env.step(tracker.act())
        return env, tracker, out
    return fly


@pytest.mark.parametrize("action_mode", ["thrust", "wrench"])
def test_step_and_read_equals_step_then_read(flown, action_mode):
    env, tracker, _ = flown("three_triangle", action_mode)
    a = env._actions(tracker.act())
    force, torque, joints, in_world, _ = env._core._actuation(a[None])
    reading = env.world.step_and_read(Actuation(force[0], torque[0], joints[0], in_world))
    team, payload = env.world.team_state(), env.world.payload_state()
    assert reading.finite and team.is_finite() and payload.is_finite()
    for f in dataclasses.fields(team):
        got, want = getattr(reading.team, f.name), getattr(team, f.name)
        np.testing.assert_array_equal(got, want, err_msg=f.name)
    for f in dataclasses.fields(payload):
        np.testing.assert_array_equal(getattr(reading.payload, f.name), getattr(payload, f.name), err_msg=f.name)


def _eager(env, team, truth):
    """The derived ground-truth fields computed directly from their definitions."""
    gp, gr = team.gripper_position, team.gripper_rotation
    n = len(gp)
    rho = np.array([[gr[i].T @ (gp[j] - gp[i]) for j in range(n)] for i in range(n)])
    heading = np.array([[np.arctan2((gr[i].T @ gr[j])[1, 0], (gr[i].T @ gr[j])[0, 0]) for j in range(n)]
                        for i in range(n)])
    w = env.world.grasp_wrench
    odom = np.array([np.concatenate([rot.rot_z(y).T @ w[i, :3], rot.rot_z(y).T @ w[i, 3:]])
                     for i, y in enumerate(truth.frame_yaw)])
    f = w[:, :3]
    return {"rho": rho, "heading": heading, "centroid": rho[0].mean(axis=0), "grasp_wrench_odom": odom,
            "force_share": w[:, 2] / w[:, 2].sum(),
            "internal_force": float(np.linalg.norm(f - f.mean(axis=0), axis=1).max())}


def test_lazy_ground_truth_fields(flown):
    env, _, (_, _, _, _, infos) = flown("three_triangle", "thrust")
    truth = infos["drone_0"]["ground_truth"]
    assert type(truth) is GroundTruth
    assert all(infos[a]["ground_truth"] is truth for a in env.possible_agents)
    team = env.world.team_state()  # the state the step ended in (nothing moved since)
    for name, value in _eager(env, team, truth).items():
        np.testing.assert_allclose(getattr(truth, name), value, rtol=1e-12, atol=1e-12, err_msg=name)
    q, qd = paper_state(team)
    np.testing.assert_array_equal(truth.q, q)
    np.testing.assert_array_equal(truth.qdot, qd)
    np.testing.assert_array_equal(truth.grasp_wrench, env.world.grasp_wrench)
    with pytest.raises(AttributeError):
        truth.no_such_field


def test_lazy_ground_truth_copies_and_pickles(flown):
    env, tracker, (_, _, _, _, infos) = flown("two_bar", "wrench", steps=10)
    truth = infos["drone_1"]["ground_truth"]
    clone = pickle.loads(pickle.dumps(truth))  # before any derived field was read
    shallow, deep = copy.copy(truth), copy.deepcopy(truth)
    env.step(tracker.act())  # the next step must not change what was taken
    for other in (clone, shallow, deep, dataclasses.replace(truth)):
        assert type(other) is GroundTruth and other == truth
        for f in dataclasses.fields(GroundTruth):
            np.testing.assert_array_equal(getattr(other, f.name), getattr(truth, f.name), err_msg=f.name)
    assert dataclasses.asdict(truth).keys() == {f.name for f in dataclasses.fields(GroundTruth)}


def test_step_reads_the_stepped_state_after_external_changes(flown):
    """The fast path reads the state PyBullet holds after the step, not anything kept from before."""
    import pybullet as p

    env, tracker, _ = flown("two_bar", "thrust", steps=5)
    w = env.world
    act = tracker.act()
    p.resetBaseVelocity(w.payload, [0.3, 0.0, 0.0], [0.0, 0.0, 0.2], physicsClientId=w.client)  # either grasp model
    _, _, _, _, infos = env.step(act)
    team = w.team_state()
    np.testing.assert_array_equal(infos["drone_1"]["state_true"]["qdot"], paper_state(team)[1][1])
    assert isinstance(w.last_actuation, Actuation)
