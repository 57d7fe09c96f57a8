"""Interim stand-in (issue 16) until the batched estimation pipeline lands: K per-agent
`EstimationPipeline`s (one per team) behind the batched pipeline's interface (`reset(obs,
teams)`, `update(obs) -> BatchEstimates`-like). Same numbers as the batched pipeline will give (it
is its per-team form); a Python loop over the teams, so no speed-up from batching the estimators.
Removed once `BatchEstimationPipeline` is in the tree."""

from __future__ import annotations

import dataclasses

import numpy as np

from baselines.evaluation.episode import _SHAPES

def active() -> bool:
    """True while the batched pipeline is not in the tree (then both stand-ins are used)."""
    try:
        from coop_aerial_env.estimation.pipeline import BatchEstimationPipeline  # noqa: F401
    except ImportError:
        return True
    return False


_FIELDS = ("mass", "com", "rho", "heading", "shares", "centroid", "grasp_force", "grasp_moment")


@dataclasses.dataclass
class StackedEstimates:
    """`BatchEstimates` (design note issue 16) stacked from K `TeamEstimates` (`teams`)."""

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
    teams: list

    @classmethod
    def of(cls, teams: list, quantities: dict, n: int) -> "StackedEstimates":
        fields = {f: np.array([[getattr(a, f) for a in t.agents] for t in teams], dtype=float) for f in _FIELDS}
        valid = {q: np.array([[a.valid[q] for a in t.agents] for t in teams], dtype=bool)
                 for q in teams[0].agents[0].valid}
        methods = {}
        for name, q in quantities.items():
            shape = _SHAPES[q](n)
            vals = np.full((len(teams), n) + shape, np.nan)
            ok = np.zeros((len(teams), n), dtype=bool)
            for k, t in enumerate(teams):
                me = t.methods[name]
                ok[k] = np.asarray(me.valid, dtype=bool).reshape(-1)
                for i in range(n):
                    if ok[k, i]:
                        vals[k, i] = np.asarray(me.values[i], dtype=float)
            methods[name] = (vals, ok)
        return cls(**fields, valid=valid, methods=methods, time=np.array([t.time for t in teams]), teams=teams)


class PerTeamPipeline:
    """K `EstimationPipeline`s (per-agent, one per team) as a batched pipeline: reset(obs (K, N, D),
    teams=None), update(obs) -> StackedEstimates."""

    def __init__(self, env, n_teams: int, config):
        from coop_aerial_env.estimation.pipeline import EstimationPipeline

        self.k = int(n_teams)
        self.config = config
        self.names = list(env.possible_agents)
        self.pipes = [EstimationPipeline(env, config) for _ in range(self.k)]
        self.last: list = [None] * self.k

    def _dict(self, row) -> dict:
        return {a: row[i] for i, a in enumerate(self.names)}

    def reset(self, obs, teams=None) -> None:
        for k in (range(self.k) if teams is None else np.flatnonzero(teams)):
            self.pipes[k].reset(self._dict(obs[k]))
            self.last[k] = None

    def update(self, obs) -> StackedEstimates:
        from coop_aerial_env.estimation import registry

        teams = [p.update(self._dict(obs[k])) for k, p in enumerate(self.pipes)]
        self.last = teams
        q = {m: registry.get(m).quantity for m in teams[0].methods}
        return StackedEstimates.of(teams, q, len(self.names))
