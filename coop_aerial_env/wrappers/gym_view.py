"""`TeamGymEnv`: the Gymnasium single-agent view of any (wrapped) ParallelEnv of this project.

Like `CoopAerial-v0` (`envs/gym_env.py`), but over an env you built and wrapped yourself, so that
the estimate / privileged / residual wrappers reach single-agent libraries too. The observation is
every possible agent's observation concatenated (agent order `drone_0` ... `drone_{M-1}`; an
absent agent of the random family contributes zeros), the action every possible agent's action
concatenated (an absent agent's part is ignored), the reward the mean over the present agents;
it terminates / truncates when the ParallelEnv's episode does. `info["agents"]` holds the
per-agent infos, `info["present"]` the (M,) mask of present agents.

    env = TeamGymEnv(EstimatesWrapper(coop_aerial_env.parallel_env("two_bar")))
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class TeamGymEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 30}

    def __init__(self, par_env):
        self.par = par_env
        self.render_mode = getattr(par_env, "render_mode", None)
        self.names = list(par_env.possible_agents)
        self._obs_dims = [int(par_env.observation_space(a).shape[0]) for a in self.names]
        self._act_dims = [int(par_env.action_space(a).shape[0]) for a in self.names]
        self._act_split = np.cumsum(self._act_dims)[:-1]
        self.observation_space = spaces.Box(-np.inf, np.inf, (sum(self._obs_dims),), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (sum(self._act_dims),), dtype=np.float32)

    def _flat(self, obs: dict) -> np.ndarray:
        return np.concatenate([np.asarray(obs[a], dtype=float) if a in obs else np.zeros(d)
                               for a, d in zip(self.names, self._obs_dims)])

    def _present(self, obs: dict) -> np.ndarray:
        return np.array([a in obs for a in self.names], dtype=bool)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        obs, infos = self.par.reset(seed=seed, options=options)
        self._last_present = self._present(obs)
        return self._flat(obs), {"agents": infos, "present": self._last_present}

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must be shape {self.action_space.shape}, currently {action.shape}")
        active = list(self.par.agents)
        parts = dict(zip(self.names, np.split(action, self._act_split)))
        obs, rew, term, trunc, infos = self.par.step({a: parts[a] for a in active})
        reward = float(np.mean([rew[a] for a in active]))
        self._last_present = self._present(obs)
        return (self._flat(obs), reward, any(term.values()), any(trunc.values()),
                {"agents": infos, "present": self._last_present})

    def render(self):
        return self.par.render()

    def close(self):
        self.par.close()
