"""The trained agents shipped in `agents/checkpoints/`, as evaluation policy factories.

Each function takes the env the evaluation flies and returns an `agents.policy.TrainedPolicy`
(the `reset(seed)` / `act(observations)` protocol on the bare env's observations), so that

    coop-aerial evaluate --policy agents.entries:random_residual_ppo_estimates ...

runs the entry through the evaluation's `module:callable` policy spec. Every entry is a residual
PPO over the scripted `paper` baseline (baselines/policy.py as of commit 96412bd, team-consistent
body roll), trained with paper noise, local frames (docs/agents.md, "Results").

Which scenarios an entry flies: a `two_bar_*` agent only envs with two_bar's observation layout
(N = 2); a `random_*` agent any transport env of N <= 4 agents (the random family's padding,
`coop_aerial_env.envs.random_family.family_observation`), hence the leaderboard's `two_bar` and `three_triangle`.
"""

from __future__ import annotations

from pathlib import Path

from agents.policy import TrainedPolicy

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"


def two_bar_residual_ppo_estimates(env) -> TrainedPolicy:
    """two_bar, estimates wrapper (`est_*` slices), seed 0, 48k slot steps (24k team steps)."""
    return TrainedPolicy(env, CHECKPOINTS / "two_bar_est_s0")


def two_bar_residual_ppo_plain(env) -> TrainedPolicy:
    """two_bar, no estimates (the comparison), seed 0, 48k slot steps."""
    return TrainedPolicy(env, CHECKPOINTS / "two_bar_plain_s0")


def two_bar_residual_ppo_estimates_seed1(env) -> TrainedPolicy:
    """two_bar, estimates wrapper, seed 1, 48k slot steps."""
    return TrainedPolicy(env, CHECKPOINTS / "two_bar_est_s1")


def two_bar_residual_ppo_plain_seed1(env) -> TrainedPolicy:
    """two_bar, no estimates, seed 1, 48k slot steps."""
    return TrainedPolicy(env, CHECKPOINTS / "two_bar_plain_s1")


def random_residual_ppo_estimates(env) -> TrainedPolicy:
    """The random family, estimates wrapper, seed 0, 24k slot steps (6k team steps: 4 padded
    slots per team step). Flies the family or any fixed scenario of N <= 4."""
    return TrainedPolicy(env, CHECKPOINTS / "random_est_s0")


def random_residual_ppo_plain(env) -> TrainedPolicy:
    """The random family, no estimates, seed 0, 24k slot steps. Flies the family or any fixed
    scenario of N <= 4."""
    return TrainedPolicy(env, CHECKPOINTS / "random_plain_s0")
