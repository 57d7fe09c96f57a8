"""Registry of the kinematic and dynamic parameter estimators, for side-by-side evaluation.

Every method has a name, the quantity it estimates, a one-line description, where it comes from
(the paper corrected, a reconstructed comparator, or ours), the `update` signature it takes and,
for the force-fed methods, which momentum observer (`observers.py`) feeds it. An evaluation builds
any set of them from one `EstimatorContext` and feeds them the same measurements:

    >>> from coop_aerial_env.estimation import registry
    >>> ctx = registry.EstimatorContext(n_agents=2, agent_index=0, layout=[[0, .4, 0], [0, -.4, 0]])
    >>> ests = registry.create_many(["mass_paper", "mass_rls"], ctx)
    >>> for e in ests.values(): e.update(f_z, dt, vel_z=vel_z)   # doctest: +SKIP

Quantities and their `update` signatures (`inputs` of each spec):

| quantity | update(...)                                              | estimate               |
|----------|----------------------------------------------------------|------------------------|
| heading  | (R_e, tilts, dt)                                         | (N,) psi^i_j, rad      |
| rho      | (v, omega, v_others, omega_others, psi, dt,              | (N, 3) rho^i_j, m      |
|          |  rho_others=None, omega_cov=None)                        |                        |
| mass     | (f_z, dt, vel_z=None, accel_z=None)                      | float, kg              |
| com      | (forces, moments, dt)  (payload axes)                    | (2,) (o_x, o_y), m     |
| shares   | (f_z, dt)                                                | (N,) c_i               |

`available(quantity=None)` lists the names; `get(name)` returns the `EstimatorSpec`;
`create(name, context, **options)` builds one (options override the preset constructor
arguments); an unknown name raises ValueError listing the valid ones.
"""

from __future__ import annotations

import copyreg
import dataclasses
import types
from typing import Any, Callable, Mapping

import numpy as np

from coop_aerial_env.estimation import heading as _heading
from coop_aerial_env.estimation import payload_params as _pp
from coop_aerial_env.estimation import rho as _rho
from coop_aerial_env.sim.vehicle import GRAVITY


def read_only(mapping: dict) -> types.MappingProxyType:
    """A read-only view of `mapping` (what a copied or unpickled proxy is rebuilt with)."""
    return types.MappingProxyType(mapping)


def _reduce_mapping_proxy(mapping: types.MappingProxyType):
    return read_only, (dict(mapping),)


# The presets are read-only mappings (MappingProxyType), which Python cannot copy or pickle; an
# estimator's state must copy with the env it is in (`envs/lifecycle.py`): a proxy copies as a proxy
# of a copy of its dict.
copyreg.pickle(types.MappingProxyType, _reduce_mapping_proxy)

__all__ = ["EstimatorContext", "EstimatorSpec", "QUANTITIES", "available", "create", "create_many", "get"]

QUANTITIES = ("heading", "rho", "mass", "com", "shares")

_INPUTS = types.MappingProxyType({
    "heading": "update(R_e, tilts, dt)",
    "rho": "update(v, omega, v_others, omega_others, psi, dt, rho_others=None, omega_cov=None)",
    "mass": "update(f_z, dt, vel_z=None, accel_z=None)",
    "com": "update(forces, moments, dt)",
    "shares": "update(f_z, dt)",
})


@dataclasses.dataclass(frozen=True)
class EstimatorContext:
    """What every estimator of one agent may be built from (never the mass or the COM).

    n_agents: N >= 2. agent_index: the agent running the estimator (0 = leader).
    layout: (N, 3) grasp points in the payload frame, m (needed by the COM methods).
    gravity: m/s^2. attitude_noise: rad, std of the roll/pitch noise (heading sample gate).
    omega_cov: the end-effector angular-rate noise covariance (variance, (3,) or (3, 3),
    rad^2/s^2) or None; the rho methods use it (the PE monitor's and rho_lsq's compensation).
    batch: None (one agent, the unbatched API) or B >= 1: the estimator runs B agents at once
    (rows), agent_index then an int or a (B,) int array; layout (N, 3) or (B, N, 3).
    """

    n_agents: int
    agent_index: Any = 0
    layout: Any = None
    gravity: float = GRAVITY
    attitude_noise: float = 0.01
    omega_cov: Any = None
    batch: int | None = None

    def __post_init__(self) -> None:
        if int(self.n_agents) != self.n_agents or self.n_agents < 2:
            raise ValueError(f"n_agents must be an integer >= 2, got {self.n_agents!r}")
        if self.batch is not None and (int(self.batch) != self.batch or self.batch < 1):
            raise ValueError(f"batch must be None or an integer >= 1, got {self.batch!r}")
        idx = np.asarray(self.agent_index)
        if self.batch is None and idx.ndim != 0:
            raise ValueError(f"agent_index must be an int without batch, got {self.agent_index!r}")
        if idx.ndim not in (0, 1) or (idx.ndim == 1 and idx.shape != (self.batch,)) or \
                not np.all((0 <= idx) & (idx < self.n_agents)):
            raise ValueError(f"agent_index must be in [0, {self.n_agents}) (an int, or (batch,) ints), "
                             f"got {self.agent_index!r}")
        if self.layout is not None:
            lay = np.asarray(self.layout, dtype=float)
            ok = lay.shape == (self.n_agents, 3) or (self.batch is not None and lay.shape == (self.batch, self.n_agents, 3))
            if not ok:
                raise ValueError(f"layout must be shape ({self.n_agents}, 3), currently {lay.shape}")

    def batch_kwargs(self) -> dict:
        """{"batch": B} for a batched context, {} otherwise (the unbatched constructors' call)."""
        return {} if self.batch is None else {"batch": int(self.batch)}


@dataclasses.dataclass(frozen=True)
class EstimatorSpec:
    """One registered method.

    name; quantity (one of QUANTITIES); description; origin ("paper (corrected)", "ref. [10]
    (reconstruction)", "ref. [4] (reconstruction)", "ref. [14] comparator", "ours", "ours (known
    configuration)" - a rho method that also uses the known grasp layout's shape, unlike the
    measurement-only ones); observer: the momentum observer whose forces feed it ("sosm" |
    "first_order"), None for the kinematic methods; inputs: its update signature; factory(context, **options) -> estimator;
    presets: the constructor arguments the name fixes (read-only).
    """

    name: str
    quantity: str
    description: str
    origin: str
    factory: Callable[..., Any]
    observer: str | None = None
    presets: Mapping[str, Any] = dataclasses.field(default_factory=lambda: types.MappingProxyType({}))

    @property
    def inputs(self) -> str:
        return _INPUTS[self.quantity]

    def create(self, context: EstimatorContext, **options):
        """Build the estimator for `context`; `options` override the presets."""
        if not isinstance(context, EstimatorContext):
            if isinstance(context, Mapping):
                context = EstimatorContext(**context)
            else:
                raise ValueError(f"context must be an EstimatorContext or a mapping, got {context!r}")
        kwargs = {**self.presets, **options}
        try:
            return self.factory(context, **kwargs)
        except TypeError as err:
            raise ValueError(f"{self.name}: bad option(s) {sorted(options)}: {err}") from None


# -- factories: take what they need from the context -------------------------------------------
def _heading_factory(cls):
    def make(ctx: EstimatorContext, **kw):
        kw.setdefault("attitude_noise", ctx.attitude_noise)
        return cls(ctx.n_agents, ctx.agent_index, **kw, **ctx.batch_kwargs())
    return make


def _rho_factory(cls):
    def make(ctx: EstimatorContext, **kw):
        kw.setdefault("omega_cov", ctx.omega_cov)
        return cls(ctx.n_agents, ctx.agent_index, **kw, **ctx.batch_kwargs())
    return make


def _rho_layout_factory(ctx: EstimatorContext, **kw):
    if ctx.layout is None:
        raise ValueError("RhoLayout needs context.layout, the (N, 3) grasp points")
    kw.setdefault("omega_cov", ctx.omega_cov)
    return _rho.RhoLayout(ctx.n_agents, ctx.agent_index, layout=ctx.layout, **kw, **ctx.batch_kwargs())


def _mass_factory(cls, with_index: bool = False):
    def make(ctx: EstimatorContext, **kw):
        kw.setdefault("gravity", ctx.gravity)
        if with_index:
            return cls(ctx.n_agents, ctx.agent_index, **kw, **ctx.batch_kwargs())
        return cls(ctx.n_agents, **kw, **ctx.batch_kwargs())
    return make


def _com_factory(cls):
    def make(ctx: EstimatorContext, **kw):
        if ctx.layout is None:
            raise ValueError(f"{cls.__name__} needs context.layout, the (N, 3) grasp points")
        return cls(ctx.layout, **kw, **ctx.batch_kwargs())
    return make


def _shares_factory(ctx: EstimatorContext, **kw):
    return _pp.ForceShares(ctx.n_agents, **kw, **ctx.batch_kwargs())


def _spec(name, quantity, description, origin, factory, observer=None, **presets) -> EstimatorSpec:
    return EstimatorSpec(name, quantity, description, origin, factory, observer,
                         types.MappingProxyType(dict(presets)))


_SPECS = (
    _spec("heading_paper", "heading",
          "eqs. 11-12 corrected: wrapped circular mean of the end-effector tilt-direction "
          "differences (atan2)", "paper (corrected)", _heading_factory(_heading.HeadingPaper)),
    _spec("heading_lsq", "heading",
          "tilt-weighted least-squares (2-D Wahba) fit of the end-effector tilt directions",
          "ours", _heading_factory(_heading.HeadingLSQ)),
    _spec("rho_paper", "rho",
          "eqs. 15-17 corrected: gradient law with the S(omega)^T factor and the rho^j_i "
          "consensus, gated by the eq. 18 PE monitor", "paper (corrected)",
          _rho_factory(_rho.RhoGradient)),
    _spec("rho_ref10", "rho",
          "adaptive estimate of the full relative rotation R_ij in SO(3) and rho from the twist "
          "residuals (6 DOF)", "ref. [10] (reconstruction)", _rho_factory(_rho.RhoRef10)),
    _spec("rho_lsq", "rho",
          "recursive least squares on sum S^T S rho = sum S^T c, errors-in-variables bias "
          "compensated with the known angular-rate noise covariance, PE-gated", "ours",
          _rho_factory(_rho.RhoLSQ), compensate=True),
    _spec("rho_lsq_plain", "rho",
          "the same least squares without the bias compensation (ablation)", "ours",
          _rho_factory(_rho.RhoLSQ), compensate=False),
    _spec("rho_lsq_filtered", "rho",
          "least squares on the prefiltered constraint (same low-pass on omega and c), bias "
          "compensated with the filtered noise covariance, solved only along directions whose "
          "eigenvalue clears the compensation's own noise; instrument = the rates shrunk by "
          "their excitation-to-noise ratio; prefilter tau 0.05 s (measurement only)", "ours",
          _rho_factory(_rho.RhoFilteredLSQ), tau=0.05, instrument=True),
    _spec("rho_layout", "rho",
          "KNOWN CONFIGURATION (assumption 3): the known grasp layout turned by one angle per "
          "agent, fitted to the prefiltered velocity constraint and fused over the team through "
          "the headings; rho_z = 0 (flat payload); prefilter tau 0.05 s (the ~1 Hz roll wobble "
          "carries much of the angle's information)", "ours (known configuration)",
          _rho_layout_factory, fuse=True, tau=0.05),
    _spec("mass_paper", "mass",
          "eq. 29 corrected, sum f_z / g, from the super-twisting observer's forces",
          "paper (corrected)", _mass_factory(_pp.MassEq29), observer="sosm"),
    _spec("mass_first_order", "mass",
          "eq. 29 corrected, sum f_z / g, from the first-order momentum observer's forces",
          "ref. [14] comparator", _mass_factory(_pp.MassEq29), observer="first_order"),
    _spec("mass_ref4", "mass",
          "uniform-share consensus adaptive law, m = N theta_i, vertical force balance as "
          "regressor", "ref. [4] (reconstruction)", _mass_factory(_pp.MassRef4, True),
          observer="sosm"),
    _spec("mass_accel", "mass",
          "sum f_z = m (g + a_z), a_z from the agents' vertical grasp-point velocities",
          "ours", _mass_factory(_pp.MassAccel), observer="sosm"),
    _spec("mass_rls", "mass",
          "recursive least squares on the integrated vertical momentum balance over the episode",
          "ours", _mass_factory(_pp.MassRLS), observer="sosm", intercept=False),
    _spec("mass_rls_intercept", "mass",
          "the same with a fitted intercept (absorbs the initial-velocity error / an offset)",
          "ours", _mass_factory(_pp.MassRLS), observer="sosm", intercept=True),
    _spec("com_eq33", "com",
          "eq. 33 corrected (f_jz in both sums), vertical forces only", "paper (corrected)",
          _com_factory(_pp.ComEq33), observer="sosm"),
    _spec("com_moment", "com",
          "moment-inclusive static balance: eq. 33 plus the grasp moments m_jx, m_jy", "ours",
          _com_factory(_pp.ComMoment), observer="sosm"),
    _spec("com_full_wrench", "com",
          "least squares over samples of sum_j (r_j x f_j + m_j) = 0 with the full grasp wrench",
          "ours", _com_factory(_pp.ComFullWrench), observer="sosm"),
    _spec("shares_paper", "shares",
          "force shares c_i = f_iz / sum f_z (Section 5.2)", "paper",
          _shares_factory, observer="sosm"),
)

_REGISTRY: Mapping[str, EstimatorSpec] = types.MappingProxyType({s.name: s for s in _SPECS})


def available(quantity: str | None = None) -> list[str]:
    """Registered names (registration order), optionally only those estimating `quantity`."""
    if quantity is None:
        return list(_REGISTRY)
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
    return [n for n, s in _REGISTRY.items() if s.quantity == quantity]


def get(name: str) -> EstimatorSpec:
    """The spec registered as `name`; ValueError listing the valid names otherwise."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown estimator {name!r}; valid names: {', '.join(_REGISTRY)}") from None


def create(name: str, context: EstimatorContext, **options):
    """Build the estimator `name` for `context` (options override its presets)."""
    return get(name).create(context, **options)


def create_many(names, context: EstimatorContext, options: Mapping[str, Mapping] | None = None) -> dict:
    """{name: estimator} for every name, all for the same context; options[name] overrides."""
    options = {} if options is None else options
    bad = [n for n in options if n not in names]
    if bad:
        raise ValueError(f"options given for names not requested: {bad}")
    return {n: create(n, context, **dict(options.get(n, {}))) for n in names}
