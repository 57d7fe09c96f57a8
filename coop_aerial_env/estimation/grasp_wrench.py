"""Grasp wrench from an estimated external generalized force (paper eq. 28 with the sign of eq. 2).

The payload acts on robot i only through its gripper, so tau_ext = J^T w_on_robot, with J the (6, 8)
gripper Jacobian in LOCAL_WORLD_ALIGNED form (rows [linear; angular] of the gripper point, in the
axes of the frame q is expressed in) and w_on_robot = [f; m] the wrench the payload applies on the
gripper at the grasp point. The paper's lambda_i is the wrench the gripper applies ON THE PAYLOAD
(eq. 2: tau_b = -J^T lambda), so (SPEC "Seed errata", eq. 28)

    lambda_hat = -(J^T)^+ tau_ext_hat,      (J^T)^+ = (J J^T)^-1 J   (J has full row rank 6).

f_z > 0 then means the gripper lifts the payload. Axes: those of the frame q is expressed in - the
world, or the agent's odometry frame (z vertical, yawed and shifted): the result rotates with the
frame's yaw and does not depend on its translation (tau_ext is in base axes, so it is the same in
either frame).
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.dynamics.robot_model import RobotModel

__all__ = ["grasp_wrench"]


def grasp_wrench(model: RobotModel, q, tau_ext_hat) -> tuple[np.ndarray, np.ndarray]:
    """Wrench the gripper applies on the payload at the grasp point, from tau_ext_hat.

    Args:
        model: the vehicle's `RobotModel`.
        q: (9,) Pinocchio configuration, base pose in the world or the agent's odometry frame.
        tau_ext_hat: (8,) estimated external generalized force (N, N m), Pinocchio coordinates
            (e.g. from `MomentumObserver` or `SuperTwistingObserver`).

    Returns:
        (force (3,) N, moment (3,) N m about the grasp point), in the axes of q's frame.
    """
    tau = np.asarray(tau_ext_hat, dtype=float)
    if tau.shape != (model.nv,):
        raise ValueError(f"tau_ext_hat must be shape ({model.nv},), currently {tau.shape}")
    J = model.gripper_jacobian(q, "world_aligned")
    lam = -np.linalg.solve(J @ J.T, J @ tau)
    return lam[:3], lam[3:]
