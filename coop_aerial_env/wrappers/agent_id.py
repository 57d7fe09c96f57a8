"""`AgentIndexWrapper`: appends a one-hot of the agent's index, for parameter sharing.

One network flies every agent; the leader (agent 0, whose odometry frame is the world frame and
who holds its grasp point in the PE phase) and the followers need different actions, so each
agent's observation gets `agent_index` (M,): 1 at its own index, M = the base's padded team size.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.wrappers._base import AppendingWrapper, n_slots


class AgentIndexWrapper(AppendingWrapper):
    """Appends `agent_index`, the (M,) one-hot of the agent's index (module docstring)."""

    def __init__(self, env):
        self._m = n_slots(env)
        super().__init__(env)

    def extra_sizes(self):
        return [("agent_index", self._m)]

    def extra(self, i, agent, infos):
        out = np.zeros(self._m)
        out[i] = 1.0
        return out
