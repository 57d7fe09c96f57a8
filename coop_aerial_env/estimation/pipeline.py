"""The estimation pipeline: what each agent estimates from what a real agent has, for K teams.

`BatchEstimationPipeline(K, N, layout, dt, obs_slices, q_std, qdot_std, config)` runs the K x N
agents of K teams as the rows b = k N + i of one `AgentBatch` (every estimator and observer over a
leading batch axis, `batch=B`; decentralised: a row reads only its own observation vector and its
team's messages) and passes the messages within each team; `reset(obs (K, N, D), teams=None)`,
then `update(obs) -> BatchEstimates` (arrays (K, N, ...)) after every env step. A team reset while
the others go on restarts its rows only. `EstimationPipeline(env, config)` is the K = 1 view with
dicts in and `TeamEstimates` out; `AgentEstimator` one agent alone (a one-row `AgentBatch`).

    >>> env = coop_aerial_env.parallel_env("two_bar", noise="paper")        # doctest: +SKIP
    >>> pipe = EstimationPipeline(env, PipelineConfig.improved())           # doctest: +SKIP
    >>> obs, infos = env.reset(seed=0); pipe.reset(obs)                     # doctest: +SKIP
    >>> obs, *_ = env.step(actions); est = pipe.update(obs)                 # doctest: +SKIP
    >>> est.agents[0].mass, est.methods["mass_paper"].values[1]             # doctest: +SKIP

What an agent sees (and nothing else)
-------------------------------------
- Its own observation vector (`obs_slices` of the env): q, qdot (paper form, own odometry frame,
  noisy), tau_applied (8, Pinocchio coordinates, the input held over the step just ended), and the
  `others` slice - the other agents' communicated gripper twists (linear, angular, in each one's
  gripper frame, from its own noisy measurements) and gripper roll, pitch.
- The messages of the other agents (`AgentMessage`, below), exchanged once per step.
- What is known by construction: N, its index, the grasp-point layout (`env.grasp_points`), the
  control period, the vehicle model (URDF) and the measurement-noise standard deviations.
  Never the payload's mass or COM, the odometry offsets, or any ground truth.

Per step, per agent (a row of `AgentBatch`)
--------------------------------------
1. `measure(obs_i) -> AgentMessage` (local): q, qdot -> `RobotModel.from_paper` -> (q, v), own
   odometry frame; the momentum observer(s) (`sosm` = SuperTwistingObserver, `first_order` =
   MomentumObserver, defaults of observers.py) with tau_applied -> tau_ext_hat; the grasp wrench
   lambda = -(J J^T)^-1 J tau_ext_hat (the formula of `grasp_wrench.grasp_wrench`, with the
   Jacobian computed once here and reused), force/moment ON the payload at the grasp point, in
   the agent's odometry axes; the gripper attitude R_e (`RobotModel.gripper_pose`) and twist in
   gripper axes (J_local v, equal to `RobotModel.gripper_twist`); the noise covariance of that
   twist (see "Angular-rate noise"); the wrench in payload axes (`payload_params.to_payload_axes`
   with gamma_i = `grasp_yaw` of the agent's latest rho estimate); the vertical grasp-point
   velocity (R_e v_e)_z. Pinocchio: from_paper (none), one evaluation of the observers' model
   terms (M, C, g; shared by both observers when both run), one frame Jacobian, one forward
   kinematics - once per agent per step, shared by every method.
2. `estimate(messages) -> AgentEstimates`: every configured method of this agent, fed with its own
   measurement and the messages of the others.

Messages (`AgentMessage`, agent j -> every agent, each step; the only coupling between agents)
---------------------------------------------------------------------------------------------
- gripper twist and tilt: NOT in the message - they reach the others through the env's
  observation (`others` slice), exactly as the env communicates them; the pipeline does not
  duplicate them.
- `f_z[observer]`: float, N, agent j's estimated vertical grasp force (vertical is common to all
  odometry frames) - the mass, force-share and eq. 33 COM inputs (the paper shares f_jz).
- `force_payload[observer]`, `moment_payload[observer]`: (3,) each, N / N m, agent j's grasp wrench
  in payload axes - the moment-inclusive and full-wrench COM inputs.
- `vel_z`: float, m/s, world-vertical velocity of j's grasp point (mass_accel, mass_rls regressors).
- `axes_valid`: bool, j's main rho estimate (from which its payload axes come) was valid when it
  measured; the COM methods are fed only when every message has it.
- `rho[name]`: (N, 3), m, j's latest estimate rho^j_k of each rho method (as of the end of the
  previous step) - agent i uses row i, rho^j_i, in the paper's consensus term |rho^i_j| - |rho^j_i|.
Same-step exchange: every agent measures first, then every agent estimates with all the messages
of that step (the env's `others` slice is of the same step too); the rho rows are one step old.

Angular-rate noise (for rho_lsq's compensation and the PE monitors)
------------------------------------------------------------------
Cov[v] of the Pinocchio velocity from qdot's noise (std `env.noise.qdot_std`, independent per
component): linear rows R^T diag(s_xyz^2) R; angular rows E diag(s_rpy^2) E^T with E the Euler-rate
matrix at the measured attitude (body rates = E * Euler rates); joint rows diag(s_eta^2); then the
gripper twist covariance J_local Cov[v] J_local^T. Approximation: first order in the noise with R,
E and J evaluated at the measured (noisy) q, and the effect of the q noise on the twist (through
R, E and J) neglected; the omega-omega block is `omega_cov`, the omega-v block `omega_vel_cov`.
Without noise both are None (no compensation).

Configuration (`PipelineConfig`)
-------------------------------
observer: "sosm" | "first_order" - feeds the main force-fed methods and the reported grasp wrench.
heading, rho, mass, com, shares: registry names (`registry.available(quantity)`).
extra: more registry names run side by side on the same data; each extra force-fed method is fed
by its registry spec's observer (e.g. mass_first_order by the first-order observer), run only if
some method needs it. options: {name: {constructor kwargs}} overrides (passed to registry.create).
observer_options: {"sosm": {...}, "first_order": {...}} observer constructor kwargs.
rho_headings: {rho method: heading method} - the heading that feeds that rho method (default
{}: every rho method takes the main heading); each heading named is run. com_arms: "layout"
(default) - the closed-form COM methods (com_eq33, com_moment) use the known grasp layout's arms
r^g_j = l_j - l_bar; "estimated" - the arms from the agent's own main rho estimate, r^g_j =
Rz(gamma_i) (rho^i_j - mean_k rho^i_k) with z = 0 (eq. 30's r_j = rho^i_j - r_g - o_g, the paper's
own chain; gamma_i the payload axes' yaw, below). feeds: {method: observer} - overrides the
observer that feeds a force-fed method (e.g. {"mass_ref4": "first_order"}). cross_cov (default
True): pass the own twist noise's omega-v cross-covariance to the rho methods that take it
(False: an ablation of that compensation term).
statics_in_transport (default True): the mass and COM methods - static force balances - are fed
only in the mission's transport phase (the observation's `phase` slice), not during the PE swing,
which violates them: measured (noise-free, 10 deg tilt swing, three_triangle) mass errors of 30-70 %
during the swing, and mass_rls carrying a 30-40 % bias long after it when fed from the start. With
False they are fed from the observer's settling on.
Presets: `paper()` (sosm + heading_paper + rho_paper + mass_paper + com_eq33 + shares_paper),
`paper_setting()` (Table 2's `--setting paper`: the same with eq. 17 ungated, COM arms from the
estimated rho, ref. [4] fed by the first-order momentum residual, our rho methods on heading_lsq),
`first_order()` (the same with the first-order observer and mass_first_order), `improved()`
(sosm + heading_lsq + rho_lsq + mass_paper + com_moment + shares_paper; see its docstring).

Outputs
-------
`TeamEstimates.agents[i]` - `AgentEstimates` of agent i (main methods); `TeamEstimates.methods[name]`
- `MethodEstimates` of every method run (main and extra): `values[i]` agent i's estimate (the same
shape as the quantity's field of `AgentEstimates`), `valid` (N,) bool.

Shared work (same values as every method run alone through its public `update`; tests/
test_estimation_speed_equivalence.py checks a row bit for bit, tests/test_pipeline_batch.py K
teams against K single teams): one `BatchRobotModel.terms` pass per step gives the kinematics and
both observers' model terms for every row; each method is called once per step for all rows;
rho_others is formed only for the methods that read it. The mass, COM and shares methods are fed
under per-row masks (settled, transport, payload axes valid): where only some rows are fed, their
per-row state arrays are saved and the other rows put back (`_masked`).

Validity (`AgentEstimates.valid`, quantity -> bool; "settled" = `SETTLE_TIME[observer]` s since
reset, before which the force-fed methods are not fed at all, so that the observer's start-up
transient does not enter their running sums - measured: mass_rls 6 % low on two_bar without this):
- heading: the heading estimator's `valid` (every pair has enough tilt samples) and the main rho
  method's PE monitor latched (the tilt the heading needs comes from the manoeuvre; before it, its
  samples are the hover's residual tilt).
- rho: the PE monitor has seen eq. 18 hold (latched) and heading valid. centroid: rho valid.
- mass, shares: the estimator's `valid` and settled (mass with statics_in_transport: fed, hence
  valid, only from the transport phase on).
- com: the estimator's `valid`, settled, and every agent's payload axes valid (they come from its
  rho; the COM methods are fed only while they are), from the transport phase on as mass.
- grasp_wrench: settled.
Validity says the estimator has had its excitation, not that it is accurate: with the paper's
noise the flags can be true while heading and rho are far off (measured: three_triangle, yaw-only
swing, paper noise, seed 1: every flag true from 9.0 s, heading 35 deg and rho 1.7 m off at 12 s).
"""

from __future__ import annotations

import dataclasses
import types
from typing import Any, Mapping

import numpy as np

from coop_aerial_env.batching import row_mask
from coop_aerial_env.dynamics.batch_model import BatchRobotModel
from coop_aerial_env.estimation import registry
from coop_aerial_env.estimation.observers import DEFAULT_FIRST_ORDER_GAIN, MomentumObserver, SuperTwistingObserver
from coop_aerial_env.sim.rotations import roll_pitch_batch

__all__ = ["AgentBatch", "AgentEstimates", "AgentEstimator", "AgentMessage", "BatchEstimates",
           "BatchEstimationPipeline", "EstimationPipeline", "Messages", "MethodEstimates", "OBSERVERS",
           "PipelineConfig", "TeamEstimates"]

OBSERVERS = ("sosm", "first_order")
COM_ARMS = ("layout", "estimated")
_ARM_COM = ("com_eq33", "com_moment")  # the closed-form COM methods whose arms com_arms sets
_MAIN = ("heading", "rho", "mass", "com", "shares")
# s after reset before a force-fed estimate counts as valid: the observers start at tau_ext = 0.
# first_order: 3 time constants of the default gain (e^-3 = 5 % left); sosm: its linear part has a
# 3.2 rad/s natural frequency (critically damped, observers.py): ~3 / 3.2 s, rounded up.
SETTLE_TIME = types.MappingProxyType({"sosm": 1.0, "first_order": 3.0 / DEFAULT_FIRST_ORDER_GAIN})
# rad: floor of the attitude noise used for the heading estimators' tilt gate (k_tilt = 3 times it).
# Noise-free, the hovering grippers still tilt 0.6-1.3 mrad (measured at the start of two_bar) from
# the closed chain's statics and the grasp constraints' compliance; that tilt's direction is not a
# common one, so samples below the gate are not used.
MIN_ATTITUDE_NOISE = 1e-3


def _empty() -> Mapping:
    return types.MappingProxyType({})


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """Which methods the pipeline runs (see the module docstring). Names are registry names."""

    observer: str = "sosm"
    heading: str = "heading_paper"
    rho: str = "rho_paper"
    mass: str = "mass_paper"
    com: str = "com_eq33"
    shares: str = "shares_paper"
    extra: tuple = ()
    options: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=_empty)
    observer_options: Mapping[str, Mapping[str, Any]] = dataclasses.field(default_factory=_empty)
    statics_in_transport: bool = True
    rho_headings: Mapping[str, str] = dataclasses.field(default_factory=_empty)
    com_arms: str = "layout"
    feeds: Mapping[str, str] = dataclasses.field(default_factory=_empty)
    cross_cov: bool = True

    def __post_init__(self) -> None:
        if self.observer not in OBSERVERS:
            raise ValueError(f"observer must be one of {OBSERVERS}, got {self.observer!r}")
        for q in _MAIN:
            name = getattr(self, q)
            spec = registry.get(name)
            if spec.quantity != q:
                raise ValueError(f"{q}={name!r} estimates {spec.quantity}, not {q}")
        object.__setattr__(self, "extra", tuple(self.extra))
        for name in self.extra:
            registry.get(name)
        bad = [k for k in self.observer_options if k not in OBSERVERS]
        if bad:
            raise ValueError(f"observer_options keys must be in {OBSERVERS}, got {bad}")
        unknown = [k for k in self.options if k not in self.method_names]
        if unknown:
            raise ValueError(f"options given for methods not configured: {unknown}")
        object.__setattr__(self, "rho_headings", types.MappingProxyType(dict(self.rho_headings)))
        object.__setattr__(self, "feeds", types.MappingProxyType(dict(self.feeds)))
        for r, h in self.rho_headings.items():
            if registry.get(r).quantity != "rho" or registry.get(h).quantity != "heading":
                raise ValueError(f"rho_headings maps rho methods to heading methods, got {r!r}: {h!r}")
        if self.com_arms not in COM_ARMS:
            raise ValueError(f"com_arms must be one of {COM_ARMS}, got {self.com_arms!r}")
        for name, kind in self.feeds.items():
            if kind not in OBSERVERS or registry.get(name).observer is None:
                raise ValueError(f"feeds maps force-fed methods to one of {OBSERVERS}, got {name!r}: {kind!r}")

    @property
    def method_names(self) -> tuple:
        """Every method run: the five main ones, then the extras (duplicates dropped)."""
        names = [getattr(self, q) for q in _MAIN]
        return tuple(dict.fromkeys(names + list(self.extra) + list(self.rho_headings.values())))

    def observer_of(self, name: str) -> str | None:
        """The observer whose forces feed method `name` (None: kinematic method)."""
        spec = registry.get(name)
        if spec.observer is None:
            return None
        if name in self.feeds:
            return self.feeds[name]
        if name in (self.mass, self.com, self.shares):
            return self.observer
        return spec.observer

    @property
    def observers_needed(self) -> tuple:
        need = {self.observer} | {self.observer_of(n) for n in self.method_names}
        return tuple(o for o in OBSERVERS if o in need)

    @classmethod
    def paper(cls, **kw) -> "PipelineConfig":
        """The paper's pipeline (corrected): super-twisting observer, eqs. 12, 15-17, 29, 33."""
        return cls(observer="sosm", heading="heading_paper", rho="rho_paper", mass="mass_paper",
                   com="com_eq33", shares="shares_paper", **kw)

    @classmethod
    def paper_setting(cls, **kw) -> "PipelineConfig":
        """Table 2's `--setting paper` (baselines/evaluation/table2.py): the paper's chain as it
        describes it - super-twisting observer, the paper's heading (eq. 12, corrected) feeding
        the paper's rho law (eqs. 15-17 corrected) stepping at every sample (no PE gate: eq. 17
        has none; eq. 18 only says when it converges), eq. 29 mass, eq. 33 COM on the arms of
        the estimated rho (eq. 30), c_i of Section 5.2. Ref. [4] (the uniform-share adaptive
        law, mass from each robot's own state) is fed by the first-order momentum residual of the
        robot's own state rather than the super-twisting observer of this paper. Our rho methods,
        run beside it, keep their own heading (heading_lsq)."""
        kw.setdefault("options", {"rho_paper": {"gate": "none"}})
        ours = ("rho_lsq", "rho_lsq_plain", "rho_lsq_filtered", "rho_layout")
        kw.setdefault("rho_headings", {r: "heading_lsq" for r in ours if r in kw.get("extra", ())})
        kw.setdefault("com_arms", "estimated")
        kw.setdefault("feeds", {"mass_ref4": "first_order"})
        return cls(observer="sosm", heading="heading_paper", rho="rho_paper", mass="mass_paper",
                   com="com_eq33", shares="shares_paper", **kw)

    @classmethod
    def first_order(cls, **kw) -> "PipelineConfig":
        """The same with the first-order momentum observer (the ref. [14] comparator)."""
        return cls(observer="first_order", heading="heading_paper", rho="rho_paper",
                   mass="mass_first_order", com="com_eq33", shares="shares_paper", **kw)

    @classmethod
    def improved(cls, **kw) -> "PipelineConfig":
        """The best measured: super-twisting observer, LSQ heading, the known-configuration rho
        (`rho_layout`), eq. 29 mass, moment-inclusive COM.

        rho: `rho_layout` uses the known grasp layout (the paper's assumption 3) and estimates one
        angle per agent from the velocity constraint; under the paper's noise the measurement-only
        fits cannot reach 0.05 m on the excitation the team flies (their Cramer-Rao floor is
        0.056-0.064 m per axis on three_triangle; docs/results.md "Table 2 redone side by side"), so the measurement-only
        `rho_lsq_filtered` is the one to run beside it (`extra`). The COM methods take their payload
        axes from this main rho.

        Mass: eq. 29 (mass_paper) measured best of the registry's mass methods on the flown
        missions of tests/test_estimators_flown.py: noise-free it meets 1 % in every episode one
        second before the end of a 10 s flight, while mass_rls is off by 1-33 % (the super-
        twisting observer, whose default derivative bound of 2 N/s the tilted swing's force rates
        exceed, needs ~3 s after the swing to catch up - measured 3.4 N too much in the first
        transport second on four_point_flown - and an integrating estimator keeps that error);
        with the paper's noise (three_triangle, tilted swing, last 2 s of 10) their rms errors were
        5.9 % (eq. 29), 5.8 % (mass_accel), 14.6 % (mass_rls)."""
        return cls(observer="sosm", heading="heading_lsq", rho="rho_layout", mass="mass_paper",
                   com="com_moment", shares="shares_paper", **kw)


@dataclasses.dataclass
class AgentMessage:
    """What agent `sender` sends every other agent after `measure` (see the module docstring)."""

    sender: int
    f_z: dict            # observer -> float, N
    force_payload: dict  # observer -> (3,) N, payload axes
    moment_payload: dict  # observer -> (3,) N m, payload axes
    vel_z: float         # m/s, world vertical
    rho: dict            # rho method name -> (N, 3) m, rho^sender_k in Sigma_{e,sender}
    axes_valid: bool     # the sender's rho (hence its payload axes) was valid when it measured


@dataclasses.dataclass
class Messages:
    """The messages of B senders (rows), arrays with a leading axis B; the fields of
    `AgentMessage` (f_z[obs] (B,), force_payload[obs], moment_payload[obs] (B, 3), vel_z (B,),
    rho[name] (B, N, 3), axes_valid (B,) bool). `team(n)` regroups rows b = k N + i as (K, N, ...)."""

    f_z: dict
    force_payload: dict
    moment_payload: dict
    vel_z: np.ndarray
    rho: dict
    axes_valid: np.ndarray

    def team(self, n: int) -> "Messages":
        def g(a):
            return a.reshape((-1, n) + a.shape[1:])
        return Messages({k: g(v) for k, v in self.f_z.items()}, {k: g(v) for k, v in self.force_payload.items()},
                        {k: g(v) for k, v in self.moment_payload.items()}, g(self.vel_z),
                        {k: g(v) for k, v in self.rho.items()}, g(self.axes_valid))

    def row(self, b: int) -> AgentMessage:
        """Row b (a sender of index `b % N` in its team) as an `AgentMessage` with sender b."""
        return AgentMessage(b, {k: float(v[b]) for k, v in self.f_z.items()},
                            {k: v[b].copy() for k, v in self.force_payload.items()},
                            {k: v[b].copy() for k, v in self.moment_payload.items()}, float(self.vel_z[b]),
                            {k: v[b].copy() for k, v in self.rho.items()}, bool(self.axes_valid[b]))

    @classmethod
    def of(cls, messages) -> "Messages":
        """A list of `AgentMessage`s (one team, sender order) as a Messages of N rows."""
        m0 = messages[0]
        return cls({k: np.array([m.f_z[k] for m in messages]) for k in m0.f_z},
                   {k: np.array([m.force_payload[k] for m in messages]) for k in m0.force_payload},
                   {k: np.array([m.moment_payload[k] for m in messages]) for k in m0.moment_payload},
                   np.array([m.vel_z for m in messages], dtype=float),
                   {k: np.array([m.rho[k] for m in messages]) for k in m0.rho},
                   np.array([m.axes_valid for m in messages], dtype=bool))


@dataclasses.dataclass
class AgentEstimates:
    """One agent's estimates (main methods). SI units; frames as stated.

    mass: kg. com: (2,) m, payload frame, from the geometric centroid. rho: (N, 3) m, row j =
    rho^i_j in the agent's gripper frame. heading: (N,) rad, psi^i_j. shares: (N,) c_j.
    centroid: (3,) m, r_g = mean_j rho^i_j, the grasp points' centroid from this agent's gripper,
    in its gripper frame. grasp_force, grasp_moment: (3,) N, N m, this agent's own grasp wrench on
    the payload, its odometry axes (config.observer). valid: quantity -> bool.
    """

    mass: float
    com: np.ndarray
    rho: np.ndarray
    heading: np.ndarray
    shares: np.ndarray
    centroid: np.ndarray
    grasp_force: np.ndarray
    grasp_moment: np.ndarray
    valid: dict


@dataclasses.dataclass
class MethodEstimates:
    """One method's estimates over the team: values[i] (agent i's), valid (N,) bool."""

    name: str
    quantity: str
    values: list
    valid: np.ndarray

    def __getitem__(self, i: int):
        return self.values[i]


@dataclasses.dataclass
class TeamEstimates:
    """agents[i]: `AgentEstimates`; methods[name]: `MethodEstimates`; time: s since reset."""

    agents: list
    methods: dict
    time: float


_FIELDS = ("mass", "com", "rho", "heading", "shares", "centroid", "grasp_force", "grasp_moment")


@dataclasses.dataclass
class BatchEstimates:
    """The main estimates of K teams x N agents (arrays (K, N, ...); fields as `AgentEstimates`):
    mass (K, N) kg; com (K, N, 2) m payload frame; rho (K, N, N, 3) m, [k, i, j] = rho^i_j in agent
    i's gripper frame; heading (K, N, N) rad psi^i_j; shares (K, N, N) c_j as agent i estimates
    them; centroid (K, N, 3) m own gripper frame; grasp_force, grasp_moment (K, N, 3) N, N m, own
    odometry axes; valid {quantity: (K, N) bool}; methods {name: (values (K, N, ...), valid (K, N))}
    of every method run; time (K,) s since each team's reset."""

    mass: np.ndarray
    com: np.ndarray
    rho: np.ndarray
    heading: np.ndarray
    shares: np.ndarray
    centroid: np.ndarray
    grasp_force: np.ndarray
    grasp_moment: np.ndarray
    valid: dict
    methods: dict
    time: np.ndarray

    def team(self, k: int, quantities: Mapping[str, str]) -> TeamEstimates:
        """Team k as `TeamEstimates` (today's per-agent form; `quantities` name -> quantity)."""
        n = self.mass.shape[1]
        agents = []
        for i in range(n):
            f = {name: getattr(self, name)[k, i] for name in _FIELDS}
            f["mass"] = float(f["mass"])
            agents.append(AgentEstimates(**f, valid={q: bool(v[k, i]) for q, v in self.valid.items()}))
        methods = {}
        for name, (values, valid) in self.methods.items():
            q = quantities[name]
            vals = [float(values[k, i]) for i in range(n)] if q == "mass" else [values[k, i] for i in range(n)]
            methods[name] = MethodEstimates(name, q, vals, valid[k].copy())
        return TeamEstimates(agents, methods, float(self.time[k]))


def _state_arrays(obj, b: int, depth: int = 0, seen=None) -> list:
    """(holder, attribute name) of every (b, ...) ndarray reachable from obj's attributes (nested
    helper objects of this package to depth 3): the per-row state of a batched estimator."""
    seen = set() if seen is None else seen
    if id(obj) in seen or depth > 3 or not hasattr(obj, "__dict__"):
        return []
    seen.add(id(obj))
    out = []
    for name, val in vars(obj).items():
        if isinstance(val, np.ndarray):
            if val.ndim and val.shape[0] == b and val.flags.writeable:
                out.append((obj, name))
        elif type(val).__module__.startswith("coop_aerial_env"):
            out += _state_arrays(val, b, depth + 1, seen)
    return out


def _masked(est, rows: np.ndarray, call) -> None:
    """Run `call()` (a batched update of `est`) so that only the rows where `rows` is True change.

    Every row updated: the call. None: nothing. Some: the per-row state arrays of `est` (see
    `_state_arrays`) are saved, the call runs on every row, and the other rows are put back."""
    if rows.all():
        call()
        return
    if not rows.any():
        return
    keep = ~rows
    saved = [(h, n, getattr(h, n)[keep].copy()) for h, n in _state_arrays(est, len(rows))]
    call()
    for h, n, old in saved:
        arr = getattr(h, n)
        if not (isinstance(arr, np.ndarray) and arr.shape[0] == len(rows)):
            raise TypeError(f"{type(est).__name__}.{n}: its per-row state changed shape in a masked update")
        if not arr.flags.writeable:
            arr = arr.copy()
            setattr(h, n, arr)
        arr[keep] = old


def _euler_R_E(rpy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, 3, 3) R = Rz(psi) Ry(theta) Rx(phi) and the Euler-rate matrix E (body rates = E rpy_dot)
    of (B, 3) ZYX angles (`sim.rotations.euler_to_matrix`, `euler_rate_matrix`)."""
    c, s = np.cos(rpy), np.sin(rpy)
    cf, ct, cp = c[:, 0], c[:, 1], c[:, 2]
    sf, st, sp = s[:, 0], s[:, 1], s[:, 2]
    b = len(rpy)
    R = np.empty((b, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -st, ct * sf, ct * cf
    E = np.zeros((b, 3, 3))
    E[:, 0, 0], E[:, 0, 2] = 1.0, -st
    E[:, 1, 1], E[:, 1, 2] = cf, sf * ct
    E[:, 2, 1], E[:, 2, 2] = -sf, cf * ct
    return R, E


@dataclasses.dataclass
class _Measurement:
    """Agent-local data of one step of B agents (never sent)."""

    R_e: np.ndarray        # (B, 3, 3) odometry <- gripper
    v_e: np.ndarray        # (B, 3) m/s gripper axes
    w_e: np.ndarray        # (B, 3) rad/s gripper axes
    transport: np.ndarray  # (B,) bool: the observation's phase slice says transport
    force: dict            # observer -> (B, 3) N odometry axes
    moment: dict           # observer -> (B, 3) N m odometry axes
    omega_cov: Any         # (B, 3, 3) or None
    omega_vel_cov: Any     # (B, 3, 3) or None
    v_others: np.ndarray   # (B, N, 3) row j: agent j's gripper linear velocity (own row: own)
    w_others: np.ndarray   # (B, N, 3)
    tilts: np.ndarray      # (B, N, 2)


class AgentBatch:
    """B agents' estimators (rows; each sees only its own observation vector and its team's
    messages). Row b is agent `agent_index[b]` of an N-agent team with grasp layout `layout`.

    Args:
        agent_index: (B,) ints i (0 = leader). n_agents: N. layout: (N, 3) grasp points, payload
        frame, m, or (B, N, 3) each row its team's (teams of one size, different layouts).
        dt: control period, s. obs_slices: name -> slice of the observation vector.
        q_std, qdot_std: (8,) measurement-noise stds (paper form; `env.noise`).
        config: `PipelineConfig`. urdf_path: the vehicle URDF (None: the package's).
    """

    def __init__(self, agent_index, n_agents: int, layout, dt: float, obs_slices: Mapping[str, slice],
                 q_std, qdot_std, config: PipelineConfig, urdf_path=None):
        self.n = int(n_agents)
        self.index = np.asarray(agent_index, dtype=np.intp).reshape(-1)
        self.b = len(self.index)
        if self.b < 1 or np.any((self.index < 0) | (self.index >= self.n)):
            raise ValueError(f"agent_index must be (B,) ints in [0, {self.n}), got {agent_index!r}")
        self.layout = np.array(layout, dtype=float)
        if self.layout.shape not in ((self.n, 3), (self.b, self.n, 3)):
            raise ValueError(f"layout must be shape ({self.n}, 3) or ({self.b}, {self.n}, 3), currently "
                             f"{self.layout.shape}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        self.dt, self.config = float(dt), config
        self.slices = dict(obs_slices)
        self.model = BatchRobotModel(urdf_path)
        self.q_std, self.qdot_std = np.asarray(q_std, float), np.asarray(qdot_std, float)
        self._noisy = bool(np.any(self.qdot_std > 0))
        self._qd_var = self.qdot_std ** 2
        att_noise = max(float(np.max(self.q_std[3:5])), MIN_ATTITUDE_NOISE)
        ctx = registry.EstimatorContext(n_agents=self.n, agent_index=self.index, layout=self.layout,
                                        attitude_noise=att_noise, batch=self.b)
        self.methods = {name: registry.create(name, ctx, **dict(config.options.get(name, {})))
                        for name in config.method_names}
        self.quantity = {name: registry.get(name).quantity for name in self.methods}
        self.feed = {name: config.observer_of(name) for name in self.methods}
        by_q = {q: [n for n, qq in self.quantity.items() if qq == q] for q in registry.QUANTITIES}
        self._heading_names = by_q["heading"]
        self._rho_list = [(n, self.methods[n], hasattr(self.methods[n], "omega_vel_cov"),
                           bool(getattr(self.methods[n], "uses_rho_others", True))) for n in by_q["rho"]]
        self._static_list = [(n, self.methods[n], self.quantity[n], self.feed[n], SETTLE_TIME[self.feed[n]])
                             for n in self.methods if self.quantity[n] in ("mass", "shares", "com")]
        self._observers = {}
        for kind in config.observers_needed:
            kw = dict(config.observer_options.get(kind, {}))
            cls = SuperTwistingObserver if kind == "sosm" else MomentumObserver
            self._observers[kind] = cls(self.model, batch=self.b, **kw)
        # row b's others, in index order: the env's `others` slice lists agents j != i ascending
        others = np.array([[j for j in range(self.n) if j != i] for i in range(self.n)], dtype=np.intp)
        self._others = others[self.index]                             # (B, N-1)
        self._rows = np.arange(self.b)
        lay = np.broadcast_to(self.layout, (self.b, self.n, 3))
        self._d = lay - lay[self._rows, self.index][:, None, :]  # (B, N, 3) l_j - l_i
        self._sl = tuple(self.slices[k] for k in ("q", "qdot", "tau_applied", "others", "phase"))
        self._nan = np.full((self.b, 3), np.nan)
        self.time = np.zeros(self.b)
        self._meas: _Measurement | None = None
        self._rho_ok = np.zeros(self.b, dtype=bool)

    # ------------------------------------------------------------------ helpers
    def _obs(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=float)
        if obs.ndim != 2 or obs.shape[0] != self.b:
            raise ValueError(f"obs must be shape ({self.b}, D), currently {obs.shape}")
        return obs

    def reset(self, obs, rows=None) -> None:
        """Start an episode for the rows (None: all; else a (B,) bool mask) from their first
        observations (observers at tau_ext = 0); the other rows go on."""
        obs = self._obs(obs)
        mask = row_mask(rows, self.b)
        sl_q, sl_qd = self._sl[0], self._sl[1]
        q, v = self.model.from_paper(obs[:, sl_q], obs[:, sl_qd])
        for ob in self._observers.values():
            ob.reset(q, v, rows=mask)
        for est in self.methods.values():
            est.reset(rows=mask)
        self.time[mask] = 0.0
        self._rho_ok[mask] = False

    def _twist_cov(self, rpy, J_local):
        """(omega_cov, omega_vel_cov) (B, 3, 3) of the gripper twist noise (module docstring)."""
        if not self._noisy:
            return None, None
        R, E = _euler_R_E(rpy)
        var = self._qd_var
        cov_v = np.zeros((self.b, 8, 8))
        cov_v[:, :3, :3] = (R.transpose(0, 2, 1) * var[:3]) @ R
        cov_v[:, 3:6, 3:6] = (E * var[3:6]) @ E.transpose(0, 2, 1)
        cov_v[:, 6, 6], cov_v[:, 7, 7] = var[6], var[7]
        c = J_local @ cov_v @ J_local.transpose(0, 2, 1)
        return c[:, 3:, 3:], c[:, 3:, :3]

    # ------------------------------------------------------------------ phase 1: local
    def measure(self, obs) -> Messages:
        """Process every row's observation of the step just taken; return the rows' messages."""
        obs = self._obs(obs)
        sl_q, sl_qd, sl_tau, sl_oth, sl_phase = self._sl
        qp, qdp, tau = obs[:, sl_q], obs[:, sl_qd], obs[:, sl_tau]
        q, v = self.model.from_paper(qp, qdp)
        if self._observers:  # one model pass: the kinematics and the observers' terms (once for both)
            all_terms = self.model.terms(q, v)
            kin, terms = all_terms.kinematics, (all_terms.momentum, all_terms.beta)
        else:
            kin, terms = self.model.kinematics(q, v), None
        J, R_e = kin.jacobian, kin.rotation
        forces, moments = {}, {}
        JJt = J @ J.transpose(0, 2, 1)
        for kind, ob in self._observers.items():
            tau_ext = ob.update(q, v, tau, self.dt, terms=terms)
            lam = -np.linalg.solve(JJt, (J @ tau_ext[:, :, None]))[:, :, 0]  # grasp_wrench's formula
            forces[kind], moments[kind] = lam[:, :3], lam[:, 3:]
        twist = kin.twist_local
        v_e, w_e = twist[:, :3], twist[:, 3:]
        omega_cov, omega_vel_cov = self._twist_cov(qp[:, 3:6], kin.jacobian_local)
        # the others' communicated twists and tilts (env's `others` slice, same step)
        oth = obs[:, sl_oth].reshape(self.b, self.n - 1, 8)
        n, rows, dest = self.n, self._rows[:, None], self._others
        v_o, w_o, tilts = np.empty((self.b, n, 3)), np.empty((self.b, n, 3)), np.empty((self.b, n, 2))
        v_o[rows, dest], w_o[rows, dest], tilts[rows, dest] = oth[:, :, :3], oth[:, :, 3:6], oth[:, :, 6:8]
        own = self._rows, self.index
        v_o[own], w_o[own] = v_e, w_e
        tilts[own] = roll_pitch_batch(R_e)  # = matrix_to_euler(R_e)[:2]
        transport = obs[:, sl_phase][:, 1] > 0.5
        self._meas = _Measurement(R_e, v_e, w_e, transport, forces, moments, omega_cov,
                                  omega_vel_cov, v_o, w_o, tilts)
        # payload axes: w_P = Rz(gamma_i) R_e^T w (pp.grasp_yaw, pp.to_payload_axes), gamma_i from
        # this row's latest main rho estimate
        r = self.methods[self.config.rho].estimate
        d = self._d
        gamma = np.arctan2((r[:, :, 0] * d[:, :, 1] - r[:, :, 1] * d[:, :, 0]).sum(axis=1),
                           (r[:, :, 0] * d[:, :, 0] + r[:, :, 1] * d[:, :, 1]).sum(axis=1))
        c, s = np.cos(gamma), np.sin(gamma)
        Rz = np.zeros((self.b, 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
        self._Rz_pay = Rz  # payload axes <- gripper axes (com_arms="estimated")
        to_pay = Rz @ R_e.transpose(0, 2, 1)  # payload axes <- odometry axes
        fp = {k: (to_pay @ f[:, :, None])[:, :, 0] for k, f in forces.items()}
        mp = {k: (to_pay @ m[:, :, None])[:, :, 0] for k, m in moments.items()}
        vel_z = (R_e[:, 2, :] * v_e).sum(axis=1)  # (R_e v_e)_z, world vertical
        rho_msg = {name: est.estimate for name, est, _, _ in self._rho_list}
        return Messages({k: f[:, 2].copy() for k, f in forces.items()}, fp, mp, vel_z, rho_msg,
                        self._rho_ok.copy())

    # ------------------------------------------------------------------ phase 2: estimators
    def estimate(self, team: Messages) -> dict:
        """Run every method with this step's messages: `team` holds, for each row b, the N
        messages of row b's team in sender order (arrays (B, N, ...)). Returns {name: (value (B,
        ...), valid (B,) bool)} of every method and the main quantities' validity under
        "_valid" (quantity -> (B,) bool)."""
        m = self._meas
        if m is None:
            raise RuntimeError("AgentBatch.estimate called before measure()")
        dt, cfg, methods = self.dt, self.config, self.methods
        self.time += dt
        time = self.time
        out: dict[str, tuple] = {}
        # heading first (rho uses it)
        pe_reached = methods[cfg.rho].pe.reached  # (B,) as of the previous step
        for name in self._heading_names:
            est = methods[name]
            est.update(m.R_e, m.tilts, dt)
            out[name] = (est.estimate, est.valid & pe_reached)
        psi_main = methods[cfg.heading].estimate
        heading_ok = out[cfg.heading][1]
        for name, est, takes_vel_cov, uses_ro in self._rho_list:
            h = cfg.rho_headings.get(name, cfg.heading)
            psi, h_ok = (psi_main, heading_ok) if h == cfg.heading else (methods[h].estimate, out[h][1])
            ro = None
            if uses_ro:  # row j: rho^j_i, sender j's estimate of its distance to this row's agent
                ro = team.rho[name][self._rows, :, self.index].copy()
                ro[self._rows, self.index] = np.nan
            kw = {"omega_vel_cov": m.omega_vel_cov} if (takes_vel_cov and m.omega_vel_cov is not None
                                                         and cfg.cross_cov) else {}
            est.update(m.v_e, m.w_e, m.v_others, m.w_others, psi, dt, rho_others=ro, omega_cov=m.omega_cov, **kw)
            out[name] = (est.estimate, est.valid & h_ok)
        if cfg.com_arms == "estimated":  # eq. 30: r_j = rho^i_j - r_g, in payload axes, flat (z = 0)
            rho = methods[cfg.rho].estimate
            arms = (rho - rho.mean(axis=1, keepdims=True)) @ self._Rz_pay.transpose(0, 2, 1)
            arms[:, :, 2] = 0.0
            for name in _ARM_COM:
                if name in methods:
                    methods[name]._r = arms
        static_any = m.transport | (not cfg.statics_in_transport)
        axes_ok = team.axes_valid.all(axis=1)
        for name, est, q, kind, settle in self._static_list:
            settled = time >= settle
            fed = settled & (static_any | (q == "shares"))
            if q == "com":
                fed = fed & axes_ok  # payload axes (from rho) mean nothing before rho is valid
                _masked(est, fed, lambda: est.update(team.force_payload[kind], team.moment_payload[kind], dt))
                out[name] = (est.estimate, fed)  # validity below (needs rho's)
            elif q == "mass":
                _masked(est, fed, lambda: est.update(team.f_z[kind], dt, vel_z=team.vel_z))
                out[name] = (est.estimate, est.valid & settled & fed)
            else:
                _masked(est, fed, lambda: est.update(team.f_z[kind], dt))
                out[name] = (est.estimate, est.valid & settled & fed)
        rho_ok = out[cfg.rho][1]
        self._rho_ok = rho_ok.copy()  # this step's payload axes came from the previous rho estimate
        for name, est, q, kind, settle in self._static_list:
            if q == "com":
                out[name] = (out[name][0], est.valid & (time >= settle) & rho_ok & out[name][1])
        out["_valid"] = {"heading": heading_ok, "rho": rho_ok, "centroid": rho_ok, "mass": out[cfg.mass][1],
                         "com": out[cfg.com][1], "shares": out[cfg.shares][1],
                         "grasp_wrench": time >= SETTLE_TIME[cfg.observer]}
        return out

    def main(self, out: dict) -> dict:
        """The `AgentEstimates` fields of `estimate`'s result, arrays (B, ...)."""
        cfg, m, kind = self.config, self._meas, self.config.observer
        rho = out[cfg.rho][0]
        return {"mass": out[cfg.mass][0], "com": out[cfg.com][0], "rho": rho, "heading": out[cfg.heading][0],
                "shares": out[cfg.shares][0], "centroid": rho.mean(axis=1),
                "grasp_force": m.force[kind].copy(), "grasp_moment": m.moment[kind].copy()}


class AgentEstimator:
    """Agent i's estimators alone (an `AgentBatch` of one row): sees only its own observation
    vector and the messages of its team (`AgentMessage`s). Same args as before (model unused:
    the batched model of the vehicle URDF is built)."""

    def __init__(self, agent_index: int, n_agents: int, layout, dt: float, obs_slices: Mapping[str, slice],
                 q_std, qdot_std, config: PipelineConfig, model=None, urdf_path=None):
        self.i = int(agent_index)
        self._batch = AgentBatch([self.i], n_agents, layout, dt, obs_slices, q_std, qdot_std, config,
                                 urdf_path if urdf_path is not None else getattr(model, "urdf_path", None))
        self.n = self._batch.n

    @property
    def methods(self) -> dict:
        return self._batch.methods

    @property
    def time(self) -> float:
        return float(self._batch.time[0])

    def reset(self, obs) -> None:
        self._batch.reset(np.asarray(obs, dtype=float)[None])

    def measure(self, obs) -> AgentMessage:
        msg = self._batch.measure(np.asarray(obs, dtype=float)[None]).row(0)
        msg.sender = self.i
        return msg

    def estimate(self, messages) -> tuple[AgentEstimates, dict]:
        """(AgentEstimates of the main methods, {name: (value, valid)} of every method)."""
        if len(messages) != self.n or any(msg.sender != j for j, msg in enumerate(messages)):
            raise ValueError(f"messages must be the list of the {self.n} agents' messages in index order")
        team = Messages.of(messages)
        team = Messages(*(
            {k: v[None] for k, v in f.items()} if isinstance(f, dict) else f[None]
            for f in (team.f_z, team.force_payload, team.moment_payload, team.vel_z, team.rho, team.axes_valid)))
        out = self._batch.estimate(team)
        valid = out.pop("_valid")
        fields = {k: v[0] for k, v in self._batch.main(out).items()}
        fields["mass"] = float(fields["mass"])
        agent = AgentEstimates(**fields, valid={q: bool(v[0]) for q, v in valid.items()})
        return agent, {name: (float(v[0]) if self._batch.quantity[name] == "mass" else v[0], bool(ok[0]))
                       for name, (v, ok) in out.items()}


class BatchEstimationPipeline:
    """K teams of N agents, every agent's estimators run as one `AgentBatch` of K N rows (row b =
    k N + i), messages exchanged within each team.

    Args: n_teams K, n_agents N, layout (N, 3) grasp points (payload frame, m) or (K, N, 3) each
    team's (teams of one size with different layouts: the randomised family's), dt (s), obs_slices,
    q_std, qdot_std (the noise spec), config (`PipelineConfig`), urdf_path (None: the package's).
    `reset(obs (K, N, D), teams=None)`; `update(obs (K, N, D)) -> BatchEstimates`.
    """

    def __init__(self, n_teams: int, n_agents: int, layout, dt: float, obs_slices, q_std, qdot_std,
                 config: PipelineConfig | None = None, urdf_path=None):
        if int(n_teams) != n_teams or n_teams < 1:
            raise ValueError(f"n_teams must be an integer >= 1, got {n_teams!r}")
        self.k, self.n = int(n_teams), int(n_agents)
        self.config = config or PipelineConfig.paper()
        layout = np.asarray(layout, dtype=float)
        if layout.shape == (self.k, self.n, 3):
            layout = np.repeat(layout, self.n, axis=0)  # row b = k N + i: team k's layout
        elif layout.shape != (self.n, 3):
            raise ValueError(f"layout must be shape ({self.n}, 3) or ({self.k}, {self.n}, 3), currently {layout.shape}")
        self.agents = AgentBatch(np.tile(np.arange(self.n), self.k), self.n, layout, dt, obs_slices, q_std,
                                 qdot_std, self.config, urdf_path)
        self.quantity = dict(self.agents.quantity)
        self.messages: Messages | None = None

    @classmethod
    def for_env(cls, env, n_teams: int = 1, config: PipelineConfig | None = None) -> "BatchEstimationPipeline":
        """For K teams of `env`'s configuration (N, grasp points, dt, obs_slices, noise stds, URDF)."""
        return cls(n_teams, len(env.possible_agents), env.grasp_points, env.dt, env.obs_slices, env.noise.q_std,
                   env.noise.qdot_std, config, env.model.urdf_path)

    def _flat(self, obs) -> np.ndarray:
        obs = np.asarray(obs, dtype=float)
        if obs.ndim != 3 or obs.shape[:2] != (self.k, self.n):
            raise ValueError(f"obs must be shape ({self.k}, {self.n}, D), currently {obs.shape}")
        return obs.reshape(self.k * self.n, -1)

    def reset(self, obs, teams=None) -> None:
        """Start an episode for the teams (None: all; else a (K,) bool mask) from obs (K, N, D)."""
        mask = row_mask(teams, self.k, "teams")
        self.agents.reset(self._flat(obs), rows=np.repeat(mask, self.n))
        self.messages = None

    def update(self, obs) -> BatchEstimates:
        """One control step of every team: every agent measures, messages exchanged within each
        team, every agent estimates."""
        flat = self._flat(obs)
        self.messages = self.agents.measure(flat)
        team = self.messages.team(self.n)  # (K, N, ...)

        def rep(a):
            return np.repeat(a, self.n, axis=0)  # row b = k N + i gets team k's messages
        per_row = Messages({k: rep(v) for k, v in team.f_z.items()},
                           {k: rep(v) for k, v in team.force_payload.items()},
                           {k: rep(v) for k, v in team.moment_payload.items()}, rep(team.vel_z),
                           {k: rep(v) for k, v in team.rho.items()}, rep(team.axes_valid))
        out = self.agents.estimate(per_row)
        valid = out.pop("_valid")
        kn = (self.k, self.n)

        def g(a):
            return np.asarray(a).reshape(kn + np.shape(a)[1:])
        fields = {k: g(v) for k, v in self.agents.main(out).items()}
        return BatchEstimates(**fields, valid={q: g(v) for q, v in valid.items()},
                              methods={name: (g(v), g(ok)) for name, (v, ok) in out.items()},
                              time=self.agents.time[::self.n].copy())


class EstimationPipeline:
    """Every agent's estimators on one env's observations, messages passed between them: the K = 1
    view of `BatchEstimationPipeline` with today's dict-in, `TeamEstimates`-out API.

    Args: env (a `CoopAerialParallelEnv`; only its known configuration is read: N, grasp_points,
    dt, obs_slices, noise stds, the vehicle URDF), config (`PipelineConfig`, default `paper()`).
    """

    def __init__(self, env, config: PipelineConfig | None = None):
        self.config = config or PipelineConfig.paper()
        self.agent_names = list(env.possible_agents)
        self.n = len(self.agent_names)
        self.batch = BatchEstimationPipeline.for_env(env, 1, self.config)
        self._quantity = dict(self.batch.quantity)

    @property
    def messages(self) -> list[AgentMessage]:
        """This step's messages, one `AgentMessage` per agent (sender order)."""
        if self.batch.messages is None:
            return []
        return [self.batch.messages.row(i) for i in range(self.n)]

    def _stack(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.stack([np.asarray(obs[name], dtype=float) for name in self.agent_names])[None]

    def reset(self, obs: Mapping[str, np.ndarray]) -> None:
        """Start an episode from the env's reset observations {agent: obs}."""
        self.batch.reset(self._stack(obs))

    def update(self, obs: Mapping[str, np.ndarray]) -> TeamEstimates:
        """One control step: every agent measures, the messages are exchanged, every agent estimates."""
        return self.batch.update(self._stack(obs)).team(0, self._quantity)
