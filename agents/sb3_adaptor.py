"""Parameter sharing for Stable-Baselines3: a team ParallelEnv as M vector-env slots.

Our own adaptor (not SuperSuit's `pettingzoo_env_to_vec_env_v1`): that conversion needs every
agent present on every step, and the random family's teams vary (2-4 agents, padded to M), so
the slots must be masked; it also cannot auto-reset a team as one unit under SB3's VecEnv API.

- `TeamSlotsEnv(spec)`: a gymnasium.Env over one team built from an `EnvSpec` (picklable, built
  inside the worker): observation (M, D) float32 (absent agents: zeros), action (M, A) (absent
  agents' rows ignored), reward (M,) per agent (absent: 0), one terminated / truncated for the team.
  `info["episode"] = {"r": team return (sum over steps of the mean reward of the present agents),
  "l": steps, "t": wall s}` at the episode's end, `info["present"]` the (M,) mask.
- `SharedPolicyVecEnv(spec, n_envs, subproc, seed)`: an SB3 `VecEnv` of n_envs teams x M slots =
  n_envs * M environments of shape (D,) / (A,), all driven by one policy (parameter sharing).
  n_envs teams run in SB3's `SubprocVecEnv` (one process each; `subproc=True`) or in this process.
  At a team's episode end every slot is `done` and carries its `terminal_observation`; only slot
  0 of the team carries `episode` (so SB3's `ep_rew_mean` is the team return).
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import SubprocVecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from coop_aerial_env.wrappers import EnvSpec


class TeamSlotsEnv(gym.Env):
    """One team as an (M, D) observation / (M, A) action env (module docstring)."""

    metadata = {"render_modes": []}

    def __init__(self, spec: EnvSpec):
        self.spec_ = spec
        self.par = spec.make()
        self.names = list(self.par.possible_agents)
        self.m = len(self.names)
        d = int(self.par.observation_space(self.names[0]).shape[0])
        a = int(self.par.action_space(self.names[0]).shape[0])
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.m, d), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self.m, a), dtype=np.float32)
        self._ret, self._len, self._t0 = 0.0, 0, time.time()

    def _stack(self, obs):
        out = np.zeros(self.observation_space.shape, dtype=np.float32)
        for k, name in enumerate(self.names):
            if name in obs:
                out[k] = obs[name]
        return out

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        obs, infos = self.par.reset(seed=seed, options=options)
        self._ret, self._len, self._t0 = 0.0, 0, time.time()
        return self._stack(obs), {"present": np.array([n in obs for n in self.names])}

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        active = list(self.par.agents)
        acts = {n: action[k] for k, n in enumerate(self.names) if n in active}
        obs, rew, term, trunc, infos = self.par.step(acts)
        r = np.array([float(rew.get(n, 0.0)) for n in self.names], dtype=np.float32)
        self._ret += float(np.mean([rew[n] for n in active]))
        self._len += 1
        terminated, truncated = any(term.values()), any(trunc.values())
        info = {"present": np.array([n in active for n in self.names])}
        if terminated or truncated:
            first = infos[active[0]]
            info["episode"] = {"r": self._ret, "l": self._len, "t": round(time.time() - self._t0, 6)}
            info["crash"] = first.get("crash")
        return self._stack(obs), r, terminated, truncated, info

    def close(self):
        self.par.close()


class _TeamFactory:
    """Picklable `() -> TeamSlotsEnv(spec)` for SubprocVecEnv workers."""

    def __init__(self, spec: EnvSpec):
        self.spec = spec

    def __call__(self):
        return TeamSlotsEnv(self.spec)


class _LocalTeams:
    """In-process stand-in of SubprocVecEnv for team envs (same auto-reset semantics)."""

    def __init__(self, factories):
        self.envs = [f() for f in factories]
        self.observation_space, self.action_space = self.envs[0].observation_space, self.envs[0].action_space
        self._seeds = [None] * len(self.envs)
        self._actions = None

    def seed(self, seed):
        self._seeds = [seed + k for k in range(len(self.envs))]

    def reset(self):
        obs = [e.reset(seed=s)[0] for e, s in zip(self.envs, self._seeds)]
        self._seeds = [None] * len(self.envs)
        return np.stack(obs)

    def step_async(self, actions):
        self._actions = actions

    def step_wait(self):
        obs, rews, dones, infos = [], [], [], []
        for e, a in zip(self.envs, self._actions):
            o, r, te, tr, info = e.step(a)
            done = te or tr
            info["TimeLimit.truncated"] = tr and not te
            if done:
                info["terminal_observation"] = o
                o, _ = e.reset()
            obs.append(o), rews.append(r), dones.append(done), infos.append(info)
        return np.stack(obs), np.stack(rews), np.array(dones), infos

    def close(self):
        for e in self.envs:
            e.close()


class SharedPolicyVecEnv(VecEnv):
    """n_envs teams x M agent slots as one SB3 VecEnv (module docstring)."""

    def __init__(self, spec: EnvSpec, n_envs: int = 1, subproc: bool = False, seed: int = 0,
                 start_method: str = "forkserver"):
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, currently {n_envs}")
        factories = [_TeamFactory(spec) for _ in range(n_envs)]
        self.teams = SubprocVecEnv(factories, start_method=start_method) if subproc else _LocalTeams(factories)
        self.n_teams = n_envs
        team_obs, team_act = self.teams.observation_space, self.teams.action_space
        self.m = team_obs.shape[0]
        obs_space = spaces.Box(-np.inf, np.inf, team_obs.shape[1:], dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, team_act.shape[1:], dtype=np.float32)
        super().__init__(n_envs * self.m, obs_space, act_space)
        self.teams.seed(seed)
        self._actions = None

    def reset(self):
        obs = self.teams.reset()
        return np.asarray(obs, dtype=np.float32).reshape(self.num_envs, -1)

    def step_async(self, actions):
        self.teams.step_async(np.asarray(actions).reshape(self.n_teams, self.m, -1))

    def step_wait(self):
        obs, rews, dones, infos = self.teams.step_wait()
        obs = np.asarray(obs, dtype=np.float32).reshape(self.num_envs, -1)
        rews = np.asarray(rews, dtype=np.float32).reshape(self.num_envs)
        dones = np.repeat(np.asarray(dones, dtype=bool), self.m)
        out = []
        for t, info in enumerate(infos):
            for k in range(self.m):
                slot = {"TimeLimit.truncated": bool(info.get("TimeLimit.truncated", False)),
                        "present": bool(info["present"][k])}
                if "terminal_observation" in info:
                    slot["terminal_observation"] = np.asarray(info["terminal_observation"][k], dtype=np.float32)
                if k == 0 and "episode" in info:
                    slot["episode"] = info["episode"]
                    slot["crash"] = info.get("crash")
                out.append(slot)
        return obs, rews, dones, out

    def worker_cpu_seconds(self) -> float:
        """User + system CPU seconds used so far by the subprocess teams (0 in-process; Linux /proc;
        the workers are forkserver children, not ours, so RUSAGE_CHILDREN does not see them)."""
        if isinstance(self.teams, _LocalTeams):
            return 0.0
        import os

        tick, total = os.sysconf("SC_CLK_TCK"), 0.0
        for proc in self.teams.processes:
            with open(f"/proc/{proc.pid}/stat") as f:
                fields = f.read().rpartition(")")[2].split()
            total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime (fields 14, 15 of stat)
        return total

    def close(self):
        self.teams.close()

    def get_attr(self, attr_name, indices=None):
        return [None] * len(self._get_indices(indices))

    def set_attr(self, attr_name, value, indices=None):
        return None

    def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
        return [None] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._get_indices(indices))
