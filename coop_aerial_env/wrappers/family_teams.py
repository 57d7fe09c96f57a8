"""The randomised family's teams in the batched wrappers (`wrappers/vector.py`): one fixed-team
object per team.

The batched estimators and the batched baseline are built for one known team: N and the grasp
layout are fixed when `BatchEstimationPipeline` or `BatchBaselinePolicy` is made (the paper's
assumption 3, and every per-row constant derived from it). The family's teams differ in both, and
each reset may draw a new payload. Over the family (`vector_env("random", ...)`) the vector
wrappers therefore keep one such object per team, for K = 1:

- built from the team's current draw (`team_env`: its N, grasp points and scenario, the
  transport env's observation slices for N) and rebuilt when a reset gives the team a new payload
  (the object of an ending episode still takes that episode's last observation first, for the
  `same_step` autoreset's `final_obs`);
- fed its team's observation cut back from the family's padded layout (`envs/layout.py:
  family_slices`, M slots) to the transport layout of its N (`transport_rows`): exactly what the
  single family env's inner transport env gives the ParallelEnv wrappers;
- its outputs padded back to the M slots (an absent agent's base action and appended slices 0).

So team k of the wrapped family vector env sees what the ParallelEnv family chain reset with seed
s + k sees (`tests/test_vector_wrappers_family.py`), but the estimators and the baseline run one
team at a time: their cost per team step is that of a K = 1 batch, not a share of a K-team batch
(`coop-aerial bench` has the figures; the physics stays batched).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from coop_aerial_env.envs.layout import family_slices, transport_slices

__all__ = ["FamilyTeamPipelines", "FamilyTeamPolicies", "team_env", "transport_rows"]


def transport_rows(obs: np.ndarray, n: int, m: int) -> np.ndarray:
    """(n, D_N) the transport layout of a team of n agents from its family observation (M, D_M):
    the first n rows, each without its padded `others` slots, `others_mask` and `grasp_layout`."""
    sl = family_slices(m)
    rows = np.asarray(obs)[:n]
    return np.concatenate([rows[:, :sl["others"].start], rows[:, sl["others"].start:sl["others"].start + 8 * (n - 1)],
                           rows[:, sl["payload_desired"]], rows[:, sl["phase"]]], axis=1)


def _base(env):
    """The vector env under a chain of vector wrappers."""
    return getattr(env, "unwrapped", env)


def team_env(env, k: int) -> SimpleNamespace:
    """Team k's static facts as a fixed-team env (what `BatchEstimationPipeline.for_env` and
    `BatchBaselinePolicy` read): its current draw's scenario, N, grasp points (payload frame, m),
    the transport layout's `obs_slices` for N, and the vector env's dt, noise, vehicle, model and
    action mode."""
    base = _base(env)
    scenario = base.team_scenarios[k]
    n = int(scenario.n_agents)
    return SimpleNamespace(scenario=scenario, possible_agents=[f"drone_{i}" for i in range(n)], n_agents=n,
                           num_envs=1, grasp_points=scenario.payload.grasp_points.copy(), obs_slices=transport_slices(n),
                           dt=base.dt, noise=base.noise, vehicle=base.vehicle, model=base.model,
                           action_mode=base.action_mode)


class _PerTeam:
    """One object per team, `make(team_env) -> object` (K = 1), built at the team's first reset and
    rebuilt when its scenario changes (`refresh`); team 0's is built at once (its settings, e.g.
    `pipeline_config`, are every team's: one `make`)."""

    def __init__(self, env, make):
        if not hasattr(_base(env), "team_scenarios"):
            raise ValueError("the per-team wrappers of the family need the in-process vector env (its teams' "
                             f"draws), not {type(_base(env)).__name__}")
        self.env, self.make = _base(env), make
        self.k, self.m = int(env.num_envs), int(env.n_agents)
        self.scenarios = [None] * self.k
        self.objects = [None] * self.k
        self.n = np.zeros(self.k, dtype=int)
        self.refresh(0)  # the others at their first reset (the env's first reset draws every team anew)

    def refresh(self, k: int):
        """Team k's object for its current draw (built anew if the draw changed)."""
        scenario = self.env.team_scenarios[k]
        if scenario is not self.scenarios[k]:
            te = team_env(self.env, k)
            self.objects[k], self.scenarios[k], self.n[k] = self.make(te), scenario, te.n_agents
        return self.objects[k]

    def built(self, k: int):
        """Team k's object; RuntimeError if the team has not been reset yet."""
        if self.objects[k] is None:
            raise RuntimeError(f"team {k} has not been reset yet: reset it before stepping its estimators or policy")
        return self.objects[k]

    def rows(self, obs: np.ndarray, k: int) -> np.ndarray:
        """(1, N_k, D_N) team k's observation in the transport layout of its object's N."""
        return transport_rows(obs[k], int(self.n[k]), self.m)[None]


class FamilyTeamPipelines(_PerTeam):
    """The estimators of every team, one `BatchEstimationPipeline` (K = 1) each: `make(team_env)`.
    `reset(obs (K, M, D), teams (K,) bool)`; `update(obs, skip=None) -> [BatchEstimates (1, N_k) or
    None]` (teams of `skip` not updated: their observation already starts an episode)."""

    def reset(self, obs, teams) -> None:
        for k in np.flatnonzero(teams):
            self.refresh(int(k)).reset(self.rows(obs, int(k)))

    def update(self, obs, skip=None) -> list:
        return [None if skip is not None and skip[k] else self.built(k).update(self.rows(obs, k))
                for k in range(self.k)]


class FamilyTeamPolicies(_PerTeam):
    """A batched base policy's interface (`reset`, `estimate`, `control`, as `BatchBaselinePolicy`)
    over the family, one policy (K = 1) per team: `make(team_env)`. `estimates` is the list of the
    teams' own estimates (`BatchEstimates` (1, N_k) or None); `control` uses each team's own (its
    `estimates` argument must be None or this list)."""

    def __init__(self, env, make):
        super().__init__(env, make)
        self._restart = np.ones(self.k, dtype=bool)
        self.estimates: list = [None] * self.k
        self.pipeline_config = getattr(self.objects[0], "pipeline_config", None)  # every team's (one make)

    def reset(self, teams=None) -> None:
        mask = np.ones(self.k, dtype=bool) if teams is None else np.asarray(teams, dtype=bool)
        if mask.shape != (self.k,):
            raise ValueError(f"teams must be None or a bool array of shape ({self.k},), currently {teams!r}"[:300])
        self._restart |= mask

    def estimate(self, observations, reset_obs=None) -> list:
        """Every team's estimates from `observations` (K, M, D); a team reset since its last step
        first takes its ending episode's last observation (when `reset_obs` holds the new one: a
        same-step autoreset), then restarts - rebuilt for a new draw - from `reset_obs` (default
        `observations`)."""
        obs = np.asarray(observations, dtype=float)
        first = obs if reset_obs is None else np.asarray(reset_obs, dtype=float)
        out = []
        for k in range(self.k):
            if not self._restart[k]:
                out.append(self.built(k).estimate(self.rows(obs, k)))
                continue
            ending = (self.objects[k].estimate(self.rows(obs, k))
                      if reset_obs is not None and self.objects[k] is not None else None)
            policy = self.refresh(k)
            policy.reset()
            started = policy.estimate(self.rows(first, k))
            out.append(ending if reset_obs is not None else started)
        self._restart[:] = False
        self.estimates = out
        return out

    def control(self, observations, estimates=None) -> np.ndarray:
        """(K, M, A) float32 every team's actions (its policy's own estimates), 0 for absent agents."""
        if estimates is not None and estimates is not self.estimates:
            raise ValueError("over the family each team's policy uses its own estimates: pass None or "
                             "this policy's `estimates`")
        obs = np.asarray(observations, dtype=float)
        acts = [self.built(k).control(self.rows(obs, k))[0] for k in range(self.k)]
        out = np.zeros((self.k, self.m, acts[0].shape[-1]), dtype=np.float32)
        for k, a in enumerate(acts):
            out[k, :len(a)] = a
        return out
