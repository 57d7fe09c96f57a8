"""The scripted baseline: estimators -> planner -> inverse kinematics -> sliding-mode controller, as a
decentralised policy for the `CoopAerialParallelEnv`.

    env = coop_aerial_env.parallel_env("two_bar", noise="paper")
    policy = make_policy("paper", env)
    obs, infos = env.reset(seed=0); policy.reset(seed=0)
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step(policy.act(obs))

Decentralisation. Agent i's action is computed from observations[agent_i] only, plus these
explicit messages of the same step (the policy computes every agent's row at once, as the K = 1
view of `baselines.batch_policy.BatchBaselinePolicy`, whose rows share nothing else):

- the estimation pipeline's `AgentMessage`s (`coop_aerial_env.estimation.pipeline`: each agent's
  vertical grasp force, grasp wrench in payload axes, grasp-point vertical velocity, rho rows),
  exchanged by `EstimationPipeline`, which runs one `AgentEstimator` per agent on that agent's own
  observation vector; the others' gripper twists and tilts arrive in the env's `others` slice;
- the leader's message (leader -> followers): its filtered gripper position (m) and yaw (rad)
  in its own frame, which is the world frame. With rho^j_0 and psi^j_0 (see "Kinematics" below)
  and its own gripper pose, a follower relates its odometry frame to the world
  (`planner.FrameEstimator`), as the paper's planner needs;
- in `thrust` mode, each agent's desired body roll (one scalar: the roll its force demand asks
  for), from which every agent takes its row of the team-consistent roll (`sliding_mode`, "Consistent
  roll"; `consistent_roll=False` lets each agent fly its own roll, the behaviour before this fix);
  a team's rolls (N,) become P @ rolls.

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

Gains: `gains=SlidingModeGains(gain_inertia="uniform_shares")` sets the feedback gains K from the
model with equal force shares instead of the estimated ones (the feed-forward keeps the estimates):
on two_bar it halves the `paper` variant's rotor saturation (12.2 % -> 5.6 % of ticks, 6 seeds) at
equal tracking; the default ("model") is the published results' setting (docs/saturation.md).
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

import numpy as np

from coop_aerial_env.estimation.pipeline import EstimationPipeline, TeamEstimates

from baselines.batch_policy import (KINEMATICS, NOMINAL_MASS, VARIANTS, BatchBaselinePolicy, PayloadPrior,
                                    TeamArrays, check_options)
from baselines.sliding_mode import SlidingModeGains
from baselines.state_filter import FilteredState, FilterParams

__all__ = ["VARIANTS", "KINEMATICS", "NOMINAL_MASS", "PayloadPrior", "BaselinePolicy", "make_policy"]


class BaselinePolicy:
    """The decentralised baseline policy (module docstring): `reset(seed)`, `act(observations)`.

    Args: env (a CoopAerialParallelEnv; static facts only), variant (a `VARIANTS` name), gains
    (`SlidingModeGains`), filter_params (`FilterParams`), nominal_mass (kg), kinematics
    ("layout", the default: rho and heading of the known grasp layout; "estimated": the pipeline's
    rho and heading once it marks them valid, the paper's planner as written - see the module
    docstring for why it is not the default), smoothing
    (rad/s, `planner.ReferenceSmoother`; None disables it), consistent_roll (`thrust` mode: the
    team-consistent body roll, default True; False: each agent its own roll).

    The control is `controller`, a `BatchBaselinePolicy` of one team; the estimation an
    `EstimationPipeline` (None for `nominal`). `stats` after each `act`: saturated (N,) bool and
    tilt (N,) rad of the step; `state` the agents' filtered `FilteredState` ((N, 8) q and qdot).
    """

    def __init__(self, env, variant: str = "paper", gains: SlidingModeGains | None = None,
                 filter_params: FilterParams | None = None, nominal_mass: float = NOMINAL_MASS,
                 kinematics: str | None = None, smoothing: float | None = 2.0, consistent_roll: bool = True):
        self.kinematics = check_options(variant, nominal_mass, kinematics)
        self.variant = variant
        self.agent_names = list(env.possible_agents)
        self.controller = BatchBaselinePolicy(env, variant, 1, gains, filter_params, nominal_mass, kinematics,
                                              smoothing, consistent_roll, own_pipeline=False)
        make_cfg = VARIANTS[variant]
        self.pipeline = EstimationPipeline(env, make_cfg()) if make_cfg is not None else None
        rp = self.controller.roll_projection  # (1, N, N): the one team's
        self.roll_projection = None if rp is None else rp[0]
        self.estimates: TeamEstimates | None = None
        self.stats: dict = {}
        self._fresh = True

    @property
    def state(self) -> FilteredState | None:
        """The agents' filtered state of the last step: q, qdot (N, 8), disturbance (N, 3)."""
        return self.controller.state

    def reset(self, seed: int | None = None) -> None:
        """Start an episode (the policy is deterministic; `seed` is accepted for the API)."""
        self.controller.reset()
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
        obs = np.stack([np.asarray(observations[name], dtype=float) for name in self.agent_names])[None]
        est = TeamArrays.stack([self.estimates], len(self.agent_names)) if self.estimates is not None else None
        actions = self.controller.control(obs, est)[0]
        self.stats = {key: value[0] for key, value in self.controller.stats.items()}
        return dict(zip(self.agent_names, actions))


def make_policy(name: str, env, **kwargs) -> BaselinePolicy:
    """The baseline policy `name` (a `VARIANTS` key) for `env`."""
    return BaselinePolicy(env, variant=name, **kwargs)
