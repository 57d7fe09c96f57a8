"""The transport task's step, written once over a batch of K teams: every env of the package runs it.

`TransportCore` holds a `TeamBatch` (`sim/batch.py`) and, per team, its random generator, its
agents' odometry frames, the generalized input applied last step and its step count, and computes
the task's actuation, observations, rewards, crashes and episode ends as arrays over the leading
batch axis - (K, M, ...) per agent, with M agent slots (the largest team; `mask` (K, M) marks the
present agents). The PettingZoo `CoopAerialParallelEnv` is its K = 1 view, `CoopAerialVectorEnv`
the K-team view; the tables of actions, observations, rewards and episode ends are in
`envs/transport.py`'s docstring. Team k of a batch seeded with s + k flies bit for bit as the
single env seeded with s (tests/test_vector_env.py).

Frames: each team's world frame (slot-relative, `sim/client.py`); each agent's observation in its
own odometry frame (`sim/noise.py`). Units SI, angles in rad.
"""

from __future__ import annotations

import contextlib
import dataclasses

import numpy as np

from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.envs.fault_model import FaultModel
from coop_aerial_env.envs.layout import family_slices, transport_slices
from coop_aerial_env.sim.batch import BatchState, TeamBatch, matvec, tmatvec
from coop_aerial_env.sim.faults import FaultError, check_for_env, parse_disturbances, parse_faults
from coop_aerial_env.sim.mission import PHASE_PE, Mission
from coop_aerial_env.envs.arguments import check_start_perturbation
from coop_aerial_env.sim.noise import FrameRanges, NoiseModel, OdometryFrames
from coop_aerial_env.sim.scenario import Scenario
from coop_aerial_env.sim.truth import GroundTruth, ground_truth, paper_state_arrays as paper_state

ACTION_MODES = ("thrust", "wrench")
CRASH_CODES = {None: 0, "non_finite": 1, "floor": 2, "tilt": 3, "grasp_broken": 4}
CRASH_NAMES = {code: name for name, code in CRASH_CODES.items()}
REWARD_TERMS = ("healthy", "position", "attitude", "control", "crash")
FLOOR_BASE, FLOOR_PAYLOAD = 0.1, 0.05   # m
TILT_LIMIT = np.radians(60.0)           # rad
_COS_TILT_LIMIT = float(np.cos(TILT_LIMIT))
_NO_CONTEXT = contextlib.nullcontext()
GRASP_BROKEN = 0.05                     # m
DIVERGED = 1.0e6                        # m, m/s: a payload farther or faster has left the physics


def state_size(n: int) -> int:
    """Entries of a team's global `state()` for n agents (`global_state`): 16 n + 13."""
    return 16 * int(n) + 13


class RewardWeights:
    """Weights of the reward terms (`envs/transport.py`'s docstring)."""

    healthy_reward = 1.0
    position = 1.0      # per m
    attitude = 0.5      # per rad
    control = 0.01
    crash_penalty = 10.0


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi]."""
    return -((-a + np.pi) % (2.0 * np.pi) - np.pi)


def _mission_key(scenario: Scenario) -> tuple:
    """A hashable key of what a scenario's reference depends on: its MissionSpec's values and the
    grasp layout (the PE swing pivots about the leader's grasp point); the family draws new, often
    equal, specs every reset."""
    m = scenario.mission
    return tuple((f.name, np.asarray(getattr(m, f.name)).tobytes()) for f in dataclasses.fields(m)) + (
        scenario.payload.grasp_points.tobytes(),)


@dataclasses.dataclass
class CoreStep:
    """One step's (or reset's) results over the batch: observations (K, M, D) float64 (zero rows for
    absent agents and for a non-finite team), rewards (K, M), terminated and truncated (K,),
    crash_code (K,) (`CRASH_CODES`), reward_terms (K, M, 5) in `REWARD_TERMS` order, time (K,) s."""

    observations: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    crash_code: np.ndarray
    reward_terms: np.ndarray
    time: np.ndarray


class TransportCore:
    """The task over K teams (module docstring).

    Args:
        scenarios: one `Scenario` per team.
        action_mode, noise, frames, frame_ranges, physics_hz, control_hz, grasp, max_cycles: the
            env's arguments (`envs/arguments.py`).
        teams_per_client: teams per PyBullet client (`sim/batch.py`).
        gui: open PyBullet's GUI on the (single) team.
        layout: "transport" (the observation of `envs/transport.py`, M = N) or "family" (the
            randomised family's padded layout with `others_mask` and `grasp_layout`, M slots).
        pad_to: M (default the largest team).
        disturbances, faults: as the env's (`sim/faults.py`); None: the scenario's (the first
            team's), if any.
        start_perturbation: (position m, yaw rad) half-widths of each episode's rigid displacement of
            the whole team from the scenario's start (`check_start_perturbation`); (0, 0): none.
        visuals: build the bodies' visual shapes (the envs pass `render_mode is not None`: without a
            renderer the team loads without them, the same physics; `sim/client.py`).
    """

    def __init__(self, scenarios: list[Scenario], action_mode: str = "thrust", noise="paper", frames: str = "local",
                 frame_ranges: FrameRanges | None = None, physics_hz: float = 240.0, control_hz: float = 120.0,
                 grasp: str = "tree", max_cycles: int | None = None, teams_per_client: int = 16, gui: bool = False,
                 layout: str = "transport", pad_to: int | None = None, disturbances=None, faults=None,
                 start_perturbation=(0.0, 0.0), visuals: bool = True):
        self.start_perturbation = check_start_perturbation(start_perturbation)
        self.batch = TeamBatch(scenarios, grasp=grasp, physics_hz=physics_hz, control_hz=control_hz,
                               teams_per_client=teams_per_client, gui=gui, pad_to=pad_to, visuals=visuals)
        b = self.batch
        self.vehicle = b.vehicle
        self.model = RobotModel(self.vehicle.urdf_path)
        self.action_mode, self.frames, self.layout = action_mode, frames, layout
        self.noise = NoiseModel.from_option(noise)
        self.frame_ranges = frame_ranges or FrameRanges()
        self.k, self.m = b.num_teams, b.n_max
        self.dt = b.dt
        self.max_cycles = max_cycles
        self.act_dim = 6 if action_mode == "thrust" else 8
        self.obs_slices = family_slices(self.m) if layout == "family" else transport_slices(self.m)
        self.obs_dim = next(reversed(self.obs_slices.values())).stop
        # agent i's others, in index order (absent agents last: their rows are zero)
        self._others = np.array([[j for j in range(self.m) if j != i] for i in range(self.m)], dtype=int).reshape(
            self.m, self.m - 1)
        self._stds = np.stack([np.asarray(self.noise.q_std, float), np.asarray(self.noise.qdot_std, float)])[None, :, None]
        self._noisy = not self.noise.is_zero
        veh = self.vehicle
        self._alloc = np.asarray(veh.allocation, dtype=float)  # [Fz, Mx, My, Mz] = A @ rotor thrusts
        self.rngs = [np.random.default_rng() for _ in range(self.k)]
        self.translation = np.zeros((self.k, self.m, 3))
        self.yaw = np.zeros((self.k, self.m))
        self.odom_rot = np.broadcast_to(np.eye(3), (self.k, self.m, 3, 3)).copy()
        self.tau_applied = np.zeros((self.k, self.m, 8))
        self.steps = np.zeros(self.k, dtype=np.int64)
        self._missions: dict[int, Mission] = {}
        self._reference: dict[tuple, tuple] = {}
        self.rotor_thrust = np.zeros((self.k, self.m, 4))  # N, what the rotors gave last step (thrust mode)
        self.faults = self._fault_model(disturbances, faults, scenarios, b)
        self._refresh_teams()
        self.state: BatchState | None = None
        self.paper: tuple[np.ndarray, np.ndarray] | None = None

    def _fault_model(self, disturbances, faults, scenarios, b) -> FaultModel | None:
        """The `FaultModel` of the constructor's (else the scenario's) faults and disturbances; None
        when there are none (the step then never calls it)."""
        dist = parse_disturbances(disturbances) if disturbances is not None else scenarios[0].disturbances
        flts = (parse_faults(faults) if faults is not None else tuple(scenarios[0].faults))
        check_for_env(flts, int(b.n_agents.min()), float(min(s.payload.mass for s in scenarios)), self.action_mode)
        if dist is not None and dist.randomization.get("thrust") and self.action_mode != "thrust":
            raise FaultError(f"disturbances.randomize.thrust randomises the rotors, which need action_mode='thrust', "
                             f"currently {self.action_mode!r}")
        if not flts and (dist is None or dist.is_empty):
            return None
        return FaultModel(flts, dist, self.k, self.m, b.n_agents, self.dt, scenarios)

    # ------------------------------------------------------------ teams
    def _refresh_teams(self) -> None:
        """Per-team constants (after a team is rebuilt): masks, grasp points, missions, step limits."""
        b = self.batch
        self.mask, self.n_agents = b.mask, b.n_agents
        self.scenarios = [w.scenario for w in b.worlds]
        if self.faults is not None:
            self.faults.set_scenarios(self.scenarios)
            self.faults.n_agents = np.asarray(self.n_agents)
        self.grasp_points = np.zeros((self.k, self.m, 3))
        for k, s in enumerate(self.scenarios):
            self.grasp_points[k, :s.n_agents] = s.payload.grasp_points
        self.max_steps = np.array([int(round(s.mission.duration / self.dt)) for s in self.scenarios])
        if self.max_cycles is not None:
            self.max_steps = np.minimum(self.max_steps, int(self.max_cycles))
        self.mission_of = []
        for s in self.scenarios:
            key = _mission_key(s)
            if key not in self._missions:
                self._missions[key] = Mission(s)
            self.mission_of.append(key)
        for key in set(self._missions) - set(self.mission_of):  # missions no team flies any more
            del self._missions[key]
        self._reference = {k: v for k, v in self._reference.items() if k[0] in self._missions}
        if self.layout == "family":
            self._family_extra = np.zeros((self.k, self.m, (self.m - 1) + 3 * self.m))
            for k in range(self.k):
                for i in range(self.m):
                    others = self._others[i]
                    self._family_extra[k, i, :self.m - 1] = self.mask[k, others]
                    self._family_extra[k, i, self.m - 1:] = self.grasp_points[k, [i, *others]].ravel()

    def rebuild(self, k: int, scenario: Scenario) -> None:
        """Team k flies `scenario` from its next reset (a new body in the same slot)."""
        record = self.batch.worlds[k]._record_wrench
        self.batch.rebuild(k, scenario)
        self.batch.worlds[k].record_grasp_wrench(record)
        self._refresh_teams()

    # ------------------------------------------------------------ reset and step
    def reset_teams(self, teams, physical: bool = True) -> None:
        """Start new episodes of `teams` (indices) from each one's generator: the odometry frames are
        drawn (`frames="local"`), then the start offsets (`start_perturbation`), the applied input
        zeroed, the bodies put back (`physical`: now; else the caller has `TeamBatch.step` do it after
        its substeps, and with a start perturbation they are placed again here, at their offsets)."""
        for k in teams:
            n = int(self.n_agents[k])
            if self.faults is not None:
                self.faults.reseed(k, self.rngs[k])
                self.faults.reset(k, self.batch.worlds[k])
            self.rotor_thrust[k] = 0.0
            if self.frames == "local":
                f = OdometryFrames.sample(self.rngs[k], n, self.frame_ranges)
            else:
                f = OdometryFrames.shared(n)
            self.translation[k] = 0.0
            self.yaw[k] = 0.0
            self.translation[k, :n], self.yaw[k, :n] = f.translation, f.yaw
            dp, dyaw = self.start_perturbation
            if dp or dyaw:  # drawn after the frames: without a perturbation the episodes are unchanged
                rng = self.rngs[k]
                self.batch.worlds[k].start_offset = (rng.uniform(-dp, dp, 3), float(rng.uniform(-dyaw, dyaw)))
            self.tau_applied[k] = 0.0
            self.steps[k] = 0
        if teams is not None and len(teams):
            idx = np.asarray(teams)
            y = self.yaw[idx]
            c, s = np.cos(y), np.sin(y)
            r = np.zeros(y.shape + (3, 3))
            r[..., 0, 0], r[..., 0, 1], r[..., 1, 0], r[..., 1, 1], r[..., 2, 2] = c, -s, s, c, 1.0
            self.odom_rot[idx] = r
            if physical or any(self.start_perturbation):
                # a step's resets (physical=False) put the bodies back before the start offsets are
                # drawn here: those teams are placed again, at their offsets
                self.batch.reset(teams)

    def reset(self, teams) -> CoreStep:
        """`reset_teams(teams)`; the results of those teams' resets, and for the other teams (a
        partial reset) their last step's results again (nothing of theirs is drawn or stepped)."""
        teams = np.asarray(teams, dtype=int)
        self.reset_teams(teams)
        return self._outcome(teams, None)

    def step(self, actions: np.ndarray, resetting: np.ndarray | None = None) -> CoreStep:
        """One control step of every team. actions (K, M, act_dim) in [-1, 1] (finite; absent agents'
        rows ignored); `resetting` (K,) bool: teams that start a new episode instead (their actions
        ignored), whose results are their reset's (reward 0, not terminated or truncated)."""
        force, torque, joints, in_world, tau = self._actuation(actions)
        reset_idx = np.flatnonzero(resetting) if resetting is not None else np.zeros(0, dtype=int)
        self.tau_applied = tau
        payload_wrench = None
        if self.faults is not None:  # wind drag, a mass step: from the state at the step's start
            drag, payload_wrench = self.faults.external(self.state, self.steps, self.batch.worlds.__getitem__)
            if drag is not None:
                force = force + (drag if in_world else tmatvec(self.state.rotation, drag))
        self.batch.step(force, torque, joints, in_world, reset=resetting, payload_wrench=payload_wrench)
        self.steps += 1
        if len(reset_idx):
            self.reset_teams(reset_idx, physical=False)
        return self._outcome(reset_idx, actions)

    def _outcome(self, reset_idx: np.ndarray, actions: np.ndarray | None) -> CoreStep:
        """Read the batch and compute observations, crashes, rewards and episode ends; teams in
        `reset_idx` (and every team when `actions` is None) report their reset."""
        st = self._read()
        q, qd = self.paper
        crash = self._crash(st)
        fresh = np.zeros(self.k, dtype=bool)
        fresh[reset_idx] = True
        partial = actions is None and not fresh.all()  # reset() of some teams: the others stand still
        crash[fresh & (crash != CRASH_CODES["non_finite"])] = 0  # a reset state is not a crash
        desired, phase, ref_pos, ref_rot = self._references()
        obs = self._observe(q, qd, crash, desired, phase, draw=fresh if partial else None, fresh=fresh)
        if partial:
            last = self.last
            keep = ~fresh
            obs[keep] = last.observations[keep]
            crash[keep] = last.crash_code[keep]
            out = CoreStep(obs, last.rewards.copy(), last.terminated.copy(), last.truncated.copy(), crash,
                           last.reward_terms.copy(), np.array([w.time for w in self.batch.worlds]))
            for f in (out.rewards, out.terminated, out.truncated, out.reward_terms):
                f[fresh] = 0
            self.last = out
            return out
        terms = np.zeros((self.k, self.m, len(REWARD_TERMS)))
        if actions is not None:
            terms = self._reward_terms(actions, st, crash, ref_pos, ref_rot)
            terms[fresh] = 0.0
        rewards = terms.sum(axis=2)
        terminated = (crash != 0) & ~fresh
        truncated = ~terminated & ~fresh & (self.steps >= self.max_steps)
        times = np.array([w.time for w in self.batch.worlds])
        self.last = CoreStep(obs, rewards, terminated, truncated, crash, terms, times)
        return self.last

    # ------------------------------------------------------------ pieces
    def _read(self) -> BatchState:
        """Read the batch's state now; keeps it (`state`) and its paper form (`paper`)."""
        st = self.state = self.batch.read()
        self.paper = paper_state(st.rotation, st.position, st.linear_velocity, st.angular_velocity,
                                 st.joint_position, st.joint_velocity)
        return st

    def _actuation(self, a: np.ndarray):
        """force, torque (K, M, 3), joint torque (K, M, 2), whether the force is in world axes, and
        the generalized input tau_applied (K, M, 8) (base force and torque in base axes, joints)."""
        veh = self.vehicle
        tau = np.zeros((self.k, self.m, 8))
        if self.action_mode == "thrust":
            rotors = (a[..., 0:4] + 1.0) * (0.5 * veh.max_thrust)  # N, per rotor
            tau[..., 2:6] = (rotors[..., None, :] * self._alloc).sum(axis=-1)  # [Fz, Mx, My, Mz] = A @ rotors
            tau[..., 6:8] = a[..., 4:6] * veh.max_joint_torque
            self.rotor_thrust = rotors
            if self.faults is not None:  # rotor and actuator faults: the rotors give other thrusts
                given = self.faults.rotor_thrusts(rotors, self.steps, veh.max_thrust)
                if given is not rotors:  # tau_applied (observed) stays the command
                    self.rotor_thrust = given
                    real = tau.copy()
                    real[..., 2:6] = (given[..., None, :] * self._alloc).sum(axis=-1)
                    return real[..., 0:3], real[..., 3:6], real[..., 6:8], False, tau
            return tau[..., 0:3], tau[..., 3:6], tau[..., 6:8], False, tau
        f_world = matvec(self.odom_rot, a[..., 0:3] * veh.wrench_max_force)
        tau[..., 0:3] = tmatvec(self.state.rotation, f_world)  # base axes, the attitude before the step
        tau[..., 3:6] = a[..., 3:6] * veh.wrench_max_torque
        tau[..., 6:8] = a[..., 6:8] * veh.max_joint_torque
        return f_world, tau[..., 3:6], tau[..., 6:8], True, tau

    def _references(self):
        """Per team the mission at its time: desired block (K, 12), phase block (K, 3), position (K, 3)
        and rotation (K, 3, 3); memoised by (mission, step count)."""
        rows = []
        for k, w in enumerate(self.batch.worlds):
            key = (self.mission_of[k], int(self.steps[k]))
            hit = self._reference.get(key)
            if hit is None:
                t = w.time
                ref = self._missions[key[0]].at(t)
                r = ref.rotation
                euler = [np.arctan2(r[2, 1], r[2, 2]), -np.arcsin(np.clip(r[2, 0], -1.0, 1.0)),
                         np.arctan2(r[1, 0], r[0, 0])]
                duration = self.scenarios[k].mission.duration
                hit = np.concatenate([ref.position, euler, ref.linear_velocity, ref.angular_velocity,
                                      [ref.phase == PHASE_PE, ref.phase != PHASE_PE, t / duration],
                                      np.asarray(r, dtype=float).ravel()])
                if len(self._reference) > 2 * len(self._missions) * (int(self.max_steps.max()) + 1) + 16:
                    self._reference.clear()
                self._reference[key] = hit
            rows.append(hit)
        ref = np.array(rows)  # (K, 24)
        return ref[:, 0:12], ref[:, 12:15], ref[:, 0:3], ref[:, 15:24].reshape(self.k, 3, 3)

    def _noise(self, broken: np.ndarray, draw: np.ndarray | None) -> np.ndarray | None:
        """(K, 2, M, 8) measurement noise on q and qdot (zeros for absent agents and for teams not
        drawn: non-finite, or not in `draw`), each team's from its own generator; None if noise-free."""
        if not self._noisy:
            return None
        k, m = self.k, self.m
        if self.batch._uniform and draw is None and not broken.any():
            z = np.array([rng.standard_normal((2, m, 8)) for rng in self.rngs])
        else:
            z = np.zeros((k, 2, m, 8))
            for t in range(k):
                if not broken[t] and (draw is None or draw[t]):
                    z[t, :, :self.n_agents[t]] = self.rngs[t].standard_normal((2, int(self.n_agents[t]), 8))
        return z * self._stds

    def _observe(self, q, qd, crash, desired, phase, draw: np.ndarray | None = None,
                 fresh: np.ndarray | None = None) -> np.ndarray:
        """(K, M, D) observations (the table in `envs/transport.py`), float64; the noise drawn for
        the teams of `draw` (K,) bool only (default all); `fresh` (K,) the teams starting an
        episode (for the faults' state)."""
        k, m = self.k, self.m
        broken = crash == CRASH_CODES["non_finite"]
        z = self._noise(broken, draw)
        s = self.obs_slices
        obs = np.empty((k, m, self.obs_dim))
        qm, qdm = obs[..., s["q"]], obs[..., s["qdot"]]  # the measurements: true state, odometry frame, + noise
        pos = tmatvec(self.odom_rot, q[..., 0:3] - self.translation)
        vel = tmatvec(self.odom_rot, qd[..., 0:3])
        yaw = wrap_angle(q[..., 5] - self.yaw)
        if z is None:
            qm[...], qdm[...] = q, qd
            qm[..., 0:3], qm[..., 5], qdm[..., 0:3] = pos, yaw, vel
        else:
            np.add(q, z[:, 0], out=qm)
            np.add(qd, z[:, 1], out=qdm)
            qm[..., 0:3] = pos + z[:, 0, :, 0:3]
            qm[..., 5] = wrap_angle(yaw + z[:, 0, :, 5])
            qdm[..., 0:3] = vel + z[:, 1, :, 0:3]
        faults = self.faults
        if faults is not None:
            updated = ~broken if draw is None else draw & ~broken
            faults.measure(qm, qdm, self.steps, updated)
        comm = np.zeros((k, m, 8))  # what each agent sends: from its own measurements
        live = self.mask & ~broken[:, None]
        if live.all():
            comm[...] = self.model.communicated(qm.reshape(-1, 8), qdm.reshape(-1, 8)).reshape(k, m, 8)
        elif live.any():
            comm[live] = self.model.communicated(qm[live], qdm[live])
        obs[..., s["tau_applied"]] = self.tau_applied
        if faults is not None and faults.by_kind["comm"]:  # each receiver's last message from each sender
            fresh = np.ones(k, dtype=bool) if fresh is None else fresh
            held = faults.deliver(comm, self.steps, fresh, updated)
            obs[..., s["others"]] = held[:, np.arange(m)[:, None], self._others].reshape(k, m, 8 * (m - 1))
        else:
            obs[..., s["others"]] = comm[:, self._others].reshape(k, m, 8 * (m - 1))
        obs[..., s["payload_desired"]] = desired[:, None, :]
        obs[..., s["phase"]] = phase[:, None, :]
        if self.layout == "family":
            obs[..., s["phase"].stop:] = self._family_extra
        if not self.batch._uniform:
            obs *= self.mask[..., None]
        if broken.any():
            obs[broken] = 0.0
        return obs

    def _crash(self, st: BatchState) -> np.ndarray:
        """(K,) crash codes (`CRASH_CODES`; the first that applies, in that order)."""
        pp = st.payload_position
        bad = ~st.finite | (np.abs(np.concatenate([pp, st.payload_linear_velocity], axis=1)) > DIVERGED).any(axis=1)
        with np.errstate(all="ignore") if bad.any() else _NO_CONTEXT:
            if self.batch._uniform:
                base_z, cos_tilt = st.position[..., 2].min(axis=1), st.rotation[..., 2, 2].min(axis=1)
            else:
                base_z = np.where(self.mask, st.position[..., 2], np.inf).min(axis=1)
                cos_tilt = np.where(self.mask, st.rotation[..., 2, 2], 1.0).min(axis=1)
            d = st.gripper_position - pp[:, None, :] - matvec(st.payload_rotation[:, None], self.grasp_points)
            if not self.batch._uniform:
                d *= self.mask[..., None]
            grasp = (d * d).sum(axis=2).max(axis=1) > GRASP_BROKEN ** 2
            floor = (base_z < FLOOR_BASE) | (pp[:, 2] < FLOOR_PAYLOAD)
            tilt = cos_tilt < _COS_TILT_LIMIT
        code = np.where(grasp, 4, 0)
        code[tilt] = 3
        code[floor] = 2
        code[bad] = 1
        return code

    def _reward_terms(self, a: np.ndarray, st: BatchState, crash: np.ndarray, ref_pos, ref_rot) -> np.ndarray:
        """(K, M, 5) reward terms in `REWARD_TERMS` order (signed)."""
        w = RewardWeights
        broken = crash == CRASH_CODES["non_finite"]
        with np.errstate(all="ignore") if broken.any() else _NO_CONTEXT:
            d = st.payload_position - ref_pos
            pos_err = np.sqrt((d * d).sum(axis=1))
            # angle(R_d^T R_o): trace(R_d^T R_o) is the sum of the element-wise products
            c = ((ref_rot * st.payload_rotation).reshape(self.k, 9).sum(axis=1) - 1.0) / 2.0
            att_err = np.arccos(np.minimum(np.maximum(c, -1.0), 1.0))
        if broken.any():
            pos_err[broken], att_err[broken] = 0.0, 0.0
        terms = np.empty((self.k, self.m, 5))
        terms[..., 0] = w.healthy_reward
        terms[..., 1] = (-w.position * pos_err)[:, None]
        terms[..., 2] = (-w.attitude * att_err)[:, None]
        terms[..., 3] = (a * a).sum(axis=2) * (-w.control / self.act_dim)
        terms[..., 4] = ((crash != 0) * -w.crash_penalty)[:, None]
        if not self.batch._uniform:
            terms *= self.mask[..., None]
        return terms

    # ------------------------------------------------------------ truth
    def offsets(self, k: int) -> OdometryFrames:
        n = int(self.n_agents[k])
        return OdometryFrames(self.translation[k, :n].copy(), self.yaw[k, :n].copy())

    def ground_truth(self, k: int, offsets: OdometryFrames | None = None) -> GroundTruth:
        """Team k's `GroundTruth` of the last step (its gripper-derived fields computed when read);
        `offsets`: `self.offsets(k)` if the caller has it."""
        n = int(self.n_agents[k])
        q, qd = self.paper
        extra = {"rotor_thrust": (self.rotor_thrust[k, :n].copy() if self.action_mode == "thrust"
                                  else np.full((n, 4), np.nan))}
        if self.faults is not None:
            extra.update(self.faults.truth(k, int(self.steps[k]), n))
        return ground_truth(self.batch.worlds[k], self.state.team(k, n), self.state.payload(k),
                            offsets if offsets is not None else self.offsets(k),
                            paper=(q[k, :n].copy(), qd[k, :n].copy()), extra=extra)

    def active_faults(self, k: int) -> list:
        """Per agent of team k, the faults and disturbances active at its last step (a list of dicts:
        kind, since (s) and the fault's keys; `sim/faults.py`)."""
        n = int(self.n_agents[k])
        if self.faults is None:
            return [[] for _ in range(n)]
        return self.faults.active(k, int(self.steps[k]), n)

    def global_state(self) -> np.ndarray:
        """(K, state_size(M)) = (K, 16 M + 13): every agent's true paper-form q and qdot (world), then
        the payload's position, roll-pitch-yaw, linear and angular velocity, and time / duration (the state is
        read now if no reset or step has read it yet)."""
        st = self.state if self.state is not None else self._read()
        q, qd = self.paper
        r = st.payload_rotation
        euler = np.stack([np.arctan2(r[:, 2, 1], r[:, 2, 2]), -np.arcsin(np.clip(r[:, 2, 0], -1.0, 1.0)),
                          np.arctan2(r[:, 1, 0], r[:, 0, 0])], axis=1)
        frac = np.array([w.time / s.mission.duration for w, s in zip(self.batch.worlds, self.scenarios)])
        return np.concatenate([np.concatenate([q, qd], axis=2).reshape(self.k, -1), st.payload_position, euler,
                               st.payload_linear_velocity, st.payload_angular_velocity, frac[:, None]], axis=1)

    def close(self) -> None:
        self.batch.close()


__all__ = ["TransportCore", "CoreStep", "RewardWeights", "CRASH_CODES", "REWARD_TERMS", "paper_state"]
