"""The randomised family's teams in the batched wrappers (`wrappers/vector.py`): one batched
object per team size.

The batched estimators and the batched baseline are built for teams of one size N: N is fixed
when `BatchEstimationPipeline` or `BatchBaselinePolicy` is made (the paper's assumption 3 makes it
known), and each team's grasp layout is a per-row constant of the object (`grasp_points` (K, N, 3)
with `team_scenarios`: its rho priors, grasp yaws, COM bound, consistent-roll projection, the
planner's PE pivot and tilt axis). The family's teams differ in N and layout, and each reset may
draw a new payload. Over the family (`vector_env("random", ...)`) the vector wrappers therefore keep,
for every team size N that has been drawn, **one object for all K teams** (capacity K; row block k
is team k), and:

- when a reset gives team k a new draw of N agents, its block in the size-N object is loaded with
  the draw (`batching.load_team` from a one-team object built for it: its layout's constants and a
  fresh state), then reset from its first observation;
- each step, every size with a member runs once, batched over its K blocks: a member team gets its
  observation cut back from the family's padded layout (`envs/layout.py: family_slices`, M slots)
  to the transport layout of its N (`transport_rows`), exactly what the single family env's inner
  transport env gives the ParallelEnv wrappers; a block whose team is of another size (or has not
  drawn this size yet) is fed the last observation it was given (a frozen, valid state: its
  outputs are never read and it is loaded afresh before its team rejoins);
- the outputs of each team are taken from its own size's object and padded back to the M slots (an
  absent agent's base action and appended slices 0).

So team k of the wrapped family vector env sees what the ParallelEnv family chain reset with seed
s + k sees (`tests/test_vector_wrappers_family.py`), while the estimators and the baseline run one
batched pass per team size (at most three for the default family) instead of one per team: the
cost per team step is a share of a K-team batch (`coop-aerial bench --sections research`). The
price is the frozen blocks: each size's object computes all K blocks.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import SimpleNamespace

import numpy as np

from coop_aerial_env.batching import load_team
from coop_aerial_env.envs.layout import family_slices, transport_slices

__all__ = ["FamilyTeamPipelines", "FamilyTeamPolicies", "group_env", "transport_rows"]


def _transport_columns(n: int, m: int) -> np.ndarray:
    """The family-layout columns (M slots) of the transport layout of n agents, in its order."""
    sl = family_slices(m)
    o = sl["others"].start
    return np.concatenate([np.arange(o), np.arange(o, o + 8 * (n - 1)),
                           np.arange(sl["payload_desired"].start, sl["payload_desired"].stop),
                           np.arange(sl["phase"].start, sl["phase"].stop)])


def transport_rows(obs: np.ndarray, n: int, m: int) -> np.ndarray:
    """(n, D_N) the transport layout of a team of n agents from its family observation (M, D_M):
    the first n rows, each without its padded `others` slots, `others_mask` and `grasp_layout`
    (also (K, M, D_M) -> (K, n, D_N))."""
    obs = np.asarray(obs)
    return obs[..., :n, :][..., _transport_columns(n, m)]


def _base(env):
    """The vector env under a chain of vector wrappers."""
    return getattr(env, "unwrapped", env)


def group_env(env, scenarios: list) -> SimpleNamespace:
    """Teams of one size as a fixed-size env (what `BatchEstimationPipeline.for_env` and
    `BatchBaselinePolicy` read): `num_envs` = len(scenarios), their N, per-team grasp points
    `grasp_points` (K', N, 3) (payload frame, m) with `team_scenarios`, `scenario` the first, the
    transport layout's `obs_slices` for N, and the vector env's dt, noise, vehicle, model and
    action mode."""
    base = _base(env)
    n = int(scenarios[0].n_agents)
    if any(int(sc.n_agents) != n for sc in scenarios):
        raise ValueError(f"a group's teams must have one size, got {[int(sc.n_agents) for sc in scenarios]}")
    return SimpleNamespace(scenario=scenarios[0], team_scenarios=list(scenarios),
                           possible_agents=[f"drone_{i}" for i in range(n)], n_agents=n, num_envs=len(scenarios),
                           grasp_points=np.array([sc.payload.grasp_points for sc in scenarios], dtype=float),
                           obs_slices=transport_slices(n), dt=base.dt, noise=base.noise, vehicle=base.vehicle,
                           model=base.model, action_mode=base.action_mode)


class _BySize:
    """One object per team size, `make(group_env) -> object` for its `num_envs` teams (module
    docstring): built for all K teams when a size is first drawn (every block then started from a
    member's observation by `start(object, obs (K, N, D_N))`), team k's block loaded when a reset
    gives it a new draw (`refresh`); a team not reset yet is in no size."""

    def __init__(self, env, make, start):
        if not hasattr(_base(env), "team_scenarios"):
            raise ValueError("the per-size wrappers of the family need the in-process vector env (its teams' "
                             f"draws), not {type(_base(env)).__name__}")
        self.env, self.make, self._start = _base(env), make, start
        self.k, self.m = int(env.num_envs), int(env.n_agents)
        self.scenarios = [None] * self.k
        self.n = np.zeros(self.k, dtype=int)      # each team's current size (0: not reset yet)
        self.objects: dict = {}                   # N -> the object of the K teams' blocks
        self._held: dict = {}                     # N -> (K, N, D_N) each block's last observation
        self._cols: dict = {}
        self.refresh(0)  # team 0's size at once (its settings are every object's: one `make`); the other
        self.config_source = self.objects[int(self.n[0])]  # teams at their first reset, which draws anew

    def refresh(self, k: int) -> None:
        """Team k's block for its current draw (loaded anew if the draw changed)."""
        scenario = self.env.team_scenarios[k]
        if scenario is self.scenarios[k]:
            return
        n = int(scenario.n_agents)
        if n not in self.objects:
            self.objects[n] = self.make(group_env(self.env, [scenario] * self.k))
            self._cols[n] = _transport_columns(n, self.m)
        else:
            load_team(self.objects[n], k, self.make(group_env(self.env, [scenario])), self.k, n)
        self.scenarios[k], self.n[k] = scenario, n

    def rows(self, obs: np.ndarray, n: int, members: np.ndarray) -> np.ndarray:
        """(K, N, D_N) the size-N object's input: the members' observations in the transport layout
        of N, every other block its last one (module docstring)."""
        obs = np.asarray(obs, dtype=float)
        if n not in self._held:  # a new size: every block starts from a member's observation
            first = obs[np.flatnonzero(members)[0], :n][:, self._cols[n]]
            self._held[n] = np.broadcast_to(first, (self.k,) + first.shape).copy()
            self._start(self.objects[n], self._held[n])
        held = self._held[n]
        if members.any():
            held[members] = obs[members, :n][:, :, self._cols[n]]
        return held

    def sizes(self, teams=None):
        """(N, the (K,) mask of its member teams [among `teams`]) of every size with a member."""
        for n in self.objects:
            members = self.n == n if teams is None else (self.n == n) & teams
            if members.any():
                yield n, members


class FamilyEstimates(Sequence):
    """The teams' estimates over the family, a sequence of K: item k is team k's `BatchEstimates`
    (1, N_k), or None (no estimates this step), cut on first access from its size's batched result;
    `groups` (N -> (member mask (K,), `BatchEstimates` (K, N))) lets a consumer pack every team of a
    size at once."""

    def __init__(self, k: int, groups: dict):
        self.groups = groups
        self._items: list = [None] * k
        self._pending = np.zeros(k, dtype=bool)
        for members, _ in groups.values():
            self._pending |= members

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        k = range(len(self))[k]  # an int in range (IndexError otherwise), negative ones counted from the end
        if self._pending[k]:
            for members, est in self.groups.values():
                if members[k]:
                    self._items[k] = _team_rows(est, k)
            self._pending[k] = False
        return self._items[k]


def _team_rows(est, k: int):
    """Team k of a `BatchEstimates` (K, N) as one of (1, N)."""
    sel = slice(k, k + 1)
    return type(est)(mass=est.mass[sel], com=est.com[sel], rho=est.rho[sel], heading=est.heading[sel],
                     shares=est.shares[sel], centroid=est.centroid[sel], grasp_force=est.grasp_force[sel],
                     grasp_moment=est.grasp_moment[sel], valid={q: v[sel] for q, v in est.valid.items()},
                     methods={name: (v[sel], ok[sel]) for name, (v, ok) in est.methods.items()}, time=est.time[sel])


class FamilyTeamPipelines(_BySize):
    """The estimators of every team, one `BatchEstimationPipeline` per team size: `make(group_env)`.
    `reset(obs (K, M, D), teams (K,) bool)`; `update(obs, skip=None) -> FamilyEstimates` (teams of
    `skip` not updated: their observation already starts an episode; their item None)."""

    def __init__(self, env, make):
        super().__init__(env, make, start=lambda pipeline, obs: pipeline.reset(obs))
        self._started = np.zeros(self.k, dtype=bool)  # teams reset at least once

    def reset(self, obs, teams) -> None:
        teams = np.asarray(teams, dtype=bool)
        self._started |= teams
        for k in np.flatnonzero(teams):
            self.refresh(int(k))
        for n, members in self.sizes(teams):
            self.objects[n].reset(self.rows(obs, n, members), members)

    def update(self, obs, skip=None) -> FamilyEstimates:
        active = np.ones(self.k, dtype=bool) if skip is None else ~np.asarray(skip, dtype=bool)
        if not self._started[active].all():
            raise RuntimeError(f"teams {np.flatnonzero(active & ~self._started).tolist()} have not been reset yet: "
                               "reset them before stepping their estimators")
        groups = {n: (members, self.objects[n].update(self.rows(obs, n, members)))
                  for n, members in self.sizes(active)}
        return FamilyEstimates(self.k, groups)


class FamilyTeamPolicies(_BySize):
    """A batched base policy's interface (`reset`, `estimate`, `control`, as `BatchBaselinePolicy`)
    over the family, one policy per team size: `make(group_env)`. `estimates` is the teams'
    `FamilyEstimates` (None where a size's policy runs no estimators or has just restarted all its
    teams); `control` uses each team's own (its `estimates` argument must be None or these)."""

    def __init__(self, env, make):
        super().__init__(env, make, start=self._start_every_block)
        self._restart = np.ones(self.k, dtype=bool)
        self.estimates = FamilyEstimates(self.k, {})
        self.pipeline_config = getattr(self.config_source, "pipeline_config", None)  # every size's (one make)

    def _start_every_block(self, policy, obs) -> None:
        policy.reset()
        policy.restart_estimators(obs, np.ones(self.k, dtype=bool))

    def reset(self, teams=None) -> None:
        mask = np.ones(self.k, dtype=bool) if teams is None else np.asarray(teams, dtype=bool)
        if mask.shape != (self.k,):
            raise ValueError(f"teams must be None or a bool array of shape ({self.k},), currently {teams!r}"[:300])
        self._restart |= mask

    def estimate(self, observations, reset_obs=None) -> FamilyEstimates:
        """Every team's estimates from `observations` (K, M, D). A team reset since its last step
        restarts - loaded for its new draw - from `reset_obs` (default `observations`); with
        `reset_obs` given (a same-step autoreset) it first takes its ending episode's last
        observation, in `observations`, with the draw it was flown with (its item: those estimates;
        without, None)."""
        obs = np.asarray(observations, dtype=float)
        first = obs if reset_obs is None else np.asarray(reset_obs, dtype=float)
        restart = self._restart.copy()
        stepping = np.ones(self.k, dtype=bool) if reset_obs is not None else ~restart
        groups = {}
        for n, members in self.sizes(stepping):  # one step of every team on the draw it flies (or flew)
            est = self.objects[n].estimate(self.rows(obs, n, members))
            if est is not None:
                groups[n] = (members, est)
        for k in np.flatnonzero(restart):
            self.refresh(int(k))
        for n, starting in self.sizes(restart):  # the new episodes' estimators start from their first observation
            x = self.rows(first, n, starting)
            policy = self.objects[n]
            policy.reset(starting)
            policy.restart_estimators(x, starting)
        self._restart[:] = False
        self.estimates = FamilyEstimates(self.k, groups)
        return self.estimates

    def control(self, observations, estimates=None) -> np.ndarray:
        """(K, M, A) float32 every team's actions (its size's policy with its own estimates), 0 for
        absent agents."""
        if estimates is not None and estimates is not self.estimates:
            raise ValueError("over the family each team's policy uses its own estimates: pass None or "
                             "this policy's `estimates`")
        obs = np.asarray(observations, dtype=float)
        out = None
        for n, members in self.sizes():
            acts = self.objects[n].control(self.rows(obs, n, members))
            if out is None:
                out = np.zeros((self.k, self.m, acts.shape[-1]), dtype=np.float32)
            out[members, :n] = acts[members]
        return out
