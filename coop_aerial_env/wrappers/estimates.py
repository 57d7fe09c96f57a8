"""`EstimatesWrapper`: each agent runs the chosen estimators and sees their outputs.

Wraps a `CoopAerialParallelEnv`, the random family, or a chain of this package's wrappers over
them. Every step, an `EstimationPipeline` (`coop_aerial_env/estimation/pipeline.py`, one
decentralised `AgentEstimator` per agent, fed only with what a real agent has: its own observation,
the communicated `others` slice and the team's messages) runs on the transport env's own
observations, and agent i's `AgentEstimates` is appended to its observation as the `est_*` slices
of `wrappers/_layout.py`: payload mass (kg), COM offset (2, payload frame, m), own force share
c_i, centroid r_g (own gripper frame, m), rho^i_j to every other agent (own gripper frame, m,
padded to M - 1), relative headings psi^i_j (rad, padded), validity flags (mass, com, share, rho,
heading). Invalid quantities read 0 with flag 0. After reset (nothing measured yet) every `est_*`
slice is 0. With the random family the pipeline is rebuilt whenever the family rebuilds its inner
env (a new payload layout). Over a `ResidualActionWrapper` whose base policy runs the same main
pipeline configuration (e.g. both "paper"), the wrapper reads that policy's estimates of the step
instead of running a second pipeline on the same observations (the same numbers, computed once).

`info[agent]["estimates"]` holds the raw `AgentEstimates` of that step as a dict (NaN kept).

    env = EstimatesWrapper(coop_aerial_env.parallel_env("two_bar", noise="paper"), PipelineConfig.paper())

Uncertainty (opt-in, `uncertainty=True`; issue 17 item 6, docs/uncertainty.md). The default
observation is unchanged (bitwise: the shipped checkpoints and the leaderboard's learned entries
were trained on it). With `uncertainty=True` these slices follow the `est_*` ones
(`uncertainty_layout`), each the standard error its main method reports (`std` of the
estimator; the same units and frames as the estimate beside it):

| slice | size | content | unit |
|---|---|---|---|
| `est_mass_std` | 1 | std of est_mass | kg |
| `est_com_std` | 2 | std of (o_x, o_y) | m |
| `est_share_std` | 1 | std of the own force share | - |
| `est_centroid_std` | 3 | sum_j std(rho^i_j) / N per component: an upper bound of the centroid's std | m |
| `est_rho_std` | 3 (M - 1) | std of each rho^i_j component (padded slots 0) | m, own gripper frame |
| `est_heading_std` | M - 1 | std of each psi^i_j (padded slots 0) | rad |
| `est_converged` | 5 | flags (1.0 / 0.0), VALID_KEYS order: the `est_valid` flag AND every std of that quantity <= its threshold (com: AND every agent's rho converged, its payload axes come from them) | - |

A std is capped at `STD_CAP[quantity]` (also where it is inf or NaN: nothing known yet) and reads
the cap, with the converged flags 0, before the first step's estimates. The thresholds are the
estimators' `std_threshold` (defaults: rho 0.1 m, heading 0.05 rad, mass 0.05 kg, COM 0.05 m,
share 0.05; override them through `PipelineConfig.options`). `est_valid` keeps its meaning
(excitation and samples) in both forms, because the scripted baselines act on it; `est_converged`
is the new flag, opt-in.
"""

from __future__ import annotations

import dataclasses

import math

import numpy as np

from coop_aerial_env.estimation.pipeline import EstimationPipeline, PipelineConfig
from coop_aerial_env.wrappers import _layout
from coop_aerial_env.wrappers._base import AppendingWrapper, core_env, n_slots

PRESETS = ("paper", "first_order", "improved")

# the cap of each appended std (its unit): "nothing known" reads as this
STD_CAP = {"mass": 10.0, "com": 1.0, "shares": 1.0, "centroid": 10.0, "rho": 10.0, "heading": math.pi}


def uncertainty_layout(prefix: str, m: int) -> list[tuple[str, int]]:
    """The opt-in uncertainty slices (module docstring), M = m slots."""
    return [(f"{prefix}_mass_std", 1), (f"{prefix}_com_std", 2), (f"{prefix}_share_std", 1),
            (f"{prefix}_centroid_std", 3), (f"{prefix}_rho_std", 3 * (m - 1)), (f"{prefix}_heading_std", m - 1),
            (f"{prefix}_converged", len(_layout.VALID_KEYS))]


def _capped(x, cap: float) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.where(np.isfinite(x), np.minimum(x, cap), cap)


def team_uncertainty(methods, config: PipelineConfig, valid: dict, k: int, n: int) -> tuple[dict, dict]:
    """The main methods' standard errors and converged flags of K teams of N agents, from the
    pipeline's methods (rows b = k N + i, `AgentBatch.methods`) and its validity {quantity: (K, N)}:
    ({mass (K, N), com (K, N, 2), shares (K, N) own share, centroid (K, N, 3), rho (K, N, N, 3),
    heading (K, N, N)}, {quantity: (K, N) bool}), capped (`STD_CAP`)."""
    def g(a):
        a = np.asarray(a)
        return a.reshape((k, n) + a.shape[1:])
    ii = np.arange(n)
    rho = _capped(g(methods[config.rho].std), STD_CAP["rho"])
    std = {"mass": _capped(g(methods[config.mass].std), STD_CAP["mass"]),
           "com": _capped(g(methods[config.com].std), STD_CAP["com"]),
           "shares": _capped(g(methods[config.shares].std)[:, ii, ii], STD_CAP["shares"]),
           "centroid": _capped(rho.sum(axis=2) / n, STD_CAP["centroid"]),
           "rho": rho, "heading": _capped(g(methods[config.heading].std), STD_CAP["heading"])}
    names = {"mass": config.mass, "com": config.com, "shares": config.shares, "rho": config.rho,
             "heading": config.heading}
    conv = {q: np.asarray(valid[q], dtype=bool).reshape(k, n) & g(methods[names[q]].converged)
            for q in _layout.VALID_KEYS}
    # the COM is expressed in payload axes that every agent takes from its own rho (pipeline.py):
    # a COM whose axes are not converged is not (measured: com_eq33 0.2 m off with a 0.015 m
    # spread while rho_paper was not converged, two_bar, paper noise)
    conv["com"] = conv["com"] & conv["rho"].all(axis=1, keepdims=True)
    return std, conv


def pack_uncertainty(std: dict, converged: dict, m: int) -> np.ndarray:
    """(K, N, size) the uncertainty slices of K teams (`team_uncertainty`'s output), M = m slots."""
    rho = std["rho"]
    k, n = rho.shape[:2]
    others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.intp).reshape(n, n - 1)
    ii = np.arange(n)
    rho_pad = np.zeros((k, n, m - 1, 3))
    rho_pad[:, :, :n - 1] = rho[:, ii[:, None], others]
    head_pad = np.zeros((k, n, m - 1))
    head_pad[:, :, :n - 1] = std["heading"][:, ii[:, None], others]
    flags = np.stack([np.asarray(converged[q], dtype=bool) for q in _layout.VALID_KEYS], axis=-1).astype(float)
    return np.concatenate([std["mass"].reshape(k, n, 1), std["com"].reshape(k, n, 2), std["shares"].reshape(k, n, 1),
                           std["centroid"].reshape(k, n, 3), rho_pad.reshape(k, n, -1), head_pad, flags], axis=-1)


def unknown_uncertainty(m: int) -> np.ndarray:
    """The uncertainty slices before any estimate: every std at its cap, the flags 0."""
    caps = [STD_CAP["mass"]] + [STD_CAP["com"]] * 2 + [STD_CAP["shares"]] + [STD_CAP["centroid"]] * 3 \
        + [STD_CAP["rho"]] * (3 * (m - 1)) + [STD_CAP["heading"]] * (m - 1) + [0.0] * len(_layout.VALID_KEYS)
    return np.array(caps)


def pipeline_config(preset: "str | PipelineConfig") -> PipelineConfig:
    """A `PipelineConfig` from a preset name (`paper`, `first_order`, `improved`) or itself."""
    if isinstance(preset, PipelineConfig):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"pipeline preset must be one of {PRESETS} or a PipelineConfig, currently {preset!r}")
    return getattr(PipelineConfig, preset)()


class EstimatesWrapper(AppendingWrapper):
    """Appends each agent's own estimates (module docstring); `config` a PipelineConfig or preset
    name; `uncertainty=True` also appends their standard errors and converged flags (opt-in)."""

    def __init__(self, env, config: "str | PipelineConfig" = "paper", uncertainty: bool = False):
        self.config = pipeline_config(config)
        self._m = n_slots(env)
        self.uncertainty = bool(uncertainty)
        super().__init__(env)
        self.pipeline: EstimationPipeline | None = None
        self._pipeline_core = None
        self._estimates = None
        self._unc = None

    def extra_sizes(self):
        out = _layout.layout("est", self._m)
        return out + uncertainty_layout("est", self._m) if self.uncertainty else out

    def _shared_policy(self):
        """The base policy of a `ResidualActionWrapper` beneath this wrapper whose own pipeline runs
        this wrapper's main configuration: it has already estimated from the same observations, so
        its estimates are this wrapper's (the same numbers, computed once). None otherwise."""
        from coop_aerial_env.wrappers.residual import ResidualActionWrapper

        inner = self.env
        while inner is not None and not isinstance(inner, ResidualActionWrapper):
            inner = inner.__dict__.get("env") if hasattr(inner, "__dict__") else None
        pipe = getattr(getattr(inner, "base_policy", None), "pipeline", None)
        if pipe is None or not hasattr(inner.base_policy, "estimates") or \
                dataclasses.replace(pipe.config, extra=()) != dataclasses.replace(self.config, extra=()):
            return None
        return inner.base_policy

    def on_reset(self, core_obs, infos):
        self._estimates = None
        self._unc = None
        if self._shared_policy() is not None:
            return
        core = core_env(self.env)
        if self.pipeline is None or self._pipeline_core is not core:
            self.pipeline = EstimationPipeline(core, self.config)
            self._pipeline_core = core
        self.pipeline.reset(core_obs)

    def on_step(self, core_obs, infos):
        shared = self._shared_policy()
        self._estimates = shared.estimates if shared is not None else self.pipeline.update(core_obs)
        if self.uncertainty:
            pipe = shared.pipeline if shared is not None else self.pipeline
            n = len(self._estimates.agents)
            valid = {q: np.array([[a.valid[q] for a in self._estimates.agents]]) for q in _layout.VALID_KEYS}
            std, conv = team_uncertainty(pipe.batch.agents.methods, self.config, valid, 1, n)
            self._unc = pack_uncertainty(std, conv, self._m)[0]
        if getattr(self._base, "infos_mode", "full") == "minimal":  # numeric arrays only (transport.py)
            return
        for a, info in infos.items():
            i = self.possible_agents.index(a)
            info["estimates"] = dataclasses.asdict(self._estimates.agents[i])

    def extra(self, i, agent, infos):
        if self._estimates is None:
            out = _layout.zeros(self._m)
            return np.concatenate([out, unknown_uncertainty(self._m)]) if self.uncertainty else out
        e = self._estimates.agents[i]
        out = _layout.pack(i, self._m, e.mass, e.com, e.shares[i], e.centroid, e.rho, e.heading, e.valid)
        return np.concatenate([out, self._unc[i]]) if self.uncertainty else out
