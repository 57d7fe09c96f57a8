"""The per-agent estimation pipeline: what each agent estimates from what a real agent has.

`EstimationPipeline(env, config)` runs one `AgentEstimator` per agent (decentralised) and passes
the messages between them; `reset(obs)` once per episode, then `update(obs) -> TeamEstimates`
after every env step.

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

Per step, per agent (`AgentEstimator`)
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
statics_in_transport (default True): the mass and COM methods - static force balances - are fed
only in the mission's transport phase (the observation's `phase` slice), not during the PE swing,
which violates them: measured (noise-free, 10 deg tilt swing, three_triangle) mass errors of 30-70 %
during the swing, and mass_rls carrying a 30-40 % bias long after it when fed from the start. With
False they are fed from the observer's settling on.
Presets: `paper()` (sosm + heading_paper + rho_paper + mass_paper + com_eq33 + shares_paper),
`first_order()` (the same with the first-order observer and mass_first_order), `improved()`
(sosm + heading_lsq + rho_lsq + mass_paper + com_moment + shares_paper; see its docstring).

Outputs
-------
`TeamEstimates.agents[i]` - `AgentEstimates` of agent i (main methods); `TeamEstimates.methods[name]`
- `MethodEstimates` of every method run (main and extra): `values[i]` agent i's estimate (the same
shape as the quantity's field of `AgentEstimates`), `valid` (N,) bool.

Shared work (same values as every method run alone through its public `update`; tests/
test_estimation_speed_equivalence.py checks it bit for bit): the rho methods of an agent get one
`rho.base._Step` per step (S(omega), S^T S, c = R_ij v_j - v_i, the rate-noise bias and the PE sample
formed once, the covariances checked once); RhoGradient, RhoRef10 and RhoLSQ without a
constructor covariance and with equal PE window and threshold share one `PEMonitor` (theirs see the
same samples); prefiltered fits in the same state (rho_lsq_filtered and rho_layout's inner fit)
share their prefilter's arrays; rho_others is formed only for the methods that read it.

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

from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.estimation import payload_params as pp
from coop_aerial_env.estimation import registry
from coop_aerial_env.estimation import rho as _rho
from coop_aerial_env.estimation.rho.base import _Step
from coop_aerial_env.estimation.rho.rate_noise import _as_cov
from coop_aerial_env.estimation.observers import DEFAULT_FIRST_ORDER_GAIN, MomentumObserver, SuperTwistingObserver
from coop_aerial_env.sim.rotations import euler_rate_matrix, euler_to_matrix

__all__ = ["AgentEstimates", "AgentEstimator", "AgentMessage", "EstimationPipeline", "MethodEstimates",
           "OBSERVERS", "PipelineConfig", "TeamEstimates"]

OBSERVERS = ("sosm", "first_order")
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

    @property
    def method_names(self) -> tuple:
        """Every method run: the five main ones, then the extras (duplicates dropped)."""
        names = [getattr(self, q) for q in _MAIN]
        return tuple(dict.fromkeys(names + list(self.extra)))

    def observer_of(self, name: str) -> str | None:
        """The observer whose forces feed method `name` (None: kinematic method)."""
        spec = registry.get(name)
        if spec.observer is None:
            return None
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


@dataclasses.dataclass
class _Measurement:
    """Agent-local data of one step (never sent)."""

    R_e: np.ndarray        # (3, 3) odometry <- gripper
    v_e: np.ndarray        # (3,) m/s gripper axes
    w_e: np.ndarray        # (3,) rad/s gripper axes
    tilt: np.ndarray       # (2,) own gripper roll, pitch, rad
    transport: bool        # the observation's phase slice says transport
    force: dict            # observer -> (3,) N odometry axes
    moment: dict           # observer -> (3,) N m odometry axes
    omega_cov: Any         # (3, 3) or None
    omega_vel_cov: Any     # (3, 3) or None
    v_others: np.ndarray   # (N, 3) row j: agent j's gripper linear velocity (own row: own)
    w_others: np.ndarray   # (N, 3)
    tilts: np.ndarray      # (N, 2)


class AgentEstimator:
    """Agent i's estimators; sees only its own observation vector and the messages.

    Args:
        agent_index: i (0 = leader). n_agents: N. layout: (N, 3) grasp points, payload frame, m.
        dt: control period, s. obs_slices: name -> slice of the observation vector.
        q_std, qdot_std: (8,) measurement-noise stds (paper form; `env.noise`).
        config: `PipelineConfig`. model: a `RobotModel` (one per agent: not thread-safe).
    """

    def __init__(self, agent_index: int, n_agents: int, layout, dt: float, obs_slices: Mapping[str, slice],
                 q_std, qdot_std, config: PipelineConfig, model: RobotModel | None = None):
        self.i, self.n = int(agent_index), int(n_agents)
        self.layout = np.array(layout, dtype=float)
        if self.layout.shape != (self.n, 3):
            raise ValueError(f"layout must be shape ({self.n}, 3), currently {self.layout.shape}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        self.dt, self.config = float(dt), config
        self.slices = dict(obs_slices)
        self.model = model or RobotModel()
        self.q_std, self.qdot_std = np.asarray(q_std, float), np.asarray(qdot_std, float)
        self._noisy = bool(np.any(self.qdot_std > 0))
        self._qd_var = self.qdot_std ** 2
        att_noise = max(float(np.max(self.q_std[3:5])), MIN_ATTITUDE_NOISE)
        ctx = registry.EstimatorContext(n_agents=self.n, agent_index=self.i, layout=self.layout,
                                        attitude_noise=att_noise)
        self.methods = {name: registry.create(name, ctx, **dict(config.options.get(name, {})))
                        for name in config.method_names}
        self.quantity = {name: registry.get(name).quantity for name in self.methods}
        self.feed = {name: config.observer_of(name) for name in self.methods}
        # method names by role, in configuration order (estimate's loops)
        self._by_quantity = {
            "heading": [n for n, q in self.quantity.items() if q == "heading"],
            "rho": [n for n, q in self.quantity.items() if q == "rho"],
            "static": [n for n, q in self.quantity.items() if q in ("mass", "shares", "com")],
            "com": [n for n, q in self.quantity.items() if q == "com"]}
        self._takes_vel_cov = {n: hasattr(self.methods[n], "omega_vel_cov") for n in self._by_quantity["rho"]}
        self._nan_row = np.full(3, np.nan)
        self._nan_row.setflags(write=False)
        self._observers = {}
        for kind in config.observers_needed:
            kw = dict(config.observer_options.get(kind, {}))
            cls = SuperTwistingObserver if kind == "sosm" else MomentumObserver
            self._observers[kind] = cls(self.model, **kw)
        self._others_idx = [j for j in range(self.n) if j != self.i]
        # per-step constants and method lists of `measure` / `estimate` (configuration order)
        self._sl = tuple(self.slices[k] for k in ("q", "qdot", "tau_applied", "others", "phase"))
        self._d = self.layout - self.layout[self.i]  # l_j - l_i (grasp_yaw), payload frame
        self._cov_v = np.zeros((8, 8))  # Cov[v] buffer (_twist_cov; its off-block zeros stay)
        self._qd_var_parts = (self._qd_var[:3], self._qd_var[3:6], self._qd_var[6], self._qd_var[7])
        self._oth_rows = np.array(self._others_idx, dtype=np.intp)  # rows of the others
        self._rho_names = list(self._by_quantity["rho"])
        self._heading_list = [(n, self.methods[n], not getattr(self.methods[n], "printed", False))
                              for n in self._by_quantity["heading"]]
        self._rho_list = [(n, self.methods[n], self._takes_vel_cov[n], hasattr(self.methods[n], "_step"),
                           bool(getattr(self.methods[n], "uses_rho_others", True)))
                          for n in self._by_quantity["rho"]]
        self._static_list = [(n, self.methods[n], self.quantity[n], self.feed[n], SETTLE_TIME[self.feed[n]])
                             for n in self._by_quantity["static"]]
        self._com_list = [(n, self.methods[n], SETTLE_TIME[self.feed[n]]) for n in self._by_quantity["com"]]
        self._share_pe_monitors()
        self.time = 0.0
        self._meas: _Measurement | None = None
        self._rho_ok = False

    # ------------------------------------------------------------------ helpers
    def _share_pe_monitors(self) -> None:
        """One `PEMonitor` for the rho methods whose monitors see the same samples.

        RhoGradient, RhoRef10 and RhoLSQ each feed their monitor dt (S(omega)^T S(omega) - B)
        of the same omega and covariance (B from the step's omega_cov, or from the constructor's
        when the step has none - so only methods without a constructor covariance qualify); with
        equal window and threshold their monitors hold equal sums, eigenvalues and latches. They
        share the first one's monitor, which takes each step's sample once (`_push_once`)."""
        kinds = (_rho.RhoGradient, _rho.RhoRef10, _rho.RhoLSQ)
        shared: dict = {}
        for name in self._by_quantity["rho"]:
            est = self.methods[name]
            if type(est) not in kinds or est._bias_const is not None or est.pe._bias is not None:
                continue
            key = (est.pe.window, est.pe.threshold)
            if key in shared:
                est.pe = shared[key]
            else:
                shared[key] = est.pe
    def _state(self, obs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs = np.asarray(obs, dtype=float)
        return (obs[self._sl[0]], obs[self._sl[1]], obs[self._sl[2]])

    def reset(self, obs) -> None:
        """Start an episode from this agent's first observation (observers at tau_ext = 0)."""
        qp, qdp, _ = self._state(obs)
        q, v = self.model.from_paper(qp, qdp)
        for ob in self._observers.values():
            ob.reset(q, v)
        for est in self.methods.values():
            est.reset()
        self.time = 0.0
        self._meas = None
        self._rho_ok = False

    def _twist_cov(self, qp, R, J_local):
        """(omega_cov, omega_vel_cov) of the gripper twist noise (module docstring)."""
        if not self._noisy:
            return None, None
        rpy = qp[3:6]
        E = euler_rate_matrix(rpy)
        cov_v = self._cov_v  # only the blocks below are written; the rest stays 0
        var_lin, var_ang, var_6, var_7 = self._qd_var_parts
        cov_v[:3, :3] = (R.T * var_lin) @ R
        cov_v[3:6, 3:6] = (E * var_ang) @ E.T
        cov_v[6, 6], cov_v[7, 7] = var_6, var_7
        c = J_local @ cov_v @ J_local.T
        return c[3:, 3:], c[3:, :3]

    # ------------------------------------------------------------------ phase 1: local
    def measure(self, obs) -> AgentMessage:
        """Process this agent's observation of the step just taken; return its message."""
        obs = np.asarray(obs, dtype=float)
        sl_q, sl_qd, sl_tau, sl_oth, sl_phase = self._sl
        qp, qdp, tau = obs[sl_q], obs[sl_qd], obs[sl_tau]
        q, v = self.model.from_paper(qp, qdp)
        forces, moments = {}, {}
        J = self.model.gripper_jacobian(q, "world_aligned")
        JJt = J @ J.T
        terms = None  # the model terms p = M v, C^T v - g: one evaluation for every observer
        for kind, ob in self._observers.items():
            if terms is None:
                terms = ob._terms(q, v)
            tau_ext = ob._update(q, v, tau, self.dt, terms)
            lam = -np.linalg.solve(JJt, J @ tau_ext)  # grasp_wrench.grasp_wrench's formula
            forces[kind], moments[kind] = lam[:3], lam[3:]
        _, R_e = self.model.gripper_pose(q)
        J_local = np.empty_like(J)
        J_local[:3], J_local[3:] = R_e.T @ J[:3], R_e.T @ J[3:]
        twist = J_local @ v
        v_e, w_e = twist[:3], twist[3:]
        omega_cov, omega_vel_cov = self._twist_cov(qp, euler_to_matrix(qp[3:6]), J_local)
        # the others' communicated twists and tilts (env's `others` slice, same step)
        oth = obs[sl_oth].reshape(self.n - 1, 8)
        v_o, w_o, tilts = np.empty((self.n, 3)), np.empty((self.n, 3)), np.empty((self.n, 2))
        rows = self._oth_rows
        v_o[rows], w_o[rows], tilts[rows] = oth[:, :3], oth[:, 3:6], oth[:, 6:8]
        # = matrix_to_euler(R_e)[:2] (its roll and pitch formulas; np.clip as minimum/maximum)
        own_tilt = np.array([np.arctan2(R_e[2, 1], R_e[2, 2]),
                             -np.arcsin(np.minimum(np.maximum(R_e[2, 0], -1.0), 1.0))])
        v_o[self.i], w_o[self.i], tilts[self.i] = v_e, w_e, own_tilt
        transport = bool(obs[sl_phase][1] > 0.5)
        self._meas = _Measurement(R_e, v_e, w_e, own_tilt, transport, forces, moments, omega_cov,
                                  omega_vel_cov, v_o, w_o, tilts)
        # pp.grasp_yaw and pp.to_payload_axes, their checks (of data built here) left out and the
        # rotation Rz(gamma) R_e^T formed once for the four vectors
        gamma = pp._grasp_yaw(self.methods[self.config.rho].estimate, self._d)
        to_pay = pp._payload_axes_matrix(R_e, gamma).T
        fp = {k: f @ to_pay for k, f in forces.items()}
        mp = {k: m @ to_pay for k, m in moments.items()}
        methods = self.methods
        rho_msg = {name: methods[name].estimate for name in self._rho_names}
        return AgentMessage(self.i, {k: float(f[2]) for k, f in forces.items()}, fp, mp,
                            float(R_e[2] @ v_e), rho_msg, self._rho_ok)

    # ------------------------------------------------------------------ phase 2: estimators
    def estimate(self, messages) -> tuple[AgentEstimates, dict]:
        """Run every method with this step's messages (list by sender, own included).

        Returns (AgentEstimates of the main methods, {name: (value, valid)} of every method)."""
        if self._meas is None:
            raise RuntimeError("AgentEstimator.estimate called before measure()")
        if len(messages) != self.n or any(msg.sender != j for j, msg in enumerate(messages)):
            raise ValueError(f"messages must be the list of the {self.n} agents' messages in index order")
        return self._estimate(messages)

    def _estimate(self, messages) -> tuple[AgentEstimates, dict]:
        """`estimate` on messages the pipeline built (their order is not re-checked)."""
        m = self._meas
        if m is None:
            raise RuntimeError("AgentEstimator.estimate called before measure()")
        dt = self.dt
        self.time += dt
        time = self.time
        cfg = self.config
        methods, i = self.methods, self.i
        out: dict[str, tuple] = {}
        # heading first (rho uses it)
        pe_reached = methods[cfg.rho].pe.reached  # as of the previous step
        for name, est, fast in self._heading_list:
            if fast:
                est._step(m.R_e, m.tilts)
            else:
                est.update(m.R_e, m.tilts, dt)
            out[name] = (est.estimate, bool(est.valid) and pe_reached)
        psi = methods[cfg.heading].estimate  # its own copy (the rho methods may keep it)
        heading_ok = out[cfg.heading][1]
        nan_row = self._nan_row
        # one `rho.base._Step` for every rho method: S(omega), S^T S, c, the rate-noise bias and the PE
        # sample formed once; the covariances checked once here as each method's update checks them
        omega_cov, vel_cov = m.omega_cov, m.omega_vel_cov
        if omega_cov is not None:
            omega_cov = _as_cov(omega_cov, "omega_cov")
        if vel_cov is not None:
            vel_cov = _rho.RhoLSQ._cross_cov(vel_cov)
        step = _Step(m.v_e, m.w_e, m.v_others, m.w_others, psi, dt, omega_cov, None, _rho.rate_noise_bias)
        for name, est, takes_vel_cov, fast, uses_ro in self._rho_list:
            if uses_ro:
                ro = np.array([msg.rho[name][i] if j != i else nan_row for j, msg in enumerate(messages)])
            else:
                ro = None  # the method does not read it
            if fast:
                step.omega_vel_cov = vel_cov if takes_vel_cov else None
                est._step(step, ro)
            else:
                kw = {}
                if m.omega_vel_cov is not None and takes_vel_cov:
                    kw["omega_vel_cov"] = m.omega_vel_cov
                est.update(m.v_e, m.w_e, m.v_others, m.w_others, psi, dt, rho_others=ro,
                           omega_cov=m.omega_cov, **kw)
            out[name] = (est.estimate, bool(est.valid) and heading_ok)
        # the force-fed methods: one array of the messages' inputs per observer, shared
        f_z, f_pay, m_pay = {}, {}, {}
        vel_z = None
        axes_ok = None
        static_any = m.transport or not cfg.statics_in_transport
        for name, est, q, obs_kind, settle in self._static_list:
            settled = time >= settle
            if not settled or not (static_any or q == "shares"):
                # the observer's start-up transient would bias every running sum
                out[name] = (est.estimate, False)
                continue
            if q == "com":
                if axes_ok is None:
                    axes_ok = all(msg.axes_valid for msg in messages)
                if not axes_ok:  # payload axes (from rho) mean nothing before rho is valid
                    out[name] = (est.estimate, False)
                    continue
                if obs_kind not in f_pay:
                    f_pay[obs_kind] = np.array([msg.force_payload[obs_kind] for msg in messages])
                    m_pay[obs_kind] = np.array([msg.moment_payload[obs_kind] for msg in messages])
                est.update(f_pay[obs_kind], m_pay[obs_kind], dt)
                out[name] = (est.estimate, None)  # validity below (needs rho's)
                continue
            if obs_kind not in f_z:
                f_z[obs_kind] = np.array([msg.f_z[obs_kind] for msg in messages])
            if q == "mass":
                if vel_z is None:
                    vel_z = np.array([msg.vel_z for msg in messages])
                est.update(f_z[obs_kind], dt, vel_z=vel_z)
                out[name] = (float(est.estimate), bool(est.valid) and settled)
            else:
                est.update(f_z[obs_kind], dt)
                out[name] = (est.estimate, bool(est.valid) and settled)
        rho_ok = out[cfg.rho][1]
        self._rho_ok = rho_ok  # this step's payload axes came from the previous rho estimate
        for name, est, settle in self._com_list:
            out[name] = (out[name][0], bool(est.valid) and time >= settle and rho_ok)
        rho = out[cfg.rho][0]
        kind = cfg.observer
        settled = time >= SETTLE_TIME[kind]
        valid = {"heading": heading_ok, "rho": rho_ok, "centroid": rho_ok,
                 "mass": out[cfg.mass][1], "com": out[cfg.com][1], "shares": out[cfg.shares][1],
                 "grasp_wrench": settled}
        agent = AgentEstimates(mass=out[cfg.mass][0], com=np.asarray(out[cfg.com][0]), rho=rho,
                               heading=np.asarray(out[cfg.heading][0]), shares=np.asarray(out[cfg.shares][0]),
                               centroid=rho.mean(axis=0),  # pp.geometric_centroid without its checks
                               grasp_force=m.force[kind].copy(),
                               grasp_moment=m.moment[kind].copy(), valid=valid)
        return agent, out


class EstimationPipeline:
    """Every agent's `AgentEstimator`, run on the env's observations, messages passed between them.

    Args: env (a `CoopAerialParallelEnv`; only its known configuration is read: N, grasp_points,
    dt, obs_slices, noise stds, the vehicle URDF), config (`PipelineConfig`, default `paper()`).
    """

    def __init__(self, env, config: PipelineConfig | None = None):
        self.config = config or PipelineConfig.paper()
        self.agent_names = list(env.possible_agents)
        self.n = len(self.agent_names)
        urdf = env.model.urdf_path
        self.agents = [AgentEstimator(i, self.n, env.grasp_points, env.dt, env.obs_slices, env.noise.q_std,
                                      env.noise.qdot_std, self.config, RobotModel(urdf))
                       for i in range(self.n)]
        self._quantity = {name: registry.get(name).quantity for name in self.config.method_names}
        self.messages: list[AgentMessage] = []

    def reset(self, obs: Mapping[str, np.ndarray]) -> None:
        """Start an episode from the env's reset observations {agent: obs}."""
        for a, name in zip(self.agents, self.agent_names):
            a.reset(obs[name])
        self.messages = []

    def update(self, obs: Mapping[str, np.ndarray]) -> TeamEstimates:
        """One control step: every agent measures, the messages are exchanged, every agent estimates."""
        self.messages = [a.measure(obs[name]) for a, name in zip(self.agents, self.agent_names)]
        results = [a._estimate(self.messages) for a in self.agents]  # messages in index order
        methods = {}
        outs = [r[1] for r in results]
        valid = np.array([[o[name][1] for o in outs] for name in self._quantity], dtype=bool)  # (methods, N)
        for k, (name, q) in enumerate(self._quantity.items()):
            methods[name] = MethodEstimates(name, q, [o[name][0] for o in outs], valid[k])
        return TeamEstimates([r[0] for r in results], methods, self.agents[0].time)
