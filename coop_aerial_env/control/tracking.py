"""A simple tracking controller: the test tool that flies the team before the paper's controller.

Per agent, decentralised and model-light: a position PID on the base (with the target derived from
a desired gripper position and yaw, arm at a given configuration) produces a desired force; a
geometric attitude controller (Lee, Leok, McClamroch, CDC 2010) turns it into collective thrust and
body torques; the arm joints are held by PID. `thrust` mode allocates to the four rotors with
saturation; `wrench` mode returns the force in world axes directly. It is a test tool, not a policy:
it takes each agent's state in the world frame (a caller with odometry-frame observations maps them
with the true frame offsets from `infos`), and it knows nothing of the payload's mass or COM - the
integral terms pick the load up.

Gains are per unit vehicle mass/inertia and documented in `TrackingGains`.

Tilting missions (`pe_tilt_amplitude` > 0, a swing of the payload about a horizontal axis): the
grippers then pitch and roll with the payload. The arm has only pitch joints (about the base y
axis), so (`tilt_targets`): each gripper's pitch (ZYX, in its own heading) goes into the elbow
(eta2), the shoulder still absorbing the body's pitch, with the joint-sum <-> gripper-pitch map
taken from `RobotModel` forward kinematics (`ArmPitchMap`); the base target is the desired gripper
position minus the arm's offset at that configuration, from the same forward kinematics (not the
nominal offset); its velocity target subtracts the offset's rate (yaw of the base, elbow turning
link 2). The bodies roll with the payload where the arm cannot absorb it - the closed chain makes
them; `roll_with_payload=True` also puts the gripper's roll into each body's desired attitude.
`TeamTracker` uses `TILT_GAINS` for such missions unless given gains. Measured (noise-free, the
25 s mission, 10 deg tilt; commands in the report of issue 4): see `TILT_GAINS`. With tilt 0 the
original targets (`team_targets`, nominal arm offset) and gains are used, bit for bit unchanged.

Tried and rejected (measured, three_triangle, default gains unless stated): the elbow target from
the rotation between the ACTUAL base and the desired gripper (the team's yaw lag, up to 50 deg,
leaks into the pitch: crash, "tilt", at 5 deg tilt); base targets from the TRUE gripper-minus-base
offset (the position loop then servoes the gripper through the compliant arm: 0.78 m payload error
after 10 s at 5 deg, against 0.14 m with offsets from the targets); the offset's rate as
omega_d x offset with the whole omega_d (the bases do not pitch with the payload: crash at 7.4 s,
5 deg); `roll_with_payload=True` with `TILT_GAINS` at 10 deg: crash ("tilt") at 19.3 s, against
none without.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.sim.mission import PayloadReference
from coop_aerial_env.sim.rotations import cross3, matrix_to_quat, rot_z, yaw_of
from coop_aerial_env.sim.vehicle import GRAVITY, VehicleParams
from coop_aerial_env.sim.world import Actuation, TeamState


@dataclasses.dataclass(frozen=True)
class TrackingGains:
    """Gains of `TrackingController` (SI units).

    kp, kd, ki: base position PID, 1/s^2, 1/s, 1/s^3 (per unit mass: a 2 rad/s, critically damped
    loop, slow against the control rate and the coupled team's attitude dynamics); ki acts on z (it
    carries the unknown payload's weight), ki_xy on x and y: opposite horizontal integrals of two
    agents form a yaw couple on the welded team, so they are kept small.
    integral_limit: m s, anti-windup bound of the position integral.
    k_att, k_rate, ki_att: attitude PID, 1/s^2, 1/s, 1/s^3 per unit inertia (about 12 rad/s); the
    integral (roll and pitch only, bounded by att_integral_limit rad s) carries the arm's and the
    payload's moments about the base, which this model-free tool does not know.
    yaw_torque_limit: N m - a welded team yaws as one body and shares its yaw authority; uncapped yaw
    torques saturate the rotors (ALGORITHM-NOTES section 6).
    arm_kp, arm_kd, arm_ki: arm joint PID, N m/rad, N m s/rad, N m/(rad s).
    """

    kp: float = 4.0
    kd: float = 4.0
    ki: float = 2.0
    ki_xy: float = 0.3
    integral_limit: float = 2.0
    k_att: float = 150.0
    k_rate: float = 25.0
    ki_att: float = 150.0
    att_integral_limit: float = 0.5
    yaw_torque_limit: float = 0.1
    arm_kp: float = 6.0
    arm_kd: float = 0.1
    arm_ki: float = 6.0
    arm_integral_limit: float = 0.5


@dataclasses.dataclass
class AgentTargets:
    """Per-agent targets, world frame, arrays over agents: base position (N, 3) m, velocity (N, 3)
    m/s, acceleration (N, 3) m/s^2, yaw (N,) rad, joint angles (N, 2) rad."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: np.ndarray
    joints: np.ndarray
    # tilting missions only (`tilt_targets`): (N,) roll (rad) added to each body's desired attitude
    # about its x axis (the gripper's roll, which the arm cannot absorb); None: no roll added
    roll: np.ndarray | None = None


def team_targets(ref: PayloadReference, grasp_points: np.ndarray, grasp_yaw: np.ndarray,
                 gripper_offset: np.ndarray, arm_nominal: np.ndarray) -> AgentTargets:
    """Targets that keep every gripper on its grasp point of the desired payload pose.

    grasp_points: (N, 3) payload frame, m; grasp_yaw: (N,) each gripper's yaw in the payload frame,
    rad; gripper_offset: (3,) gripper position relative to the base at the nominal arm, base axes.
    The bases stay level (roll and pitch are the attitude loop's); the gripper's yaw follows the
    payload's.
    """
    n = len(grasp_points)
    r = (ref.rotation @ grasp_points.T).T
    g_pos = ref.position + r
    g_vel = ref.linear_velocity + cross3(ref.angular_velocity, r)
    g_acc = ref.linear_acceleration + cross3(ref.angular_velocity, cross3(ref.angular_velocity, r))
    yaw = np.array([yaw_of(ref.rotation @ rot_z(grasp_yaw[i])) for i in range(n)])
    offs = np.array([rot_z(yaw[i]) @ gripper_offset for i in range(n)])
    w = ref.angular_velocity[2]
    pos = g_pos - offs
    vel = g_vel - cross3([0.0, 0.0, w], offs)
    return AgentTargets(pos, vel, g_acc, yaw, np.tile(arm_nominal, (n, 1)))


class ArmPitchMap:
    """The arm's kinematics for tilting targets, from `RobotModel` forward kinematics (nothing
    hand-derived). With both joints about the base y axis, R_base^T R_gripper = Ry(delta),
    delta = sign * (eta1 + eta2) + offset (rad); `joint_sum(delta)` inverts it, and
    `gripper_offset(R_base, joints)` is the gripper position relative to the base COM (world axes)."""

    def __init__(self, model=None, arm_nominal=(-np.pi / 2, 0.0)):
        from coop_aerial_env.dynamics.robot_model import RobotModel

        self.model = model or RobotModel()
        nominal = np.asarray(arm_nominal, dtype=float)

        def delta(joints):
            _, R = self._pose(np.eye(3), joints)
            if abs(R[0, 1]) + abs(R[1, 0]) + abs(R[1, 2]) + abs(R[2, 1]) > 1e-9:
                raise ValueError(f"the arm's joints are not both about the base y axis: R_bg = {R}")
            return float(np.arctan2(R[0, 2], R[0, 0]))

        d0 = delta(nominal)
        step = 0.1
        self.sign = float(np.round((delta(nominal + [step, 0.0]) - d0) / step))
        if self.sign not in (-1.0, 1.0) or abs(delta(nominal + [0.0, step]) - d0 - self.sign * step) > 1e-9:
            raise ValueError("the gripper pitch is not +-(eta1 + eta2) + const for this URDF")
        self.offset = d0 - self.sign * float(nominal.sum())

    def _pose(self, R_base, joints):
        q = np.zeros(self.model.nq)
        q[3:7] = matrix_to_quat(R_base)
        q[7:] = joints
        return self.model.gripper_pose(q)

    def joint_sum(self, delta) -> np.ndarray:
        """eta1 + eta2 (rad) that pitches the gripper by delta (rad) relative to the base."""
        return (np.asarray(delta, dtype=float) - self.offset) / self.sign

    def gripper_offset(self, R_base, joints) -> np.ndarray:
        """(3,) gripper position minus base COM position, m, world axes, for the base attitude
        R_base (3, 3) and the joint angles (2,) rad."""
        return self._pose(R_base, joints)[0]


def tilt_targets(ref: PayloadReference, grasp_points: np.ndarray, grasp_yaw: np.ndarray,
                 arm_nominal: np.ndarray, arm_map: ArmPitchMap, roll_with_payload: bool = False) -> AgentTargets:
    """Targets for a tilting payload (module docstring), from the desired payload pose (world).

    Desired gripper i: position ref.position + R_d l_i, attitude R_gd = R_d Rz(grasp_yaw_i) with ZYX
    angles (roll_i, pitch_i, yaw_i); these do not depend on the payload's yaw, so the team's yaw lag
    does not leak into them. Joints (nominal targets; the controller's shoulder still absorbs the
    body's pitch): the elbow takes the gripper's pitch, eta2 = nominal + joint_sum(pitch_i) -
    joint_sum(0). Base target: the desired gripper position minus the arm's offset at that
    configuration (`ArmPitchMap.gripper_offset`, RobotModel forward kinematics, base at yaw_i and
    roll_i, link 1 level); velocity: the desired gripper velocity minus the offset's rate (the
    base yaws with the payload, link 2 turns with the elbow; the bases do not pitch with it). With
    `roll_with_payload` the body's desired attitude also gets roll_i (it rolls with the payload).
    """
    n = len(grasp_points)
    r = (ref.rotation @ grasp_points.T).T
    w = ref.angular_velocity
    g_pos = ref.position + r
    g_vel = ref.linear_velocity + cross3(w, r)
    g_acc = ref.linear_acceleration + cross3(w, cross3(w, r))
    R_gd = np.einsum("ab,nbc->nac", ref.rotation, np.array([rot_z(a) for a in grasp_yaw]))
    yaw = np.arctan2(R_gd[:, 1, 0], R_gd[:, 0, 0])
    pitch = -np.arcsin(np.clip(R_gd[:, 2, 0], -1.0, 1.0))
    roll = np.arctan2(R_gd[:, 2, 1], R_gd[:, 2, 2])
    joints = np.tile(np.asarray(arm_nominal, dtype=float), (n, 1))
    joints[:, 1] += arm_map.joint_sum(pitch) - arm_map.joint_sum(0.0)
    # d(pitch)/dt from dR/dt = S(w) R: d(R[2, 0])/dt = (w x R[:, 0])_z
    pitch_rate = -(w[0] * R_gd[:, 1, 0] - w[1] * R_gd[:, 0, 0]) / np.maximum(np.cos(pitch), 1e-6)
    eta2_rate = pitch_rate / arm_map.sign
    offs, offs_vel = np.empty((n, 3)), np.empty((n, 3))
    h = 1e-4  # rad, finite-difference step of the elbow
    for i in range(n):
        cr, sr = np.cos(roll[i]), np.sin(roll[i])
        R_b = rot_z(yaw[i]) @ np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
        offs[i] = arm_map.gripper_offset(R_b, joints[i])
        d_elbow = (arm_map.gripper_offset(R_b, joints[i] + [0.0, h]) - offs[i]) / h
        # the base yaws with the payload; link 2 turns with the elbow (the shoulder keeps link 1)
        offs_vel[i] = cross3([0.0, 0.0, w[2]], offs[i]) + d_elbow * eta2_rate[i]
    return AgentTargets(g_pos - offs, g_vel - offs_vel, g_acc, yaw, joints,
                        roll=roll if roll_with_payload else None)


# Gains for tilting missions (`TeamTracker` uses them when none are given): a stiffer, better damped
# position loop. The tilt swing runs at twice the yaw frequency (0.4 Hz = 2.5 rad/s, above the
# default loop's 2 rad/s) and with the default gains the tilt overshoots ~2.5x and the team
# crashes (three_triangle, 10 deg: "tilt" at 4.0 s); with these it flies both built-in scenarios at
# 10 deg (measured: final payload error 6 mm / 2 mm, max internal force 4.8 N / 9.2 N).
TILT_GAINS = TrackingGains(kp=6.0, kd=8.0)


class TrackingController:
    """Decentralised PID + geometric attitude tracking for N vehicles (see the module docstring).

    Args:
        vehicle: vehicle parameters (mass, inertia estimate from the URDF is folded into the gains).
        n_agents: team size.
        dt: control period, s.
        gains: `TrackingGains`.
    """

    def __init__(self, vehicle: VehicleParams, n_agents: int, dt: float, gains: TrackingGains | None = None,
                 inertia: np.ndarray = np.array([0.016, 0.016, 0.024])):
        self.vehicle, self.n, self.dt = vehicle, n_agents, dt
        self.gains = gains or TrackingGains()
        self.inertia = np.asarray(inertia, dtype=float)
        self.reset()

    def reset(self) -> None:
        self._pos_int = np.zeros((self.n, 3))
        self._att_int = np.zeros((self.n, 3))
        self._arm_int = np.zeros((self.n, 2))

    def _desired_force(self, s: TeamState, t: AgentTargets) -> np.ndarray:
        g = self.gains
        e = t.position - s.position
        ed = t.velocity - s.linear_velocity
        self._pos_int = np.clip(self._pos_int + e * self.dt, -g.integral_limit, g.integral_limit)
        ki = np.array([g.ki_xy, g.ki_xy, g.ki])
        acc = g.kp * e + g.kd * ed + ki * self._pos_int + t.acceleration
        return self.vehicle.mass * (acc + np.array([0.0, 0.0, GRAVITY]))

    def _attitude(self, s: TeamState, force: np.ndarray, yaw: np.ndarray, roll: np.ndarray | None = None):
        g = self.gains
        n = self.n
        thrust, torque = np.empty(n), np.empty((n, 3))
        for i in range(n):
            R = s.rotation[i]
            f = force[i]
            b3 = f / max(np.linalg.norm(f), 1e-6)
            c = np.array([np.cos(yaw[i]), np.sin(yaw[i]), 0.0])
            b2 = cross3(b3, c)
            b2 /= max(np.linalg.norm(b2), 1e-9)
            Rd = np.column_stack([cross3(b2, b3), b2, b3])
            if roll is not None:  # the body rolls with its gripper (the arm has no roll joint)
                cr, sr = np.cos(roll[i]), np.sin(roll[i])
                Rd = Rd @ np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
            E = 0.5 * (Rd.T @ R - R.T @ Rd)
            e_R = np.array([E[2, 1], E[0, 2], E[1, 0]])
            omega = R.T @ s.angular_velocity[i]
            self._att_int[i, :2] = np.clip(self._att_int[i, :2] + e_R[:2] * self.dt,
                                           -g.att_integral_limit, g.att_integral_limit)
            tq = self.inertia * (-g.k_att * e_R - g.k_rate * omega - g.ki_att * self._att_int[i])
            tq[2] = np.clip(tq[2], -g.yaw_torque_limit, g.yaw_torque_limit)
            thrust[i] = f @ R[:, 2]
            torque[i] = tq
        return thrust, torque

    def _arm(self, s: TeamState, t: AgentTargets) -> np.ndarray:
        """Joint torques. The targets are made consistent with the closed chain: the gripper's pitch
        is the payload's, and body pitch + eta1 + eta2 is fixed by it, so the shoulder absorbs the
        body's pitch (link 1 keeps its direction in the world) and the elbow holds the rest."""
        g = self.gains
        pitch = -np.arcsin(np.clip(s.rotation[:, 2, 0], -1.0, 1.0))
        target = t.joints.copy()
        target[:, 0] -= pitch
        e = target - s.joint_position
        self._arm_int = np.clip(self._arm_int + e * self.dt, -g.arm_integral_limit, g.arm_integral_limit)
        tau = g.arm_kp * e - g.arm_kd * s.joint_velocity + g.arm_ki * self._arm_int
        return np.clip(tau, -self.vehicle.max_joint_torque, self.vehicle.max_joint_torque)

    def rotor_command(self, s: TeamState, t: AgentTargets) -> tuple[np.ndarray, np.ndarray]:
        """`thrust` mode: (N, 4) rotor thrusts in [0, max_thrust] N and (N, 2) joint torques, N m."""
        thrust, torque = self._attitude(s, self._desired_force(s, t), t.yaw, t.roll)
        w = np.column_stack([thrust, torque])
        rotors = w @ self.vehicle.allocation_inverse.T
        return np.clip(rotors, 0.0, self.vehicle.max_thrust), self._arm(s, t)

    def wrench_command(self, s: TeamState, t: AgentTargets) -> Actuation:
        """`wrench` mode: force in world axes (N, 3), body torque (N, 3) and joint torques (N, 2)."""
        force = self._desired_force(s, t)
        _, torque = self._attitude(s, force, t.yaw, t.roll)
        return Actuation(force, torque, self._arm(s, t), force_in_world=True)

    def actuation(self, s: TeamState, t: AgentTargets) -> Actuation:
        """`thrust` mode as an `Actuation` (body-frame rotor wrench), for driving a `World` directly."""
        rotors, joints = self.rotor_command(s, t)
        w = rotors @ self.vehicle.allocation.T
        force = np.zeros((self.n, 3))
        force[:, 2] = w[:, 0]
        return Actuation(force, w[:, 1:4], joints)


class TeamTracker:
    """The tracking controller driving a `CoopAerialParallelEnv`: `act(env) -> {agent: action}`.

    It reads the true state from the env's world (a test tool may), follows the env's mission (or
    holds the initial pose with `hold=True`: the leaderboard's `hover` entry), and returns actions
    normalised for the env's action mode. A mission with `pe_tilt_amplitude` > 0 is flown with
    `tilt_targets` and, unless `gains` are given, `TILT_GAINS`; `roll_with_payload` adds the
    grippers' roll to the bodies' desired attitude (off by default: measured worse, see
    `tilt_targets`).
    """

    def __init__(self, env, gains: TrackingGains | None = None, hold: bool = False,
                 roll_with_payload: bool = False):
        from coop_aerial_env.sim.scenario import initial_base_layout

        self.env, self.hold = env, hold
        w = env.world
        _, self.grasp_yaw = initial_base_layout(env.scenario.payload)
        self.tilting = (not hold) and env.scenario.mission.pe_tilt_amplitude > 0.0
        if gains is None and self.tilting:
            gains = TILT_GAINS
        self.ctl = TrackingController(w.vehicle, w.n_agents, w.dt, gains)
        self.arm_map = ArmPitchMap(env.model, w.vehicle.arm_nominal) if self.tilting else None
        self.roll_with_payload = bool(roll_with_payload)

    def reset(self) -> None:
        self.ctl.reset()

    def targets(self) -> AgentTargets:
        """This step's targets, world frame (`tilt_targets` for a tilting mission)."""
        w = self.env.world
        ref = self.env.mission.at(0.0 if self.hold else w.time)
        if self.hold:
            ref.linear_velocity = ref.angular_velocity = ref.linear_acceleration = np.zeros(3)
            ref.position, ref.rotation = self.env.mission.start.copy(), np.eye(3)
        if self.tilting:
            return tilt_targets(ref, self.env.grasp_points, self.grasp_yaw, w.vehicle.arm_nominal, self.arm_map,
                                self.roll_with_payload)
        return team_targets(ref, self.env.grasp_points, self.grasp_yaw, w.gripper_offset, w.vehicle.arm_nominal)

    def act(self, env=None) -> dict[str, np.ndarray]:
        env = env or self.env
        w, veh = env.world, env.vehicle
        s = w.team_state()
        t = self.targets()
        if env.action_mode == "thrust":
            rotors, joints = self.ctl.rotor_command(s, t)
            a = np.column_stack([2.0 * rotors / veh.max_thrust - 1.0, joints / veh.max_joint_torque])
        else:
            act = self.ctl.wrench_command(s, t)
            f_odom = np.array([rot_z(env.offsets.yaw[i]).T @ act.force[i] for i in range(w.n_agents)])
            a = np.column_stack([f_odom / veh.wrench_max_force, act.torque / veh.wrench_max_torque,
                                 act.joint_torque / veh.max_joint_torque])
        a = np.clip(a, -1.0, 1.0)
        return {ag: a[i].astype(np.float32) for i, ag in enumerate(env.possible_agents)}
