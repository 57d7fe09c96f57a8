"""What every observation wrapper of this package needs from the env beneath it.

The base of a wrapper chain is either the transport env (`envs/transport.py`,
`CoopAerialParallelEnv`) or the randomised family (`envs/random_family.py`,
`RandomPayloadParallelEnv`, which owns an inner transport env, `core`, and pads to M agents).
Wrappers append to the observation; the estimators and the baseline policy need the transport
env's own (unpadded, unappended) observations, which `core_observations` returns.
"""

from __future__ import annotations

from pettingzoo.utils.wrappers import BaseParallelWrapper

from coop_aerial_env.envs.transport import CoopAerialParallelEnv


def base_env(env):
    """The base of a wrapper chain: walk `.env` until a transport env or the random family."""
    from coop_aerial_env.envs.random_family import RandomPayloadParallelEnv

    seen = env
    while True:
        if isinstance(seen, (CoopAerialParallelEnv, RandomPayloadParallelEnv)):
            return seen
        nxt = seen.__dict__.get("env") if hasattr(seen, "__dict__") else None
        if nxt is None:
            raise ValueError(f"{type(env).__name__} does not wrap a CoopAerialParallelEnv or the random family")
        seen = nxt


def core_env(env) -> CoopAerialParallelEnv:
    """The transport env that currently simulates (the random family's inner env, or the base)."""
    b = base_env(env)
    return b if isinstance(b, CoopAerialParallelEnv) else b.core


def n_slots(env) -> int:
    """M: the padded team size of the base (the family's n_max, else the transport env's N)."""
    b = base_env(env)
    return b.n if isinstance(b, CoopAerialParallelEnv) else b.n_max


class AppendingWrapper(BaseParallelWrapper):
    """A ParallelEnv wrapper that appends named slices to every agent's observation.

    Subclasses define `extra_sizes()` -> [(name, size)] and `extra(i, agent, infos) -> (size,)
    array` for the agent of index i, called after the inner env's reset/step with its infos. The
    observation space and `info["obs_slices"]` grow accordingly. The wrapper keeps the transport
    env's own observations (`core_observations()`) for the estimators and the baseline policy.
    """

    def __init__(self, env):
        super().__init__(env)
        self._base = base_env(env)
        inner_space = env.observation_space(env.possible_agents[0])
        self._inner_dim = int(inner_space.shape[0])
        self._extra = list(self.extra_sizes())
        self.obs_slices = dict(getattr(env, "obs_slices", {}))
        k = self._inner_dim
        for name, size in self._extra:
            self.obs_slices[name] = slice(k, k + size)
            k += size
        self._obs_dim = k
        self._space = type(inner_space)(-float("inf"), float("inf"), (k,), dtype=inner_space.dtype)
        self._core_obs: dict = {}

    # subclasses -------------------------------------------------------------
    def extra_sizes(self) -> list[tuple[str, int]]:
        raise NotImplementedError

    def extra(self, i: int, agent: str, infos: dict):
        raise NotImplementedError

    def on_reset(self, core_obs: dict, infos: dict) -> None:
        """Hook after the inner reset (core_obs: the transport env's observations)."""

    def on_step(self, core_obs: dict, infos: dict) -> None:
        """Hook after the inner step."""

    # API ---------------------------------------------------------------------
    def observation_space(self, agent):
        return self._space

    def core_observations(self) -> dict:
        return self._core_obs

    def _grab_core(self, obs: dict) -> dict:
        self._core_obs = self.env.core_observations()
        return self._core_obs

    def _augment(self, obs: dict, infos: dict) -> tuple[dict, dict]:
        import numpy as np

        out_obs, out_infos = {}, {}
        dtype = self._space.dtype
        for a, o in obs.items():
            i = self.possible_agents.index(a)
            parts = [np.asarray(o, dtype=float)] + [np.asarray(self.extra(i, a, infos), dtype=float)]
            out_obs[a] = np.concatenate(parts).astype(dtype, copy=False)
        if getattr(self._base, "infos_mode", "full") == "minimal":  # numeric arrays only (transport.py)
            return out_obs, infos
        for a, info in infos.items():
            info = dict(info)
            info["obs_slices"] = {**info.get("obs_slices", {}), **self.obs_slices}
            out_infos[a] = info
        return out_obs, out_infos

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.on_reset(self._grab_core(obs), infos)
        return self._augment(obs, infos)

    def step(self, actions):
        obs, rew, term, trunc, infos = self.env.step(actions)
        self.on_step(self._grab_core(obs), infos)
        obs, infos = self._augment(obs, infos)
        return obs, rew, term, trunc, infos
