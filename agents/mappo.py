"""MAPPO for Stable-Baselines3: PPO with a centralised critic and decentralised actors, shared parameters.

    from agents.mappo import CentralCriticPolicy, mappo_policy_kwargs
    venv = BatchedSharedPolicyVecEnv.from_spec(spec, n_teams=32, central_state=True)
    model = PPO(CentralCriticPolicy, VecNormalize(venv), policy_kwargs=mappo_policy_kwargs(venv))

The slot observation of `BatchedSharedPolicyVecEnv(central_state=True)` is [the agent's own
observation + one-hot (`local_dim`) | the team's global noise-free `state()` (`state_dim`)]. The
actor's features are that vector with the state part multiplied by zero - the actor's first layer
sees only the agent's own entries, so the policy acts from local information alone (decentralised
execution: at evaluation the state part may hold anything, zeros included) - while the critic reads
all of it (centralised training: the value of the team's true state, Yu et al. 2022, "The Surprising
Effectiveness of PPO in Cooperative Multi-Agent Games"). One network for every agent (parameter
sharing, the agent one-hot telling them apart), as `coop-aerial train`'s IPPO.
"""

from __future__ import annotations

import gymnasium
import numpy as np
import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

__all__ = ["LocalFeatures", "CentralCriticPolicy", "mappo_policy_kwargs", "LocalActorPolicy"]


class LocalFeatures(BaseFeaturesExtractor):
    """The observation with every entry from `local_dim` on set to zero (the actor's view)."""

    def __init__(self, observation_space: gymnasium.spaces.Box, local_dim: int):
        dim = int(observation_space.shape[0])
        if not 0 < local_dim <= dim:
            raise ValueError(f"local_dim must be in (0, {dim}], currently {local_dim!r}")
        super().__init__(observation_space, features_dim=dim)
        mask = torch.zeros(dim)
        mask[:local_dim] = 1.0
        self.register_buffer("mask", mask)
        self.local_dim = int(local_dim)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return observations.flatten(1) * self.mask


class CentralCriticPolicy(ActorCriticPolicy):
    """SB3's MLP actor-critic with separate feature extractors: the actor's `LocalFeatures`
    (the agent's own `local_dim` entries), the critic's the whole observation (module docstring)."""

    def __init__(self, *args, local_dim: int, **kwargs):
        kwargs["share_features_extractor"] = False
        self.local_dim = int(local_dim)
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule) -> None:
        # the actor's extractor before the networks and the optimizer are made (it has no parameters)
        self.pi_features_extractor = LocalFeatures(self.observation_space, self.local_dim)
        self.features_extractor = self.pi_features_extractor
        super()._build(lr_schedule)

    def _get_constructor_parameters(self) -> dict:
        data = super()._get_constructor_parameters()
        data["local_dim"] = self.local_dim
        return data


def mappo_policy_kwargs(venv, **kwargs) -> dict:
    """policy_kwargs for `PPO(CentralCriticPolicy, venv, ...)` from a `BatchedSharedPolicyVecEnv`
    built with central_state=True (or a VecEnv wrapper of one, e.g. VecNormalize)."""
    inner = venv
    while not hasattr(inner, "local_dim") and hasattr(inner, "venv"):
        inner = inner.venv
    if not getattr(inner, "central_state", False):
        raise ValueError("MAPPO needs a BatchedSharedPolicyVecEnv built with central_state=True")
    return {"local_dim": int(inner.local_dim), **kwargs}


class LocalActorPolicy:
    """A MAPPO checkpoint's actor on observations without the team state: `inner` (a policy of the
    `reset(seed)` / `act({agent: obs})` protocol acting on the training observation, e.g.
    `agents.policy.WrappedEnvPolicy`) gets each agent's observation with `state_dim` zeros appended
    in place of the state, which the actor masks out (`LocalFeatures`): the same actions as with the
    true state, bit for bit (tests/test_mappo.py)."""

    privileged = False

    def __init__(self, inner, state_dim: int):
        self.inner, self.state_dim = inner, int(state_dim)

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)

    def act(self, observations: dict) -> dict:
        pad = np.zeros(self.state_dim)
        return self.inner.act({a: np.concatenate([np.asarray(o, dtype=np.float64), pad])
                               for a, o in observations.items()})
