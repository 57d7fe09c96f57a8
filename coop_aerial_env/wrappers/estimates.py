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
"""

from __future__ import annotations

import dataclasses

from coop_aerial_env.estimation.pipeline import EstimationPipeline, PipelineConfig
from coop_aerial_env.wrappers import _layout
from coop_aerial_env.wrappers._base import AppendingWrapper, core_env, n_slots

PRESETS = ("paper", "first_order", "improved")


def pipeline_config(preset: "str | PipelineConfig") -> PipelineConfig:
    """A `PipelineConfig` from a preset name (`paper`, `first_order`, `improved`) or itself."""
    if isinstance(preset, PipelineConfig):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"pipeline preset must be one of {PRESETS} or a PipelineConfig, currently {preset!r}")
    return getattr(PipelineConfig, preset)()


class EstimatesWrapper(AppendingWrapper):
    """Appends each agent's own estimates (module docstring); `config` a PipelineConfig or preset name."""

    def __init__(self, env, config: "str | PipelineConfig" = "paper"):
        self.config = pipeline_config(config)
        self._m = n_slots(env)
        super().__init__(env)
        self.pipeline: EstimationPipeline | None = None
        self._pipeline_core = None
        self._estimates = None

    def extra_sizes(self):
        return _layout.layout("est", self._m)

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
        if getattr(self._base, "infos_mode", "full") == "minimal":  # numeric arrays only (transport.py)
            return
        for a, info in infos.items():
            i = self.possible_agents.index(a)
            info["estimates"] = dataclasses.asdict(self._estimates.agents[i])

    def extra(self, i, agent, infos):
        if self._estimates is None:
            return _layout.zeros(self._m)
        e = self._estimates.agents[i]
        return _layout.pack(i, self._m, e.mass, e.com, e.shares[i], e.centroid, e.rho, e.heading, e.valid)
