"""K teams of the transport task stepped as arrays: `coop_aerial_env.vector_env(...)`.

## Description
The same task as `CoopAerialParallelEnv` (`envs/transport.py`: its tables of actions, observations,
rewards and episode ends hold here per team), for K teams at once: the batched core
(`envs/core.py`) steps every team's physics, noise, observations, rewards and episode ends as
arrays over a leading axis of K teams and N agents. Team k reset with seed s + k flies bit for bit
as the single env reset with seed s, for the same actions, while it stays in its slot's binade
(`sim/client.py`; the teams of a client never touch each other - a floor contact of one leaves
the others unchanged, also bit for bit; `teams_per_client=1` isolates every team in its own client
whatever happens). The randomised family (`scenario="random"`) pads every team to the family's M
slots (its observation layout, `envs/random_family.py`) with `infos["agent_mask"]`. One
exception to the bitwise rule, measured: the family on `grasp="constraint"` with several teams per
client - a team rebuilt for a new payload takes new places in Bullet's constraint arrays, and its
path then drifts from the single env's at the 200-iteration solver's tolerance (~1e-7 m);
`teams_per_client=1` keeps it exact (the tree grasp, the default, is exact either way).

| | |
|---|---|
| Observations | (K, N, D) float64 (or `obs_dtype`), D as the single env's; zero rows for absent agents |
| Actions | (K, N, A) in [-1, 1] (clipped; non-finite values raise), A = 6 (`thrust`) or 8 (`wrench`); absent agents' rows ignored |
| Rewards | (K, N) float64, each agent's reward as the single env's |
| Terminations, truncations | (K, N) bool (every agent of a team ends together) |
| `state()` | (K, 16 N + 13): the single env's `state()` per team |
| Import | `coop_aerial_env.vector_env(scenario="two_bar", num_envs=64)` |

## Autoreset (Gymnasium's vector conventions, `autoreset_mode`)
- `"next_step"` (default, Gymnasium's `AutoresetMode.NEXT_STEP`): the step that ends a team's
  episode returns its last observation; the next `step()` resets that team instead of stepping it
  (its action is ignored) and returns its first observation with reward 0, not terminated or
  truncated.
- `"same_step"`: the ending step resets the team at once and returns its first observation;
  `infos["final_obs"]` (K, N, D) and `infos["final_info"]` hold the last observation and infos,
  `infos["_final_obs"]` (K,) marks the teams that ended; `infos["final_state"]` (K, 16 N + 13)
  their last `state()` (zero rows for the others).
- `"disabled"`: no reset; reset ended teams with `reset(options={"reset_mask": mask})` (K,) bool.
  Stepping an ended team raises.
A team's later episodes continue its own generator, as the single env's `reset()` without a seed.

## Infos (a dict of arrays over K)
`time` (K,) s; `crash_code` (K,) (0 none, 1 non_finite, 2 floor, 3 tilt, 4 grasp_broken);
`reward_terms` (K, N, 5) (healthy, position, attitude, control, crash); `agent_mask` (K, N) bool.
With `infos="full"` also `ground_truth` (K,) object array of each team's `GroundTruth`
(`sim/truth.py`; its gripper-derived fields and grasp wrenches computed when first read);
`infos="minimal"` (the default here) skips the grasp-wrench bookkeeping that the truth needs.
With `infos="full"` also `faults` (K,) object array: per team, per agent, the active faults and
disturbances (as the single env's `infos[agent]["faults"]`, `sim/faults.py`).

## Arguments
`vector_env(scenario, num_envs, autoreset_mode="next_step", teams_per_client=16, infos="minimal",
**the single env's arguments)` (`help(coop_aerial_env.parallel_env)`), except `render_mode`
(`"rgb_array"` renders team 0).

## Lifecycle
`close()` frees every client; later calls but `close()` raise `ClosedEnvError`. A vector env is
not copied or pickled (TypeError): build another from the same arguments.
"""

from __future__ import annotations

import numbers

import numpy as np
from gymnasium import spaces

from coop_aerial_env.envs.core import CRASH_CODES, CoreStep, TransportCore
from coop_aerial_env.envs.lifecycle import ClosedEnvError
from coop_aerial_env.envs.transport import _render_size, check_env_arguments
from coop_aerial_env.sim.noise import FrameRanges
from coop_aerial_env.sim.scenario import load_scenario

AUTORESET_MODES = ("next_step", "same_step", "disabled")


def check_actions(actions, shape: tuple, agent_mask: np.ndarray | None) -> np.ndarray:
    """(K, N, A) actions as float64, clipped to [-1, 1]; a ValueError names a misshaped array or the
    first non-finite action of a present agent (`agent_mask` (K, N); None: all present)."""
    try:
        a = np.asarray(actions, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"actions must be an array of shape {shape}, currently {actions!r}"[:300]) from None
    if a.shape != shape:
        raise ValueError(f"actions must be shape {shape} (teams, agents, action), currently {a.shape}")
    finite = np.isfinite(a).all(axis=2)
    if agent_mask is not None:
        finite |= ~agent_mask
    if not finite.all():
        k, i = map(int, np.argwhere(~finite)[0])
        raise ValueError(f"action of team {k} agent {i} is not finite: {a[k, i].tolist()}")
    return np.minimum(np.maximum(a, -1.0), 1.0)


def reset_mask(options, num_envs: int, started: bool) -> np.ndarray | None:
    """The (K,) bool `reset_mask` of a vector env's `reset(options=...)`, or None (every team); a
    TypeError or ValueError names a bad option (the first reset must reset every team)."""
    if options is None:
        return None
    if not isinstance(options, dict):
        raise TypeError(f"options must be a dict or None, currently {options!r}")
    unknown = set(options) - {"reset_mask"}
    if unknown:
        raise ValueError(f"unknown reset options {sorted(unknown)}; the vector env takes 'reset_mask'")
    if "reset_mask" not in options:
        return None
    mask = np.asarray(options["reset_mask"])
    if mask.shape != (num_envs,) or mask.dtype != bool:
        raise ValueError(f"reset_mask must be a bool array of shape ({num_envs},), "
                         f"currently {options['reset_mask']!r}"[:300])
    if not started and not mask.all():
        raise ValueError("the first reset() must reset every team (reset_mask all True)")
    return mask


class CoopAerialVectorEnv:
    """K teams of the transport task (module docstring)."""

    metadata = {"name": "coop_aerial_transport_vector_v0", "render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, scenario="two_bar", num_envs: int = 16, action_mode: str = "thrust", noise="paper",
                 frames: str = "local", frame_ranges: FrameRanges | None = None, physics_hz: float = 240.0,
                 control_hz: float = 120.0, grasp: str = "tree", infos: str = "minimal", obs_dtype: str = "float64",
                 max_cycles: int | None = None, autoreset_mode: str = "next_step", teams_per_client: int = 16,
                 render_mode=None, render_size: tuple[int, int] = (640, 480), random_config=None,
                 disturbances: dict | None = None, faults: list | None = None,
                 start_perturbation: tuple = (0.0, 0.0)):
        self._closed = True  # until built
        if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral) or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, currently {num_envs!r}")
        if autoreset_mode not in AUTORESET_MODES:
            raise ValueError(f"autoreset_mode must be one of {AUTORESET_MODES}, currently {autoreset_mode!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array' for a vector env, currently {render_mode!r}")
        check_env_arguments(action_mode, frames, render_mode, infos, obs_dtype, frame_ranges, grasp, max_cycles)
        self.render_size = _render_size(render_size)
        self.num_envs = int(num_envs)
        self.family = isinstance(scenario, str) and scenario == "random"
        if self.family:
            from coop_aerial_env.envs.random_family import RandomPayloadConfig, check_family_faults, draw_payload

            if random_config is not None and not isinstance(random_config, RandomPayloadConfig):
                raise TypeError(f"random_config must be a RandomPayloadConfig, currently {random_config!r}")
            self.config = random_config or RandomPayloadConfig()
            check_family_faults(faults, self.config, action_mode)
            self._draw = draw_payload
            # every team starts from the family's fixed first draw (as the single family env), so
            # that the spaces exist before reset; each reset draws the team's own payload
            first = draw_payload(np.random.default_rng(0), self.config)
            scenarios, layout, pad_to = [first] * self.num_envs, "family", self.config.n_max
            self._family_rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        elif random_config is not None:
            raise ValueError("random_config is for scenario='random'")
        else:
            scenarios, layout, pad_to = [load_scenario(scenario)] * self.num_envs, "transport", None
        self.scenario = scenarios[0]
        self.autoreset_mode, self.infos_mode, self.render_mode = autoreset_mode, infos, render_mode
        self.obs_dtype = np.dtype(obs_dtype)
        self.core = TransportCore(scenarios, action_mode=action_mode, noise=noise, frames=frames,
                                  frame_ranges=frame_ranges, physics_hz=physics_hz, control_hz=control_hz, grasp=grasp,
                                  max_cycles=max_cycles, teams_per_client=teams_per_client, layout=layout,
                                  pad_to=pad_to, disturbances=disturbances, faults=faults,
                                  start_perturbation=start_perturbation, visuals=render_mode is not None)
        self._closed = False
        self.core.batch.record_grasp_wrench(infos == "full")
        if render_mode is not None:
            w = self.core.batch.worlds[0]
            w.physics.show_floor(w.origin)
        self.n_agents = self.core.m
        self.possible_agents = [f"drone_{i}" for i in range(self.n_agents)]
        self.dt = self.core.dt
        self.obs_slices = dict(self.core.obs_slices)
        # the static facts an agent knows by construction (as the single env's attributes): the
        # estimators and the baseline policy read these; the family's layouts differ per team
        self.action_mode, self.noise, self.vehicle = action_mode, self.core.noise, self.core.vehicle
        self.grasp_points = None if self.family else self.scenario.payload.grasp_points.copy()
        d, a = self.core.obs_dim, self.core.act_dim
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self.n_agents, d), dtype=self.obs_dtype)
        self.single_action_space = spaces.Box(-1.0, 1.0, (self.n_agents, a), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.num_envs, self.n_agents, d), dtype=self.obs_dtype)
        self.action_space = spaces.Box(-1.0, 1.0, (self.num_envs, self.n_agents, a), dtype=np.float32)
        self._ended = np.zeros(self.num_envs, dtype=bool)  # teams whose episode ended (to reset)
        self._started = False

    # ------------------------------------------------------------ API
    def reset(self, seed=None, options: dict | None = None):
        """Reset every team (or those of `options["reset_mask"]`, (K,) bool). seed: an int s (team k
        seeded s + k), a list of K ints or None (each team continues its generator)."""
        self._check_open("reset")
        mask = reset_mask(options, self.num_envs, self._started)
        teams = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        for k, s in zip(teams, self._seeds(seed, teams)):
            if s is not None:
                if self.family:
                    self._family_rngs[k] = np.random.default_rng(s)
                else:
                    self.core.rngs[k] = np.random.default_rng(s)
        self._draw_teams(teams)
        out = self.core.reset(teams)
        self._ended[teams] = False
        self._started = True
        return self._obs(out.observations), self._infos(out)

    def step(self, actions):
        self._check_open("step")
        if not self._started:
            raise RuntimeError("step() called before reset()")
        a = self._actions(actions)
        core = self.core
        if self.autoreset_mode == "next_step":
            resetting = self._ended.copy()
            if resetting.any():
                self._draw_teams(np.flatnonzero(resetting))
            out = core.step(a, resetting if resetting.any() else None)
            self._ended = out.terminated | out.truncated
            return self._results(out, self._infos(out))
        if self.autoreset_mode == "disabled" and self._ended.any():
            raise RuntimeError(f"teams {np.flatnonzero(self._ended).tolist()} ended their episode; reset them with "
                               "reset(options={'reset_mask': mask}) before stepping (autoreset_mode='disabled')")
        out = core.step(a)
        ended = out.terminated | out.truncated
        infos = self._infos(out)
        if self.autoreset_mode == "same_step" and ended.any():
            final_obs = self._obs(out.observations)
            final_obs[~ended] = 0
            final_state = core.global_state()  # the ending teams' last state(), for centralised critics
            final_state[~ended] = 0
            final_info = infos
            self._draw_teams(np.flatnonzero(ended))
            after = core.reset(np.flatnonzero(ended))
            obs, infos = self._obs(after.observations), self._infos(after)
            infos["final_obs"], infos["_final_obs"] = final_obs, ended
            infos["final_info"], infos["_final_info"] = final_info, ended
            infos["final_state"] = final_state
            return obs, *self._results(out, infos)[1:]
        self._ended = ended
        return self._results(out, infos)

    @property
    def model(self):
        """The vehicle's `RobotModel` (its URDF: `model.urdf_path`)."""
        return self.core.model

    @property
    def team_scenarios(self) -> list:
        """Each team's current `Scenario` (the randomised family's: the team's current draw, replaced
        when a reset draws a new payload); the same object K times for a fixed team."""
        return list(self.core.scenarios)

    def state(self) -> np.ndarray:
        """(K, 16 N + 13) the single env's `state()` of every team, after the last reset or step."""
        self._check_open("state")
        if self.core.state is None:
            raise RuntimeError("state() called before reset()")
        return self.core.global_state()

    def ground_truth(self, k: int):
        """Team k's `GroundTruth` of the last reset or step (any `infos` mode; computed now)."""
        self._check_open("ground_truth")
        if not (0 <= k < self.num_envs):
            raise IndexError(f"team {k!r} out of range for {self.num_envs} teams")
        return self.core.ground_truth(k)

    def render(self):
        """Team 0's frame ((H, W, 3) uint8) with `render_mode="rgb_array"`, else None."""
        self._check_open("render")
        if self.render_mode != "rgb_array":
            return None
        from coop_aerial_env.envs.rendering import render_rgb

        return render_rgb(self.core.batch.worlds[0], *self.render_size)

    def close(self) -> None:
        """Free every PyBullet client (idempotent)."""
        if not self._closed:
            self._closed = True
            self.core.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __reduce__(self):
        raise TypeError("a CoopAerialVectorEnv owns PyBullet clients and is not copied or pickled; build another "
                        "with the same arguments (coop_aerial_env.vector_env(...))")

    def __del__(self):
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass

    # ------------------------------------------------------------ internals
    def _check_open(self, call: str) -> None:
        if self._closed:
            raise ClosedEnvError(f"{call}() called on a closed {type(self).__name__}; create a new env")

    def _draw_teams(self, teams) -> None:
        """The randomised family: before teams start an episode, draw each one's payload and the seed
        of its episode from its family generator (as the single family env's reset), and rebuild
        the teams whose payload changed."""
        if not self.family:
            return
        from coop_aerial_env.envs.random_family import _same_payload

        for k in teams:
            rng = self._family_rngs[k]
            scen = self._draw(rng, self.config)
            inner_seed = int(rng.integers(2**31 - 1))
            if not _same_payload(scen.payload, self.core.scenarios[k].payload):
                self.core.rebuild(int(k), scen)
            self.core.rngs[k] = np.random.default_rng(inner_seed)

    def _seeds(self, seed, teams) -> list:
        if seed is None:
            return [None] * len(teams)
        if isinstance(seed, numbers.Integral) and not isinstance(seed, bool):
            return [int(seed) + int(k) for k in teams]
        if isinstance(seed, (list, tuple, np.ndarray)) and len(seed) == self.num_envs and all(
                isinstance(s, numbers.Integral) and not isinstance(s, bool) for s in seed):
            return [int(seed[k]) for k in teams]
        raise TypeError(f"seed must be an int, a list of {self.num_envs} ints or None, currently {seed!r}"[:300])

    def _actions(self, actions) -> np.ndarray:
        return check_actions(actions, self.action_space.shape, self.core.mask)

    def _obs(self, obs: np.ndarray) -> np.ndarray:
        return obs.astype(self.obs_dtype, copy=True)

    def _infos(self, out: CoreStep) -> dict:
        infos = {"time": out.time.copy(), "crash_code": out.crash_code.copy(), "reward_terms": out.reward_terms.copy(),
                 "agent_mask": self.core.mask.copy()}
        if self.infos_mode == "full":
            truth = np.empty(self.num_envs, dtype=object)
            for k in range(self.num_envs):
                if out.crash_code[k] != CRASH_CODES["non_finite"]:
                    truth[k] = self.core.ground_truth(k)
            infos["ground_truth"] = truth
            infos["_ground_truth"] = np.array([t is not None for t in truth])
            faults = np.empty(self.num_envs, dtype=object)
            for k in range(self.num_envs):
                faults[k] = self.core.active_faults(k)
            infos["faults"] = faults
        return infos

    def _results(self, out: CoreStep, infos: dict):
        n = self.n_agents
        term = np.repeat(out.terminated[:, None], n, axis=1)
        trunc = np.repeat(out.truncated[:, None], n, axis=1)
        return self._obs(out.observations), out.rewards.copy(), term, trunc, infos

