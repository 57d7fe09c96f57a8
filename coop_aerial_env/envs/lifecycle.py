"""What the envs of this package share about their life: closing, and copies that are real envs.

An env owns a PyBullet client (through its `World`). Two rules follow:

- **Closed means closed.** After `close()` every call that would touch the simulation (`reset`,
  `step`, `state`, `render`) raises `ClosedEnvError`; `close()` again is a no-op. The spaces and
  the constructor's attributes stay readable. (PyBullet reuses client ids: a closed env that kept
  its id would drive whichever env connected next.)
- **A copy is an independent env.** `pickle`, `cloudpickle` and `copy.deepcopy` do not copy the
  client: the copy is rebuilt from the constructor's arguments, in its own client (in whatever
  process unpickles it: fork, forkserver and spawn alike), and then brought to the original's state
  by replaying the original's episode since its last `reset` - that reset's random-generator
  state, its options and every action since - so the copy continues bitwise as the original would
  (the env is deterministic under a seed; `tests/test_env_copies.py`). Replaying costs what the
  steps cost (about 1 ms each; a copy taken before the first reset replays nothing). A copy taken
  before any `reset` is a fresh env with the original's random-generator state. A closed env cannot
  be copied (`ClosedEnvError`).

A third rule keeps dropped envs collectable: **the spaces are built once per env** and kept in
`observation_spaces` / `action_spaces` (`AgentSpaces`); a cache on the space methods
(`functools.lru_cache`) would hold every env ever made, and its PyBullet server, forever.

`ReplayableEnv` implements the first two for an env class that calls `_remember_init(kwargs)` first in
`__init__`, `_remember_reset(options)` in `reset` once its generator is seeded, and
`_remember_step(action)` in `step` once the action is valid; it replays with `_replay_reset` and
`_replay_step`, which the class defines (the same code paths as `reset` and `step`).
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
from gymnasium import spaces


class ClosedEnvError(RuntimeError):
    """A call on an env after its `close()`."""


@dataclasses.dataclass
class EpisodeLog:
    """What a copy needs to rebuild the current episode: the generator's state at the reset, the
    reset's options and the validated actions since (in the form `_replay_step` takes)."""

    rng_state: dict
    options: dict | None
    actions: list


class AgentSpaces:
    """Mixin: per-agent Box spaces built once (`_build_spaces`), looked up by name."""

    def _build_spaces(self, obs_dim: int, act_dim: int, obs_dtype) -> None:
        obs_space = spaces.Box(-np.inf, np.inf, (obs_dim,), dtype=obs_dtype)
        act_space = spaces.Box(-1.0, 1.0, (act_dim,), dtype=np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[self._known(agent)]

    def _known(self, agent: str) -> str:
        if agent not in self.observation_spaces:
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return agent


class ReplayableEnv:
    """Mixin: closed-state checks and replaying copies (module docstring)."""

    _closed = False
    _replaying = False

    # ------------------------------------------------------------ bookkeeping
    def _remember_init(self, kwargs: dict) -> None:
        self._init_kwargs = dict(kwargs)
        self._episode: EpisodeLog | None = None
        self._closed = False

    def _remember_reset(self, options) -> None:
        self._episode = EpisodeLog(copy.deepcopy(self._rng.bit_generator.state), copy.deepcopy(options), [])

    def _remember_step(self, action) -> None:
        if self._episode is not None:
            self._episode.actions.append(action)

    def _check_open(self, call: str) -> None:
        if self._closed:
            raise ClosedEnvError(f"{call}() called on a closed {type(self).__name__}; create a new env")

    @property
    def closed(self) -> bool:
        """Whether `close()` has been called."""
        return self._closed

    # ------------------------------------------------------------ copies
    def __getstate__(self) -> dict:
        if self._closed:
            raise ClosedEnvError(f"cannot copy a closed {type(self).__name__}")
        if self._replaying:
            raise RuntimeError(f"cannot copy a {type(self).__name__} while it is being rebuilt")
        rng_state = self._rng.bit_generator.state
        return {"init": self._init_kwargs, "rng_state": rng_state, "episode": self._episode}

    def __setstate__(self, state: dict) -> None:
        self.__init__(**state["init"])
        episode: EpisodeLog | None = state["episode"]
        self._replaying = True
        try:
            if episode is not None:
                self._rng = _generator(episode.rng_state)
                self._replay_reset(episode.options)
                for action in episode.actions:
                    self._replay_step(action)
            self._rng = _generator(state["rng_state"])
        finally:
            self._replaying = False

    def __deepcopy__(self, memo):
        new = self.__class__.__new__(self.__class__)
        memo[id(self)] = new
        new.__setstate__(copy.deepcopy(self.__getstate__(), memo))
        return new


def _generator(state: dict) -> np.random.Generator:
    bit = getattr(np.random, state["bit_generator"])()
    bit.state = state
    return np.random.Generator(bit)
