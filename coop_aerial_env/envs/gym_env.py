"""`CoopAerial-v0`: the Gymnasium single-agent view of the transport task.

The same task as `CoopAerialParallelEnv` with every agent's observation concatenated (agent order
`drone_0` ... `drone_{N-1}`) and one action vector holding every agent's action in that order - for
single-agent RL libraries and for centralised control. The reward is the team's mean reward; an
episode terminates or truncates when the ParallelEnv's does. Arguments are the ParallelEnv's
(`coop_aerial_env.envs.transport`); `info` carries the ParallelEnv's per-agent infos under `agents`.

    env = gymnasium.make("CoopAerial-v0", scenario="two_bar", noise="none")
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from coop_aerial_env.envs.transport import CoopAerialParallelEnv


class CoopAerialGymEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 30}

    def __init__(self, render_mode=None, **kwargs):
        self.par = CoopAerialParallelEnv(render_mode=render_mode, **kwargs)
        self.render_mode = render_mode
        self.agents = list(self.par.possible_agents)
        obs_dims = [self.par.observation_space(a).shape[0] for a in self.agents]
        act_dims = [self.par.action_space(a).shape[0] for a in self.agents]
        self._obs_split = np.cumsum(obs_dims)[:-1]
        self._act_split = np.cumsum(act_dims)[:-1]
        self.observation_space = spaces.Box(-np.inf, np.inf, (sum(obs_dims),), dtype=self.par.obs_dtype)
        self.action_space = spaces.Box(-1.0, 1.0, (sum(act_dims),), dtype=np.float32)
        self.dt = self.par.dt

    def _flat(self, obs: dict) -> np.ndarray:
        return np.concatenate([obs[a] for a in self.agents])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        obs, infos = self.par.reset(seed=seed, options=options)
        return self._flat(obs), {"agents": infos}

    def step(self, action):
        action = np.asarray(action, dtype=float).reshape(-1)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must be shape {self.action_space.shape}, currently {action.shape}")
        parts = np.split(action, self._act_split)
        obs, rew, term, trunc, infos = self.par.step(dict(zip(self.agents, parts)))
        reward = float(np.mean([rew[a] for a in self.agents]))
        return (self._flat(obs), reward, any(term.values()), any(trunc.values()), {"agents": infos})

    def render(self):
        return self.par.render()

    def close(self):
        """Close the ParallelEnv beneath (idempotent); every later call but `close()` raises."""
        self.par.close()
