"""`EnvSpec`: one picklable, JSON-able description of a (wrapped) env, and `make()` to build it.

Subprocess vector envs pickle the spec (a frozen dataclass of plain values), never a live env
(a PyBullet client does not cross processes); each worker calls `spec.make()`. The checkpoint
JSON beside an agent's `model.zip` is `spec.to_dict()` (see `docs/agents.md`).

Wrapper order built by `make()` (innermost first): base env (`scenario`; `"random"` = the
randomised family with `random_config`) -> `ResidualActionWrapper` (if `residual`) ->
`EstimatesWrapper` (if `observation` has `estimates`) -> `PrivilegedTruthWrapper` (if it has
`privileged`) -> `AgentIndexWrapper` (if `agent_index`).

| field | default | meaning |
|---|---|---|
| scenario | "two_bar" | built-in name, TOML path, or "random" |
| action_mode, noise, frames | "thrust", "paper", "local" | the transport env's |
| grasp | "tree" | the transport env's grasp model: "tree" (the env's default) or "constraint"; a saved spec without the key (release 0.1) reads "constraint", the model it was trained on |
| observation | "plain" | "plain", "estimates", "privileged" or "estimates+privileged" |
| pipeline | "paper" | estimates preset: "paper", "first_order", "improved" |
| uncertainty | False | with an estimates observation: also each estimate's standard error and converged flag (`EstimatesWrapper(uncertainty=True)`, docs/uncertainty.md; `coop-aerial train --uncertainty`) |
| residual, residual_base, residual_scale | False, "paper", 0.2 | residual actions over a base policy, named (`base_policies.py` resolves the name) |
| agent_index | True | append the agent one-hot (parameter sharing) |
| random_config | {} | overrides of `RandomPayloadConfig` fields (lists for ranges) |
| start_perturbation | (0.0, 0.0) | (position m, yaw rad): the transport env's randomised start (each episode's rigid displacement of the team) |
| faults | () | the transport env's `faults` (a list of tables, `sim/faults.py`; e.g. a mass step drawn per episode to train through faults), checked when the spec is made; kept as tuples (hashable), `to_dict()` gives the list back |
| num_envs | None | None: `make()` builds the ParallelEnv chain above; K: the batched env of K teams with the same configuration (`coop_aerial_env.vector_env(..., wrapper=, residual=, agent_index=)`, `wrappers/vector.py`) |
"""

from __future__ import annotations

import dataclasses

OBSERVATIONS = ("plain", "estimates", "privileged", "estimates+privileged")


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    scenario: str = "two_bar"
    action_mode: str = "thrust"
    noise: "str | float" = "paper"
    frames: str = "local"
    observation: str = "plain"
    pipeline: str = "paper"
    residual: bool = False
    residual_base: str = "paper"
    residual_scale: float = 0.2
    agent_index: bool = True
    random_config: tuple = ()  # ((field, value), ...): hashable form of the overrides
    grasp: str = "tree"
    num_envs: "int | None" = None
    uncertainty: bool = False
    start_perturbation: tuple = (0.0, 0.0)
    faults: tuple = ()  # ((key, value), ...) per fault: hashable form of the tables

    def __post_init__(self):
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, currently {self.observation!r}")
        if self.uncertainty and "estimates" not in self.observation:
            raise ValueError(f"uncertainty=True needs an estimates observation, currently {self.observation!r}")
        if self.num_envs is not None and (isinstance(self.num_envs, bool) or int(self.num_envs) != self.num_envs
                                          or self.num_envs < 1):
            raise ValueError(f"num_envs must be None or an integer >= 1, currently {self.num_envs!r}")
        if isinstance(self.random_config, dict):
            object.__setattr__(self, "random_config", tuple(sorted(self.random_config.items())))
        object.__setattr__(self, "faults", _frozen_faults(self.faults))
        from coop_aerial_env.envs.arguments import check_start_perturbation

        object.__setattr__(self, "start_perturbation", check_start_perturbation(self.start_perturbation))

    def random(self):
        from coop_aerial_env.envs.random_family import RandomPayloadConfig

        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in dict(self.random_config).items()}
        return RandomPayloadConfig(**kw)

    def make_base(self, render_mode=None):
        kw = dict(action_mode=self.action_mode, noise=self.noise, frames=self.frames, render_mode=render_mode,
                  grasp=self.grasp, **self._env_kw())
        if self.scenario == "random":
            from coop_aerial_env.envs.random_family import make_random_env

            return make_random_env(config=self.random(), **kw)
        from coop_aerial_env.envs.transport import CoopAerialParallelEnv

        return CoopAerialParallelEnv(scenario=self.scenario, **kw)

    def make_vector(self, render_mode=None, **options):
        """The batched env of `num_envs` teams (K) with this configuration; `options` go to
        `coop_aerial_env.vector_env` (e.g. autoreset_mode, num_workers)."""
        import coop_aerial_env

        if self.num_envs is None:
            raise ValueError("make_vector() needs num_envs (the number of teams K)")
        wrapper = None if self.observation == "plain" else self.observation
        kw = dict(action_mode=self.action_mode, noise=self.noise, frames=self.frames, grasp=self.grasp,
                  render_mode=render_mode, **self._env_kw())
        if self.scenario == "random":
            kw["random_config"] = self.random()
        return coop_aerial_env.vector_env(self.scenario, int(self.num_envs), wrapper=wrapper,
                                          residual=self.residual_base if self.residual else None,
                                          residual_scale=self.residual_scale, pipeline=self.pipeline,
                                          agent_index=self.agent_index, uncertainty=self.uncertainty, **kw,
                                          **options)

    def _env_kw(self) -> dict:
        """The env's `start_perturbation` and `faults` arguments, only where there are some (so that
        the envs of the specs without them are built with the same arguments as before the fields;
        a spec without faults leaves the scenario file's)."""
        kw = {"start_perturbation": self.start_perturbation} if any(self.start_perturbation) else {}
        if self.faults:
            kw["faults"] = self.fault_tables()
        return kw

    def fault_tables(self) -> list:
        """The faults as the env takes them: a list of dicts (ranges as lists)."""
        return [{k: list(v) if isinstance(v, tuple) else v for k, v in f} for f in self.faults]

    def make(self, render_mode=None):
        """The ParallelEnv chain (num_envs None), else `make_vector()`."""
        if self.num_envs is not None:
            return self.make_vector(render_mode)
        from coop_aerial_env.wrappers import (AgentIndexWrapper, EstimatesWrapper, PrivilegedTruthWrapper,
                                              ResidualActionWrapper)

        env = self.make_base(render_mode)
        if self.residual:
            env = ResidualActionWrapper(env, base=self.residual_base, scale=self.residual_scale)
        if "estimates" in self.observation:
            env = EstimatesWrapper(env, self.pipeline, uncertainty=self.uncertainty)
        if "privileged" in self.observation:
            env = PrivilegedTruthWrapper(env)
        if self.agent_index:
            env = AgentIndexWrapper(env)
        return env

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["random_config"] = {k: list(v) if isinstance(v, tuple) else v for k, v in self.random_config}
        d["faults"] = self.fault_tables()
        if not d["faults"]:
            del d["faults"]  # as the specs saved before the field
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "EnvSpec":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown EnvSpec keys {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{"grasp": "constraint", **d})  # specs saved before the key: release 0.1's model


def _frozen_faults(faults) -> tuple:
    """Fault tables (a list of dicts, or their frozen form) -> a tuple of sorted (key, value) tuples,
    lists as tuples; each table checked (`sim/faults.py`: a FaultError names the bad key or value)."""
    from coop_aerial_env.sim.faults import FaultError, parse_faults

    if faults is None:
        return ()
    if isinstance(faults, (dict, str, bytes)) or not hasattr(faults, "__iter__"):
        raise FaultError(f"faults must be a list of tables (dicts), currently {faults!r}"[:300])
    tables = [dict(f) if isinstance(f, tuple) else f for f in faults]
    parse_faults(tables)
    return tuple(tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in t.items())) for t in tables)
