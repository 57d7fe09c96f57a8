"""Fidelity of the controller's payload terms (baselines/sliding_mode.py) to the paper's eqs. 5-10
and 35, checked against finite differences of the motion of one vehicle and its payload share.

Setting: agent i of a two-grasp team, the payload rigidly held (it moves with gripper i). Along
q(t) = q0 (+) (t v + t^2/2 a) (Pinocchio's integrate: at t = 0 the base twist is v, its rate a),
every payload quantity is taken from the vehicle's forward kinematics alone, by central differences:
the payload COM p_o(t) = p_g(t) - r_i(t) (r_k the vector from the COM to gripper k, world axes,
turning with the gripper), its angular velocity from log(R_g(t + h) R_g(t - h)^T), its angular
momentum J_o(t) omega(t) with J_o(t) = R J_o(0) R^T. Then the wrench the grippers must give the
payload at its COM is w_o = [m (a_o + g e_z); dL/dt] (eq. 3), gripper i's share is lambda_i =
c_i E_i^+ w_o (eq. 5, with eq. 6 written out here), and the vehicle needs (eqs. 1-2)

    tau = M a + C v + g + J^T lambda_i                     (M, C, g: Pinocchio's robot-only model).

Eq. 9 as printed differentiates q_o = E^-T J q only through J (its C has J^T cE^+ H_o E^-T dJ/dt)
and not through E^-T, whose r_i turns with the payload: it leaves out the COM's centripetal
acceleration relative to the gripper, a_o - E^-T (J a + dJ/dt v) = (omega x r_i) x omega. The
controller follows eq. 9 as printed, so the first test checks

    D a + C_eq9 v + G + J^T cE^+ [m (omega x r_i) x omega; 0] = tau     (to the differences' accuracy)

and the second that the omitted term is the only difference and is of that size. delta of eq. 35,
c/2 J^T E^+ (dH_o/dt - 2 mu_o) E^-T J, is compared with dH_o/dt from the differences of J_o(t).
A sign flipped in the off-diagonal blocks of E^-T ([[I, S(r)], [0, I]]) or of eq. 6's c E^+
([[c I, -c S(r) Pi^-1], [0, c Pi^-1]]) fails them (each mutation tried once, docs/fidelity.md).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from baselines.sliding_mode import PayloadModel, SlidingModeController
from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.sim.vehicle import GRAVITY, load_vehicle

MASS = 0.5  # kg
SHARES = np.array([0.25, 0.75])  # the two_bar's static shares: sum_k c_k r_k = 0
H_POS, H_ROT = 1e-3, 1e-5  # s: the outer (positions, momentum) and inner (angular velocity) steps
TOL = 1e-5  # N, N m: the differences' accuracy here (measured residual <= 3e-7)


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _eq6(r, c, i):
    """c_i E_i^+ of eq. 6, written out: [[c_i I, -c_i S(r_i) Pi^-1], [0, c_i Pi^-1]],
    Pi = I + sum_k c_k S(r_k) S(r_k)^T."""
    Pi = np.eye(3) + sum(ck * _skew(rk) @ _skew(rk).T for ck, rk in zip(c, r))
    Pi_inv = np.linalg.inv(Pi)
    P = np.zeros((6, 6))
    P[:3, :3] = c[i] * np.eye(3)
    P[:3, 3:] = -c[i] * _skew(r[i]) @ Pi_inv
    P[3:, 3:] = c[i] * Pi_inv
    return P


@pytest.fixture(scope="module")
def setup():
    veh = load_vehicle()
    return RobotModel(veh.urdf_path), SlidingModeController(veh.urdf_path)


def _motion(model, seed):
    rng = np.random.default_rng(seed)
    q0, _ = model.from_paper(np.r_[0.1, 0.2, 0.6, rng.uniform(-0.2, 0.2, 2), rng.uniform(-np.pi, np.pi),
                                   -1.5 + rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3)], np.zeros(8))
    v = rng.uniform(-1.0, 1.0, 8) * np.r_[0.5, 0.5, 0.5, 0.8, 0.8, 0.8, 1.0, 1.0]
    a = rng.uniform(-2.0, 2.0, 8)
    pm = model._model

    def q_at(t):
        return pin.integrate(pm, q0, t * v + 0.5 * t * t * a)

    return q0, v, a, q_at


def _payload_at(model, q_at, r0, R0, t):
    """Gripper pose and the payload's r_k (world axes) at time t (the payload turns with gripper i)."""
    p_g, R_g = model.gripper_pose(q_at(t))
    turn = R_g @ R0.T
    return p_g, R_g, (turn @ r0.T).T


def _omega(model, q_at, t):
    """World angular velocity of the gripper (and payload) at t, by a central difference."""
    R_plus = model.gripper_pose(q_at(t + H_ROT))[1]
    R_minus = model.gripper_pose(q_at(t - H_ROT))[1]
    return pin.log3(R_plus @ R_minus.T) / (2.0 * H_ROT)


def _direct(model, q0, v, a, q_at, r0, i):
    """(tau the vehicle needs (eqs. 1-5), the payload's omega (world), J_o(0), dJ_o/dt)."""
    _, R0 = model.gripper_pose(q0)
    h = H_POS
    p = {}
    for t in (-h, 0.0, h):
        p_g, _, r = _payload_at(model, q_at, r0, R0, t)
        p[t] = p_g - r[i]                                # payload COM, world
    a_o = (p[h] - 2.0 * p[0.0] + p[-h]) / (h * h)
    inertia = {t: PayloadModel.point_masses(MASS, _payload_at(model, q_at, r0, R0, t)[2], SHARES, i).inertia
               for t in (-h, 0.0, h)}
    L = {t: inertia[t] @ _omega(model, q_at, t) for t in (-h, h)}
    dL = (L[h] - L[-h]) / (2.0 * h)
    w_o = np.r_[MASS * (a_o + np.array([0.0, 0.0, GRAVITY])), dL]  # eq. 3: H q_o'' + mu q_o' + G_o
    lam = _eq6(r0, SHARES, i) @ w_o                                # eq. 5
    J = model.gripper_jacobian(q0, "world_aligned")
    tau = model.mass_matrix(q0) @ a + model.coriolis(q0, v) @ v + model.gravity(q0) + J.T @ lam
    dJo = (inertia[h] - inertia[-h]) / (2.0 * h)
    return tau, _omega(model, q_at, 0.0), inertia[0.0], dJo


def _r0(model, q0):
    """r_k at t = 0 (COM -> gripper k, world axes): the two_bar's grasps about its COM (0.6 m and
    0.2 m from it along the bar), the bar along the gripper's y axis."""
    _, R0 = model.gripper_pose(q0)
    return np.array([R0 @ [0.0, 0.6, 0.0], R0 @ [0.0, -0.2, 0.0]])


def test_eq6_is_the_share_weighted_pseudo_inverse_of_the_grasp_matrix():
    """Eq. 6 is c_i E_i^T (sum_k c_k E_k E_k^T)^-1 (E_k of eq. 4) when sum_k c_k r_k = 0 (r_k about
    the COM, c_k the static shares): the force distribution of eq. 5 (sum_i E_i lambda_i = w_o)."""
    c = np.array([0.25, 0.75])
    r = np.array([[0.1, 0.6, 0.05], [0.0, 0.0, 0.0]])
    r[1] = -c[0] * r[0] / c[1]
    E = [np.block([[np.eye(3), np.zeros((3, 3))], [_skew(rk), np.eye(3)]]) for rk in r]
    G = sum(ck * Ek @ Ek.T for ck, Ek in zip(c, E))
    w = np.array([0.3, -0.2, 4.9, 0.05, -0.1, 0.02])
    total = np.zeros(6)
    for i in range(2):
        np.testing.assert_allclose(_eq6(r, c, i), c[i] * E[i].T @ np.linalg.inv(G), atol=1e-12)
        total += E[i] @ _eq6(r, c, i) @ w
    np.testing.assert_allclose(total, w, atol=1e-12)


@pytest.mark.parametrize("i", [0, 1])
@pytest.mark.parametrize("seed", [0, 1])
def test_eq9_reproduces_the_vehicle_and_payload_share_dynamics(setup, i, seed):
    model, ctl = setup
    q0, v, a, q_at = _motion(model, seed)
    r0 = _r0(model, q0)
    tau, omega, inertia, _ = _direct(model, q0, v, a, q_at, r0, i)
    terms = ctl.model_terms(q0, v, PayloadModel(MASS, r0, SHARES, inertia, i))
    tau_eq9 = terms.D @ a + terms.C @ v + terms.G
    J = model.gripper_jacobian(q0, "world_aligned")
    omitted = J.T @ _eq6(r0, SHARES, i) @ np.r_[MASS * np.cross(np.cross(omega, r0[i]), omega), np.zeros(3)]
    np.testing.assert_allclose(tau_eq9 + omitted, tau, rtol=0.0, atol=TOL)


def test_the_term_eq9_leaves_out_is_the_centripetal_one_and_small(setup):
    """Without the omitted term the residual is the centripetal share, m c_i |omega|^2 |r_i| in
    size (not a finite-difference artefact: it scales with |omega|^2)."""
    model, ctl = setup
    q0, v, a, q_at = _motion(model, 0)
    r0 = _r0(model, q0)
    i = 1
    tau, omega, inertia, _ = _direct(model, q0, v, a, q_at, r0, i)
    terms = ctl.model_terms(q0, v, PayloadModel(MASS, r0, SHARES, inertia, i))
    gap = np.linalg.norm((terms.D @ a + terms.C @ v + terms.G - tau)[:3])  # base-force rows, N
    centripetal = MASS * SHARES[i] * np.linalg.norm(np.cross(np.cross(omega, r0[i]), omega))
    assert gap > 20 * TOL
    assert gap == pytest.approx(centripetal, rel=1e-3)


@pytest.mark.parametrize("i", [0, 1])
def test_eq35_delta_against_the_payload_inertia_rate(setup, i):
    """delta = c/2 J^T E^+ (dH_o/dt - 2 mu_o) E^-T J with dH_o/dt = diag(0, dJ_o/dt) from the
    differences of J_o(t) and mu_o = diag(0, S(omega) J_o) (eq. 3's gyroscopic term)."""
    model, ctl = setup
    q0, v, a, q_at = _motion(model, 2)
    r0 = _r0(model, q0)
    _, omega, inertia, dJo = _direct(model, q0, v, a, q_at, r0, i)
    # the identity the controller's dH_o/dt rests on: dJ_o/dt = S(omega) J_o - J_o S(omega)
    np.testing.assert_allclose(dJo, _skew(omega) @ inertia - inertia @ _skew(omega), atol=1e-6)
    J = model.gripper_jacobian(q0, "world_aligned")
    Hdot, mu = np.zeros((6, 6)), np.zeros((6, 6))
    Hdot[3:, 3:], mu[3:, 3:] = dJo, _skew(omega) @ inertia
    EmT = np.block([[np.eye(3), _skew(r0[i])], [np.zeros((3, 3)), np.eye(3)]])
    delta = 0.5 * J.T @ _eq6(r0, SHARES, i) @ (Hdot - 2.0 * mu) @ EmT @ J
    terms = ctl.model_terms(q0, v, PayloadModel(MASS, r0, SHARES, inertia, i))
    assert np.abs(delta).max() > 1e-3  # a non-trivial delta at this state
    np.testing.assert_allclose(terms.delta, delta, rtol=0.0, atol=1e-6)
