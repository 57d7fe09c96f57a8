"""The team view of K teams as a Gymnasium `VectorEnv`: `CoopAerialTeamVectorEnv`.

## Description
K teams of the transport task (`coop_aerial_env.vector_env`, `envs/vector.py`: its tables of shapes,
autoreset modes and infos hold here) seen as `gymnasium.make("CoopAerial-v0")` sees one team
(`envs/gym_env.py`): every agent's observation concatenated in agent order (`drone_0` ...
`drone_{N-1}`), one action vector holding every agent's action in that order, the team's mean
reward, one termination and one truncation per team. For single-agent (centralised) learners that
take a Gymnasium vector env, and for TorchRL's `GymWrapper` (`docs/rl_libraries.md`).

| | |
|---|---|
| Observations | (K, N D), the vector env's (K, N, D) with each team's rows concatenated; its dtype (float64 or `obs_dtype`) |
| Actions | (K, N A) float32 in [-1, 1], split into (K, N, A) in agent order |
| Rewards | (K,) float64: the mean of the team's present agents' rewards (all N but in the random family) |
| Terminations, truncations | (K,) bool: the team's episode ended (every agent ends together) |
| Infos | the vector env's dict of arrays, passed through; with `"same_step"` `infos["final_obs"]` is (K, N D) too |
| `metadata["autoreset_mode"]`, `autoreset_mode` | the `gymnasium.vector.AutoresetMode` of the vector env's `autoreset_mode` |
| `single_observation_space`, `single_action_space` | Box (N D,), Box (N A,); `observation_space`, `action_space` their batches over K |

Seeds as the vector env's (and as Gymnasium's `SyncVectorEnv` of `CoopAerial-v0`): `reset(seed=s)`
resets team k with s + k, so team k's first episode is `gymnasium.make("CoopAerial-v0")`'s reset with
seed s + k, bit for bit. Later episodes of a team continue its own generator (`SyncVectorEnv`'s single
envs draw a fresh seed instead, so from the second episode on the two differ).
`reset(options={"reset_mask": mask})` (K,) bool resets only those teams (`"disabled"` mode: Gymnasium's
convention for `AutoresetMode.DISABLED`).

## Arguments
`CoopAerialTeamVectorEnv(num_envs=K, **kwargs)` builds `coop_aerial_env.vector_env(num_envs=K, **kwargs)`
(K = 16 if not given; `kwargs` are the vector env's: `scenario`, `autoreset_mode`, ... and the single
env's); `CoopAerialTeamVectorEnv(vector_env=venv)` wraps a vector env you built (any object with the
vector env's API). Through Gymnasium's registry:

    env = gymnasium.make_vec("CoopAerial-v0", num_envs=8, vectorization_mode="vector_entry_point",
                             scenario="two_bar", autoreset_mode="same_step")

(needs `vector_entry_point=VECTOR_ENTRY_POINT` in the `CoopAerial-v0` registration.)

## Lifecycle
`close()` closes the vector env beneath, also one given to the constructor (idempotent).
`render()` returns the vector env's frame, team 0's (H, W, 3) uint8 with `render_mode="rgb_array"`, not
Gymnasium's tuple of one frame per team (so Gymnasium's vector video wrappers do not take it).
"""

from __future__ import annotations

import numbers

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

__all__ = ["AUTORESET_MODES", "CoopAerialTeamVectorEnv", "VECTOR_ENTRY_POINT"]

VECTOR_ENTRY_POINT = "coop_aerial_env.envs.gym_vector:CoopAerialTeamVectorEnv"

# the vector env's autoreset_mode names -> Gymnasium's enum
AUTORESET_MODES = {"next_step": AutoresetMode.NEXT_STEP, "same_step": AutoresetMode.SAME_STEP,
                   "disabled": AutoresetMode.DISABLED}


class CoopAerialTeamVectorEnv(gym.vector.VectorEnv):
    """K teams, each seen as one agent acting for all N (module docstring)."""

    def __init__(self, num_envs: int | None = None, *, vector_env=None, **kwargs):
        if vector_env is None:
            import coop_aerial_env

            vector_env = coop_aerial_env.vector_env(num_envs=16 if num_envs is None else num_envs, **kwargs)
        else:
            if kwargs:
                raise TypeError(f"arguments {sorted(kwargs)} build a vector env; they cannot be given with "
                                "vector_env= (an env already built)")
            if num_envs is not None and num_envs != vector_env.num_envs:
                raise ValueError(f"num_envs={num_envs!r} but the vector env given has {vector_env.num_envs} teams")
        self.vector_env = vector_env
        mode = getattr(vector_env, "autoreset_mode", None)
        if mode not in AUTORESET_MODES:
            raise ValueError(f"the vector env's autoreset_mode must be one of {tuple(AUTORESET_MODES)}, "
                             f"currently {mode!r}")
        self.num_envs = int(vector_env.num_envs)
        obs_space, act_space = vector_env.single_observation_space, vector_env.single_action_space
        self.n_agents, self.obs_dim = obs_space.shape
        self.act_dim = act_space.shape[1]
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self.n_agents * self.obs_dim,),
                                                   dtype=obs_space.dtype)
        self.single_action_space = spaces.Box(-1.0, 1.0, (self.n_agents * self.act_dim,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.autoreset_mode = AUTORESET_MODES[mode]
        self.render_mode = getattr(vector_env, "render_mode", None)
        inner_meta = getattr(vector_env, "metadata", {})
        self.metadata = {"autoreset_mode": self.autoreset_mode,
                         "render_modes": list(inner_meta.get("render_modes", [])),
                         "render_fps": inner_meta.get("render_fps", 30)}
        self.possible_agents = list(getattr(vector_env, "possible_agents",
                                            [f"drone_{i}" for i in range(self.n_agents)]))

    # ------------------------------------------------------------ API
    def reset(self, *, seed=None, options: dict | None = None):
        """Reset every team (or those of `options["reset_mask"]`); seed: int s (team k: s + k), a list
        of K ints or None. Returns observations (K, N D) and the vector env's infos."""
        if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
            super().reset(seed=int(seed))  # Gymnasium's np_random (unused by the teams, which seed themselves)
        obs, infos = self.vector_env.reset(seed=seed, options=options)
        return self._flat_obs(obs), infos

    def step(self, actions):
        """actions (K, N A) -> observations (K, N D), rewards (K,), terminations (K,), truncations (K,),
        infos (the vector env's)."""
        a = np.asarray(actions)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions must be shape {self.action_space.shape} (teams, agents x action), "
                             f"currently {a.shape}")
        obs, rewards, terms, truncs, infos = self.vector_env.step(a.reshape(self.num_envs, self.n_agents,
                                                                           self.act_dim))
        if "final_obs" in infos:
            infos["final_obs"] = self._flat_obs(infos["final_obs"])
        return (self._flat_obs(obs), self.team_reward(rewards, self._mask(infos)), terms.any(axis=1),
                truncs.any(axis=1), infos)

    def state(self) -> np.ndarray:
        """(K, S) the vector env's global state of every team."""
        return self.vector_env.state()

    def render(self):
        """The vector env's frame (team 0's, module docstring), or None without a render mode."""
        return self.vector_env.render()

    def close_extras(self, **kwargs) -> None:
        self.vector_env.close()

    @staticmethod
    def team_reward(rewards: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
        """(K,) the mean over each team's present agents of rewards (K, N); mask (K, N) bool or None (all)."""
        if mask is None or mask.all():
            return rewards.mean(axis=1)
        return np.where(mask, rewards, 0.0).sum(axis=1) / np.maximum(mask.sum(axis=1), 1)

    # ------------------------------------------------------------ internals
    def _flat_obs(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(obs).reshape(self.num_envs, self.n_agents * self.obs_dim)

    def _mask(self, infos: dict):
        """The mask of the agents that acted this step: an ended team's from its final infos (a
        same-step reset may draw another team), the others' from infos."""
        mask = infos.get("agent_mask")
        final = infos.get("final_info")
        if mask is None or final is None or "agent_mask" not in final:
            return mask
        ended = infos["_final_info"]
        return np.where(ended[:, None], final["agent_mask"], mask)
