"""The scripted baseline over a batch of teams: `BatchBaselinePolicy`, K teams x N agents at once.

    venv = coop_aerial_env.vector_env("two_bar", num_envs=64)        # autoreset_mode="next_step"
    policy = BatchBaselinePolicy(venv, "paper")
    obs, infos = venv.reset(seed=0); policy.reset()
    ended = np.zeros(64, dtype=bool)
    for _ in range(1000):
        obs, rewards, terms, truncs, infos = venv.step(policy.act(obs))
        if ended.any():
            policy.reset(ended)  # the step after a team's last one returned its new episode's first obs
        ended = terms[:, 0] | truncs[:, 0]

(With `autoreset_mode="same_step"` the ending step itself returns the new episode's first
observation: reset those teams right after it.)

The method is the one of `baselines.policy` (its module docstring: decentralisation, the messages,
the static facts, the estimates used, the variants), computed for B = K N agent rows at once, row
b = k N + i (team k, agent i); `BaselinePolicy` is the K = 1 view of this class. Per step, every
stage over the B rows with no Python loop over them:

| stage | module | per row |
|---|---|---|
| the variant's estimators (`estimate`) | `estimation.pipeline.BatchEstimationPipeline` | own obs., team messages |
| Kalman filter of q, qdot (the known sensor stds) | `state_filter` | own observation |
| Pinocchio terms: from_paper, gripper pose, J, dJ/dt, M, C, g | `dynamics.batch_model.BatchRobotModel` | own state |
| frame relation (followers) | `planner.FrameEstimator` | the leader's message (its row of the team) |
| mission at each team's time, alpha | `planner.PayloadPlanner(batch=K)` | the leader's broadcast |
| eq. 20 gripper plan, reference smoother, odometry frame | `planner` | own |
| inverse kinematics | `inverse_kinematics.ArmInverseKinematics` | own |
| payload model (estimates clamped), eqs. 34-36 with eqs. 5-10 | `sliding_mode.SlidingModeController` | own estimates |
| thrust cascade, consistent roll, rotor allocation | `sliding_mode.ThrustCascade` | the team's rolls: (K, N) @ P^T |
| `wrench` mode: yaw torque cap, clip to [-1, 1] | here | own |

The only couplings between rows are those messages: the leader's gripper position and yaw (row
k N of team k), the mission reference (one per team), the team's rolls.

Estimates (`control(obs, estimates)`; by default this policy's own, from `estimate`): an object with
the fields of the batched pipeline's `BatchEstimates` (`coop_aerial_env.estimation.pipeline`):
mass (K, N) kg, com (K, N, 2) m payload frame, shares (K, N, N), rho (K, N, N, 3) m own gripper
frame, heading (K, N, N) rad, valid {quantity: (K, N) bool}; a quantity missing from `valid` counts
as not valid, and None uses the prior (`PayloadPrior`, the layout's kinematics) everywhere. A
team's estimates are ignored on its first step after `reset` (as `BaselinePolicy` has none before
the first pipeline update). Before use they are bounded per row as in the single-agent policy:
mass to [0, what the team can lift], shares to [0, 1] renormalised (if they sum above 1e-6), the
COM to the payload's circumradius; non-finite values keep the prior.

`reset(teams)` ((K,) bool, None = all) restarts those teams: filter, frame relation, smoother,
the planner's finite difference, and each team's time is its own (the observation's phase slice).
"""

from __future__ import annotations

import dataclasses
import numbers
from typing import Callable, Mapping

import numpy as np

from coop_aerial_env.estimation.pipeline import BatchEstimates, BatchEstimationPipeline, PipelineConfig
from coop_aerial_env.sim.vehicle import GRAVITY

from baselines.inverse_kinematics import ArmInverseKinematics
from baselines.planner import (FrameEstimator, PayloadPlanner, ReferenceSmoother, geometric_centroid, grasp_yaws,
                               nominal_heading, nominal_rho, plan_gripper)
from baselines.sliding_mode import (ControlTarget, PayloadModel, SlidingModeController, SlidingModeGains,
                                    ThrustCascade, roll_projection)
from baselines.state_filter import AgentStateFilter, FilteredState, FilterParams

__all__ = ["VARIANTS", "KINEMATICS", "NOMINAL_MASS", "PayloadPrior", "TeamArrays", "BatchBaselinePolicy"]

KINEMATICS = ("estimated", "layout")
NOMINAL_MASS = 0.5  # kg, the `nominal` variant's payload mass (and every variant's prior)

VARIANTS: Mapping[str, Callable[[], PipelineConfig] | None] = {
    "paper": PipelineConfig.paper,
    "first_order": PipelineConfig.first_order,
    "improved": PipelineConfig.improved,
    "nominal": None,
}


@dataclasses.dataclass(frozen=True)
class PayloadPrior:
    """What an agent assumes before (or without) estimates: mass kg, com (2,) m payload frame."""

    mass: float = NOMINAL_MASS
    com: tuple = (0.0, 0.0)


def check_options(variant: str, nominal_mass: float, kinematics: str | None) -> str:
    """Validate the policy options shared by `BatchBaselinePolicy` and `BaselinePolicy`; returns
    the kinematics setting (None -> "layout")."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {sorted(VARIANTS)}, currently {variant!r}")
    if not nominal_mass >= 0:
        raise ValueError(f"nominal_mass must be >= 0 kg, currently {nominal_mass!r}")
    kinematics = "layout" if kinematics is None else kinematics
    if kinematics not in KINEMATICS:
        raise ValueError(f"kinematics must be one of {KINEMATICS}, currently {kinematics!r}")
    return kinematics


@dataclasses.dataclass
class TeamArrays:
    """Estimates of K teams in the form of the batched pipeline's `BatchEstimates` (the fields
    `control` reads; `BaselinePolicy` converts its `TeamEstimates` with `stack`): mass
    (K, N) kg, com (K, N, 2) m payload frame, shares (K, N, N), rho (K, N, N, 3) m own gripper
    frame, heading (K, N, N) rad, valid {quantity: (K, N) bool}."""

    mass: np.ndarray
    com: np.ndarray
    shares: np.ndarray
    rho: np.ndarray
    heading: np.ndarray
    valid: dict

    @classmethod
    def stack(cls, teams: list, n: int) -> "TeamArrays":
        """The `TeamEstimates` of K teams (None: a team without estimates - NaN, not valid)."""
        shapes = {"mass": (), "com": (2,), "shares": (n,), "rho": (n, 3), "heading": (n,)}
        fields = {f: np.full((len(teams), n) + shape, np.nan) for f, shape in shapes.items()}
        valid: dict = {}
        for k, team in enumerate(teams):
            if team is None:
                continue
            for i, a in enumerate(team.agents):
                for f in shapes:
                    fields[f][k, i] = getattr(a, f)
                for name, ok in a.valid.items():
                    valid.setdefault(name, np.zeros((len(teams), n), dtype=bool))[k, i] = bool(ok)
        return cls(valid=valid, **fields)


def _rot_z(psi: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations by psi (B,) rad about z."""
    c, s = np.cos(psi), np.sin(psi)
    R = np.zeros((len(psi), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


class BatchBaselinePolicy:
    """The decentralised baseline policy for K teams of N agents (module docstring).

    Args: env (the static facts of `BaselinePolicy`: possible_agents, dt, grasp_points, vehicle,
    action_mode, obs_slices, scenario, noise, and model for the estimators - a `vector_env`, a
    `parallel_env` or a namespace of them), variant (a `VARIANTS` name: its estimators, run per
    team by `estimate`; `nominal` runs none), n_teams K (default: the vector env's num_envs, else
    1), gains, filter_params, nominal_mass (kg), kinematics ("layout" | "estimated"), smoothing
    (rad/s; None disables), consistent_roll (`thrust` mode) - as `BaselinePolicy`; own_pipeline
    (False: no estimators here, `control` takes the estimates - `BaselinePolicy` runs its own).

    `act(obs (K, N, D), estimates=None) -> (K, N, A) float32` in [-1, 1]: with estimates None,
    `estimate(obs)` then `control(obs)`; with estimates given, `control(obs, estimates)` alone.
    `estimate(obs)` updates every team's estimators (a team's first step after `reset` restarts
    them: no estimates that step) and returns the `estimates` (`BatchEstimates`, or None); `stats`
    after each step: saturated (K, N) bool, tilt (K, N) rad; `state` the filtered `FilteredState`
    of the B rows.
    """

    def __init__(self, env, variant: str = "paper", n_teams: int | None = None,
                 gains: SlidingModeGains | None = None, filter_params: FilterParams | None = None,
                 nominal_mass: float = NOMINAL_MASS, kinematics: str | None = None,
                 smoothing: float | None = 2.0, consistent_roll: bool = True, own_pipeline: bool = True):
        self.kinematics = check_options(variant, nominal_mass, kinematics)
        self.variant = variant
        if n_teams is None:
            n_teams = getattr(env, "num_envs", 1)
        if isinstance(n_teams, bool) or not isinstance(n_teams, numbers.Integral) or n_teams < 1:
            raise ValueError(f"n_teams must be an integer >= 1, currently {n_teams!r}")
        if getattr(env, "grasp_points", None) is None:
            raise ValueError("the baseline needs the known grasp layout of every team (env.grasp_points, (N, 3) "
                             "or (K, N, 3) with env.team_scenarios); the randomised family's vector env has "
                             "none: its wrappers build one per team size (wrappers/family_teams.py)")
        self.agent_names = list(env.possible_agents)
        self.k, self.n = int(n_teams), len(self.agent_names)
        K, N = self.k, self.n
        B = self.rows = K * N
        self.mode = env.action_mode
        self.vehicle = veh = env.vehicle
        self.dt = float(env.dt)
        self.slices = dict(env.obs_slices)
        self.obs_dim = max(s.stop for s in self.slices.values())
        self.duration = float(env.scenario.mission.duration)
        # the known layouts, per team (K, N, 3) m payload frame, and the grasp yaws (K, N) rad
        layout = np.asarray(env.grasp_points, float)
        if layout.shape == (N, 3):
            self.layouts, self.yaws = np.broadcast_to(layout, (K, N, 3)), np.broadcast_to(grasp_yaws(env.scenario), (K, N))
            scenarios = None
        elif layout.shape == (K, N, 3):
            scenarios = list(getattr(env, "team_scenarios", None) or ())
            if len(scenarios) != K:
                raise ValueError(f"per-team grasp_points {layout.shape} need env.team_scenarios, the {K} teams' "
                                 f"scenarios, got {len(scenarios)}")
            self.layouts, self.yaws = layout, np.array([grasp_yaws(sc) for sc in scenarios])
        else:
            raise ValueError(f"grasp_points must be shape ({N}, 3) or ({K}, {N}, 3), currently {layout.shape}")
        self.prior = PayloadPrior(mass=float(nominal_mass))
        urdf = veh.urdf_path
        # agent rows b = k N + i
        self.agent_index = np.tile(np.arange(N), K)
        self.team_of = np.repeat(np.arange(K), N)
        self._leader_rows = np.arange(K) * N
        self.ctl = SlidingModeController(urdf, gains, batch=B)
        self.model = self.ctl.model  # BatchRobotModel
        self.cascade = ThrustCascade(self.ctl, veh)
        self.ik = ArmInverseKinematics(urdf, veh.arm_nominal, batch=B)
        self.filter = AgentStateFilter(env.noise.q_std, env.noise.qdot_std, veh.mass, self.dt, filter_params, batch=B)
        self.frame = FrameEstimator(self.dt, is_leader=self.agent_index == 0, batch=B)
        self.planner = PayloadPlanner(env.scenario, batch=K, scenarios=scenarios)
        self.smoother = ReferenceSmoother(self.dt, smoothing, batch=B)
        # constants of the known layouts, per row (every one a (B, ...) array: `family_teams` loads a
        # team's rows for a new draw)
        tm = self.team_of
        self._rho_prior = np.stack([nominal_rho(self.layouts[k], self.yaws[k], np.arange(N))
                                    for k in range(K)]).reshape(B, N, 3)        # (B, N, 3) m, own gripper
        self._heading_prior = np.stack([nominal_heading(self.yaws[k], np.arange(N))
                                        for k in range(K)]).reshape(B, N)       # (B, N) rad
        self._yaw_rows = self.yaws[tm, self.agent_index]                                # (B,) gripper yaw, payload
        self._grasp_rotation = _rot_z(self._yaw_rows)                                   # payload <- own gripper
        self._payload_from_gripper = _rot_z(-self._yaw_rows)                            # own gripper <- payload
        self._prior_mass = np.full(B, self.prior.mass)
        self._prior_com = np.tile(np.asarray(self.prior.com, float), (B, 1))
        self._uniform_shares = np.full((B, N), 1.0 / N)
        self.radius = np.max(np.linalg.norm(self.layouts[:, :, :2], axis=2), axis=1)[tm]  # (B,) m, the COM bound
        extra_lift = N * (veh.max_total_thrust - veh.mass * GRAVITY)
        self.mass_limit = max(extra_lift / GRAVITY, 0.0)
        use_roll = consistent_roll and self.mode == "thrust"
        # (K, N, N) each team's consistent-roll projection
        self.roll_projection = np.array([roll_projection(y) for y in self.yaws]) if use_roll else None
        make_cfg = VARIANTS[variant] if own_pipeline else None
        self.pipeline = BatchEstimationPipeline.for_env(env, K, make_cfg()) if make_cfg is not None else None
        self.estimates: BatchEstimates | TeamArrays | None = None
        self._estimating = np.zeros(K, dtype=bool)  # the team's estimators have started since reset
        self.state: FilteredState | None = None
        self.stats: dict = {}
        self._started = np.zeros(K, dtype=bool)  # the team has had its first step since reset

    # ------------------------------------------------------------ API
    @property
    def pipeline_config(self) -> PipelineConfig | None:
        """The configuration of this policy's estimators (None: it runs none)."""
        return None if self.pipeline is None else self.pipeline.config

    def reset(self, teams=None) -> None:
        """Restart the teams of `teams` ((K,) bool; None: every team) at their next step."""
        if teams is None:
            mask = np.ones(self.k, dtype=bool)
        else:
            mask = np.asarray(teams)
            if mask.shape != (self.k,) or mask.dtype != bool:
                raise ValueError(f"teams must be None or a bool array of shape ({self.k},), currently {teams!r}"[:300])
        rows = np.repeat(mask, self.n)
        self._started[mask] = False
        self._estimating[mask] = False
        self.frame.reset(rows)
        self.smoother.reset(rows)
        self.planner.reset(mask)

    def act(self, observations, estimates=None) -> np.ndarray:
        """Actions (K, N, A) float32 in [-1, 1] for observations (K, N, D): `estimate` then
        `control`, or with `estimates` given `control(observations, estimates)`."""
        if estimates is None:
            self.estimate(observations)
            estimates = self.estimates
        return self.control(observations, estimates)

    def estimate(self, observations, reset_obs=None) -> BatchEstimates | None:
        """The estimation half of `act`: every team's estimators (`BatchEstimationPipeline`; a
        team's restart on its first step after `reset`, and that step's estimates of the team are
        not used), kept in `estimates` and returned (None without estimators, or when every team
        has just restarted). reset_obs: (K, N, D) the observations the restarting teams restart
        from, when they differ from `observations` (a same-step autoreset: `observations` holds
        the ending step's last observation of those teams, whose estimates the update returns)."""
        obs = self._observations(observations)
        first = obs if reset_obs is None else self._observations(reset_obs)
        fresh = ~self._estimating
        self._estimating[:] = True
        if self.pipeline is None or (fresh.all() and reset_obs is None):
            if self.pipeline is not None:
                self.pipeline.reset(first)
            self.estimates = None
            return None
        self.estimates = self.pipeline.update(obs)  # every team steps; the restarting ones are reset below
        if fresh.any():
            self.pipeline.reset(first, teams=fresh)
        return self.estimates

    def restart_estimators(self, observations, teams) -> None:
        """Restart the estimators of `teams` ((K,) bool, teams `reset` since their last step) from
        their first observations (K, N, D) now, the other teams untouched (`estimate` would restart
        them at its next call, stepping every team: the randomised family's wrappers step the ending
        draws first, `coop_aerial_env/wrappers/family_teams.py`)."""
        mask = np.asarray(teams)
        if mask.shape != (self.k,) or mask.dtype != bool:
            raise ValueError(f"teams must be a bool array of shape ({self.k},), currently {teams!r}"[:300])
        if np.any(mask & self._estimating):
            raise ValueError(f"teams {np.flatnonzero(mask & self._estimating).tolist()} were not reset since their "
                             "last step: reset them first")
        self._estimating[mask] = True
        if self.pipeline is not None:
            self.pipeline.reset(self._observations(observations), teams=mask)

    def control(self, observations, estimates=None) -> np.ndarray:
        """One control step of every row: filter, frame relation, plan, IK, eqs. 34-36, cascade or
        wrench clip (module docstring). estimates: as described there; None: `self.estimates`
        when this policy runs its own estimators, else the prior."""
        obs = self._observations(observations)
        if estimates is None and self.pipeline is not None:
            estimates = self.estimates
        K, N, B = self.k, self.n, self.rows
        o = obs.reshape(B, -1)
        s = self.slices
        started_rows = np.repeat(self._started, N)
        st = self.state = self._filter(o[:, s["q"]], o[:, s["qdot"]], o[:, s["tau_applied"]], ~started_rows)
        t = obs[:, 0, s["phase"]][:, 2] * self.duration  # each team's time, s (the leader's reading)
        q, v = self.model.from_paper(st.q, st.qdot)
        kin = self.model.kinematics(q, v)
        p_e, R_e = kin.position, kin.rotation
        yaw_e = np.arctan2(R_e[:, 1, 0], R_e[:, 0, 0])
        rho, heading = self._kinematics(estimates, started_rows)
        centroid = geometric_centroid(rho)  # eq. 19, (B, 3) own gripper frame
        # the frame relation from the leader's message (its gripper position and yaw, world frame)
        lead = self._leader_rows[self.team_of]
        raw = FrameEstimator.raw(p_e, yaw_e, rho[:, 0], heading[:, 0], R_e, p_e[lead], yaw_e[lead])
        frame = self.frame.update(raw)
        ref, alpha = self.planner.at(t)
        tm = self.team_of
        ref = dataclasses.replace(ref, position=ref.position[tm], rotation=ref.rotation[tm],
                                  linear_velocity=ref.linear_velocity[tm], angular_velocity=ref.angular_velocity[tm],
                                  linear_acceleration=ref.linear_acceleration[tm], phase=ref.phase[tm])
        plan = plan_gripper(ref, alpha[tm], centroid, self._yaw_rows, self._grasp_rotation)
        traj = frame.to_odometry(self.smoother(plan))
        target_state = self.ik.solve(traj.position, traj.yaw, traj.velocity, traj.yaw_rate, traj.acceleration,
                                     traj.yaw_acceleration, gripper_pitch=traj.pitch)
        # closed chain: the shoulder absorbs the measured body pitch (the gripper's pitch is the payload's)
        nominal = float(self.ik.arm_nominal[1])
        zeros = np.zeros(B)
        joints = np.stack([traj.pitch - np.pi / 2 - st.q[:, 4] - nominal, np.full(B, nominal)], axis=1)
        joint_rates = np.stack([-st.qdot[:, 4], zeros], axis=1)
        target = ControlTarget(target_state.q[:, :3], target_state.qdot[:, :3], target_state.qddot[:, :3],
                               _rot_z(traj.yaw), np.stack([zeros, zeros, traj.yaw_rate], axis=1),
                               np.stack([zeros, zeros, traj.yaw_acceleration], axis=1), joints, joint_rates,
                               np.zeros((B, 2)))
        mass, com, shares = self._payload(estimates, started_rows)
        payload = self._payload_model(mass, com, shares, rho, centroid, R_e)
        terms = self.ctl.model_terms(q, v, payload, kin)
        veh = self.vehicle
        if self.mode == "wrench":
            tau = self.ctl.generalized_force(terms, q, v, target)
            lim = self.ctl.gains.yaw_torque_limit
            tau[:, 5] = np.minimum(np.maximum(tau[:, 5], -lim), lim)
            f_odom = np.matmul(terms.R, tau[:, :3, None])[:, :, 0]
            a = np.concatenate([f_odom / veh.wrench_max_force, tau[:, 3:6] / veh.wrench_max_torque,
                                tau[:, 6:8] / veh.max_joint_torque], axis=1)
            saturated = np.any(np.abs(a) > 1.0, axis=1)
            tilt = np.arccos(np.clip(terms.R[:, 2, 2], -1.0, 1.0))
        else:
            demand = self.cascade.force_demand(terms, q, v, target)
            roll = None
            if self.roll_projection is not None:  # the team-consistent roll: each row its row of P phi_d
                rolls = ThrustCascade.roll_of(demand[0], traj.yaw).reshape(K, N)
                roll = np.matmul(self.roll_projection, rolls[:, :, None]).reshape(B)
            out = self.cascade.command(terms, q, v, target, traj.yaw, roll, demand)
            max_joint = veh.max_joint_torque
            a = np.concatenate([2.0 * out.rotors / veh.max_thrust - 1.0, out.joint_torques / max_joint], axis=1)
            saturated = out.saturated | np.any(np.abs(out.joint_torques) >= max_joint, axis=1)
            tilt = np.arccos(np.clip(out.desired_rotation[:, 2, 2], -1.0, 1.0))
        self._started[:] = True
        self.stats = {"saturated": saturated.reshape(K, N), "tilt": tilt.reshape(K, N)}
        return np.clip(a, -1.0, 1.0).astype(np.float32).reshape(K, N, -1)

    def _observations(self, observations) -> np.ndarray:
        obs = np.asarray(observations, dtype=float)
        if obs.ndim != 3 or obs.shape[:2] != (self.k, self.n) or obs.shape[2] < self.obs_dim:
            raise ValueError(f"observations must be shape ({self.k}, {self.n}, {self.obs_dim}), currently {obs.shape}")
        return obs

    def _filter(self, q_meas, qdot_meas, tau, fresh) -> FilteredState:
        """The Kalman filter's step: rows of `fresh` (B,) restart from their measurement, the
        others predict with the applied input and correct."""
        if fresh.all():
            return self.filter.reset(q_meas, qdot_meas)
        state = self.filter.update(q_meas, qdot_meas, tau, restarting=fresh)
        if fresh.any():  # the restarted rows' update is discarded: reset overwrites their state
            state = self.filter.reset(q_meas, qdot_meas, rows=fresh)
        return state

    # ------------------------------------------------------------ estimates -> what is used
    def _valid(self, estimates, quantity: str, started_rows: np.ndarray) -> np.ndarray:
        """(B,) rows whose estimate of `quantity` is valid (and whose team has started)."""
        valid = getattr(estimates, "valid", {}) or {}
        if quantity not in valid:
            return np.zeros(self.rows, dtype=bool)
        return np.asarray(valid[quantity], dtype=bool).reshape(self.rows) & started_rows

    def _kinematics(self, estimates, started_rows) -> tuple[np.ndarray, np.ndarray]:
        """rho (B, N, 3) m own gripper frame and heading (B, N) rad: the layout's, or with
        kinematics="estimated" the estimates of the rows where both are valid."""
        rho, heading = self._rho_prior, self._heading_prior
        if self.kinematics == "estimated" and estimates is not None:
            use = self._valid(estimates, "rho", started_rows) & self._valid(estimates, "heading", started_rows)
            if use.any():
                B, N = self.rows, self.n
                rho = np.where(use[:, None, None], np.asarray(estimates.rho, float).reshape(B, N, 3), rho)
                heading = np.where(use[:, None], np.asarray(estimates.heading, float).reshape(B, N), heading)
        return rho, heading

    def _payload(self, estimates, started_rows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """mass (B,) kg, com (B, 2) m payload frame, shares (B, N): the prior, replaced row by row by
        the valid, finite estimates, bounded (module docstring)."""
        mass, com, shares = self._prior_mass, self._prior_com, self._uniform_shares
        if estimates is None:
            return mass, com, shares
        B, N = self.rows, self.n
        with np.errstate(divide="ignore", invalid="ignore"):
            ok = self._valid(estimates, "mass", started_rows)
            if ok.any():
                m = np.asarray(estimates.mass, float).reshape(B)
                ok &= np.isfinite(m)
                mass = np.where(ok, np.clip(m, 0.0, self.mass_limit), mass)
            ok = self._valid(estimates, "com", started_rows)
            if ok.any():
                c = np.asarray(estimates.com, float).reshape(B, 2)
                ok &= np.isfinite(c).all(axis=1)
                norm = np.sqrt(np.sum(c * c, axis=1))
                c = np.where((norm > self.radius)[:, None], c * (self.radius / norm)[:, None], c)
                com = np.where(ok[:, None], c, com)
            ok = self._valid(estimates, "shares", started_rows)
            if ok.any():
                c = np.asarray(estimates.shares, float).reshape(B, N)
                ok &= np.isfinite(c).all(axis=1)
                c = np.clip(c, 0.0, 1.0)
                total = c.sum(axis=1)
                ok &= total > 1e-6
                shares = np.where(ok[:, None], c / total[:, None], shares)
        return mass, com, shares

    def _payload_model(self, mass, com, shares, rho, centroid, R_e) -> PayloadModel:
        """r_k (odometry axes) from each row's gripper attitude, r_g, rho and the COM estimate."""
        R_o = R_e @ self._payload_from_gripper  # odometry <- payload, from this gripper (rigid grasp)
        com3 = np.concatenate([com, np.zeros((self.rows, 1))], axis=1)
        com_odom = np.matmul(R_o, com3[:, :, None])[:, :, 0]
        r_i = -np.matmul(R_e, centroid[:, :, None])[:, :, 0] - com_odom  # COM -> own gripper
        r = r_i[:, None, :] + np.matmul(R_e[:, None], rho[:, :, :, None])[:, :, :, 0]
        return PayloadModel.point_masses(mass, r, shares, self.agent_index)
