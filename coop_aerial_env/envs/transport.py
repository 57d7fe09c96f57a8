"""Cooperative transport of an unknown payload: the PettingZoo ParallelEnv (version 0).

## Description
N aerial manipulators (quadrotor + 2-DOF pitch arm, `sim/assets/aerial_manipulator.urdf`) rigidly
grasp one payload of unknown mass and centre of mass and carry it along the mission of the paper's
Section 5.1 (a 5 s persistent-excitation swing, then eq. 39). PyBullet simulates the closed chain;
each agent sees only its own noisy state in its own odometry frame plus what the others
communicate. Agents are `drone_0` (the leader, whose odometry frame is the world frame) to
`drone_{N-1}`; agent i grasps the scenario's grasp point i.

| | |
|---|---|
| Agents | N = number of grasp points (2 for `two_bar`, 3 for `three_triangle`, 2-8 from a file) |
| Action shape | (6,) `thrust` mode, (8,) `wrench` mode, values in [-1, 1] |
| Observation shape | (24 + 8 (N - 1) + 15,) |
| Import | `coop_aerial_env.parallel_env(scenario="two_bar", ...)` |

## Action Space (per agent, normalised to [-1, 1]; out-of-range values are clipped, non-finite ones raise)
`thrust` (the real, underactuated vehicle):

| index | action | scaling | unit |
|---|---|---|---|
| 0-3 | rotor k thrust (front-left, front-right, rear-right, rear-left) | (a + 1) / 2 * max_thrust (10 N) | N |
| 4-5 | arm joint 1, 2 torque | a * max_torque (3 N m) | N m |

`wrench` (the paper's fully actuated idealisation of eq. 1, for ablations):

| index | action | scaling | unit |
|---|---|---|---|
| 0-2 | force on the base COM, in the agent's odometry axes | a * 40 N | N |
| 3-5 | torque about the base axes | a * 2 N m | N m |
| 6-7 | arm joint 1, 2 torque | a * 3 N m | N m |

## Observation Space (per agent; `info["obs_slices"]` maps the names to slices)

| slice | name | content | frame / unit |
|---|---|---|---|
| 0-7 | `q` | [x, y, z, phi, theta, psi, eta1, eta2], noisy | own odometry frame; m, rad |
| 8-15 | `qdot` | d/dt of q, noisy | own odometry axes; m/s, rad/s |
| 16-23 | `tau_applied` | generalized input applied last step: base force (3), base torque (3), joint torques (2) | base axes (Pinocchio's coordinates); N, N m |
| 24-24+8(N-1) | `others` | for each other agent j in index order: its gripper linear (3) and angular (3) velocity in its own gripper frame, from its own noisy measurements, then its gripper roll, pitch (2) | gripper frame j; m/s, rad/s, rad |
| next 12 | `payload_desired` | desired payload position (3), roll-pitch-yaw (3), linear velocity (3), angular velocity (3) | leader's (= world) frame; m, rad, m/s, rad/s |
| last 3 | `phase` | one-hot [PE, transport], time / duration | - |

The payload's known configuration - its grasp-point layout (the paper's assumption 3), never its
mass or COM - is the attribute `grasp_points` ((N, 3), payload frame, m).

## Rewards (shared team terms plus each agent's own control cost; each term in `info["reward_terms"]`, with its sign)
    reward = healthy_reward - w_pos * |p_o - p_d| - w_att * angle(R_d^T R_o) - w_ctrl * mean(a_i^2)
             - crash_penalty * [crashed]
with healthy_reward = 1, w_pos = 1 per m, w_att = 0.5 per rad, w_ctrl = 0.01, crash_penalty = 10,
p_o/R_o the payload frame's true pose, p_d/R_d the mission's desired pose at the step's end.

## Starting State
The payload at the mission's start, level, yaw 0; every vehicle level, at rest, arm at the nominal
configuration (eta1, eta2) = (-90, 0) deg (straight out along the base's x axis), its gripper on its
grasp point, facing it from 0.2 m outside the payload. Followers' odometry offsets are drawn from
`frame_ranges` (`frames="local"`, default) or zero (`frames="shared"`).

## Episode End
Termination (all agents) on a crash: `"non_finite"` state, `"floor"` (a base below 0.1 m or the
payload below 0.05 m), `"tilt"` (a base tilted more than 60 deg), `"grasp_broken"` (a gripper more
than 5 cm from its grasp point); `infos[agent]["crash"]` names it. Truncation at `duration` s.

## Arguments
| parameter | type | default | description |
|---|---|---|---|
| scenario | str, Path or Scenario | `"two_bar"` | built-in name or a TOML file (`sim/scenario.py`) |
| action_mode | str | `"thrust"` | `"thrust"` or `"wrench"` |
| noise | str or float | `"paper"` | `"none"`, `"paper"` or a scale of the paper's stds |
| frames | str | `"local"` | `"local"` odometry frames or `"shared"` (all = world) |
| frame_ranges | FrameRanges | 1 m xy, 0.2 m z, pi yaw | ranges of the followers' frame offsets |
| render_mode | str or None | None | `"rgb_array"` (TinyRenderer) or `"human"` (PyBullet GUI) |
| physics_hz | float | 240 | physics rate; the grasp error stays under 0.25 mm on both missions (README) |
| control_hz | float | 120 | step rate; a divisor of physics_hz. At 48 Hz the arm's PD loop hits its discrete-time limit |
| render_size | (int, int) | (640, 480) | rgb_array frame width, height |
| grasp | str | "constraint" | how the rigid grasps are simulated: "constraint" (one PyBullet fixed constraint per grasp, 200 solver iterations; SPEC's model) or "tree" (the team as one multibody tree rooted at the payload: exactly rigid, 3-7x cheaper physics; `sim/tree_world.py`) |

    env = coop_aerial_env.parallel_env(scenario="three_triangle", noise="none", frames="shared")

## Version History
- v0: initial release.
"""

from __future__ import annotations

import functools
import math
import types

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.sim.mission import PHASE_PE, Mission
from coop_aerial_env.sim.noise import FrameRanges, NoiseModel, OdometryFrames
from coop_aerial_env.sim.rotations import matrix_to_euler
from coop_aerial_env.sim.scenario import Scenario, load_scenario
from coop_aerial_env.sim.truth import GroundTruth, ground_truth, paper_state
from coop_aerial_env.sim.world import Actuation, make_world

ACTION_MODES = ("thrust", "wrench")
FLOOR_BASE, FLOOR_PAYLOAD = 0.1, 0.05   # m
TILT_LIMIT = np.radians(60.0)           # rad
_COS_TILT_LIMIT = float(np.cos(TILT_LIMIT))
GRASP_BROKEN = 0.05                     # m


def slice_layout(sizes) -> dict[str, slice]:
    """Consecutive named slices of a flat vector from (name, size) pairs."""
    out, k = {}, 0
    for name, size in sizes:
        out[name] = slice(k, k + size)
        k += size
    return out


class RewardWeights:
    """Weights of the reward terms (see the module docstring)."""

    healthy_reward = 1.0
    position = 1.0      # per m
    attitude = 0.5      # per rad
    control = 0.01
    crash_penalty = 10.0


class CoopAerialParallelEnv(ParallelEnv):
    metadata = {"name": "coop_aerial_transport_v0", "render_modes": ["rgb_array", "human"],
                "render_fps": 30, "is_parallelizable": True}

    def __init__(self, scenario="two_bar", action_mode: str = "thrust", noise="paper", render_mode=None,
                 frames: str = "local", frame_ranges: FrameRanges | None = None, physics_hz: float = 240.0,
                 control_hz: float = 120.0, render_size: tuple[int, int] = (640, 480), grasp: str = "constraint"):
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, currently {action_mode!r}")
        if frames not in ("local", "shared"):
            raise ValueError(f"frames must be 'local' or 'shared', currently {frames!r}")
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(f"render_mode must be None, 'rgb_array' or 'human', currently {render_mode!r}")
        self.scenario: Scenario = load_scenario(scenario)
        self.action_mode, self.frames, self.render_mode = action_mode, frames, render_mode
        self.noise = NoiseModel.from_option(noise)
        self.frame_ranges = frame_ranges or FrameRanges()
        self.render_size = tuple(int(v) for v in render_size)
        self.grasp = grasp
        self.world = make_world(self.scenario, grasp, physics_hz=physics_hz, control_hz=control_hz,
                                gui=(render_mode == "human"))
        self.vehicle = self.world.vehicle
        self.model = RobotModel(self.vehicle.urdf_path)
        self.mission = Mission(self.scenario)
        self.n = self.scenario.n_agents
        self.possible_agents = [f"drone_{i}" for i in range(self.n)]
        self.agents: list[str] = []
        self.dt = self.world.dt
        self.max_steps = int(round(self.scenario.mission.duration / self.dt))
        self.grasp_points = self.scenario.payload.grasp_points.copy()
        self.obs_slices = self._obs_slices()
        self._slices = types.SimpleNamespace(**self.obs_slices)  # attribute access in the hot path
        self._obs_dim = self.obs_slices["phase"].stop
        self._act_dim = 6 if action_mode == "thrust" else 8
        self._rng = np.random.default_rng()
        self.offsets = OdometryFrames.shared(self.n)
        self._tau_applied = np.zeros((self.n, 8))
        self._last_obs = None
        self._steps = 0
        self._reference_cache: dict[float, tuple] = {}
        self._allocation_t = self.vehicle.allocation.T  # a transposed view, as `allocation.T` gives

    # ------------------------------------------------------------ spaces
    def _obs_slices(self) -> dict[str, slice]:
        return slice_layout([("q", 8), ("qdot", 8), ("tau_applied", 8), ("others", 8 * (self.n - 1)),
                             ("payload_desired", 12), ("phase", 3)])

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, (self._obs_dim,), dtype=np.float64)

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (self._act_dim,), dtype=np.float32)

    @property
    def state_space(self) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, (16 * self.n + 13,), dtype=np.float64)

    # ------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.world.reset()
        self.offsets = (OdometryFrames.sample(self._rng, self.n, self.frame_ranges) if self.frames == "local"
                        else OdometryFrames.shared(self.n))
        self._tau_applied = np.zeros((self.n, 8))
        self.agents = list(self.possible_agents)
        self._steps = 0
        team, payload = self.world.team_state(), self.world.payload_state()
        paper = paper_state(team)
        obs = self._observe(team, paper)
        truth = ground_truth(self.world, team, payload, self.offsets, paper=paper)
        infos = {a: self._info(i, truth, team) for i, a in enumerate(self.agents)}
        return obs, infos

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        a = self._actions(actions)
        reading = self.world.step_and_read(self._actuation(a))
        self._steps += 1
        team, payload = reading.team, reading.payload
        crash = self._crash(team, payload, reading.finite)
        if crash == "non_finite":
            obs = {ag: np.zeros(self._obs_dim) for ag in self.agents}
            truth = None
        else:
            paper = paper_state(team)
            obs = self._observe(team, paper)
            truth = ground_truth(self.world, team, payload, self.offsets, paper=paper)
        terms = self._reward_terms(a, payload, crash)
        control = terms["control"].tolist()
        shared = terms["healthy"] + terms["position"] + terms["attitude"]
        rewards = {ag: float(shared + control[i] + terms["crash"]) for i, ag in enumerate(self.agents)}
        terminated = crash is not None
        truncated = (not terminated) and self._steps >= self.max_steps
        infos = {}
        for i, ag in enumerate(self.agents):
            info = self._info(i, truth, team if truth is not None else None)
            info["reward_terms"] = {"healthy": terms["healthy"], "position": terms["position"],
                                    "attitude": terms["attitude"], "control": control[i],
                                    "crash": terms["crash"]}
            if crash is not None:
                info["crash"] = crash
            infos[ag] = info
        terminations = dict.fromkeys(self.agents, terminated)
        truncations = dict.fromkeys(self.agents, truncated)
        if terminated or truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global noise-free state: every agent's true paper-form q (8) and qdot (8), world frame, then
        the payload's position (3), roll-pitch-yaw (3), linear (3) and angular (3) velocity, world,
        and time / duration."""
        team, payload = self.world.team_state(), self.world.payload_state()
        q, qd = paper_state(team)
        return np.concatenate([np.column_stack([q, qd]).ravel(), payload.position, matrix_to_euler(payload.rotation),
                               payload.linear_velocity, payload.angular_velocity,
                               [self.world.time / self.scenario.mission.duration]])

    def render(self):
        if self.render_mode == "rgb_array":
            from coop_aerial_env.envs.rendering import render_rgb

            return render_rgb(self.world, *self.render_size)
        return None

    def close(self):
        self.world.close()

    # ------------------------------------------------------------ internals
    def _actions(self, actions: dict) -> np.ndarray:
        """(N, act_dim) actions in agent order, clipped to [-1, 1]; a ValueError names a missing,
        misshaped or non-finite action."""
        try:
            a = np.array([actions[ag] for ag in self.possible_agents], dtype=float).reshape(self.n, -1)
            ok = a.shape[1] == self._act_dim and bool(np.logical_and.reduce(np.isfinite(a), axis=None))
        except (KeyError, ValueError, TypeError):
            ok = False
        if not ok:  # the slow path only to name the bad action
            for agent in self.possible_agents:
                if agent not in actions:
                    raise ValueError(f"no action for agent {agent!r}")
                act = np.asarray(actions[agent], dtype=float).reshape(-1)
                if act.shape != (self._act_dim,):
                    raise ValueError(f"action of {agent!r} must be shape ({self._act_dim},), currently {act.shape}")
                if not np.all(np.isfinite(act)):
                    raise ValueError(f"action of {agent!r} is not finite: {act.tolist()}")
            raise ValueError(f"actions must be shape ({self._act_dim},) per agent, currently {actions!r}")
        return np.minimum(np.maximum(a, -1.0, out=a), 1.0, out=a)  # = np.clip(a, -1, 1) for finite a

    def _reference(self) -> tuple:
        """The mission at the world's time, as (desired (12,) observation block, phase (3,) block,
        position (3,), rotation (3, 3), then the desired and phase blocks as one list of 15 Python
        floats, and whether the rotation is exactly the identity), read-only (the list: never
        modified); memoised by time (an episode's times repeat
        exactly from episode to episode)."""
        t = self.world.time
        hit = self._reference_cache.get(t)
        if hit is not None:
            return hit
        ref = self.mission.at(t)
        desired = np.concatenate([ref.position, matrix_to_euler(ref.rotation), ref.linear_velocity,
                                  ref.angular_velocity])
        phase = np.array([ref.phase == PHASE_PE, ref.phase != PHASE_PE, t / self.scenario.mission.duration],
                         dtype=float)
        out = (desired, phase, np.array(ref.position, dtype=float), np.array(ref.rotation, dtype=float))
        for arr in out:
            arr.setflags(write=False)
        out = out + (desired.tolist() + phase.tolist(), bool((ref.rotation == np.eye(3)).all()))
        if len(self._reference_cache) > 4 * self.max_steps + 16:  # times off the control grid
            self._reference_cache.clear()
        self._reference_cache[t] = out
        return out

    def _actuation(self, a: np.ndarray) -> Actuation:
        veh = self.vehicle
        if self.action_mode == "thrust":
            # Python floats for the element-wise scaling (the same operations as on the arrays),
            # numpy's matmul for the allocation (its BLAS kernel rounds differently from floats)
            rows = a.tolist()
            thrust, torque = veh.max_thrust, veh.max_joint_torque
            rotors = np.array([[(r[0] + 1.0) * 0.5 * thrust, (r[1] + 1.0) * 0.5 * thrust,
                                (r[2] + 1.0) * 0.5 * thrust, (r[3] + 1.0) * 0.5 * thrust] for r in rows])
            w = (rotors @ self._allocation_t).tolist()  # [Fz, Mx, My, Mz] body
            # [force (3), torque (3), joints (2)], base axes
            tau = np.array([[0.0, 0.0, wi[0], wi[1], wi[2], wi[3], r[4] * torque, r[5] * torque]
                            for wi, r in zip(w, rows)])
            self._tau_applied = tau
            return Actuation(tau[:, 0:3], tau[:, 3:6], tau[:, 6:8])
        f_odom = a[:, :3] * veh.wrench_max_force
        f_world = (self.offsets.rotations() @ f_odom[:, :, None])[:, :, 0]
        torque = a[:, 3:6] * veh.wrench_max_torque
        joints = a[:, 6:8] * veh.max_joint_torque
        f_body = np.einsum("nji,nj->ni", self.world.base_rotations(), f_world)  # base axes, before the step
        self._tau_applied = np.concatenate((f_body, torque, joints), axis=1)  # = np.column_stack of 2-d blocks
        return Actuation(f_world, torque, joints, force_in_world=True)

    def _observe(self, team, paper: tuple[np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
        """Every agent's observation from the true state `team` and its paper form `paper` = (q, qdot)
        (world frame; not modified)."""
        q_world, qd_world = paper
        n, offsets = self.n, self.offsets
        # to each agent's odometry frame: the rotations by numpy's matmul (BLAS rounds differently
        # from plain floats), the rest in Python floats (the same operations as on the arrays)
        rt = offsets.rotations().transpose(0, 2, 1)  # odometry <- world
        pos = (rt @ (q_world[:, :3] - offsets.translation)[:, :, None]).tolist()
        vel = (rt @ qd_world[:, :3, None]).tolist()
        nq, nqd = self.noise.sample(self._rng, n)
        pi, two_pi = math.pi, 2.0 * math.pi  # rotations.wrap_angle: -((-a + pi) % (2 pi) - pi)
        q_rows, qd_rows = [], []  # the measurements: true state (odometry frame) + noise
        for p, v, qw, qdw, yaw, a, b in zip(pos, vel, q_world.tolist(), qd_world.tolist(), offsets.yaw.tolist(),
                                            nq.tolist(), nqd.tolist()):
            psi = -((-(qw[5] - yaw) + pi) % two_pi - pi) + a[5]
            q_rows.append([p[0][0] + a[0], p[1][0] + a[1], p[2][0] + a[2], qw[3] + a[3], qw[4] + a[4],
                           -((-psi + pi) % two_pi - pi), qw[6] + a[6], qw[7] + a[7]])
            qd_rows.append([v[0][0] + b[0], v[1][0] + b[1], v[2][0] + b[2], qdw[3] + b[3], qdw[4] + b[4],
                            qdw[5] + b[5], qdw[6] + b[6], qdw[7] + b[7]])
        # what each agent communicates: its gripper twist (gripper axes) and tilt, from its measurements
        model = self.model
        grip = model._gripper_twist_tilt_rows(*model._from_paper_rows(q_rows, np.array(qd_rows)))
        # = rotations.roll_pitch_batch of the gripper rotations (np.clip as min/max of floats)
        roll = np.arctan2([g[2][1] for g in grip], [g[2][2] for g in grip]).tolist()
        pitch = np.negative(np.arcsin([min(max(g[2][0], -1.0), 1.0) for g in grip])).tolist()
        comm = [lin + ang + [r, t] for (lin, ang, _), r, t in zip(grip, roll, pitch)]
        tail = self._reference()[4]  # payload_desired, then phase
        rows = []  # q, qdot, tau_applied, others, payload_desired, phase (`_obs_slices`)
        for i, tau in enumerate(self._tau_applied.tolist()):
            row = q_rows[i] + qd_rows[i] + tau
            for j in range(n):
                if j != i:
                    row += comm[j]
            rows.append(row + tail)
        full = np.array(rows, dtype=float)
        obs = dict(zip(self.possible_agents, full))
        self._last_obs = obs
        return obs

    def _crash(self, team, payload, finite: bool | None = None) -> str | None:
        """The crash's name, or None. `finite`: whether team and payload are finite, if known."""
        if not (finite if finite is not None else (team.is_finite() and payload.is_finite())):
            return "non_finite"
        # Python floats for the comparisons (the state is finite here): cheaper than numpy's any()
        if min(team.position[:, 2].tolist()) < FLOOR_BASE or payload.position[2] < FLOOR_PAYLOAD:
            return "floor"
        if min(team.rotation[:, 2, 2].tolist()) < _COS_TILT_LIMIT:
            return "tilt"
        d = team.gripper_position - (payload.position + self.grasp_points @ payload.rotation.T)
        if math.sqrt(max((d * d).sum(axis=1).tolist())) > GRASP_BROKEN:  # = any(np.linalg.norm(d, axis=1) > ...)
            return "grasp_broken"
        return None

    def _reward_terms(self, a: np.ndarray, payload, crash) -> dict:
        w = RewardWeights
        if crash == "non_finite":
            pos_err, att_err = 0.0, 0.0
        else:
            _, _, ref_position, ref_rotation, _, level = self._reference()
            d = payload.position - ref_position
            pos_err = math.sqrt(float(d @ d))  # = np.linalg.norm (its 1-d float path is sqrt(dot))
            # R_d = I (the transport phase): the diagonal of I^T R_o is R_o's own, exactly (every
            # other product is a zero, and adding zeros to a sum does not round; the trace below
            # then does not depend on a zero's sign either)
            m = payload.rotation.tolist() if level else (ref_rotation.T @ payload.rotation).tolist()
            c = (m[0][0] + m[1][1] + m[2][2] - 1.0) / 2.0  # = np.trace (summed in the same order)
            att_err = float(np.arccos(min(max(c, -1.0), 1.0)))  # = np.clip(c, -1, 1)
        return {"healthy": w.healthy_reward, "position": -w.position * pos_err, "attitude": -w.attitude * att_err,
                "control": -w.control * ((a * a).sum(axis=1) / a.shape[1]),  # = np.mean(a * a, axis=1)
                "crash": -w.crash_penalty if crash is not None else 0.0}

    def _info(self, i: int, truth: GroundTruth | None, team) -> dict:
        info = {"obs_slices": dict(self.obs_slices), "time": self.world.time,
                "frame_offset": {"translation": self.offsets.translation[i].copy(), "yaw": float(self.offsets.yaw[i])}}
        if truth is not None:
            info["ground_truth"] = truth
            info["state_true"] = {"q": truth.q[i], "qdot": truth.qdot[i]}
        return info
