"""The env as RLlib takes it: the wrapped ParallelEnv of an `EnvSpec` through RLlib's PettingZoo wrapper.

`make_rllib_env(config)` is the env creator registered with RLlib (`register_env(ENV_NAME, ...)`,
built on every env runner, local or on a cluster node): config = {"spec": EnvSpec.to_dict(),
"central_state": bool}. It builds `EnvSpec.from_dict(spec).make()` - the same wrapper chain as the
Stable-Baselines3 route (estimates, privileged truth, residual actions, the random family, the agent
one-hot) - and wraps it in `ray.rllib.env.wrappers.pettingzoo_env.ParallelPettingZooEnv`.

With central_state, `StateObservation` makes every agent's observation the dict
{"obs": its own observation (D,), "state": the team's global state (S,)} for the centralised critic
(`agents/rllib_module.py`; the actor reads "obs" only). The state is the base env's `state()`
(`CoopAerialParallelEnv.state`: every agent's true q (8) and qdot (8), then the payload's 13
entries), its agent part padded with zeros to the M slots of the random family, so that
S = 16 M + 13 whatever team is drawn.
"""

from __future__ import annotations

import numpy as np

ENV_NAME = "coop_aerial"
AGENT_STATE = 16     # true q (8) and qdot (8) of one agent in `state()`
PAYLOAD_STATE = 13   # payload position, rpy, linear and angular velocity (3 each), time / duration


def padded_state(state: np.ndarray, m: int) -> np.ndarray:
    """`state()` of a team of N <= m agents as the (16 m + 13,) vector of m slots (zeros for the
    absent agents), float32."""
    state = np.asarray(state, dtype=np.float32)
    n = (state.shape[0] - PAYLOAD_STATE) // AGENT_STATE
    if n * AGENT_STATE + PAYLOAD_STATE != state.shape[0] or n > m:
        raise ValueError(f"state of length {state.shape[0]} is not 16 N + 13 with N <= {m}")
    out = np.zeros(AGENT_STATE * m + PAYLOAD_STATE, dtype=np.float32)
    out[:AGENT_STATE * n] = state[:AGENT_STATE * n]
    out[AGENT_STATE * m:] = state[AGENT_STATE * n:]
    return out


def state_observation_wrapper():
    """The `StateObservation` class (built on first use: PettingZoo's wrapper base, Gymnasium's spaces)."""
    from gymnasium import spaces
    from pettingzoo.utils.wrappers import BaseParallelWrapper

    from coop_aerial_env.wrappers._base import base_env, n_slots

    class StateObservation(BaseParallelWrapper):
        """Every agent's observation as {"obs": its own, "state": the padded global state} (module
        docstring)."""

        def __init__(self, env):
            super().__init__(env)
            self.m = n_slots(env)
            self._base = base_env(env)
            self.state_space = spaces.Box(-np.inf, np.inf, (AGENT_STATE * self.m + PAYLOAD_STATE,), np.float32)
            self._spaces = {a: spaces.Dict({"obs": env.observation_space(a), "state": self.state_space})
                            for a in env.possible_agents}

        def observation_space(self, agent):
            return self._spaces[agent]

        def _wrap(self, obs: dict) -> dict:
            s = padded_state(self._base.state(), self.m)
            return {a: {"obs": o, "state": s} for a, o in obs.items()}

        def reset(self, seed=None, options=None):
            obs, infos = self.env.reset(seed=seed, options=options)
            self.agents = list(self.env.agents)
            return self._wrap(obs), infos

        def step(self, actions):
            obs, rew, term, trunc, infos = self.env.step(actions)
            self.agents = list(self.env.agents)
            return self._wrap(obs), rew, term, trunc, infos

    return StateObservation


def make_parallel_env(config: dict):
    """The wrapped ParallelEnv of `config` (module docstring), before RLlib's wrapper."""
    from coop_aerial_env.wrappers import EnvSpec

    env = EnvSpec.from_dict(dict(config["spec"])).make()
    if config.get("central_state"):
        env = state_observation_wrapper()(env)
    return env


def make_rllib_env(config: dict):
    """RLlib's env creator: `ParallelPettingZooEnv(make_parallel_env(config))`."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(make_parallel_env(config))
