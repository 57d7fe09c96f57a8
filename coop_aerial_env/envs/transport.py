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
Termination (all agents) on a crash: `"non_finite"` state (or diverged: the payload beyond 1e6 m or
1e6 m/s), `"floor"` (a base below 0.1 m or the
payload below 0.05 m), `"tilt"` (a base tilted more than 60 deg), `"grasp_broken"` (a gripper more
than 5 cm from its grasp point); `infos[agent]["crash"]` names it. Truncation at `duration` s.

## Arguments
(`coop_aerial_env/envs/arguments.py`, also in `help(coop_aerial_env.parallel_env)`)

<<ARGUMENTS>>

    env = coop_aerial_env.parallel_env(scenario="three_triangle", noise="none", frames="shared")

## Lifecycle and copies
`close()` disconnects the simulation; every later call but `close()` raises `ClosedEnvError`, and an
env garbage-collected without `close()` frees its PyBullet client. `pickle`, `cloudpickle` and
`copy.deepcopy` give an independent env in its own client, rebuilt from the constructor's arguments
and replayed to the original's state (`coop_aerial_env/envs/lifecycle.py`). `render_mode="human"`
without a reachable X display raises a RuntimeError saying so.

## Version History
- v0: initial release.
"""

from __future__ import annotations

import math
import numbers
import types

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.envs.arguments import ARGUMENTS_TABLE
from coop_aerial_env.envs.lifecycle import AgentSpaces, ReplayableEnv
from coop_aerial_env.sim.mission import PHASE_PE, Mission
from coop_aerial_env.sim.noise import FrameRanges, NoiseModel, OdometryFrames
from coop_aerial_env.sim.rotations import matrix_to_euler
from coop_aerial_env.sim.scenario import Scenario, load_scenario
from coop_aerial_env.sim.truth import GroundTruth, ground_truth, paper_state
from coop_aerial_env.sim.world import Actuation, make_world

__doc__ = __doc__.replace("<<ARGUMENTS>>", ARGUMENTS_TABLE)

ACTION_MODES = ("thrust", "wrench")
INFO_MODES = ("full", "minimal")
OBS_DTYPES = ("float64", "float32")
MAX_RENDER_SIDE = 4096  # px; TinyRenderer aborts the interpreter on sizes far beyond it
CRASH_CODES = {None: 0, "non_finite": 1, "floor": 2, "tilt": 3, "grasp_broken": 4}  # infos="minimal"
REWARD_TERMS = ("healthy", "position", "attitude", "control", "crash")
FLOOR_BASE, FLOOR_PAYLOAD = 0.1, 0.05   # m
TILT_LIMIT = np.radians(60.0)           # rad
_COS_TILT_LIMIT = float(np.cos(TILT_LIMIT))
GRASP_BROKEN = 0.05                     # m
DIVERGED = 1.0e6                        # m, m/s: a payload farther or faster has left the physics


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


class CoopAerialParallelEnv(ReplayableEnv, AgentSpaces, ParallelEnv):
    metadata = {"name": "coop_aerial_transport_v0", "render_modes": ["rgb_array", "human"],
                "render_fps": 30, "is_parallelizable": True}

    def __init__(self, scenario="two_bar", action_mode: str = "thrust", noise="paper", render_mode=None,
                 frames: str = "local", frame_ranges: FrameRanges | None = None, physics_hz: float = 240.0,
                 control_hz: float = 120.0, render_size: tuple[int, int] = (640, 480), grasp: str = "constraint",
                 infos: str = "full", obs_dtype: str = "float64", max_cycles: int | None = None):
        self._remember_init(dict(scenario=scenario, action_mode=action_mode, noise=noise, render_mode=render_mode,
                                 frames=frames, frame_ranges=frame_ranges, physics_hz=physics_hz,
                                 control_hz=control_hz, render_size=render_size, grasp=grasp, infos=infos,
                                 obs_dtype=obs_dtype, max_cycles=max_cycles))
        if action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of {ACTION_MODES}, currently {action_mode!r}")
        if frames not in ("local", "shared"):
            raise ValueError(f"frames must be 'local' or 'shared', currently {frames!r}")
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(f"render_mode must be None, 'rgb_array' or 'human', currently {render_mode!r}")
        if infos not in INFO_MODES:
            raise ValueError(f"infos must be one of {INFO_MODES}, currently {infos!r}")
        if obs_dtype not in OBS_DTYPES:
            raise ValueError(f"obs_dtype must be one of {OBS_DTYPES}, currently {obs_dtype!r}")
        self.render_size = _render_size(render_size)
        self.scenario: Scenario = load_scenario(scenario)
        self.action_mode, self.frames, self.render_mode = action_mode, frames, render_mode
        self.noise = NoiseModel.from_option(noise)
        if frame_ranges is not None and not isinstance(frame_ranges, FrameRanges):
            raise TypeError(f"frame_ranges must be a FrameRanges, currently {frame_ranges!r}")
        self.frame_ranges = frame_ranges or FrameRanges()
        self.grasp = grasp
        self.infos_mode, self.obs_dtype = infos, np.dtype(obs_dtype)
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
        if max_cycles is not None:
            if isinstance(max_cycles, bool) or not isinstance(max_cycles, numbers.Integral) or max_cycles < 1:
                raise ValueError(f"max_cycles must be None or an integer >= 1, currently {max_cycles!r}")
            self.max_steps = min(self.max_steps, int(max_cycles))
        self.max_cycles = max_cycles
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
        self._build_spaces(self._obs_dim, self._act_dim, self.obs_dtype)

    # ------------------------------------------------------------ spaces
    def _obs_slices(self) -> dict[str, slice]:
        return slice_layout([("q", 8), ("qdot", 8), ("tau_applied", 8), ("others", 8 * (self.n - 1)),
                             ("payload_desired", 12), ("phase", 3)])

    @property
    def state_space(self) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, (16 * self.n + 13,), dtype=np.float64)

    # ------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        self._check_open("reset")
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
                raise TypeError(f"seed must be an int or None, currently {seed!r}")
            self._rng = np.random.default_rng(seed)
        self._remember_reset(options)
        return self._replay_reset(options)

    def _replay_reset(self, options):
        """reset() from the current generator (`lifecycle.py`)."""
        self.world.reset()
        self.offsets = (OdometryFrames.sample(self._rng, self.n, self.frame_ranges) if self.frames == "local"
                        else OdometryFrames.shared(self.n))
        self._tau_applied = np.zeros((self.n, 8))
        self.agents = list(self.possible_agents)
        self._steps = 0
        team, payload = self.world.team_state(), self.world.payload_state()
        paper = paper_state(team)
        obs = self._observe(team, paper)
        if self.infos_mode == "minimal":
            return obs, {a: self._minimal_info(None, [0.0] * len(REWARD_TERMS)) for a in self.agents}
        truth = ground_truth(self.world, team, payload, self.offsets, paper=paper)
        infos = {a: self._info(i, truth, team) for i, a in enumerate(self.agents)}
        return obs, infos

    def step(self, actions: dict):
        self._check_open("step")
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        a = self._actions(actions)
        self._remember_step(a)  # a fresh array (`_actions`), never modified afterwards
        return self._replay_step(a)

    def _replay_step(self, a: np.ndarray):
        """step() with the validated, clipped (N, act_dim) actions `a` (`lifecycle.py`)."""
        reading = self.world.step_and_read(self._actuation(a))
        self._steps += 1
        team, payload = reading.team, reading.payload
        crash = self._crash(team, payload, reading.finite)
        minimal = self.infos_mode == "minimal"
        truth = None
        if crash == "non_finite":
            obs = {ag: np.zeros(self._obs_dim, dtype=self.obs_dtype) for ag in self.agents}
            self._last_obs = {ag: np.zeros(self._obs_dim) for ag in self.agents}
        else:
            paper = paper_state(team)
            obs = self._observe(team, paper)
            if not minimal:
                truth = ground_truth(self.world, team, payload, self.offsets, paper=paper)
        terms = self._reward_terms(a, payload, crash)
        control = terms["control"].tolist()
        shared = terms["healthy"] + terms["position"] + terms["attitude"]
        rewards = {ag: float(shared + control[i] + terms["crash"]) for i, ag in enumerate(self.agents)}
        terminated = crash is not None
        truncated = (not terminated) and self._steps >= self.max_steps
        infos = {}
        for i, ag in enumerate(self.agents):
            # in REWARD_TERMS' order
            values = [terms["healthy"], terms["position"], terms["attitude"], control[i], terms["crash"]]
            if minimal:
                infos[ag] = self._minimal_info(crash, values)
                continue
            info = self._info(i, truth, team if truth is not None else None)
            info["reward_terms"] = dict(zip(REWARD_TERMS, values))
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
        self._check_open("state")
        team, payload = self.world.team_state(), self.world.payload_state()
        q, qd = paper_state(team)
        return np.concatenate([np.column_stack([q, qd]).ravel(), payload.position, matrix_to_euler(payload.rotation),
                               payload.linear_velocity, payload.angular_velocity,
                               [self.world.time / self.scenario.mission.duration]])

    def render(self):
        self._check_open("render")
        if self.render_mode == "rgb_array":
            from coop_aerial_env.envs.rendering import render_rgb

            return render_rgb(self.world, *self.render_size)
        return None

    def close(self):
        """Disconnect the simulation (idempotent); every later call but `close()` raises."""
        if not self._closed:
            self._closed = True
            self.agents = []
            self.world.close()

    def core_observations(self) -> dict[str, np.ndarray]:
        """The last reset/step's observations in float64 whatever `obs_dtype` is (the estimators and
        the scripted baseline read these), read-only."""
        return self._last_obs

    # ------------------------------------------------------------ internals
    def _actions(self, actions: dict) -> np.ndarray:
        """(N, act_dim) actions in agent order, clipped to [-1, 1]; a ValueError names a missing,
        misshaped, non-numeric or non-finite action, or an agent the env does not have."""
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict {{agent: action}} over {self.possible_agents}, "
                            f"currently a {type(actions).__name__}: {actions!r}"[:300])
        if len(actions) != self.n:
            unknown = [k for k in actions if k not in self.possible_agents]
            if unknown:
                raise ValueError(f"actions for unknown agents {unknown}; agents are {self.possible_agents}")
        try:
            a = np.array([actions[ag] for ag in self.possible_agents], dtype=float).reshape(self.n, -1)
            ok = a.shape[1] == self._act_dim and bool(np.logical_and.reduce(np.isfinite(a), axis=None))
        except (KeyError, ValueError, TypeError):
            ok = False
        if not ok:  # the slow path only to name the bad action
            for agent in self.possible_agents:
                if agent not in actions:
                    raise ValueError(f"no action for agent {agent!r}")
                try:
                    act = np.asarray(actions[agent], dtype=float).reshape(-1)
                except (TypeError, ValueError):
                    raise ValueError(f"action of {agent!r} must be {self._act_dim} numbers, "
                                     f"currently {actions[agent]!r}"[:300]) from None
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
        self._last_obs = dict(zip(self.possible_agents, full))
        if self.obs_dtype != full.dtype:
            return dict(zip(self.possible_agents, full.astype(self.obs_dtype)))
        return dict(zip(self.possible_agents, full.copy()))

    def _crash(self, team, payload, finite: bool | None = None) -> str | None:
        """The crash's name, or None. `finite`: whether team and payload are finite, if known."""
        if not (finite if finite is not None else (team.is_finite() and payload.is_finite())):
            return "non_finite"
        # finite but diverged (a blown-up simulation passes through huge values before NaN; squares
        # of them overflow the reward): counted as non-finite
        if max(map(abs, payload.position.tolist() + payload.linear_velocity.tolist())) > DIVERGED:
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

    def _minimal_info(self, crash, reward_terms) -> dict:
        """`infos="minimal"`: numeric arrays only, the same keys at reset and every step."""
        return {"time": np.array(self.world.time), "crash_code": np.array(CRASH_CODES[crash], dtype=np.int64),
                "reward_terms": np.array(reward_terms, dtype=float)}

    def _info(self, i: int, truth: GroundTruth | None, team) -> dict:
        info = {"obs_slices": dict(self.obs_slices), "time": self.world.time,
                "frame_offset": {"translation": self.offsets.translation[i].copy(), "yaw": float(self.offsets.yaw[i])}}
        if truth is not None:
            info["ground_truth"] = truth
            info["state_true"] = {"q": truth.q[i], "qdot": truth.qdot[i]}
        return info


def _render_size(size) -> tuple[int, int]:
    """(width, height) in px, each an integer in [1, MAX_RENDER_SIDE]; a ValueError names a bad one."""
    try:
        w, h = size
        ok = all(isinstance(v, numbers.Integral) and not isinstance(v, bool) and 1 <= v <= MAX_RENDER_SIDE
                 for v in (w, h))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"render_size must be (width, height), integers in [1, {MAX_RENDER_SIDE}] px, "
                         f"currently {size!r}")
    return int(w), int(h)
