"""Ground truth of a control step: what the estimators are checked against.

Everything is noise-free and in the world frame unless stated; per-agent quantities are arrays over
agents, agent 0 (the leader) first.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.sim.noise import OdometryFrames
from coop_aerial_env.sim.rotations import matrix_to_euler_batch
from coop_aerial_env.sim.world import PayloadState, TeamState, World

rotation_to_euler_batch = matrix_to_euler_batch  # the former name (one implementation, in rotations.py)


def paper_state(team: TeamState) -> tuple[np.ndarray, np.ndarray]:
    """True paper-form (N, 8) q = [x, y, z, phi, theta, psi, eta1, eta2] (world; m, rad) and (N, 8)
    qdot (world-axes linear velocity, ZYX Euler rates, joint rates) of a `TeamState`."""
    return paper_state_arrays(team.rotation, team.position, team.linear_velocity, team.angular_velocity,
                              team.joint_position, team.joint_velocity)


def paper_state_arrays(rotation: np.ndarray, position: np.ndarray, linear_velocity: np.ndarray,
                angular_velocity: np.ndarray, joint_position: np.ndarray,
                joint_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Paper-form q = [x, y, z, phi, theta, psi, eta1, eta2] (..., 8) and its rate qdot (world-axes
    linear velocity, ZYX Euler rates, joint rates) of the true state (world frame; (..., 3, 3)
    rotations world <- base, angular velocity in world axes)."""
    shape = position.shape[:-1]
    q, qd = np.empty(shape + (8,)), np.empty(shape + (8,))
    q[..., :3], q[..., 6:] = position, joint_position
    phi = q[..., 3] = np.arctan2(rotation[..., 2, 1], rotation[..., 2, 2])
    theta = q[..., 4] = -np.arcsin(np.minimum(np.maximum(rotation[..., 2, 0], -1.0), 1.0))
    q[..., 5] = np.arctan2(rotation[..., 1, 0], rotation[..., 0, 0])
    w = (angular_velocity[..., None, :] @ rotation)[..., 0, :]  # R^T omega: body axes
    # the inverse of W(phi, theta) (omega_body = W d(phi, theta, psi)/dt), in closed form
    cf, sf, ct = np.cos(phi), np.sin(phi), np.cos(theta)
    yaw_rate = (sf * w[..., 1] + cf * w[..., 2]) / ct
    qd[..., :3], qd[..., 6:] = linear_velocity, joint_velocity
    qd[..., 3] = w[..., 0] + yaw_rate * np.sin(theta)
    qd[..., 4] = cf * w[..., 1] - sf * w[..., 2]
    qd[..., 5] = yaw_rate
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
    Faults and disturbances (`sim/faults.py`; nominal values without): rotor_thrust (N, 4) N, the
    thrust each rotor gave last step (NaN in `wrench` mode); rotor_efficiency (N, 4); wind (3,)
    m/s, the wind velocity of the step, world; wind_force (N, 3) and payload_wind_force (3,) N, its
    drag on the vehicles and the payload, world axes; vehicle_factors (N, 4): the domain
    randomisation's factors (mass, inertia, thrust, arm_mass) of each vehicle (ones without). After a payload-mass fault, payload_mass and
    payload_com_offset are the changed payload's.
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
    rotor_thrust: np.ndarray
    rotor_efficiency: np.ndarray
    wind: np.ndarray
    wind_force: np.ndarray
    payload_wind_force: np.ndarray
    vehicle_factors: np.ndarray

    def __eq__(self, other) -> bool:
        """Field-by-field exact equality (NaN equal to NaN), so that determinism checks can compare."""
        if not isinstance(other, GroundTruth):
            return NotImplemented
        return all(np.array_equal(getattr(self, f.name), getattr(other, f.name), equal_nan=True)
                   for f in dataclasses.fields(self))

    __hash__ = None

    # `ground_truth` leaves the fields derived from the grippers' poses and the grasp wrenches
    # (`_DERIVED`) to be computed on their first read, from the step's values it holds: a training
    # loop that never reads them does not pay for them. Reading, comparing, copying or pickling
    # computes them; the values are those an eager computation gives.
    def __getattr__(self, name: str):
        pending = self.__dict__.get("_pending")
        if pending is None or name not in _DERIVED:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        self._materialise()
        return self.__dict__[name]

    def _materialise(self) -> None:
        pending = self.__dict__.pop("_pending", None)
        if pending is not None:
            self.__dict__.update(_derived_fields(*pending))

    def __getstate__(self) -> dict:
        self._materialise()
        return dict(self.__dict__)


_DERIVED = frozenset({"rho", "heading", "centroid", "grasp_wrench", "grasp_wrench_odom", "force_share",
                      "internal_force"})


def _derived_fields(gp: np.ndarray, gr: np.ndarray, wrench, odom_rot: np.ndarray) -> dict:
    """The `_DERIVED` fields from the gripper positions gp (N, 3) and rotations gr (N, 3, 3), world,
    the step's grasp wrenches (`wrench()`: (N, 6), world axes; `World.grasp_wrench_deferred`), and
    the odometry rotations (N, 3, 3) world <- odometry."""
    w = wrench()
    n = len(gp)
    diff = gp[None, :, :] - gp[:, None, :]                    # [i, j] = p_j - p_i, world
    rho = np.einsum("iba,ijb->ija", gr, diff)                 # into gripper i's frame
    rel = np.einsum("iba,jbc->ijac", gr, gr)                  # R_gi^T R_gj
    heading = np.arctan2(rel[:, :, 1, 0], rel[:, :, 0, 0])
    centroid = rho[0].sum(axis=0) / n                         # = mean, same arithmetic
    rt = odom_rot.transpose(0, 2, 1)                          # odometry <- world
    w_odom = np.empty_like(w)
    w_odom[:, :3], w_odom[:, 3:] = (rt @ w[:, :3, None])[:, :, 0], (rt @ w[:, 3:, None])[:, :, 0]
    fz = w[:, 2]
    total = fz.sum()
    share = fz / total if abs(total) > 1e-9 else np.full(n, np.nan)
    f = w[:, :3]
    dev = f - f.sum(axis=0) / n
    internal = float(np.sqrt((dev * dev).sum(axis=1)).max())  # = max of np.linalg.norm rows
    return {"rho": rho, "heading": heading, "centroid": centroid, "grasp_wrench": w.copy(), "grasp_wrench_odom": w_odom,
            "force_share": share, "internal_force": internal}


def derived_batch(truths) -> dict:
    """The `_DERIVED` fields of several teams' truths of one team size N at once, stacked on a
    leading axis (K, ...): rho (K, N, N, 3), heading (K, N, N), centroid (K, 3), grasp_wrench and
    grasp_wrench_odom (K, N, 6), force_share (K, N), internal_force (K,). Each truth's own fields
    take the same values (computed once here, not again on a later read): the arithmetic is
    `_derived_fields`' term by term, so they are bit for bit those an eager computation gives
    (tests/test_truth_batch.py). The truths already computed are read, not recomputed."""
    truths = list(truths)
    if not truths:
        raise ValueError("derived_batch needs at least one truth")
    pending = [t.__dict__.get("_pending") for t in truths]
    todo = [i for i, pd in enumerate(pending) if pd is not None]
    if todo:
        gp = np.stack([pending[i][0] for i in todo])
        gr = np.stack([pending[i][1] for i in todo])
        w = np.stack([pending[i][2]() for i in todo])
        odom = np.stack([pending[i][3] for i in todo])
        n = gp.shape[1]
        diff = gp[:, None, :, :] - gp[:, :, None, :]                   # [k, i, j] = p_j - p_i, world
        rho = np.einsum("kiba,kijb->kija", gr, diff)                    # into gripper i's frame
        rel = np.einsum("kiba,kjbc->kijac", gr, gr)                     # R_gi^T R_gj
        heading = np.arctan2(rel[..., 1, 0], rel[..., 0, 0])
        centroid = rho[:, 0].sum(axis=1) / n
        rt = odom.transpose(0, 1, 3, 2)                                 # odometry <- world
        w_odom = np.empty_like(w)
        w_odom[..., :3], w_odom[..., 3:] = (rt @ w[..., :3, None])[..., 0], (rt @ w[..., 3:, None])[..., 0]
        fz = w[..., 2]
        total = fz.sum(axis=1)
        ok = np.abs(total) > 1e-9
        share = np.full(fz.shape, np.nan)
        share[ok] = fz[ok] / total[ok, None]
        f = w[..., :3]
        dev = f - f.sum(axis=1, keepdims=True) / n
        internal = np.sqrt((dev * dev).sum(axis=2)).max(axis=1)
        for j, i in enumerate(todo):
            t = truths[i]
            t.__dict__.pop("_pending", None)
            t.__dict__.update(rho=rho[j], heading=heading[j], centroid=centroid[j], grasp_wrench=w[j].copy(),
                              grasp_wrench_odom=w_odom[j], force_share=share[j], internal_force=float(internal[j]))
    return {name: np.stack([np.asarray(getattr(t, name)) for t in truths]) for name in sorted(_DERIVED)}


def ground_truth(world: World, team: TeamState, payload: PayloadState, frames: OdometryFrames,
                 paper: tuple[np.ndarray, np.ndarray] | None = None, extra: dict | None = None) -> GroundTruth:
    """The `GroundTruth` of the world's current step. `paper`: `paper_state(team)` if the caller has
    it already (it is not recomputed; the arrays are taken over, not copied). The fields derived
    from the gripper poses and grasp wrenches are computed when first read (see `GroundTruth`).
    `extra`: the faults' fields (`envs/core.py`), replacing the nominal ones."""
    q, qd = paper_state(team) if paper is None else paper
    spec = world.scenario.payload
    truth = GroundTruth.__new__(GroundTruth)
    # the grasp wrench too is read when first needed (`TreeWorld` computes it then); `World.step`
    # replaces its array every step (never writes into it)
    wrench = world.grasp_wrench_deferred()
    truth.__dict__.update(
        payload_mass=float(spec.mass), payload_com_offset=np.asarray(spec.com, dtype=float).copy(),
        payload_com=payload.com_position, payload_position=payload.position, payload_rotation=payload.rotation,
        frame_translation=frames.translation.copy(), frame_yaw=frames.yaw.copy(), q=q, qdot=qd,
        _pending=(team.gripper_position, team.gripper_rotation, wrench, frames.rotations()),
    )
    n = len(q)
    truth.__dict__.update(rotor_thrust=np.full((n, 4), np.nan), rotor_efficiency=np.ones((n, 4)), wind=np.zeros(3),
                          wind_force=np.zeros((n, 3)), payload_wind_force=np.zeros(3), vehicle_factors=np.ones((n, 4)))
    if extra:
        truth.__dict__.update(extra)
    return truth
