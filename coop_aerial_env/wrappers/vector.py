"""The observation and action wrappers on the batched env (`coop_aerial_env.vector_env`): the same
slices and layout as the ParallelEnv wrappers (`wrappers/_layout.py`), over K teams at once.

    venv = coop_aerial_env.vector_env("two_bar", num_envs=64, wrapper="estimates", residual="paper")
    obs, infos = venv.reset(seed=0)                    # (K, N, D + extra)
    obs, rew, term, trunc, infos = venv.step(residual_actions)   # (K, N, A) in [-1, 1]

| wrapper | appends, per agent (`obs_slices`) | needs; over the random family |
|---|---|---|
| `VectorEstimatesWrapper(env, config="paper", uncertainty=False)` | `est_*` (`_layout`): own estimates of the batched pipeline (`estimation/pipeline.py`, `BatchEstimationPipeline`); with `uncertainty=True` also their standard errors and converged flags (`wrappers/estimates.py`, opt-in) | over the random family: one pipeline per team size (`wrappers/family_teams.py`), no `uncertainty` |
| `VectorPrivilegedWrapper(env)` | `true_*`: the ground truth (PRIVILEGED) | `infos="full"` |
| `VectorAgentIndexWrapper(env)` | `agent_index`: the agent one-hot (M) | - |
| `VectorResidualWrapper(env, base="paper", scale=0.2)` | nothing; the action becomes a residual: clip(base + scale clip(a, -1, 1), -1, 1) over the batched scripted baseline (`baselines/batch_policy.py`); `infos["base_action"]` (K, N, A) | over the random family: one baseline per team size (`wrappers/family_teams.py`) |

Order built by `vector_env(..., wrapper=, residual=, agent_index=)` (innermost first): the vector env
-> residual -> estimates -> privileged -> agent index, as `EnvSpec.make` orders the ParallelEnv's.
The estimates wrapper over a residual whose baseline runs the same main pipeline configuration
reads that policy's estimates instead of running a second pipeline (the same inputs, the same
numbers). Autoreset: every mode of the vector env; a team that (re)starts has its estimator rows
and its baseline reset, and its `est_*` read 0 on its first observation as after `reset()`; with
`"same_step"`, `infos["final_obs"]` carries the appended slices of the ending step.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from coop_aerial_env.estimation.pipeline import BatchEstimationPipeline
from coop_aerial_env.sim.truth import derived_batch
from coop_aerial_env.wrappers import _layout
from coop_aerial_env.wrappers.family_teams import FamilyTeamPipelines, FamilyTeamPolicies

__all__ = ["VectorAgentIndexWrapper", "VectorEstimatesWrapper", "VectorPrivilegedWrapper", "VectorResidualWrapper",
           "VectorWrapper", "wrap_vector_env"]

WRAPPERS = (None, "estimates", "privileged", "estimates+privileged")


class VectorWrapper:
    """A wrapper of a vector env (or of another wrapper): forwards every attribute it does not set."""

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):
        if name.startswith("__") or name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def unwrapped(self):
        return getattr(self.env, "unwrapped", self.env)

    def core_observations(self) -> np.ndarray:
        """(K, N, D) the vector env's own observations of the last reset or step (no appended slices)."""
        return self.env.core_observations() if isinstance(self.env, VectorWrapper) else self._core

    def reset(self, seed=None, options=None):
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        return self.env.step(actions)

    def close(self) -> None:
        self.env.close()


def _started_teams(env, options, num_envs: int) -> np.ndarray:
    mask = None if options is None else options.get("reset_mask")
    return np.ones(num_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool).copy()


class _Tracking(VectorWrapper):
    """Tracks which teams start an episode at each step (autoreset) and the core observations."""

    def __init__(self, env):
        super().__init__(env)
        self._ended = np.zeros(env.num_envs, dtype=bool)
        self._core = None

    def _inner_core(self, obs):
        return self.env.core_observations() if isinstance(self.env, VectorWrapper) else obs

    def _restart(self, term, trunc, infos) -> tuple[np.ndarray, np.ndarray]:
        """(teams whose returned observation starts an episode, teams whose episode ended this step)."""
        ended = np.asarray(term).any(axis=1) | np.asarray(trunc).any(axis=1)
        mode = self.env.autoreset_mode
        if mode == "next_step":
            restart, self._ended = self._ended, ended
            return restart, ended
        if mode == "same_step":
            return ended, ended
        return np.zeros_like(ended), ended


class _Appending(_Tracking):
    """Appends named slices to every agent's observation (subclasses: `extra_sizes()`,
    `extra(infos) -> (K, M, E)`; `on_reset(core, teams, infos)` and `on_step(core, restart, infos)` for
    a wrapper with state)."""

    def __init__(self, env):
        super().__init__(env)
        self._extra = list(self.extra_sizes())
        d = int(env.single_observation_space.shape[-1])
        self.obs_slices = dict(env.obs_slices)
        for name, size in self._extra:
            self.obs_slices[name] = slice(d, d + size)
            d += size
        m = env.n_agents
        dtype = env.single_observation_space.dtype
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (m, d), dtype=dtype)
        self.observation_space = spaces.Box(-np.inf, np.inf, (env.num_envs, m, d), dtype=dtype)

    def extra_sizes(self) -> list:
        raise NotImplementedError

    def on_reset(self, core, teams, infos) -> None:
        """The teams `teams` (K,) bool started (their first observations `core`); default: nothing."""

    def on_step(self, core, restart, infos) -> None:
        """A step's observations `core`, the teams `restart` (K,) bool restarting; default: nothing."""

    def _augment(self, obs, extra):
        return np.concatenate([obs, extra.astype(obs.dtype, copy=False)], axis=-1)

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        teams = _started_teams(self.env, options, self.env.num_envs)
        self._core = self._inner_core(obs)
        self._ended[teams] = False
        self.on_reset(self._core, teams, infos)
        return self._augment(obs, self.extra(infos)), infos

    def step(self, actions):
        obs, rew, term, trunc, infos = self.env.step(actions)
        self._core = self._inner_core(obs)
        restart, ended = self._restart(term, trunc, infos)
        final = infos.get("final_obs") if self.env.autoreset_mode == "same_step" and ended.any() else None
        if final is not None:
            final_core = self.env.core_final_observations(infos) if isinstance(self.env, VectorWrapper) else final
            self._final_core = final_core
            # the ending step's appended slices (before the teams restart)
            mixed = np.where(ended[:, None, None], final_core, self._core)
            self.on_step(mixed, np.zeros_like(ended), infos.get("final_info", infos))
            infos["final_obs"] = self._augment(final, np.where(ended[:, None, None], self.extra(infos["final_info"]), 0.0))
            self.on_reset(self._core, ended, infos)
        else:
            self.on_step(self._core, restart, infos)
            if restart.any():
                self.on_reset(self._core, restart, infos)
        return self._augment(obs, self.extra(infos)), rew, term, trunc, infos

    def core_final_observations(self, infos) -> np.ndarray:
        """The core observations of the ending step (same_step autoreset)."""
        return self._final_core


class VectorEstimatesWrapper(_Appending):
    """Appends each agent's own estimates (`est_*`, module docstring); `config` a PipelineConfig or
    preset name ("paper", "first_order", "improved"); `uncertainty=True` also appends the standard
    errors and converged flags (`est_*_std`, `est_converged`: `wrappers/estimates.py`, opt-in; the
    default observation is unchanged)."""

    def __init__(self, env, config="paper", uncertainty: bool = False):
        from coop_aerial_env.wrappers.estimates import pipeline_config

        self.family = bool(getattr(env, "family", False))
        if self.family and uncertainty:
            raise ValueError("uncertainty=True over the random family is not supported (its standard errors are "
                             "packed for one fixed team); use the ParallelEnv EstimatesWrapper")
        self.config = pipeline_config(config)
        self.uncertainty = bool(uncertainty)
        super().__init__(env)
        self.pipeline = None
        self._shared = _shared_policy(env, self.config)
        if self._shared is None and self.family:  # one pipeline per team size (wrappers/family_teams.py)
            cfg = self.config
            self.pipeline = FamilyTeamPipelines(env, lambda ge: BatchEstimationPipeline.for_env(ge, ge.num_envs, cfg))
        elif self._shared is None:
            self.pipeline = BatchEstimationPipeline(env.num_envs, env.n_agents, env.grasp_points, env.dt,
                                                    env.obs_slices, env.noise.q_std, env.noise.qdot_std,
                                                    self.config, env.vehicle.urdf_path)
        self.estimates = None
        self._fresh = np.ones(env.num_envs, dtype=bool)

    def extra_sizes(self):
        from coop_aerial_env.wrappers.estimates import uncertainty_layout

        out = _layout.layout("est", self.env.n_agents)
        return out + uncertainty_layout("est", self.env.n_agents) if self.uncertainty else out

    def on_reset(self, core, teams, infos):
        if self.pipeline is not None:
            self.pipeline.reset(core, teams)
        self._fresh |= teams

    def on_step(self, core, restart, infos):
        if self.family and self.pipeline is not None:
            self.estimates = self.pipeline.update(core, skip=restart)  # a restarting team is reset next
        elif self.pipeline is not None:
            self.estimates = self.pipeline.update(core)
        else:
            self.estimates = self._shared.estimates
        self._fresh &= ~restart
        self._fresh[restart] = True

    def extra(self, infos):
        from coop_aerial_env.wrappers.estimates import pack_uncertainty, team_uncertainty, unknown_uncertainty

        m = self.env.n_agents
        e = self.estimates
        out = np.zeros((self.env.num_envs, m, sum(s for _, s in self._extra)))
        d = len(_layout.zeros(m))  # the default est_* slices; the uncertainty slices follow
        if self.uncertainty:
            out[:, :, d:] = unknown_uncertainty(m)
        if e is None:
            return out
        if self.family:  # each team size's estimates at once, its N agents padded to the M slots
            for n, (teams, es) in e.groups.items():
                out[teams, :n, :d] = _layout.pack_batch(es.mass[teams], es.com[teams], es.shares[teams],
                                                        es.centroid[teams], es.rho[teams], es.heading[teams],
                                                        {q: v[teams] for q, v in es.valid.items()}, m=m)
            out[self._fresh, :, :d] = 0.0
            return out
        out[:, :, :d] = _layout.pack_batch(e.mass, e.com, e.shares, e.centroid, e.rho, e.heading, e.valid)
        if self.uncertainty:
            pipe = self.pipeline if self.pipeline is not None else self._shared.policy.pipeline
            std, conv = team_uncertainty(pipe.agents.methods, self.config, e.valid, self.env.num_envs, m)
            out[:, :, d:] = pack_uncertainty(std, conv, m)
        out[self._fresh, :, :d] = 0.0  # a team's first observation: nothing measured yet
        if self.uncertainty:
            out[self._fresh, :, d:] = unknown_uncertainty(m)
        return out

    def step(self, actions):
        self._fresh[:] = False
        return super().step(actions)


def _shared_policy(env, config):
    """The batched baseline of a residual wrapper under `env` whose pipeline runs `config`'s main
    methods (its estimates are then this wrapper's), else None."""
    import dataclasses

    inner = env
    while isinstance(inner, VectorWrapper):
        if isinstance(inner, VectorResidualWrapper):
            cfg = getattr(inner.policy, "pipeline_config", None)
            if cfg is not None and dataclasses.replace(cfg, extra=()) == dataclasses.replace(config, extra=()):
                return inner
        inner = inner.env
    return None


class VectorPrivilegedWrapper(_Appending):
    """Appends the ground truth (`true_*`). PRIVILEGED: not for deployable policies."""

    def __init__(self, env):
        if getattr(env, "infos_mode", "minimal") != "full":
            raise ValueError(f"VectorPrivilegedWrapper reads the ground truth from the infos: it needs "
                             f"infos='full', currently infos={getattr(env, 'infos_mode', None)!r}")
        super().__init__(env)
        self._truth = None

    def extra_sizes(self):
        return _layout.layout("true", self.env.n_agents)

    def extra(self, infos):
        m = self.env.n_agents
        out = np.zeros((self.env.num_envs, m, sum(s for _, s in self._extra)))
        truths = infos.get("ground_truth")
        if truths is None:
            return out
        groups: dict = {}  # the teams of each size (the random family's differ), their truths at once
        for k, t in enumerate(truths):
            if t is not None:
                groups.setdefault(len(t.q), []).append(k)
        for n, teams in groups.items():
            ts = [truths[k] for k in teams]
            d = derived_batch(ts)  # the grasp-wrench bookkeeping of the K teams in one pass
            kk = len(teams)
            valid = {q: np.ones((kk, n), dtype=bool) for q in _layout.VALID_KEYS}
            mass = np.repeat(np.array([t.payload_mass for t in ts], dtype=float)[:, None], n, axis=1)
            com = np.broadcast_to(np.array([np.asarray(t.payload_com_offset[:2], float) for t in ts])[:, None, :],
                                  (kk, n, 2))
            shares = np.broadcast_to(d["force_share"][:, None, :], (kk, n, n))
            out[teams, :n] = _layout.pack_batch(mass, com, shares, d["rho"].mean(axis=2), d["rho"], d["heading"],
                                                valid, m=m)
        return out


class VectorAgentIndexWrapper(_Appending):
    """Appends the agent one-hot `agent_index` (M) for parameter sharing."""

    def extra_sizes(self):
        return [("agent_index", self.env.n_agents)]

    def extra(self, infos):
        m = self.env.n_agents
        return np.broadcast_to(np.eye(m), (self.env.num_envs, m, m))


class VectorResidualWrapper(_Tracking):
    """Residual actions over the batched scripted baseline (module docstring).

    base: a baseline variant name ("paper", "first_order", "improved", "nominal"), resolved through
    the entry-point group `coop_aerial_env.batch_base_policies`, or a factory(env, n_teams); scale: > 0,
    normalised action units per unit of the agent's action."""

    def __init__(self, env, base="paper", scale: float = 0.2):
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be > 0, currently {scale!r}")
        family = bool(getattr(env, "family", False))
        super().__init__(env)
        self.base, self.scale = base, float(scale)
        # the batched baseline is injected (entry-point group `coop_aerial_env.batch_base_policies`,
        # registered by the baselines package): this library imports no policy package
        if callable(base):  # a factory(env, n_teams) -> a policy with reset/estimate/control
            make = base
        else:
            factory = _batch_policy_factory()

            def make(e, k):
                return factory(e, variant=base, n_teams=k)
        # over the family, one policy per team size (wrappers/family_teams.py)
        self.policy = FamilyTeamPolicies(env, lambda ge: make(ge, ge.num_envs)) if family else make(env, env.num_envs)
        self.estimates = None
        self._base_actions = None

    def _plan(self, core, estimate_obs=None):
        """This step's estimates (from `estimate_obs`, default `core`; the teams that restart are
        reset from `core`) and the base actions from `core`."""
        if estimate_obs is None:
            self.estimates = self.policy.estimate(core)
        else:
            self.estimates = self.policy.estimate(estimate_obs, reset_obs=core)
        self._base_actions = np.asarray(self.policy.control(core, self.estimates), dtype=np.float32)

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        teams = _started_teams(self.env, options, self.env.num_envs)
        self._core = self._inner_core(obs)
        self._ended[teams] = False
        self.policy.reset(teams)
        self._plan(self._core)
        infos["base_action"] = self._base_actions.copy()
        return obs, infos

    def step(self, actions):
        a = np.asarray(actions, dtype=np.float32)
        if a.shape != self._base_actions.shape:
            raise ValueError(f"actions must be shape {self._base_actions.shape}, currently {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"action of team {bad[0]}, agent {bad[1]} is not finite: {a[tuple(bad[:2])].tolist()}")
        out = np.clip(self._base_actions + self.scale * np.clip(a, -1.0, 1.0), -1.0, 1.0)
        obs, rew, term, trunc, infos = self.env.step(out)
        self._core = self._inner_core(obs)
        restart, ended = self._restart(term, trunc, infos)
        if self.env.autoreset_mode == "same_step" and ended.any():
            self._final_core = (self.env.core_final_observations(infos) if isinstance(self.env, VectorWrapper)
                                else infos["final_obs"])
            # the ending teams' estimators take their last observation (the estimates of the
            # ending step, for final_obs), then restart from their first one
            self.policy.reset(ended)
            self._plan(self._core, np.where(ended[:, None, None], self._final_core, self._core))
        else:
            if restart.any():
                self.policy.reset(restart)
            self._plan(self._core)
        infos["base_action"] = self._base_actions.copy()
        return obs, rew, term, trunc, infos

    def core_final_observations(self, infos) -> np.ndarray:
        return self._final_core


BATCH_ENTRY_POINT_GROUP = "coop_aerial_env.batch_base_policies"


def _batch_policy_factory():
    """The batched base policy's factory(env, variant=, n_teams=) of the entry-point group (the
    baselines package registers `BatchBaselinePolicy`)."""
    from importlib import metadata

    for dist in metadata.distributions():
        for ep in dist.entry_points:
            if ep.group == BATCH_ENTRY_POINT_GROUP:
                return ep.load()
    raise ValueError(f"no batched base policy is installed (entry-point group {BATCH_ENTRY_POINT_GROUP!r}); "
                     "install the project with its baselines (pip install -e .)")


def wrap_vector_env(env, wrapper=None, residual=None, residual_scale: float = 0.2, pipeline="paper",
                    agent_index: bool = False, uncertainty: bool = False):
    """The research configuration on a vector env in one call (module docstring's order);
    `uncertainty=True` (with an estimates wrapper only) appends the estimates' standard errors and
    converged flags (`VectorEstimatesWrapper`)."""
    if wrapper not in WRAPPERS:
        raise ValueError(f"wrapper must be one of {WRAPPERS}, currently {wrapper!r}")
    if uncertainty and (wrapper is None or "estimates" not in wrapper):
        raise ValueError(f"uncertainty=True needs an estimates wrapper, currently wrapper={wrapper!r}")
    if residual is not None:
        env = VectorResidualWrapper(env, base=residual, scale=residual_scale)
    if wrapper is not None and "estimates" in wrapper:
        env = VectorEstimatesWrapper(env, pipeline, uncertainty=uncertainty)
    if wrapper is not None and "privileged" in wrapper:
        env = VectorPrivilegedWrapper(env)
    if agent_index:
        env = VectorAgentIndexWrapper(env)
    return env
