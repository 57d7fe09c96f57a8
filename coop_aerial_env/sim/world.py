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
import weakref

import numpy as np
import pybullet as p
import pybullet_data

from coop_aerial_env.sim.payload import PayloadBody, create_payload_multibody
from coop_aerial_env.sim.rotations import matrix_to_quat, quat_to_matrix, quat_to_matrix_batch, rot_z
from coop_aerial_env.sim.scenario import Scenario, initial_base_layout
from coop_aerial_env.sim.vehicle import GRAVITY, VehicleParams, load_vehicle

GRASP_MAX_FORCE = 1.0e4  # N, the grasp constraints' force limit (PyBullet's default is 500 N)
# Constraint-solver iterations per physics step. PyBullet's default (50) leaves the closed chain
# compliant: on the two_bar yaw swing the two grippers tilt ~5 mrad relative to each other, which
# is larger than the tilt the heading estimators observe. 200 iterations cut it to ~0.15 mrad.
SOLVER_ITERATIONS = 200
_ROBOT_GROUP, _PLANE_GROUP = 1, 2
GRASP_MODELS = ("constraint", "tree")  # `make_world`'s choices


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


def team_from_flat(flat: list, n: int, nj: int, gripper_rot: np.ndarray | None) -> tuple[TeamState, np.ndarray]:
    """TeamState of n vehicles with nj arm joints from the values read from PyBullet, field after
    field (base COM position, quaternion, linear and angular velocity, joint angles, joint rates,
    gripper position, linear and angular velocity, quaternion; each (n, k) block agent-major), and
    the flat array of them all (every field is finite iff it is). `gripper_rot`: the grippers'
    (n, 3, 3) rotations if already computed."""
    # one flat array, each field's (N, k) block C-contiguous (as separately built arrays: matmul on
    # them takes the same path, to the last bit)
    a = np.array(flat)
    fields, k = [], 0
    for size in (3, 4, 3, 3, nj, nj, 3, 3, 3, 4):
        fields.append(a[k:k + n * size].reshape(n, size))
        k += n * size
    pos, quat, lin, ang, jp, jv, gp, gl, ga, gq = fields
    if gripper_rot is None:
        rot = quat_to_matrix_batch(np.concatenate([quat, gq]))
        base_rot, gripper_rot = rot[:n], rot[n:]  # bases, then grippers
    else:
        base_rot = quat_to_matrix_batch(quat)
    return TeamState(pos, quat, base_rot, lin, ang, jp, jv, gp, gripper_rot, gl, ga), a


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
    """A PyBullet scene of one scenario.

    Args:
        scenario: the payload and mission (`coop_aerial_env.sim.scenario`).
        physics_hz: physics rate, Hz; an integer multiple of `control_hz`.
        control_hz: rate of `step` calls, Hz.
        gui: open the PyBullet GUI instead of a headless (DIRECT) client.
        vehicle: vehicle parameters (default: `load_vehicle()`).
    """

    def __init__(self, scenario: Scenario, physics_hz: float = 240.0, control_hz: float = 48.0,
                 gui: bool = False, vehicle: VehicleParams | None = None):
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
        if gui:
            require_display()
        try:
            self.client = p.connect(p.GUI if gui else p.DIRECT)
        except p.error as exc:  # a second GUI in this process
            self.client = -1
            reason = str(exc)
        else:
            reason = "connect returned -1"
        if self.client < 0:
            raise RuntimeError("could not connect to PyBullet" + (
                " in GUI mode (PyBullet allows one GUI connection per process: is another env with "
                "render_mode='human' open?)" if gui else "") + f": {reason}")
        self._closed = False
        # frees the client when the world is garbage-collected without close() (and at exit); it
        # holds the client id, not the world
        self._finalizer = weakref.finalize(self, _disconnect, self.client)
        try:
            self._build()
        except Exception:
            self.close()
            raise
        self.time = 0.0
        self.grasp_wrench = np.zeros((self.n_agents, 6))
        self.last_actuation: Actuation | None = None  # the last `step`'s input

    # ------------------------------------------------------------------ build
    def _new_scene(self) -> None:
        """Empty the client: gravity, the physics step and solver iterations, and the floor (which
        collides with the robots' group only)."""
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -GRAVITY, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=self.physics_dt, numSolverIterations=SOLVER_ITERATIONS,
                                    physicsClientId=c)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        self.plane = p.loadURDF("plane.urdf", physicsClientId=c)
        p.setCollisionFilterGroupMask(self.plane, -1, _PLANE_GROUP, _ROBOT_GROUP, physicsClientId=c)

    def _build(self) -> None:
        c = self.client
        self._new_scene()
        veh = self.vehicle
        self.robots: list[int] = []
        for _ in range(self.n_agents):
            uid = p.loadURDF(veh.urdf_path, flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
            self.robots.append(uid)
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
        p.resetBasePositionAndOrientation(self.robots[0], [0, 0, 0], [0, 0, 0, 1], physicsClientId=c)
        for j, a in zip(self.arm_joint_ids, veh.arm_nominal):
            p.resetJointState(self.robots[0], j, a, 0.0, physicsClientId=c)
        ls = p.getLinkState(self.robots[0], self.gripper_link, computeForwardKinematics=1, physicsClientId=c)
        self.gripper_offset = np.array(ls[4])  # m, base frame, nominal arm
        gripper_rot = quat_to_matrix(np.array(ls[5]))
        if not np.allclose(gripper_rot, np.eye(3), atol=1e-9):
            raise ValueError("the URDF's gripper frame must have the base's axes at the nominal arm")
        self._initial = self._initial_configuration()
        pos, rot = self._initial["payload"]
        self.payload = create_payload_multibody(c, self.payload_body, pos, rot)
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

    def _initial_configuration(self) -> dict:
        """Initial payload pose and each vehicle's base pose: payload at the mission start with the
        world's axes, every gripper at its grasp point, arm nominal, all at rest."""
        spec = self.scenario.payload
        start = np.asarray(self.scenario.mission.start, dtype=float)
        _, yaw = initial_base_layout(spec)
        bases = np.array([start + spec.grasp_points[i] - rot_z(yaw[i]) @ self.gripper_offset
                          for i in range(self.n_agents)])
        return {"payload": (start, np.eye(3)), "base": bases, "yaw": yaw}

    def _place_initial(self) -> None:
        c = self.client
        for uid, base, yaw in zip(self.robots, self._initial["base"], self._initial["yaw"]):
            p.resetBasePositionAndOrientation(uid, list(base), p.getQuaternionFromEuler([0, 0, yaw]),
                                              physicsClientId=c)
            p.resetBaseVelocity(uid, [0, 0, 0], [0, 0, 0], physicsClientId=c)
            for j, a in zip(self.arm_joint_ids, self.vehicle.arm_nominal):
                p.resetJointState(uid, j, a, 0.0, physicsClientId=c)
        pos, rot = self._initial["payload"]
        com, r_in = self.payload_body.inertial_pose_from_payload(pos, rot)
        # resetBasePositionAndOrientation takes the inertial frame's pose
        p.resetBasePositionAndOrientation(self.payload, list(com), list(matrix_to_quat(r_in)),
                                          physicsClientId=c)
        p.resetBaseVelocity(self.payload, [0, 0, 0], [0, 0, 0], physicsClientId=c)

    # ------------------------------------------------------------------ run
    def reset(self) -> None:
        """Move every body back to the initial hover configuration. Nothing is rebuilt, unless the
        last episode broke the simulation (a non-finite state poisons PyBullet's solver caches, so
        the scene is then built anew)."""
        broken = not (np.all(np.isfinite(self.grasp_wrench)) and self.team_state().is_finite()
                      and self.payload_state().is_finite())
        if broken:
            self._build()
        self._place_initial()
        self.time = 0.0
        self.grasp_wrench = np.zeros((self.n_agents, 6))

    def step(self, act: Actuation) -> None:
        """Advance one control period: `substeps` physics steps with `act` re-applied each substep.

        Afterwards `grasp_wrench` (N, 6) holds, averaged over the substeps, the force (N) and the
        moment (N m, about the grasp point) that each gripper applies on the payload, world axes.
        """
        self._advance(act)

    def step_and_read(self, act: Actuation) -> StepReading:
        """`step(act)`, then the state it ends in: equal to `team_state()` and `payload_state()`
        called right after `step`, from fewer PyBullet queries (the gripper link states that
        `step` reads for the grasp torques are reused)."""
        links, gripper_rot = self._advance(act)
        team, team_raw = self._read_team(links, gripper_rot)
        payload, payload_raw = self._read_payload()
        all_of = np.logical_and.reduce  # = ndarray.all, without its Python-level wrapper
        finite = bool(all_of(np.isfinite(team_raw), axis=None) and all_of(np.isfinite(payload_raw), axis=None))
        return StepReading(team, payload, finite)

    def _advance(self, act: Actuation) -> tuple[list, np.ndarray]:
        """The physics of `step`; returns the grippers' `getLinkState` results (with velocities)
        at the end and their (N, 3, 3) rotations world <- gripper."""
        # Hot loop: Python floats converted once per control period (PyBullet parses lists faster
        # than numpy arrays), PyBullet functions bound locally, positional arguments.
        c = self.client
        in_world = act.force_in_world
        frame = p.WORLD_FRAME if in_world else p.LINK_FRAME
        robots, joints, constraints = self.robots, self.arm_joint_ids, self.constraints
        commands = list(zip(robots, np.asarray(act.force, dtype=float).tolist(),
                            np.asarray(act.torque, dtype=float).tolist(),
                            np.asarray(act.joint_torque, dtype=float).tolist()))
        apply_force, apply_torque, motors = p.applyExternalForce, p.applyExternalTorque, p.setJointMotorControlArray
        base_pose, constraint_state, step_simulation = p.getBasePositionAndOrientation, p.getConstraintState, \
            p.stepSimulation
        link_frame, torque_control, origin = p.LINK_FRAME, p.TORQUE_CONTROL, (0.0, 0.0, 0.0)
        states = []
        for _ in range(self.substeps):
            for uid, force, torque, jt in commands:
                apply_force(uid, -1, force, base_pose(uid, c)[0] if in_world else origin, frame, c)
                apply_torque(uid, -1, torque, link_frame, c)
                motors(uid, joints, torque_control, forces=jt, physicsClientId=c)
            step_simulation(c)
            states.append([constraint_state(cid, c) for cid in constraints])
        per_substep = np.array(states)  # (substeps, N, 6)
        acc = per_substep[0].copy()
        for s in per_substep[1:]:  # summed in substep order
            acc += s
        # getConstraintState: the constraint's wrench on the parent (gripper), force in world axes,
        # torque in the gripper frame; the gripper's wrench on the payload is its opposite.
        acc /= -self.substeps
        g, link_state = self.gripper_link, p.getLinkState
        links = [link_state(uid, g, 1, 1, c) for uid in robots]
        gripper_rot = quat_to_matrix_batch(np.array([ls[1] for ls in links]))
        acc[:, 3:] = (gripper_rot @ acc[:, 3:, None])[:, :, 0]
        self.grasp_wrench = acc
        self.time += self.dt
        self.last_actuation = act
        return links, gripper_rot

    def grasp_wrench_deferred(self):
        """A function of no arguments returning this step's `grasp_wrench` (here already computed;
        `TreeWorld` computes its wrenches when first read)."""
        value = self.grasp_wrench
        return lambda: value

    def apply_actuation(self, act: Actuation) -> None:
        """Apply `act` for the next `stepSimulation` only (what `step` does before each substep);
        for measuring the physics of a loaded scene (`coop_aerial_env.bench`)."""
        c = self.client
        frame = p.WORLD_FRAME if act.force_in_world else p.LINK_FRAME
        for uid, force, torque, jt in zip(self.robots, np.asarray(act.force, dtype=float).tolist(),
                                          np.asarray(act.torque, dtype=float).tolist(),
                                          np.asarray(act.joint_torque, dtype=float).tolist()):
            at = p.getBasePositionAndOrientation(uid, c)[0] if act.force_in_world else (0.0, 0.0, 0.0)
            p.applyExternalForce(uid, -1, force, at, frame, c)
            p.applyExternalTorque(uid, -1, torque, p.LINK_FRAME, c)
            p.setJointMotorControlArray(uid, self.arm_joint_ids, p.TORQUE_CONTROL, forces=jt, physicsClientId=c)

    # ------------------------------------------------------------------ read
    def team_state(self) -> TeamState:
        """The true state of every vehicle, read from PyBullet now (nothing is cached)."""
        c, g = self.client, self.gripper_link
        links = [p.getLinkState(uid, g, 1, 1, c) for uid in self.robots]
        return self._read_team(links, None)[0]

    def _read_team(self, links: list, gripper_rot: np.ndarray | None) -> tuple[TeamState, np.ndarray]:
        """TeamState from the bases and joints read now and the grippers' `getLinkState` results
        `links` (with velocities; `gripper_rot` their rotations if already computed); also the
        flat array of every value read (all finite iff every field is)."""
        c, joints = self.client, self.arm_joint_ids
        base_pose, base_vel, joint_states = p.getBasePositionAndOrientation, p.getBaseVelocity, p.getJointStates
        bases = [base_pose(uid, c) for uid in self.robots]
        vels = [base_vel(uid, c) for uid in self.robots]
        js = [joint_states(uid, joints, c) for uid in self.robots]
        # one flat array, field after field, each field's (N, k) block C-contiguous (as separately
        # built arrays: matmul on them takes the same path, to the last bit)
        flat: list = []
        ext = flat.extend
        for b in bases:
            ext(b[0])
        for b in bases:
            ext(b[1])
        for v in vels:
            ext(v[0])
        for v in vels:
            ext(v[1])
        for s in js:
            ext([j[0] for j in s])
        for s in js:
            ext([j[1] for j in s])
        for key in (0, 6, 7, 1):  # gripper position, linear, angular velocity, quaternion
            for ls in links:
                ext(ls[key])
        return team_from_flat(flat, len(bases), len(joints), gripper_rot)

    def base_rotations(self) -> np.ndarray:
        """(N, 3, 3) base attitudes world <- base, read from PyBullet now (cheaper than `team_state`)."""
        c = self.client
        return quat_to_matrix_batch(np.array([p.getBasePositionAndOrientation(uid, physicsClientId=c)[1]
                                              for uid in self.robots]))

    def payload_state(self) -> PayloadState:
        """The true payload state, read from PyBullet now."""
        return self._read_payload()[0]

    def _read_payload(self) -> tuple[PayloadState, np.ndarray]:
        """PayloadState and the (13,) array of the values read (all finite iff every field is)."""
        c = self.client
        com, q = p.getBasePositionAndOrientation(self.payload, c)
        lin, ang = p.getBaseVelocity(self.payload, c)
        a = np.array(com + q + lin + ang)
        com = a[0:3]
        pos, rot = self.payload_body.payload_pose_from_inertial(com, a[3:7])
        return PayloadState(pos, rot, com, a[7:10], a[10:13]), a

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent). Afterwards `client` is -1, so a stray call
        with it raises PyBullet's "not connected" error instead of driving a client that a later
        world got with the same id."""
        if not self._closed:
            self._closed = True
            self._finalizer()
            self.client = -1

    def __reduce__(self):
        raise TypeError(f"a {type(self).__name__} owns a PyBullet client and cannot be pickled or copied; "
                        "copy the env that owns it (its copies rebuild their own world)")


def _disconnect(client: int) -> None:
    try:
        p.disconnect(physicsClientId=client)
    except p.error:  # already disconnected
        pass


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


def make_world(scenario: Scenario, grasp: str = "constraint", **kwargs) -> World:
    """The world of `scenario` with the grasp model `grasp`: "constraint" (`World`: one PyBullet
    fixed constraint per grasp) or "tree" (`coop_aerial_env.sim.tree_world.TreeWorld`: the team as
    one multibody tree, exactly rigid). `kwargs` go to the world (physics_hz, control_hz, gui,
    vehicle)."""
    if grasp == "constraint":
        return World(scenario, **kwargs)
    if grasp == "tree":
        from coop_aerial_env.sim.tree_world import TreeWorld

        return TreeWorld(scenario, **kwargs)
    raise ValueError(f"grasp must be one of {GRASP_MODELS}, currently {grasp!r}")
