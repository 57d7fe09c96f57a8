"""The scripted baseline: estimators -> planner -> inverse kinematics -> sliding-mode controller, as a
decentralised policy for the `CoopAerialParallelEnv`.

    env = coop_aerial_env.parallel_env("two_bar", noise="paper")
    policy = make_policy("paper", env)
    obs, infos = env.reset(seed=0); policy.reset(seed=0)
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(policy.act(obs))

Decentralisation. The policy holds one `AgentController` per agent. Agent i's action is computed
from observations[agent_i] only, plus these explicit messages of the same step:

- the estimation pipeline's `AgentMessage`s (`coop_aerial_env.estimation.pipeline`: each agent's
  vertical grasp force, grasp wrench in payload axes, grasp-point vertical velocity, rho rows),
  exchanged by `EstimationPipeline`, which runs one `AgentEstimator` per agent on that agent's own
  observation vector; the others' gripper twists and tilts arrive in the env's `others` slice;
- `LeaderMessage` (leader -> followers): the leader's filtered gripper position (m) and yaw (rad)
  in its own frame, which is the world frame. With rho^j_0 and psi^j_0 (see "Kinematics" below)
  and its own gripper pose, a follower relates its odometry frame to the world
  (`planner.FrameEstimator`), as the paper's planner needs;
- in `thrust` mode, each agent's desired body roll (one scalar: `AgentController.prepare` returns
  it), from which every agent takes its row of the team-consistent roll (`sliding_mode`, "Consistent
  roll"; `consistent_roll=False` lets each agent fly its own roll, the behaviour before this fix).

Static facts the policy reads (known by construction, never ground truth): env.dt, env.grasp_points
and the grasp layout (assumption 3), env.vehicle (URDF, limits, rotor allocation), env.action_mode,
env.obs_slices, env.scenario.mission (the mission is known to the leader and broadcast), env.noise
(the sensor specification: the Kalman filter's measurement stds).

Estimates used by the controller (per agent, from its own `AgentEstimates`): mass, com, shares
(eqs. 5-10); until the pipeline marks one valid, the agent uses the nominal payload (below).
Kinematics (rho, heading, hence r_g of eq. 19, the frame relation and the r_k of eq. 6):
`kinematics="layout"` (default) takes them from the known grasp layout (the paper's assumption 3:
the configuration is known; each gripper faces its grasp point); `kinematics="estimated"` takes the
pipeline's once valid (the paper's planner as written). Measured (issue 5 report): `rho_paper` at
the paper's noise stays 0.1-0.3 m where the truth is 0.8 m (t = 3-9 s, two_bar, seed 0), and on a
2 s PE swing without noise it reaches 0.06 m of 0.8 m while the pipeline already marks it valid;
planning with it left the payload 0.2-0.6 m from the goal (single seeded episodes). `rho_lsq` is
closer (0.74-1.1 m) but its partner heading_lsq (3.02-3.05 rad for pi) still shifts a follower's
frame by ~0.2 m. Estimates are bounded before use: mass to [0, what the team can lift], shares to
[0, 1] (renormalised), the COM to the payload's circumradius.

Variants (`VARIANTS`): `paper` (PipelineConfig.paper(): super-twisting observer, eqs. 12, 15-17, 29,
33), `first_order` (the first-order momentum observer), `improved` (PipelineConfig.improved()), and
`nominal` - no estimation: the known layout for the kinematics, a uniform payload of nominal mass
`NOMINAL_MASS` = 0.5 kg with c_i = 1/N and the COM at the geometric centroid. (0.5 kg is the true
mass of both built-in missions, so on them `nominal` errs only in the COM and the force shares.)

Per step, per agent: Kalman filter of the measurements (`state_filter.py`, the noise stds are the
known sensor spec) -> frame relation -> eq. 20 gripper target (`planner.py`) -> IK (`inverse_kinematics.py`;
the shoulder absorbs the measured body pitch) -> eqs. 34-36 with eqs. 8-10 (`sliding_mode.py`) ->
`wrench` mode: tau applied directly; `thrust` mode: thrust-vector / geometric-attitude cascade and
rotor allocation with saturation. In `wrench` mode the yaw torque is capped like in the cascade
(`SlidingModeGains.yaw_torque_limit`) and the action is clipped to [-1, 1].
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Mapping

import numpy as np

from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.estimation.pipeline import AgentEstimates, EstimationPipeline, PipelineConfig
from coop_aerial_env.sim.rotations import rot_z, yaw_of
from coop_aerial_env.sim.vehicle import GRAVITY

from baselines.inverse_kinematics import ArmInverseKinematics
from baselines.planner import (FrameEstimator, PayloadPlanner, ReferenceSmoother, geometric_centroid, grasp_yaws,
                               nominal_heading, nominal_rho, plan_gripper)
from baselines.sliding_mode import (ControlTarget, PayloadModel, SlidingModeController, SlidingModeGains,
                                    ThrustCascade, _clip, roll_projection)
from baselines.state_filter import AgentStateFilter, FilterParams

__all__ = ["VARIANTS", "KINEMATICS", "NOMINAL_MASS", "LeaderMessage", "AgentController", "BaselinePolicy", "make_policy"]

KINEMATICS = ("estimated", "layout")
NOMINAL_MASS = 0.5  # kg, the `nominal` variant's payload mass (and every variant's prior)

VARIANTS: Mapping[str, Callable[[], PipelineConfig] | None] = {
    "paper": PipelineConfig.paper,
    "first_order": PipelineConfig.first_order,
    "improved": PipelineConfig.improved,
    "nominal": None,
}


@dataclasses.dataclass(frozen=True)
class LeaderMessage:
    """Leader -> followers, once per step: its filtered gripper position (3,) m and yaw (rad), in its
    odometry frame = the world frame."""

    gripper_position: np.ndarray
    gripper_yaw: float


@dataclasses.dataclass(frozen=True)
class PayloadPrior:
    """What an agent assumes before (or without) estimates: mass kg, com (2,) m payload frame."""

    mass: float = NOMINAL_MASS
    com: tuple = (0.0, 0.0)


@dataclasses.dataclass
class StepDiagnostics:
    """One agent's step: saturated (`thrust`: the rotor command did not fit, or a joint torque hit
    its limit; `wrench`: an action component beyond [-1, 1]), tilt (rad) of the cascade's R_d
    (`thrust`) or of the filtered attitude (`wrench`), tau (8,) the eq.-34 generalized force
    (Pinocchio coordinates)."""

    saturated: bool
    tilt: float
    tau: np.ndarray


class AgentController:
    """Agent i's whole pipeline after estimation (module docstring). Sees only its observation,
    its own estimates and the leader's message.

    Args: env (static facts only), index i, gains, filter_params, prior (`PayloadPrior`)."""

    def __init__(self, env, index: int, gains: SlidingModeGains | None = None,
                 filter_params: FilterParams | None = None, prior: PayloadPrior | None = None,
                 planner: PayloadPlanner | None = None, kinematics: str = "layout",
                 smoothing: float | None = 2.0):
        self.i, self.n = int(index), len(env.possible_agents)
        self.mode = env.action_mode
        self.vehicle = env.vehicle
        self.dt = float(env.dt)
        self.slices = dict(env.obs_slices)
        self.layout = np.asarray(env.grasp_points, float)
        self.yaws = grasp_yaws(env.scenario)
        self.prior = prior or PayloadPrior()
        urdf = env.vehicle.urdf_path
        self.model = RobotModel(urdf)
        self.ik = ArmInverseKinematics(urdf, env.vehicle.arm_nominal)
        self.ctl = SlidingModeController(urdf, gains)
        self.cascade = ThrustCascade(self.ctl, env.vehicle)
        self.filter = AgentStateFilter(env.noise.q_std, env.noise.qdot_std, env.vehicle.mass, self.dt, filter_params)
        self.frame = FrameEstimator(self.dt, is_leader=(self.i == 0))
        self.planner = planner or PayloadPlanner(env.scenario)
        self.kinematics = kinematics
        self.smoother = ReferenceSmoother(self.dt, smoothing)
        self.duration = float(env.scenario.mission.duration)
        self.rho_prior = nominal_rho(self.layout, self.yaws, self.i)
        self.heading_prior = nominal_heading(self.yaws, self.i)
        self.rho_prior.flags.writeable = False  # constants of the layout (cached below)
        self.heading_prior.flags.writeable = False
        self._centroid_prior = geometric_centroid(self.rho_prior)  # eq. 19 of the known layout, (3,) m
        self._grasp_rotation = rot_z(self.yaws[self.i])            # payload <- own gripper (3, 3)
        self._payload_from_gripper = rot_z(-self.yaws[self.i])     # own gripper <- payload (3, 3)
        self._uniform_shares = np.full(self.n, 1.0 / self.n)
        self._uniform_shares.flags.writeable = False
        self._prior_com = np.asarray(self.prior.com, float)
        self._prior_com.flags.writeable = False
        self.radius = float(np.max(np.linalg.norm(self.layout[:, :2], axis=1)))
        extra_lift = self.n * (self.vehicle.max_total_thrust - self.vehicle.mass * GRAVITY)
        self.mass_limit = max(extra_lift / GRAVITY, 0.0)
        self.state = None
        self._started = False

    def reset(self) -> None:
        self.frame.reset()
        self.smoother.reset()
        self.state = None
        self._started = False

    # ---------------------------------------------------------------- estimates -> what is used
    def _kinematics(self, est: AgentEstimates | None) -> tuple[np.ndarray, np.ndarray]:
        if self.kinematics == "estimated" and est is not None and est.valid.get("rho", False) and est.valid.get("heading", False):
            return np.asarray(est.rho, float), np.asarray(est.heading, float)
        return self.rho_prior, self.heading_prior

    def _payload(self, est: AgentEstimates | None) -> tuple[float, np.ndarray, np.ndarray]:
        mass, com, shares = self.prior.mass, self._prior_com, self._uniform_shares
        if est is not None:
            if est.valid.get("mass", False) and math.isfinite(est.mass):
                mass = float(_clip(est.mass, 0.0, self.mass_limit))
            if est.valid.get("com", False):
                com_est = np.asarray(est.com, float)
                if all(map(math.isfinite, com_est.tolist())):
                    com = com_est
                    norm = math.sqrt(com.dot(com))  # = np.linalg.norm(com)
                    if norm > self.radius:
                        com = com * (self.radius / norm)
            if est.valid.get("shares", False):
                shares_est = np.asarray(est.shares, float).tolist()
                if all(map(math.isfinite, shares_est)):
                    c = np.array([_clip(x, 0.0, 1.0) for x in shares_est])  # = np.clip(shares, 0, 1)
                    total = c.sum()
                    if total > 1e-6:
                        shares = c / total
        return mass, com, shares

    # ---------------------------------------------------------------- the step
    def measure(self, obs: np.ndarray) -> None:
        """Filter this step's measurement (own observation only)."""
        obs = np.asarray(obs, float)
        qm, qdm, tau = obs[self.slices["q"]], obs[self.slices["qdot"]], obs[self.slices["tau_applied"]]
        if not self._started:
            self.state = self.filter.reset(qm, qdm)
            self._started = True
        else:
            self.state = self.filter.update(qm, qdm, tau)
        self._time = float(obs[self.slices["phase"]][2]) * self.duration
        self._qv = self.model.from_paper(self.state.q, self.state.qdot)
        self._gripper = self.model.gripper_pose(self._qv[0])

    def leader_message(self) -> LeaderMessage:
        """The leader's broadcast (call after `measure`)."""
        p, R = self._gripper
        return LeaderMessage(p.copy(), yaw_of(R))

    def prepare(self, est: AgentEstimates | None, leader: LeaderMessage) -> float:
        """Plan this step up to the force demand (call after `measure`); return the body roll
        (rad) this agent's force demand asks for (`thrust` mode; 0 in `wrench` mode) - the
        scalar it sends for the team-consistent roll (module docstring)."""
        q, v = self._qv
        p_e, R_e = self._gripper
        rho, heading = self._kinematics(est)
        centroid = self._centroid_prior if rho is self.rho_prior else geometric_centroid(rho)
        if self.i != 0:
            raw = FrameEstimator.raw(p_e, yaw_of(R_e), rho[0], heading[0], R_e, leader.gripper_position,
                                     leader.gripper_yaw)
            self.frame.update(raw)
        frame = self.frame.frame
        ref, alpha = self.planner.at(self._time)
        traj = frame.to_odometry(self.smoother(plan_gripper(ref, alpha, centroid, self.yaws[self.i],
                                                            self._grasp_rotation)))
        pitch = float(self.state.q[4])
        pitch_rate = float(self.state.qdot[4])
        st = self.ik.solve(traj.position, traj.yaw, traj.velocity, traj.yaw_rate, traj.acceleration,
                           traj.yaw_acceleration, gripper_pitch=traj.pitch)
        # closed chain: the shoulder absorbs the measured body pitch (the gripper's pitch is the payload's)
        nominal = float(self.ik.arm_nominal[1])
        joints = np.array([traj.pitch - np.pi / 2 - pitch - nominal, nominal])
        joint_rates = np.array([-pitch_rate, 0.0])
        target = ControlTarget(st.q[:3], st.qdot[:3], st.qddot[:3], rot_z(traj.yaw),
                               np.array([0.0, 0.0, traj.yaw_rate]), np.array([0.0, 0.0, traj.yaw_acceleration]),
                               joints, joint_rates, np.zeros(2))
        mass, com, shares = self._payload(est)
        payload = self._payload_model(mass, com, shares, rho, centroid, R_e)
        terms = self.ctl.model_terms(q, v, payload)
        demand = self.cascade.force_demand(terms, q, v, target) if self.mode == "thrust" else None
        self._prepared = (terms, target, traj.yaw, demand)
        return ThrustCascade.roll_of(demand[0], traj.yaw) if demand is not None else 0.0

    def finish(self, roll: float | None = None) -> tuple[np.ndarray, StepDiagnostics]:
        """This agent's normalised action for the env and the step's diagnostics (after
        `prepare`). roll (rad): the team-consistent body roll (`thrust` mode), or None for the
        roll of its own force demand."""
        terms, target, yaw, demand = self._prepared
        q, v = self._qv
        veh = self.vehicle
        if self.mode == "wrench":
            tau = self.ctl.generalized_force(terms, q, v, target)
            tau[5] = np.clip(tau[5], -self.ctl.gains.yaw_torque_limit, self.ctl.gains.yaw_torque_limit)
            f_odom = terms.R @ tau[:3]
            a = np.concatenate([f_odom / veh.wrench_max_force, tau[3:6] / veh.wrench_max_torque,
                                tau[6:8] / veh.max_joint_torque])
            sat = bool(np.any(np.abs(a) > 1.0))
            diag = StepDiagnostics(sat, float(np.arccos(np.clip(terms.R[2, 2], -1, 1))), tau)
        else:
            out = self.cascade.command(terms, q, v, target, yaw, roll, demand)
            # element-wise in Python floats (the same operations as numpy's on the arrays)
            max_thrust, max_joint = veh.max_thrust, veh.max_joint_torque
            joint_torques = out.joint_torques.tolist()
            a = [2.0 * f / max_thrust - 1.0 for f in out.rotors.tolist()] + [t / max_joint for t in joint_torques]
            sat = out.saturated or any(abs(t) >= max_joint for t in joint_torques)
            diag = StepDiagnostics(sat, float(np.arccos(_clip(out.desired_rotation[2, 2], -1, 1))), out.tau_desired)
            return np.array([_clip(x, -1.0, 1.0) for x in a], dtype=np.float32), diag
        return np.clip(a, -1.0, 1.0).astype(np.float32), diag

    def act(self, est: AgentEstimates | None, leader: LeaderMessage,
            roll: float | None = None) -> tuple[np.ndarray, StepDiagnostics]:
        """`prepare` then `finish(roll)`: one agent on its own (no team-consistent roll unless
        `roll` is given)."""
        self.prepare(est, leader)
        return self.finish(roll)

    def _payload_model(self, mass, com, shares, rho, centroid, R_e) -> PayloadModel:
        """r_k (odometry axes) from this agent's gripper attitude, r_g, rho and the COM estimate."""
        R_o = R_e @ self._payload_from_gripper  # odometry <- payload, from this gripper (rigid grasp)
        com_odom = R_o @ np.array([com[0], com[1], 0.0])
        r_i = -(R_e @ centroid) - com_odom  # COM -> own gripper
        r = r_i + (R_e @ np.asarray(rho).T).T
        return PayloadModel.point_masses(mass, r, shares, self.i)


class BaselinePolicy:
    """The decentralised baseline policy (module docstring): `reset(seed)`, `act(observations)`.

    Args: env (a CoopAerialParallelEnv; static facts only), variant (a `VARIANTS` name), gains
    (`SlidingModeGains`), filter_params (`FilterParams`), nominal_mass (kg), kinematics
    ("layout", the default: rho and heading of the known grasp layout; "estimated": the pipeline's
    rho and heading once it marks them valid, the paper's planner as written - see the module
    docstring for why it is not the default), smoothing
    (rad/s, `planner.ReferenceSmoother`; None disables it), consistent_roll (`thrust` mode: the
    team-consistent body roll, default True; False: each agent its own roll).

    `stats` after each `act`: saturated (N,) bool and tilt (N,) rad of the step.
    """

    def __init__(self, env, variant: str = "paper", gains: SlidingModeGains | None = None,
                 filter_params: FilterParams | None = None, nominal_mass: float = NOMINAL_MASS,
                 kinematics: str | None = None, smoothing: float | None = 2.0, consistent_roll: bool = True):
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {sorted(VARIANTS)}, currently {variant!r}")
        if not nominal_mass >= 0:
            raise ValueError(f"nominal_mass must be >= 0 kg, currently {nominal_mass!r}")
        if kinematics is None:
            kinematics = "layout"
        if kinematics not in KINEMATICS:
            raise ValueError(f"kinematics must be one of {KINEMATICS}, currently {kinematics!r}")
        self.variant, self.kinematics = variant, kinematics
        self.agent_names = list(env.possible_agents)
        prior = PayloadPrior(mass=float(nominal_mass))
        planner = PayloadPlanner(env.scenario)
        self.agents = [AgentController(env, i, gains, filter_params, prior, planner, kinematics, smoothing)
                       for i in range(len(self.agent_names))]
        make_cfg = VARIANTS[variant]
        self.pipeline = EstimationPipeline(env, make_cfg()) if make_cfg is not None else None
        self.estimates = None
        self.stats: dict = {}
        self._fresh = True
        use_roll = consistent_roll and env.action_mode == "thrust"
        self.roll_projection = roll_projection(grasp_yaws(env.scenario)) if use_roll else None

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (the policy is deterministic; `seed` is accepted for the API)."""
        for a in self.agents:
            a.reset()
        self.estimates = None
        self._fresh = True

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Actions {agent: (6,) or (8,) float32 in [-1, 1]} for one ParallelEnv step
        (`estimate`, then `control`)."""
        self.estimate(observations)
        return self.control(observations)

    def adopt_pipeline(self, pipeline: EstimationPipeline) -> bool:
        """Use `pipeline` as this policy's own estimator if its main configuration is this
        policy's (its extra methods then ride along, computed once - the evaluation's side-by-side
        pipeline); True if adopted. Call `estimate` after each env step, `control` to act."""
        if self.pipeline is None or dataclasses.replace(pipeline.config, extra=()) != \
                dataclasses.replace(self.pipeline.config, extra=()):
            return False
        self.pipeline = pipeline
        return True

    def estimate(self, observations: Mapping[str, np.ndarray]) -> None:
        """The estimation half of `act`: every agent's pipeline update (sets `estimates`)."""
        if self.pipeline is not None:
            obs = {name: observations[name] for name in self.agent_names}
            if self._fresh:
                self.pipeline.reset(obs)
                self.estimates = None
            else:
                self.estimates = self.pipeline.update(obs)
        self._fresh = False

    def control(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The control half of `act` (after `estimate`): filter, plan, consistent roll, controller."""
        for a, name in zip(self.agents, self.agent_names):
            a.measure(observations[name])
        leader = self.agents[0].leader_message()
        est = self.estimates.agents if self.estimates is not None else [None] * len(self.agents)
        rolls = np.array([a.prepare(e, leader) for a, e in zip(self.agents, est)])
        team_rolls = self.roll_projection @ rolls if self.roll_projection is not None else [None] * len(rolls)
        actions, sat, tilt = {}, [], []
        for a, name, roll in zip(self.agents, self.agent_names, team_rolls):
            act, diag = a.finish(roll)
            actions[name] = act
            sat.append(diag.saturated)
            tilt.append(diag.tilt)
        self.stats = {"saturated": np.array(sat), "tilt": np.array(tilt)}
        return actions


def make_policy(name: str, env, **kwargs) -> BaselinePolicy:
    """The baseline policy `name` (a `VARIANTS` key) for `env`."""
    return BaselinePolicy(env, variant=name, **kwargs)
