"""Ground truth of a control step: what the estimators are checked against.

Everything is noise-free and in the world frame unless stated; per-agent quantities are arrays over
agents, agent 0 (the leader) first.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.sim.noise import OdometryFrames
from coop_aerial_env.sim.rotations import euler_rate_matrix, matrix_to_euler, rot_z
from coop_aerial_env.sim.world import PayloadState, TeamState, World


def paper_state(team: TeamState) -> tuple[np.ndarray, np.ndarray]:
    """True paper-form (N, 8) q = [x, y, z, phi, theta, psi, eta1, eta2] (world; m, rad) and (N, 8)
    qdot (world-axes linear velocity, ZYX Euler rates, joint rates)."""
    n = len(team.position)
    q, qd = np.empty((n, 8)), np.empty((n, 8))
    for i in range(n):
        rpy = matrix_to_euler(team.rotation[i])
        omega_body = team.rotation[i].T @ team.angular_velocity[i]
        q[i] = np.concatenate([team.position[i], rpy, team.joint_position[i]])
        qd[i] = np.concatenate([team.linear_velocity[i], np.linalg.solve(euler_rate_matrix(rpy), omega_body),
                                team.joint_velocity[i]])
    return q, qd


@dataclasses.dataclass(eq=False)
class GroundTruth:
    """The simulator's truth after a step.

    payload_mass: kg. payload_com_offset (3,): COM offset from the geometric centroid, payload frame,
    m (the scenario's `com`). payload_com (3,), payload_position (3,) (geometric centroid), m, and
    payload_rotation (3, 3), world. rho (N, N, 3): rho[i, j] from gripper i to gripper j in gripper
    i's frame, m. heading (N, N): psi[i, j] with R_gi^T R_gj = Rz(psi[i, j]) for level grippers, rad.
    centroid (3,): r_g, the grasp points' centroid from the leader's gripper, in its frame, m.
    frame_translation (N, 3), frame_yaw (N,): odometry offsets. grasp_wrench (N, 6): force (N) and
    moment about the grasp point (N m) that each gripper applies on the payload, world axes, averaged
    over the step's substeps; grasp_wrench_odom (N, 6): the same in each agent's odometry axes.
    force_share (N,): c_i = f_iz / sum f_z. internal_force: N, largest deviation of a grasp force
    from the mean grasp force. q, qdot (N, 8): true paper-form state, world frame.
    """

    payload_mass: float
    payload_com_offset: np.ndarray
    payload_com: np.ndarray
    payload_position: np.ndarray
    payload_rotation: np.ndarray
    rho: np.ndarray
    heading: np.ndarray
    centroid: np.ndarray
    frame_translation: np.ndarray
    frame_yaw: np.ndarray
    grasp_wrench: np.ndarray
    grasp_wrench_odom: np.ndarray
    force_share: np.ndarray
    internal_force: float
    q: np.ndarray
    qdot: np.ndarray

    def __eq__(self, other) -> bool:
        """Field-by-field exact equality (NaN equal to NaN), so that determinism checks can compare."""
        if not isinstance(other, GroundTruth):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name), equal_nan=True)
                   for f in dataclasses.fields(self))

    __hash__ = None


def ground_truth(world: World, team: TeamState, payload: PayloadState, frames: OdometryFrames) -> GroundTruth:
    n = world.n_agents
    gp, gr = team.gripper_position, team.gripper_rotation
    diff = gp[None, :, :] - gp[:, None, :]                    # [i, j] = p_j - p_i, world
    rho = np.einsum("iba,ijb->ija", gr, diff)                 # into gripper i's frame
    rel = np.einsum("iba,jbc->ijac", gr, gr)                  # R_gi^T R_gj
    heading = np.arctan2(rel[:, :, 1, 0], rel[:, :, 0, 0])
    centroid = rho[0].mean(axis=0)
    w = world.grasp_wrench
    w_odom = np.empty_like(w)
    for i in range(n):
        r = rot_z(frames.yaw[i]).T
        w_odom[i, :3], w_odom[i, 3:] = r @ w[i, :3], r @ w[i, 3:]
    fz = w[:, 2]
    total = fz.sum()
    share = fz / total if abs(total) > 1e-9 else np.full(n, np.nan)
    internal = float(np.max(np.linalg.norm(w[:, :3] - w[:, :3].mean(axis=0), axis=1)))
    q, qd = paper_state(team)
    spec = world.scenario.payload
    return GroundTruth(
        payload_mass=float(spec.mass), payload_com_offset=np.asarray(spec.com, dtype=float).copy(),
        payload_com=payload.com_position, payload_position=payload.position, payload_rotation=payload.rotation,
        rho=rho, heading=heading, centroid=centroid, frame_translation=frames.translation.copy(),
        frame_yaw=frames.yaw.copy(), grasp_wrench=w.copy(), grasp_wrench_odom=w_odom, force_share=share,
        internal_force=internal, q=q, qdot=qd,
    )
