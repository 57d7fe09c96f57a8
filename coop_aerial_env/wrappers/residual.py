"""`ResidualActionWrapper`: the agent's action is a scaled correction to a base policy's.

    a_env = clip(a_base(observations) + scale * a_agent, -1, 1)        (normalised action units)

The base policy is injected (`base_policies.py`): a policy object (`reset(seed)`,
`act(observations)`), a factory `factory(core_env) -> policy`, or a name resolved by the
registered resolvers - with this distribution installed, `baselines.evaluation.policies.make_policy`:
`"paper"`, `"first_order"`, `"improved"`, ... the scripted baseline, `"tracker"` / `"hover"` the
test tool `TeamTracker` (PRIVILEGED: it reads the simulator's true state), `"module:callable"` any
factory. The base policy acts on the transport env's own observations (never on appended
slices), is reset with the episode's seed (or 0 without one), and - given as a factory or a name -
is rebuilt when the random family rebuilds its inner env. Observations are passed through
unchanged; the action space is unchanged ([-1, 1]^A, the correction), so scale = 0.2 lets the
agent move each normalised command by at most +-0.2 around the base policy's.
`info[agent]["base_action"]` holds a_base.

Place it directly over the base env (transport env or random family) or over this package's
observation wrappers; PettingZoo's own wrappers go outside.

    env = ResidualActionWrapper(coop_aerial_env.parallel_env("two_bar"), base="paper", scale=0.2)
    env = ResidualActionWrapper(coop_aerial_env.parallel_env("two_bar"), base=MyPolicy, scale=0.2)
"""

from __future__ import annotations

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from coop_aerial_env.envs.transport import CoopAerialParallelEnv
from coop_aerial_env.wrappers._base import base_env, core_env
from coop_aerial_env.wrappers.base_policies import build_base_policy, check_base, is_policy


class ResidualActionWrapper(BaseParallelWrapper):
    """Residual actions over an injected base policy (module docstring).

    base: a policy name (str), a policy object or a factory(core_env) -> policy
    (`base_policies.py`); scale: > 0, normalised action units per unit of the agent's action.
    """

    def __init__(self, env, base="paper", scale: float = 0.2):
        super().__init__(env)
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be > 0, currently {scale!r}")
        check_base(base)
        self.base, self.scale = base, float(scale)
        self._base_env = base_env(env)
        self.base_policy = None
        self._policy_core = None
        self._base_actions: dict = {}
        self._last_core: dict = {}
        # fail now, not at the first reset, if the base cannot be built
        self._ensure_policy()

    def _core_obs(self, obs):
        inner = self.env
        if inner is self._base_env and isinstance(inner, CoopAerialParallelEnv):
            return obs
        return inner.core_observations()

    def core_observations(self) -> dict:
        return self.env.core_observations() if hasattr(self.env, "core_observations") else self._last_core

    def _ensure_policy(self):
        core = core_env(self.env)
        if self.base_policy is None or (self._policy_core is not core and not is_policy(self.base)):
            self.base_policy = build_base_policy(self.base, core)
            self._policy_core = core

    def _plan(self, obs):
        core_obs = self._core_obs(obs)
        self._last_core = core_obs
        self._base_actions = {a: np.asarray(v, dtype=np.float32)
                              for a, v in self.base_policy.act(dict(core_obs)).items()}

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self._ensure_policy()
        self.base_policy.reset(0 if seed is None else int(seed))
        self._plan(obs)
        return obs, self._tag(infos)

    def step(self, actions):
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict {{agent: residual action}} over {self.agents}, "
                            f"currently a {type(actions).__name__}: {actions!r}"[:300])
        out = {}
        for a, act in actions.items():
            if a not in self._base_actions:
                continue  # an absent (padded) agent of the random family: ignored as by the family
            act = np.asarray(act, dtype=np.float32).reshape(self._base_actions[a].shape)
            if not np.all(np.isfinite(act)):
                raise ValueError(f"action of {a!r} is not finite: {act.tolist()}")
            out[a] = np.clip(self._base_actions[a] + self.scale * np.clip(act, -1.0, 1.0), -1.0, 1.0)
        obs, rew, term, trunc, infos = self.env.step(out)
        # also on the episode's last step: its estimates are those of its last observation (an
        # EstimatesWrapper above reads them) and its base_action the one planned for it, as the
        # batched wrapper's (wrappers/vector.py)
        self._plan(obs)
        return obs, rew, term, trunc, self._tag(infos)

    def _tag(self, infos):
        for a, info in infos.items():
            if a in self._base_actions:
                info["base_action"] = self._base_actions[a]
        return infos
