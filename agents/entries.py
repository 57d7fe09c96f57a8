"""The trained agents shipped in `agents/checkpoints/`, as evaluation policy factories.

Each function takes the env the evaluation flies and returns an `agents.policy.TrainedPolicy`
(the `reset(seed)` / `act(observations)` protocol on the bare env's observations), so that

    coop-aerial evaluate --policy agents.entries:two_bar_residual_ppo_estimates ...

runs the entry through the evaluation's `module:callable` policy spec. Every entry is a residual
PPO over the scripted `paper` baseline, trained with paper noise (docs/agents.md, "Results").
"""

from __future__ import annotations

from pathlib import Path

from agents.policy import TrainedPolicy

CHECKPOINTS = Path(__file__).resolve().parent / "checkpoints"


def two_bar_residual_ppo_estimates(env) -> TrainedPolicy:
    """two_bar, estimates wrapper (`est_*` slices), 24k slot steps."""
    return TrainedPolicy(env, CHECKPOINTS / "two_bar_est")


def two_bar_residual_ppo_plain(env) -> TrainedPolicy:
    """two_bar, no estimates (the comparison), 24k slot steps."""
    return TrainedPolicy(env, CHECKPOINTS / "two_bar_plain")


def random_residual_ppo_estimates(env) -> TrainedPolicy:
    """The random family (fly it on `make_random_env()`), estimates wrapper, 12k slot steps."""
    return TrainedPolicy(env, CHECKPOINTS / "random_est")


def random_residual_ppo_plain(env) -> TrainedPolicy:
    """The random family, no estimates, 12k slot steps."""
    return TrainedPolicy(env, CHECKPOINTS / "random_plain")
