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

## One core for one team and for K
The step is `envs/core.py`'s `TransportCore`, written over a batch of teams; this env is its K = 1
view (`coop_aerial_env.vector_env` the K-team view), so team k of a vector env seeded s + k flies
as this env seeded s, bit for bit. The team flies in slot 0 of its own PyBullet client
(`sim/client.py`): its positions are reported relative to the slot origin, the world frame here.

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

import numbers

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.envs.arguments import ARGUMENTS_TABLE
from coop_aerial_env.envs.core import (  # noqa: F401 - the task's constants, importable from here
    ACTION_MODES, CRASH_CODES, CRASH_NAMES, DIVERGED, FLOOR_BASE, FLOOR_PAYLOAD, GRASP_BROKEN, REWARD_TERMS,
    TILT_LIMIT, RewardWeights, TransportCore)
from coop_aerial_env.envs.core import state_size
from coop_aerial_env.envs.layout import slice_layout, transport_slices  # noqa: F401
from coop_aerial_env.envs.lifecycle import AgentSpaces, ReplayableEnv
from coop_aerial_env.sim.mission import Mission
from coop_aerial_env.sim.noise import FrameRanges, OdometryFrames
from coop_aerial_env.sim.scenario import Scenario, load_scenario
from coop_aerial_env.sim.world import GRASP_MODELS

__doc__ = __doc__.replace("<<ARGUMENTS>>", ARGUMENTS_TABLE)

INFO_MODES = ("full", "minimal")
OBS_DTYPES = ("float64", "float32")
MAX_RENDER_SIDE = 4096  # px; TinyRenderer aborts the interpreter on sizes far beyond it


def check_env_arguments(action_mode, frames, render_mode, infos, obs_dtype, frame_ranges, grasp, max_cycles) -> None:
    """Raise a ValueError or TypeError naming the first bad argument of the env's constructors."""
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
    if frame_ranges is not None and not isinstance(frame_ranges, FrameRanges):
        raise TypeError(f"frame_ranges must be a FrameRanges, currently {frame_ranges!r}")
    if grasp not in GRASP_MODELS:
        raise ValueError(f"grasp must be one of {GRASP_MODELS}, currently {grasp!r}")
    if max_cycles is not None and (isinstance(max_cycles, bool) or not isinstance(max_cycles, numbers.Integral)
                                   or max_cycles < 1):
        raise ValueError(f"max_cycles must be None or an integer >= 1, currently {max_cycles!r}")


def check_seed(seed) -> None:
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, numbers.Integral)):
        raise TypeError(f"seed must be an int or None, currently {seed!r}")


class CoopAerialParallelEnv(ReplayableEnv, AgentSpaces, ParallelEnv):
    metadata = {"name": "coop_aerial_transport_v0", "render_modes": ["rgb_array", "human"],
                "render_fps": 30, "is_parallelizable": True}

    def __init__(self, scenario="two_bar", action_mode: str = "thrust", noise="paper", render_mode=None,
                 frames: str = "local", frame_ranges: FrameRanges | None = None, physics_hz: float = 240.0,
                 control_hz: float = 120.0, render_size: tuple[int, int] = (640, 480), grasp: str = "tree",
                 infos: str = "full", obs_dtype: str = "float64", max_cycles: int | None = None,
                 disturbances: dict | None = None, faults: list | None = None,
                 start_perturbation: tuple = (0.0, 0.0)):
        self._remember_init(dict(scenario=scenario, action_mode=action_mode, noise=noise, render_mode=render_mode,
                                 frames=frames, frame_ranges=frame_ranges, physics_hz=physics_hz,
                                 control_hz=control_hz, render_size=render_size, grasp=grasp, infos=infos,
                                 obs_dtype=obs_dtype, max_cycles=max_cycles, disturbances=disturbances,
                                 faults=faults, start_perturbation=start_perturbation))
        check_env_arguments(action_mode, frames, render_mode, infos, obs_dtype, frame_ranges, grasp, max_cycles)
        self.render_size = _render_size(render_size)
        self.scenario: Scenario = load_scenario(scenario)
        self.action_mode, self.frames, self.render_mode = action_mode, frames, render_mode
        self.grasp = grasp
        self.infos_mode, self.obs_dtype = infos, np.dtype(obs_dtype)
        self._core = TransportCore([self.scenario], action_mode=action_mode, noise=noise, frames=frames,
                                  frame_ranges=frame_ranges, physics_hz=physics_hz, control_hz=control_hz,
                                  grasp=grasp, max_cycles=max_cycles, teams_per_client=1,
                                  gui=(render_mode == "human"), disturbances=disturbances, faults=faults,
                                  start_perturbation=start_perturbation, visuals=render_mode is not None)
        self._core.batch.record_grasp_wrench(infos == "full")
        self.noise, self.frame_ranges = self._core.noise, self._core.frame_ranges
        self.world = self._core.batch.worlds[0]
        if render_mode is not None:
            self.world.physics.show_floor(self.world.origin)
        if render_mode == "human":  # the GUI's camera on the team's slot
            import pybullet as p

            p.resetDebugVisualizerCamera(1.9, 45.0, -30.0, list(self.world.origin + self.scenario.mission.start),
                                         physicsClientId=self.world.client)
        self.vehicle = self.world.vehicle
        self.mission = Mission(self.scenario)
        self.n = self.scenario.n_agents
        self.possible_agents = [f"drone_{i}" for i in range(self.n)]
        self.agents: list[str] = []
        self.dt = self.world.dt
        self.max_steps = int(self._core.max_steps[0])
        self.max_cycles = max_cycles
        self.grasp_points = self.scenario.payload.grasp_points.copy()
        self.obs_slices = dict(self._core.obs_slices)
        self._obs_dim = self._core.obs_dim
        self._act_dim = self._core.act_dim
        self._last_obs = None
        self._build_spaces(self._obs_dim, self._act_dim, self.obs_dtype)

    @property
    def _rng(self) -> np.random.Generator:
        """The episode's random generator (odometry frames, noise): the core's team 0's."""
        return self._core.rngs[0]

    @_rng.setter
    def _rng(self, rng: np.random.Generator) -> None:
        self._core.rngs[0] = rng

    @property
    def model(self) -> RobotModel:
        """Pinocchio model of one vehicle (built on first use)."""
        if self.__dict__.get("_model") is None:
            self._model = RobotModel(self.vehicle.urdf_path)
        return self._model

    @property
    def offsets(self) -> OdometryFrames:
        """The agents' odometry-frame offsets of this episode."""
        return self._core.offsets(0)

    # ------------------------------------------------------------ spaces
    @property
    def state_space(self) -> spaces.Box:
        return spaces.Box(-np.inf, np.inf, (state_size(self.n),), dtype=np.float64)

    # ------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        self._check_open("reset")
        check_seed(seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._remember_reset(options)
        return self._replay_reset(options)

    def _replay_reset(self, options):
        """reset() from the current generator (`lifecycle.py`)."""
        out = self._core.reset([0])
        self.agents = list(self.possible_agents)
        return self._observations(out), self._infos(out, reset=True)

    def step(self, actions: dict):
        self._check_open("step")
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        a = self._actions(actions)
        self._remember_step(a)  # a fresh array (`_actions`), never modified afterwards
        return self._replay_step(a)

    def _replay_step(self, a: np.ndarray):
        """step() with the validated, clipped (N, act_dim) actions `a` (`lifecycle.py`)."""
        out = self._core.step(a[None])
        obs = self._observations(out)
        rewards = dict(zip(self.agents, out.rewards[0].tolist()))
        terminated, truncated = bool(out.terminated[0]), bool(out.truncated[0])
        infos = self._infos(out, reset=False)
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
        return self._core.global_state()[0]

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
            self._core.close()

    def core_observations(self) -> dict[str, np.ndarray]:
        """The last reset/step's observations in float64 whatever `obs_dtype` is (the estimators and
        the scripted baseline read these), read-only."""
        return self._last_obs

    # ------------------------------------------------------------ internals
    def _observations(self, out) -> dict[str, np.ndarray]:
        full = out.observations[0]
        full.setflags(write=False)
        self._last_obs = dict(zip(self.possible_agents, full))
        return dict(zip(self.possible_agents, full.astype(self.obs_dtype)))

    def _infos(self, out, reset: bool) -> dict:
        code = int(out.crash_code[0])
        time = float(out.time[0])
        terms = out.reward_terms[0]
        if self.infos_mode == "minimal":  # numeric arrays only, the same keys at reset and every step
            return {a: {"time": np.array(time), "crash_code": np.array(code, dtype=np.int64),
                        "reward_terms": terms[i].copy()} for i, a in enumerate(self.possible_agents)}
        offsets = self._core.offsets(0)
        truth = None if code == CRASH_CODES["non_finite"] else self._core.ground_truth(0, offsets)
        active = self._core.active_faults(0)
        infos = {}
        for i, a in enumerate(self.possible_agents):
            info = {"obs_slices": dict(self.obs_slices), "time": time,
                    "frame_offset": {"translation": offsets.translation[i].copy(), "yaw": float(offsets.yaw[i])},
                    "faults": active[i]}
            if truth is not None:
                info["ground_truth"] = truth
                info["state_true"] = {"q": truth.q[i], "qdot": truth.qdot[i]}
            if not reset:
                info["reward_terms"] = dict(zip(REWARD_TERMS, terms[i].tolist()))
                if code:
                    info["crash"] = CRASH_NAMES[code]
            infos[a] = info
        return infos

    def _actions(self, actions: dict) -> np.ndarray:
        """(N, act_dim) actions in agent order, clipped to [-1, 1]; a ValueError names a missing,
        misshaped, non-numeric or non-finite action, or an agent the env does not have."""
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict {{agent: action}} over {self.possible_agents}, "
                            f"currently a {type(actions).__name__}: {actions!r}"[:300])
        unknown = [k for k in actions if k not in self.observation_spaces]
        if unknown:
            raise ValueError(f"actions for unknown agents {unknown}; agents are {self.possible_agents}")
        rows = []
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
            rows.append(act)
        a = np.array(rows)
        if not np.isfinite(a).all():
            bad = next(ag for ag, r in zip(self.possible_agents, rows) if not np.isfinite(r).all())
            raise ValueError(f"action of {bad!r} is not finite: {actions[bad]!r}"[:300])
        return np.clip(a, -1.0, 1.0)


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
