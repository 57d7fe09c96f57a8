"""A PPO RLModule with a centralised critic: the actor on the agent's own observation, the value on
the team's global state (centralised training, decentralised execution; MAPPO's critic).

Observation space: the dict {"obs": Box (D,), "state": Box (S,)} of `agents/rllib_env.py`'s
`StateObservation`. Actor: MLP(D -> hidden -> 2 A), the mean and log std of RLlib's diagonal
Gaussian (`TorchDiagGaussian`, the default for a Box action space). Critic: MLP(S + D -> hidden -> 1):
the state and the agent's own observation (which carries its one-hot, so that the value is the
agent's). Only the actor is needed to fly: `agents/rllib_policy.py` reads its mean.

model_config: {"hidden": [64, 64]} (tanh layers).
"""

from __future__ import annotations

import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule

__all__ = ["CentralCriticModule"]


def _mlp(sizes: list[int]) -> torch.nn.Sequential:
    layers: list[torch.nn.Module] = []
    for k in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[k], sizes[k + 1]))
        if k < len(sizes) - 2:
            layers.append(torch.nn.Tanh())
    return torch.nn.Sequential(*layers)


class CentralCriticModule(TorchRLModule, ValueFunctionAPI):
    """See the module docstring."""

    def setup(self):
        space = self.observation_space
        d_obs, d_state = int(space["obs"].shape[0]), int(space["state"].shape[0])
        a = int(self.action_space.shape[0])
        hidden = list((self.model_config or {}).get("hidden", [64, 64]))
        self.pi = _mlp([d_obs] + hidden + [2 * a])
        self.vf = _mlp([d_state + d_obs] + hidden + [1])

    def _forward(self, batch, **kwargs):
        obs = batch[Columns.OBS]["obs"].float()
        return {Columns.ACTION_DIST_INPUTS: self.pi(obs)}

    def compute_values(self, batch, embeddings=None):
        o = batch[Columns.OBS]
        return self.vf(torch.cat([o["state"].float(), o["obs"].float()], dim=-1)).squeeze(-1)
