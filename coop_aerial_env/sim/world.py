"""The PyBullet world: N aerial manipulators rigidly grasping one payload.

`World` owns one PyBullet client. It builds the scene once (vehicles from the URDF, the payload
from its `PayloadBody`, one fixed constraint per grasp) and `reset()` only moves the bodies back to
the initial hover configuration: the constraints, shapes and client are kept. `make_world(scenario,
grasp)` builds it (`grasp="constraint"`) or `tree_world.TreeWorld` (`grasp="tree"`: the team as one
multibody tree, the same interface).

PyBullet facts this module relies on (SPEC, "PyBullet facts"; each one is tested in
tests/test_world.py):
- base poses and constraint frames refer to a body's inertial (COM) frame. The vehicles' base and
  gripper inertial frames coincide with their URDF frames; the payload's does not (`payload.py`);
- URDF inertias are used only with `URDF_USE_INERTIA_FROM_FILE`;
- default linear, angular and joint damping are not zero: every body here has them set to zero;
- external forces, torques and TORQUE_CONTROL torques last one `stepSimulation`: `step` re-applies
  them every physics substep; the default velocity motors are disabled once at build;
- `getConstraintState` returns the constraint's force and torque on the parent body (the gripper):
  the force in world axes, but the torque - about the constraint point - in the parent's constraint
  frame (here the gripper frame), not in world axes as SPEC.md says (measured in
  tests/test_world.py); `step` rotates it. The default `maxForce` of 500 N is raised to
  `GRASP_MAX_FORCE`.

Units SI, world frame z up, gravity (0, 0, -9.81) m/s^2.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import os
import sys

import numpy as np
import pybullet as p

from coop_aerial_env.sim.client import (PLANE_GROUP as _PLANE_GROUP, ROBOT_GROUP as _ROBOT_GROUP, SOLVER_ITERATIONS,
                                        PhysicsClient, slot_origin, slot_spacing)
from coop_aerial_env.sim.payload import PayloadBody, create_payload_multibody
from coop_aerial_env.sim.rotations import matrix_to_quat, quat_to_matrix, quat_to_matrix_batch, rot_z
from coop_aerial_env.sim.scenario import Scenario, initial_base_layout
from coop_aerial_env.sim.vehicle import VehicleParams, load_vehicle

__all__ = ["World", "make_world", "team_extent", "SOLVER_ITERATIONS"]

GRASP_MAX_FORCE = 1.0e4  # N, the grasp constraints' force limit (PyBullet's default is 500 N)
GRASP_MODELS = ("tree", "constraint")  # `make_world`'s choices, the default first
VEHICLE_REACH = 1.0  # m, a bound on a vehicle's distance from its grasp point (arm 0.25 m + base)


def team_extent(scenario: Scenario) -> float:
    """m: how far from the world origin, in x or y, the team flies its mission (start, goal and the
    grasp layout with the vehicles around it) - what `client.slot_spacing` needs."""
    spec, mission = scenario.payload, scenario.mission
    reach = float(np.max(np.abs(np.concatenate([mission.start[:2], mission.goal[:2]]))))
    radius = float(np.max(np.linalg.norm(spec.grasp_points[:, :2], axis=1)))
    return reach + radius + VEHICLE_REACH


@dataclasses.dataclass
class TeamState:
    """True state of all N vehicles, world frame, SI units (arrays over agents, agent 0 first).

    position (N, 3): base COM, m. quaternion (N, 4): base attitude (x, y, z, w). rotation (N, 3, 3):
    world <- base. linear_velocity (N, 3): base COM velocity, world axes, m/s. angular_velocity
    (N, 3): world axes, rad/s. joint_position, joint_velocity (N, 2): rad, rad/s.
    gripper_position (N, 3), gripper_rotation (N, 3, 3) world <- gripper, gripper_linear_velocity
    and gripper_angular_velocity (N, 3): world axes.
    """

    position: np.ndarray
    quaternion: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    joint_position: np.ndarray
    joint_velocity: np.ndarray
    gripper_position: np.ndarray
    gripper_rotation: np.ndarray
    gripper_linear_velocity: np.ndarray
    gripper_angular_velocity: np.ndarray

    def is_finite(self) -> bool:
        return bool(np.isfinite(np.concatenate([getattr(self, f).reshape(-1) for f in _TEAM_FIELDS])).all())


_TEAM_FIELDS = tuple(f.name for f in dataclasses.fields(TeamState))
_ZERO_ROW = (0.0,) * 13  # a padded agent's link row (`World.raw_rows`)




@dataclasses.dataclass
class PayloadState:
    """True payload state, world frame: payload-frame origin `position` (m) and `rotation` (world <-
    payload), `com_position` (m), `linear_velocity` of the COM (m/s) and `angular_velocity` (rad/s),
    world axes."""

    position: np.ndarray
    rotation: np.ndarray
    com_position: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray

    def is_finite(self) -> bool:
        return bool(np.isfinite(np.concatenate([getattr(self, f).reshape(-1) for f in _PAYLOAD_FIELDS])).all())


_PAYLOAD_FIELDS = tuple(f.name for f in dataclasses.fields(PayloadState))


@dataclasses.dataclass
class Actuation:
    """What every vehicle applies during one control period (held constant over its substeps).

    force (N, 3): on the base COM, N - in base axes if `force_in_world` is False (rotor thrust),
    in world axes if True (`wrench` mode). torque (N, 3): about the base COM, base axes, N m.
    joint_torque (N, 2): N m.
    """

    force: np.ndarray
    torque: np.ndarray
    joint_torque: np.ndarray
    force_in_world: bool = False


@dataclasses.dataclass
class StepReading:
    """What `World.step_and_read` returns: the team and payload state after the step, and whether
    every value read from PyBullet is finite (= `team.is_finite() and payload.is_finite()`)."""

    team: TeamState
    payload: PayloadState
    finite: bool


class World:
    """A PyBullet scene of one scenario: one team, in a slot of a (possibly shared) client.

    Args:
        scenario: the payload and mission (`coop_aerial_env.sim.scenario`).
        physics_hz: physics rate, Hz; an integer multiple of `control_hz`.
        control_hz: rate of `step` calls, Hz.
        gui: open the PyBullet GUI instead of a headless (DIRECT) client (own client only).
        visuals: build visual shapes (own client only; a shared client's `visuals` decides):
            False where nothing renders (`PhysicsClient`).
        vehicle: vehicle parameters (default: `load_vehicle()`).
        client: the `PhysicsClient` to build into, shared with other teams (`sim/batch.py` steps
            them); None: a client of its own, which `close()` disconnects.
        slot: the team's slot in the client (`sim/client.py`; 0 for a lone world).

    Positions read and set through this class are in the world frame of the team, relative to its
    slot origin `origin` (PyBullet's own coordinates are that plus `origin`).
    """

    # an external force and torque (6,) on the payload COM, world axes, N and N m, applied every
    # substep of the coming step (the wind's drag, a shifted COM's gravity moment: `envs/fault_model.py`);
    # None: nothing (set by `TeamBatch.step` before each step)
    payload_wrench: "list | None" = None
    # the next reset's rigid displacement of the whole team from its initial configuration: (dp (3,)
    # m, world; dyaw rad, about the vertical through the payload's centroid), or None (set by the
    # env's core before each reset: its `start_perturbation`)
    start_offset: "tuple | None" = None

    def __init__(self, scenario: Scenario, physics_hz: float = 240.0, control_hz: float = 48.0,
                 gui: bool = False, vehicle: VehicleParams | None = None, client: PhysicsClient | None = None,
                 slot: int = 0, visuals: bool = True):
        for name, rate in (("physics_hz", physics_hz), ("control_hz", control_hz)):
            if not (np.isfinite(rate) and rate > 0):
                raise ValueError(f"{name} must be > 0, currently {rate}")
        ratio = physics_hz / control_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"physics_hz ({physics_hz}) must be an integer multiple of control_hz ({control_hz})"
            )
        self.scenario = scenario
        self.vehicle = vehicle or load_vehicle()
        self.n_agents = scenario.n_agents
        self.physics_hz, self.control_hz = float(physics_hz), float(control_hz)
        self.substeps = int(round(ratio))
        self.physics_dt = 1.0 / self.physics_hz
        self.dt = 1.0 / self.control_hz
        self.payload_body = PayloadBody.from_spec(scenario.payload)
        self._owns_client = client is None
        if client is None:
            client = PhysicsClient(self.physics_dt, gui=gui, visuals=visuals)
        elif client.physics_dt != self.physics_dt:
            raise ValueError(f"the client steps {client.physics_dt} s, this world {self.physics_dt} s")
        self.physics = client
        client.teams += 1
        self.client = client.id
        self.slot = slot
        self.origin = slot_origin(slot, slot_spacing(team_extent(scenario)))
        self._closed = False
        self._bodies: list[int] = []
        self._record_wrench = True
        try:
            self._build()
        except Exception:
            self.close()
            raise
        self.time = 0.0
        self.grasp_wrench = np.zeros((self.n_agents, 6))
        self.last_actuation: Actuation | None = None  # the last `step`'s input

    # ------------------------------------------------------------------ build
    def _build(self) -> None:
        c = self.client
        veh = self.vehicle
        self.robots: list[int] = []
        for _ in range(self.n_agents):
            uid = p.loadURDF(veh.urdf_path, flags=self.physics.urdf_flags, physicsClientId=c)
            self.robots.append(uid)
            self._bodies.append(uid)
        names = {p.getJointInfo(self.robots[0], j, physicsClientId=c)[12].decode():
                 j for j in range(p.getNumJoints(self.robots[0], physicsClientId=c))}
        joints = {p.getJointInfo(self.robots[0], j, physicsClientId=c)[1].decode():
                  j for j in range(p.getNumJoints(self.robots[0], physicsClientId=c))}
        try:
            self.gripper_link = names[veh.gripper_link]
            self.arm_joint_ids = [joints[n] for n in veh.arm_joints]
        except KeyError as exc:
            raise ValueError(f"vehicle {veh.name!r}: URDF has no link/joint {exc}") from None
        for uid in self.robots:
            for link in range(-1, p.getNumJoints(uid, physicsClientId=c)):
                p.changeDynamics(uid, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                                 physicsClientId=c)
                p.setCollisionFilterGroupMask(uid, link, _ROBOT_GROUP, _PLANE_GROUP, physicsClientId=c)
            p.setJointMotorControlArray(uid, self.arm_joint_ids, p.VELOCITY_CONTROL, forces=[0.0, 0.0],
                                        physicsClientId=c)
        # gripper pose relative to the base at the nominal arm configuration
        probe = self.robots[0]
        p.resetBasePositionAndOrientation(probe, list(self.origin), [0, 0, 0, 1], physicsClientId=c)
        for j, a in zip(self.arm_joint_ids, veh.arm_nominal):
            p.resetJointState(probe, j, a, 0.0, physicsClientId=c)
        ls = p.getLinkState(probe, self.gripper_link, computeForwardKinematics=1, physicsClientId=c)
        # ls[0], the link COM (= the gripper frame origin, URDF): getLinkState gives the link frame pose
        # (ls[4], ls[5]) in float32 precision, 1e-5 m at the slot coordinates
        self.gripper_offset = np.array(ls[0]) - self.origin  # m, base frame, nominal arm
        gripper_rot = quat_to_matrix(np.array(ls[1]))
        if not np.allclose(gripper_rot, np.eye(3), atol=1e-9):
            raise ValueError("the URDF's gripper frame must have the base's axes at the nominal arm")
        self._initial = self._initial_configuration()
        pos, rot = self._initial["payload"]
        self.payload = create_payload_multibody(c, self.payload_body, pos + self.origin, rot,
                                                visual=self.physics.visuals)
        self._bodies.append(self.payload)
        p.setCollisionFilterGroupMask(self.payload, -1, _ROBOT_GROUP, _PLANE_GROUP, physicsClientId=c)
        self._place_initial()
        body = self.payload_body
        self.constraints = []
        for i, uid in enumerate(self.robots):
            grasp = self.scenario.payload.grasp_points[i]
            r_gripper = rot_z(self._initial["yaw"][i])  # payload frame <- gripper frame at start
            cid = p.createConstraint(
                uid, self.gripper_link, self.payload, -1, p.JOINT_FIXED, [0, 0, 0],
                parentFramePosition=[0, 0, 0],
                childFramePosition=list(body.principal_axes.T @ (grasp - body.com)),
                parentFrameOrientation=[0, 0, 0, 1],
                childFrameOrientation=list(matrix_to_quat(body.principal_axes.T @ r_gripper)),
                physicsClientId=c,
            )
            p.changeConstraint(cid, maxForce=GRASP_MAX_FORCE, physicsClientId=c)
            self.constraints.append(cid)

    def _remove_bodies(self) -> None:
        """Take this team's bodies (and so its constraints) out of the client."""
        c = self.client
        for cid in getattr(self, "constraints", []):
            p.removeConstraint(cid, physicsClientId=c)
        for uid in self._bodies:
            p.removeBody(uid, physicsClientId=c)
        self._bodies, self.constraints = [], []

    def _initial_configuration(self) -> dict:
        """Initial payload pose and each vehicle's base pose (slot-relative): payload at the mission
        start with the world's axes, every gripper at its grasp point, arm nominal, all at rest."""
        spec = self.scenario.payload
        start = np.asarray(self.scenario.mission.start, dtype=float)
        _, yaw = initial_base_layout(spec)
        bases = np.array([start + spec.grasp_points[i] - rot_z(yaw[i]) @ self.gripper_offset
                          for i in range(self.n_agents)])
        return {"payload": (start, np.eye(3)), "base": bases, "yaw": yaw}

    def _start_pose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(payload position (3,), payload rotation (3, 3), base positions (N, 3), base yaws (N,)),
        slot-relative: the initial configuration moved rigidly by `start_offset`."""
        pos, rot = self._initial["payload"]
        bases, yaws = self._initial["base"], self._initial["yaw"]
        if self.start_offset is None:
            return pos, rot, bases, yaws
        dp, dyaw = self.start_offset
        r = rot_z(float(dyaw))
        shifted = pos + np.asarray(dp, dtype=float)
        return shifted, r @ rot, shifted + (bases - pos) @ r.T, yaws + float(dyaw)

    def _place_initial(self) -> None:
        c = self.client
        pos, rot, bases, yaws = self._start_pose()
        for uid, base, yaw in zip(self.robots, bases, yaws):
            p.resetBasePositionAndOrientation(uid, list(base + self.origin), p.getQuaternionFromEuler([0, 0, yaw]),
                                              physicsClientId=c)
            p.resetBaseVelocity(uid, [0, 0, 0], [0, 0, 0], physicsClientId=c)
            for j, a in zip(self.arm_joint_ids, self.vehicle.arm_nominal):
                p.resetJointState(uid, j, a, 0.0, physicsClientId=c)
        com, r_in = self.payload_body.inertial_pose_from_payload(pos, rot)
        # resetBasePositionAndOrientation takes the inertial frame's pose
        p.resetBasePositionAndOrientation(self.payload, list(com + self.origin), list(matrix_to_quat(r_in)),
                                          physicsClientId=c)
        p.resetBaseVelocity(self.payload, [0, 0, 0], [0, 0, 0], physicsClientId=c)

    # ------------------------------------------------------------------ run
    def reset(self) -> None:
        """Move every body back to the initial hover configuration. Nothing is rebuilt, unless the
        last episode broke the simulation (a non-finite state poisons PyBullet's solver caches, so
        the team's bodies are then built anew)."""
        if self.broken():
            self._remove_bodies()
            self._build()
        self._place_initial()
        self.time = 0.0
        self.grasp_wrench = np.zeros((self.n_agents, 6))

    def broken(self) -> bool:
        """Whether the team's state is not finite."""
        rows, joints, payload = self.raw_rows()
        return not (np.isfinite(rows).all() and np.isfinite(joints).all() and np.isfinite(payload).all())

    def _check_own_client(self, call: str) -> None:
        if self.physics.teams > 1:
            raise RuntimeError(f"World.{call}() steps the whole client, which this world shares with other "
                               "teams: step them together (`coop_aerial_env.sim.batch.TeamBatch`)")

    def step(self, act: Actuation) -> None:
        """Advance one control period: `substeps` physics steps with `act` re-applied each substep.

        Afterwards `grasp_wrench` (N, 6) holds, averaged over the substeps, the force (N) and the
        moment (N m, about the grasp point) that each gripper applies on the payload, world axes.
        """
        self._check_own_client("step")
        self._advance(act)

    def step_and_read(self, act: Actuation) -> StepReading:
        """`step(act)`, then the state it ends in (`team_state()`, `payload_state()`)."""
        self._check_own_client("step_and_read")
        self._advance(act)
        team, payload = self.team_state(), self.payload_state()
        return StepReading(team, payload, team.is_finite() and payload.is_finite())

    def _advance(self, act: Actuation) -> None:
        self.begin_step(act)
        for i in range(self.substeps):
            self.apply_substep(i == 0)
            self.physics.step()
            self.end_substep()
        self.finish_step()

    # The four phases of a step, which `TeamBatch` interleaves over the teams of a client:
    # begin_step, then per substep apply_substep / (the client's stepSimulation) / end_substep, then
    # finish_step.
    def begin_step(self, act: Actuation) -> None:
        """Take the control period's actuation (converted to Python floats once per step)."""
        self.begin_lists(act, np.asarray(act.force, dtype=float).tolist(), np.asarray(act.torque, dtype=float).tolist(),
                         np.asarray(act.joint_torque, dtype=float).tolist())

    def begin_lists(self, act: Actuation, forces: list, torques: list, joints: list) -> None:
        """`begin_step` with `act`'s force, torque and joint torque already as (N, k) lists of floats."""
        self._commands = list(zip(self.robots, forces, torques, joints))
        self._in_world = act.force_in_world
        self._substep_wrenches: list = []
        self.last_actuation = act

    def apply_substep(self, first: bool = False) -> None:
        """Apply the actuation for the next `stepSimulation` (PyBullet forgets it after one); `first`:
        the step's first substep."""
        c, joints, in_world = self.client, self.arm_joint_ids, self._in_world
        frame = p.WORLD_FRAME if in_world else p.LINK_FRAME
        for uid, force, torque, jt in self._commands:
            p.applyExternalForce(uid, -1, force, p.getBasePositionAndOrientation(uid, c)[0] if in_world
                                 else (0.0, 0.0, 0.0), frame, c)
            p.applyExternalTorque(uid, -1, torque, p.LINK_FRAME, c)
            p.setJointMotorControlArray(uid, joints, p.TORQUE_CONTROL, forces=jt, physicsClientId=c)
        if self.payload_wrench is not None:
            self._apply_payload_wrench()

    def _apply_payload_wrench(self) -> None:
        """`payload_wrench` on the payload body's base (its COM), world axes, for the next substep."""
        c, body, w = self.client, self.payload, self.payload_wrench
        com = p.getBasePositionAndOrientation(body, c)[0]
        p.applyExternalForce(body, -1, w[0:3], com, p.WORLD_FRAME, c)
        p.applyExternalTorque(body, -1, w[3:6], p.WORLD_FRAME, c)

    def set_payload_mass(self, mass: "float | None") -> None:
        """The payload's mass in PyBullet, kg (its inertia scaled with it, its COM where it was
        built); None: the scenario's mass (a payload-mass fault, `sim/faults.py`)."""
        body = self.payload_body
        m = float(body.mass) if mass is None else float(mass)
        p.changeDynamics(self.payload, -1, mass=m, localInertiaDiagonal=list(body.principal_moments * (m / body.mass)),
                         physicsClientId=self.client)

    def vehicle_links(self, i: int) -> list:
        """(body, link, is_base) of agent i's links in PyBullet, its base first."""
        uid = self.robots[i]
        return [(uid, -1, True)] + [(uid, j, False) for j in range(p.getNumJoints(uid, physicsClientId=self.client))]

    def set_vehicle_dynamics(self, factors: np.ndarray) -> None:
        """Domain randomisation (`sim/faults.py`): factors (N, 3) per agent on its base's mass, on
        every link's inertia and on its arm links' masses (1: nominal); a link's inertia scales with
        its mass factor times the inertia factor, its COM stays."""
        c = self.client
        nominal = self.__dict__.setdefault("_nominal_links", {})
        for i, (fm, fi, fa) in enumerate(np.asarray(factors, dtype=float).tolist()):
            for body, link, is_base in self.vehicle_links(i):
                if (i, link) not in nominal:
                    info = p.getDynamicsInfo(body, link, physicsClientId=c)
                    nominal[(i, link)] = (float(info[0]), np.array(info[2], dtype=float))
                m, diag = nominal[(i, link)]
                f = fm if is_base else fa
                p.changeDynamics(body, link, mass=m * f, localInertiaDiagonal=list(diag * (f * fi)), physicsClientId=c)
        self._vehicle_factors_changed(np.asarray(factors, dtype=float))

    def _vehicle_factors_changed(self, factors: np.ndarray) -> None:
        """Hook for the models that mirror PyBullet's inertias (`TreeWorld`'s grasp wrenches)."""

    def end_substep(self) -> None:
        """After the client's `stepSimulation`: the grasp constraints' wrenches of the substep."""
        if self._record_wrench:
            c = self.client
            self._substep_wrenches.append([p.getConstraintState(cid, c) for cid in self.constraints])

    def finish_step(self) -> None:
        """The step's grasp wrench (when recorded) and the clock."""
        if self._record_wrench:
            per_substep = np.array(self._substep_wrenches)  # (substeps, N, 6)
            acc = per_substep.sum(axis=0)
            # getConstraintState: the constraint's wrench on the parent (gripper), force in world
            # axes, torque in the gripper frame; the gripper's wrench on the payload is its opposite.
            acc /= -self.substeps
            c, g = self.client, self.gripper_link
            gq = np.array([p.getLinkState(uid, g, 0, 0, c)[1] for uid in self.robots])
            gripper_rot = quat_to_matrix_batch(gq)
            acc[:, 3:] = (gripper_rot @ acc[:, 3:, None])[:, :, 0]
            self.grasp_wrench = acc
        else:
            self.grasp_wrench = np.full((self.n_agents, 6), np.nan)
        self.time += self.dt

    def record_grasp_wrench(self, on: bool) -> None:
        """Whether steps compute `grasp_wrench` (the ground truth reads it; a training loop that
        never does can skip it: the wrench is then NaN)."""
        self._record_wrench = bool(on)

    def grasp_wrench_deferred(self):
        """A function of no arguments returning this step's `grasp_wrench` (here already computed;
        `TreeWorld` computes its wrenches when first read)."""
        value = self.grasp_wrench
        return lambda: value

    def apply_actuation(self, act: Actuation) -> None:
        """Apply `act` for the next `stepSimulation` only (what `step` does before each substep);
        for measuring the physics of a loaded scene (`coop_aerial_env.bench`)."""
        self.begin_step(act)
        self.apply_substep()

    # ------------------------------------------------------------------ read
    def raw_rows(self, pad_to: int | None = None) -> tuple[list, list, tuple]:
        """The team's state as PyBullet has it now (absolute positions): per vehicle base then per
        gripper a row of 13 (COM position, quaternion x, y, z, w, linear and angular velocity, world
        axes), with `pad_to` = M >= N zero rows after each group's N; per arm joint, agent after
        agent, (angle, rate), zero pairs for the padding; and the payload's COM position,
        inertial-frame quaternion, COM linear and angular velocity (13)."""
        c, g, joints = self.client, self.gripper_link, self.arm_joint_ids
        rows, grippers, js = [], [], []
        for uid in self.robots:
            pos, orn = p.getBasePositionAndOrientation(uid, c)
            lin, ang = p.getBaseVelocity(uid, c)
            rows.append(pos + orn + lin + ang)
            ls = p.getLinkState(uid, g, 1, 1, c)
            grippers.append(ls[0] + ls[1] + ls[6] + ls[7])
            js += [(s[0], s[1]) for s in p.getJointStates(uid, joints, c)]
        pad = (pad_to or self.n_agents) - self.n_agents
        if pad:
            rows, grippers = rows + [_ZERO_ROW] * pad, grippers + [_ZERO_ROW] * pad
            js += [(0.0, 0.0)] * (pad * len(joints))
        com, q = p.getBasePositionAndOrientation(self.payload, c)
        lin, ang = p.getBaseVelocity(self.payload, c)
        return rows + grippers, js, com + q + lin + ang

    def team_state(self) -> TeamState:
        """The true state of every vehicle, read from PyBullet now (nothing is cached)."""
        from coop_aerial_env.sim.batch import team_state_of

        return team_state_of(self)

    def base_rotations(self) -> np.ndarray:
        """(N, 3, 3) base attitudes world <- base, read from PyBullet now (cheaper than `team_state`)."""
        c = self.client
        return quat_to_matrix_batch(np.array([p.getBasePositionAndOrientation(uid, physicsClientId=c)[1]
                                              for uid in self.robots]))

    def payload_state(self) -> PayloadState:
        """The true payload state, read from PyBullet now."""
        c = self.client
        com, q = p.getBasePositionAndOrientation(self.payload, c)
        lin, ang = p.getBaseVelocity(self.payload, c)
        com = np.array(com) - self.origin
        pos, rot = self.payload_body.payload_pose_from_inertial(com, np.array(q))
        return PayloadState(pos, rot, com, np.array(lin), np.array(ang))

    def close(self) -> None:
        """Remove the team from a shared client, or disconnect its own client (idempotent).
        Afterwards `client` is -1."""
        if not self._closed:
            self._closed = True
            self.physics.teams -= 1
            if self._owns_client:
                self.physics.close()
            elif not self.physics.closed:
                self._remove_bodies()
            self.client = -1

    def __reduce__(self):
        raise TypeError(f"a {type(self).__name__} owns a PyBullet client and cannot be pickled or copied; "
                        "copy the env that owns it (its copies rebuild their own world)")


def require_display() -> None:
    """Raise a RuntimeError unless an X display can be opened (Linux and the BSDs; other systems pass).

    PyBullet's GUI, started without a reachable X server, prints "cannot connect to X server" and
    ends the whole interpreter (no Python exception); this check runs before it."""
    if sys.platform == "darwin" or sys.platform.startswith("win"):
        return
    display = os.environ.get("DISPLAY")
    if not display:
        raise RuntimeError("render_mode='human' needs a display, but DISPLAY is not set (a headless "
                           "machine?); use render_mode='rgb_array', or run under Xvfb (xvfb-run ...)")
    lib = ctypes.util.find_library("X11")
    if lib is None:  # cannot probe without libX11; PyBullet's GUI needs it anyway
        raise RuntimeError(f"render_mode='human' needs libX11 to open the display DISPLAY={display!r}, "
                           "and it is not installed (Debian: apt-get install libx11-6)")
    x11 = ctypes.CDLL(lib)
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    handle = x11.XOpenDisplay(display.encode())
    if not handle:
        raise RuntimeError(f"render_mode='human' cannot open the X display DISPLAY={display!r} (no X server "
                           "there?); use render_mode='rgb_array', or run under Xvfb (xvfb-run ...)")
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    x11.XCloseDisplay(handle)


def make_world(scenario: Scenario, grasp: str = "tree", **kwargs) -> World:
    """The world of `scenario` with the grasp model `grasp`: "tree" (the default,
    `coop_aerial_env.sim.tree_world.TreeWorld`: the team as one multibody tree, exactly rigid) or
    "constraint" (`World`: one PyBullet fixed constraint per grasp, the SPEC's reference model).
    `kwargs` go to the world (physics_hz, control_hz, gui, vehicle, client, slot, visuals)."""
    if grasp == "constraint":
        return World(scenario, **kwargs)
    if grasp == "tree":
        from coop_aerial_env.sim.tree_world import TreeWorld

        return TreeWorld(scenario, **kwargs)
    raise ValueError(f"grasp must be one of {GRASP_MODELS}, currently {grasp!r}")
