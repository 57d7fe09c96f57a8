"""Parameter sharing for Stable-Baselines3 over the batched env: K teams x N agents as K N VecEnv slots.

`BatchedSharedPolicyVecEnv` is an SB3 `VecEnv` over one vector env (`coop_aerial_env.vector_env`,
`envs/vector.py`, with its batched observation and residual wrappers, `wrappers/vector.py`) that steps
K teams as arrays in this process: slot i = k N + j is agent j of team k,
all driven by one policy. The same slots and info conventions as `agents/sb3_adaptor.py`'s
`SharedPolicyVecEnv` (a team per gymnasium env, in this process or in SB3's `SubprocVecEnv`), without a
Python env per team:

- `num_envs` = K N slots (`n_teams` = K, 16 if not given; `m` = N slots per team).
- Observation (D,) float32 per slot: agent j's observation of team k, with `agent_index` the (N,)
  one-hot of j appended (as `AgentIndexWrapper`); an absent agent's slot is all zeros.
- Action (A,) float32 per slot in [-1, 1]; an absent agent's is ignored.
- Reward: agent j's reward (absent: 0).
- Done: every slot of a team at the team's episode end, with SB3's same-step reset: the slot's
  observation is the next episode's first, `infos[i]["terminal_observation"]` the last one.
- `infos[i]`: `"TimeLimit.truncated"` (truncated and not terminated) and `"present"` (the agent
  acted in this step); at an episode end, on slot 0 of the team only, also `"episode"` = {"r": the
  team return (the sum over steps of the mean reward of the present agents), "l": steps, "t": wall s}
  and `"crash"` (None or the crash's name), so SB3's `ep_rew_mean` is the team return.

The vector env is built with `autoreset_mode="same_step"`: SB3's `VecEnv` resets a finished env in
the step that ends it, which is exactly that mode (the ended teams are reset inside the vector env's
step, the others untouched). `"next_step"` would cost a step per episode whose action is ignored and
whose transition SB3 would record as real; a vector env given to the constructor must be in
`"same_step"` mode (ValueError otherwise).

Seeding as `SharedPolicyVecEnv` and the vector env: `seed(s)` (SB3 calls it from `PPO(..., seed=s)`)
makes the next `reset()` reset team k with s + k, so team k's first episode is the single env's reset
with s + k, bit for bit; later episodes continue each team's own generator.

    from agents.sb3_vector import BatchedSharedPolicyVecEnv
    venv = BatchedSharedPolicyVecEnv(n_teams=8, scenario="two_bar", noise="paper")   # 16 slots
    venv = BatchedSharedPolicyVecEnv.from_spec(EnvSpec(scenario="two_bar"), n_teams=8)   # coop-aerial train

`central_state=True` (MAPPO's centralised critic, `agents/mappo.py`) appends the team's global
noise-free `state()` (16 N + 13, `envs/vector.py`) to every slot after the one-hot: `local_dim`
entries are the agent's own, the last `state_dim` the team's (at an episode end, the terminal
observation carries the ending state, `infos["final_state"]`). The actor of `mappo.CentralCriticPolicy`
masks the state out; only the critic reads it.

`vector_infos` holds the vector env's infos of the last step (a dict of arrays over the K teams:
the ground truth with `infos="full"`, `final_info` of the teams that ended).

`get_attr(name)` returns the vector env's attribute for every slot (they share it); `set_attr` and
`env_method` raise NotImplementedError (no per-slot env exists to set or call; use `.vector_env`);
`env_is_wrapped` is False for every slot (no gymnasium wrappers); `render("rgb_array")` is the vector
env's frame (team 0).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from coop_aerial_env.envs.core import CRASH_NAMES, state_size
from coop_aerial_env.envs.gym_vector import CoopAerialTeamVectorEnv

__all__ = ["BatchedSharedPolicyVecEnv", "batched_unsupported"]

BATCHED_BASES = ("paper", "first_order", "improved", "nominal")  # residual bases with a batched form


def batched_unsupported(spec) -> str | None:
    """Why the batched VecEnv cannot train on `spec` (an `EnvSpec`), or None if it can: the batched
    residual runs the scripted baseline's variants (`tracker` / `hover` bases run per team); over the
    random family the estimates' opt-in uncertainty slices are not batched
    (`coop_aerial_env/wrappers/family_teams.py`)."""
    if spec.residual and spec.residual_base not in BATCHED_BASES:
        return (f"the batched residual-action wrapper runs the scripted baseline's variants {BATCHED_BASES}; "
                f"the base {spec.residual_base!r} runs per team")
    if spec.scenario == "random" and spec.uncertainty:
        return "the batched estimates wrapper has no uncertainty slices over the random family"
    return None


class BatchedSharedPolicyVecEnv(VecEnv):
    """K teams x N agent slots of one vector env as an SB3 VecEnv (module docstring)."""

    def __init__(self, vector_env=None, *, n_teams: int | None = None, agent_index: bool = True,
                 seed: int | None = None, central_state: bool = False, **kwargs):
        if vector_env is None:
            import coop_aerial_env

            mode = kwargs.setdefault("autoreset_mode", "same_step")
            if mode != "same_step":
                raise ValueError(f"the SB3 VecEnv resets a team in the step that ends it: autoreset_mode must be "
                                 f"'same_step', currently {mode!r}")
            vector_env = coop_aerial_env.vector_env(num_envs=16 if n_teams is None else n_teams, **kwargs)
        else:
            if kwargs:
                raise TypeError(f"arguments {sorted(kwargs)} build a vector env; they cannot be given with "
                                "vector_env= (an env already built)")
            if n_teams is not None and n_teams != vector_env.num_envs:
                raise ValueError(f"n_teams={n_teams!r} but the vector env given has {vector_env.num_envs} teams")
            mode = getattr(vector_env, "autoreset_mode", None)
            if mode != "same_step":
                raise ValueError("the SB3 VecEnv resets a team in the step that ends it: build the vector env with "
                                 f"autoreset_mode='same_step', currently {mode!r}")
        self.vector_env = vector_env
        self.n_teams = int(vector_env.num_envs)
        self.m, d = vector_env.single_observation_space.shape
        a = vector_env.single_action_space.shape[1]
        self.agent_index = bool(agent_index)
        self._one_hot = np.broadcast_to(np.eye(self.m), (self.n_teams, self.m, self.m))
        self.central_state = bool(central_state)
        self.local_dim = d + (self.m if self.agent_index else 0)  # what an actor may see
        self.state_dim = state_size(vector_env.n_agents) if self.central_state else 0  # envs/vector.py state()
        obs_space = spaces.Box(-np.inf, np.inf, (self.local_dim + self.state_dim,), dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, (a,), dtype=np.float32)
        super().__init__(self.n_teams * self.m, obs_space, act_space)
        self._team_seed = seed
        self._actions = None
        self._mask = np.ones((self.n_teams, self.m), dtype=bool)  # agents of each team's current episode
        self._ret = np.zeros(self.n_teams)
        self._len = np.zeros(self.n_teams, dtype=np.int64)
        self._t0 = np.zeros(self.n_teams)
        self.vector_infos = None

    @classmethod
    def from_spec(cls, spec, n_teams: int, seed: int | None = None, central_state: bool = False,
                  **kwargs) -> "BatchedSharedPolicyVecEnv":
        """The batched form of `SharedPolicyVecEnv(spec, n_teams, seed=seed)` (`agents/sb3_adaptor.py`):
        the same observations, rewards and episode ends for the same actions, the observation and
        residual wrappers included (`EnvSpec.make_vector`, the batched wrappers of
        `coop_aerial_env/wrappers/vector.py`; the agent one-hot appended here). ValueError if the spec
        has no batched form (`batched_unsupported`). `kwargs` go to the vector env."""
        reason = batched_unsupported(spec)
        if reason is not None:
            raise ValueError(f"the batched VecEnv cannot train this configuration: {reason}")
        mode = kwargs.pop("autoreset_mode", "same_step")
        if mode != "same_step":
            raise ValueError(f"the SB3 VecEnv resets a team in the step that ends it: autoreset_mode must be "
                             f"'same_step', currently {mode!r}")
        vector_env = dataclasses.replace(spec, num_envs=int(n_teams), agent_index=False).make_vector(
            autoreset_mode="same_step", **kwargs)
        try:
            return cls(vector_env, agent_index=spec.agent_index, seed=seed, central_state=central_state)
        except Exception:
            vector_env.close()
            raise

    # ------------------------------------------------------------ VecEnv
    def reset(self):
        if any(self._options):
            raise NotImplementedError(f"{type(self).__name__} takes no reset options, currently {self._options[0]!r}")
        obs, infos = self.vector_env.reset(seed=self._team_seed)
        self._team_seed = None  # later resets continue each team's generator
        self._mask = np.asarray(infos["agent_mask"], dtype=bool).copy()
        self._ret[:], self._len[:], self._t0[:] = 0.0, 0, time.time()
        self.reset_infos = [{"present": bool(p)} for p in self._mask.ravel()]
        return self._slots(obs, self._mask, self._state())

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, *self.action_space.shape):
            raise ValueError(f"actions must be shape {(self.num_envs, *self.action_space.shape)} (slots, action), "
                             f"currently {actions.shape}")
        self._actions = actions.reshape(self.n_teams, self.m, -1)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        actions, self._actions = self._actions, None
        obs, rewards, terms, truncs, infos = self.vector_env.step(actions)
        self.vector_infos = infos
        acted = self._mask  # the agents of the episode this step belongs to
        self._ret += CoopAerialTeamVectorEnv.team_reward(rewards, acted)
        self._len += 1
        terminated, truncated = terms.any(axis=1), truncs.any(axis=1)
        ended = terminated | truncated
        self._mask = np.asarray(infos["agent_mask"], dtype=bool).copy()  # after the same-step resets
        slot_obs = self._slots(obs, self._mask, self._state())
        slot_rew = np.where(acted, rewards, 0.0).astype(np.float32).reshape(self.num_envs)
        time_limit = truncated & ~terminated
        slot_infos = [{"TimeLimit.truncated": bool(time_limit[k]), "present": bool(acted[k, j])}
                      for k in range(self.n_teams) for j in range(self.m)]
        if ended.any():
            final_state = None
            if self.central_state:
                if "final_state" not in infos:
                    raise RuntimeError("central_state needs the vector env's infos['final_state'] "
                                       "(autoreset_mode='same_step')")
                final_state = infos["final_state"]
            final_obs = self._slots(infos["final_obs"], acted, final_state)
            codes = infos["final_info"]["crash_code"]
            now = time.time()
            for k in np.flatnonzero(ended):
                base = k * self.m
                for j in range(self.m):
                    slot_infos[base + j]["terminal_observation"] = final_obs[base + j]
                slot_infos[base]["episode"] = {"r": float(self._ret[k]), "l": int(self._len[k]),
                                               "t": round(float(now - self._t0[k]), 6)}
                slot_infos[base]["crash"] = CRASH_NAMES[int(codes[k])]
                self._ret[k], self._len[k], self._t0[k] = 0.0, 0, now
        return slot_obs, slot_rew, np.repeat(ended, self.m), slot_infos

    def close(self) -> None:
        self.vector_env.close()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Team k's next reset uses seed + k (SB3's VecEnv.seed: only at the next reset). Returns the
        seed of every slot (a team's slots share the team's)."""
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._team_seed = int(seed)
        return [self._team_seed + k for k in range(self.n_teams) for _ in range(self.m)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list:
        """The vector env's attribute `attr_name`, once per slot (the slots share one env)."""
        if "vector_env" not in self.__dict__:
            raise AttributeError(attr_name)
        value = getattr(self.vector_env, attr_name)  # AttributeError names it
        return [value] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value, indices: VecEnvIndices = None) -> None:
        raise NotImplementedError(f"set_attr({attr_name!r}): the slots of {type(self).__name__} share one batched "
                                  "env and have no env of their own; set attributes on .vector_env")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list:
        raise NotImplementedError(f"env_method({method_name!r}): the slots of {type(self).__name__} share one "
                                  "batched env and have no env of their own; call .vector_env's methods")

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))

    def get_images(self) -> Sequence[np.ndarray | None]:
        """The vector env's frame (team 0's with render_mode="rgb_array")."""
        return [self.vector_env.render()]

    def worker_cpu_seconds(self) -> float:
        """CPU seconds of worker processes (0: the teams step in this process), as `SharedPolicyVecEnv`."""
        return 0.0

    # ------------------------------------------------------------ internals
    def _state(self):
        return self.vector_env.state() if self.central_state else None

    def _slots(self, obs: np.ndarray, mask: np.ndarray, state=None) -> np.ndarray:
        """(K, N, D) observations -> (K N, D') float32 slots (the one-hot appended, then with
        central_state the team's (K, S) state; absent agents zero)."""
        obs = np.asarray(obs)
        if self.agent_index:
            obs = np.concatenate([obs.astype(np.float64, copy=False), self._one_hot], axis=2)
        if self.central_state:
            st = np.broadcast_to(np.asarray(state, dtype=np.float64)[:, None, :], (self.n_teams, self.m, self.state_dim))
            obs = np.concatenate([obs.astype(np.float64, copy=False), st], axis=2)
        out = obs.astype(np.float32)
        if not mask.all():
            out[~mask] = 0.0
        return out.reshape(self.num_envs, -1)
