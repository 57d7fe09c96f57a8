"""The randomised-payload task family (`scenario="random"`): a PettingZoo ParallelEnv.

## Description
Every `reset(seed=...)` draws a new payload - its mass, its centre-of-mass offset and its grasp
layout (2 to 4 grasp points on a jittered regular polygon of drawn radius) - from the ranges of a
`RandomPayloadConfig`, then flies the transport mission of the paper's Section 5.1 with it. A
payload that never changes is not unknown; this family is what makes the estimates worth anything
to a learner. The family owns an inner `CoopAerialParallelEnv` (`coop_aerial_env/envs/transport.py`)
and rebuilds it only when the drawn payload differs from the current one; all physics, noise,
odometry frames, rewards and episode ends are the inner env's.

Draws are reproducible: `reset(seed=s)` seeds the family's generator, which draws the payload and
then the seed handed to the inner env (noise and odometry frames), so two families reset with the
same seed fly the same task bit for bit. `reset()` without a seed continues the generator.

| | |
|---|---|
| Agents | `possible_agents` = `drone_0` ... `drone_{M-1}`, M = max(config.team_sizes) (4 by default); `agents` = the drawn team's `drone_0` ... `drone_{N-1}` |
| Action shape | (6,) `thrust` or (8,) `wrench`, [-1, 1], as the inner env |
| Observation shape | (24 + 8 (M - 1) + 15 + (M - 1) + 3 M,) = (78,) for M = 4, the same for every draw |
| Import | `coop_aerial_env.envs.random_family.make_random_env(noise="paper")` |

## Observation Space (per agent, padded to the largest team; `info["obs_slices"]` names the slices)

| slice (M = 4) | name | content | frame / unit |
|---|---|---|---|
| 0-7, 8-15, 16-23 | `q`, `qdot`, `tau_applied` | the inner env's | as the inner env |
| 24-47 | `others` | the inner env's `others` block (8 per other agent: gripper twist (6) in its gripper frame, gripper roll, pitch) for the N - 1 others in index order, then zeros for the M - N absent slots | gripper frame j; m/s, rad/s, rad |
| 48-59 | `payload_desired` | as the inner env | leader's (= world) frame |
| 60-62 | `phase` | as the inner env | - |
| 63-65 | `others_mask` | 1 for each `others` slot that holds an agent, 0 for a padded one | - |
| 66-77 | `grasp_layout` | the known grasp points (paper assumption 3), own first, then the others in the order of `others`, zeros for absent slots | payload frame; m |

(with M = 4 the observation has 78 entries: 24 + 24 + 12 + 3 + 3 + 12.)
The mass and the COM are never observed. A padded (absent) agent is not in `agents`: it gets no
observation, and an action given for it is ignored.

## Rewards, Starting State, Episode End
The inner env's (`coop_aerial_env/envs/transport.py`), with the drawn scenario. The mission is the
config's (by default two_bar's: start [0, 0.6, 0.6] m, goal [1.2, 1.6, 0.6] m, 0.1 m/s, 5 s PE, 25 s).

## Arguments
| parameter | type | default | description |
|---|---|---|---|
| config | RandomPayloadConfig | `RandomPayloadConfig()` | the ranges (below) |
| action_mode, noise, frames, frame_ranges, physics_hz, control_hz, render_mode, render_size | | | passed to every inner `CoopAerialParallelEnv` |

`RandomPayloadConfig` fields (SI units; each `(low, high)` range is sampled uniformly):

| field | default | meaning |
|---|---|---|
| team_sizes | (2, 3, 4) | team sizes N drawn uniformly (each in 2..8) |
| radius | (0.3, 0.5) m | distance of the grasp points from the payload's centroid ("size") |
| angle_jitter | 0.25 rad | each grasp point's polar angle is 2 pi k / N + U(-j, j) (+ a common rotation) |
| rotate | True | draw the layout's common rotation in [-pi, pi) (else the leader sits on +y) |
| mass | (0.2, 1.0) kg | payload mass |
| com_fraction | (0.0, 0.6) | the COM offset is this fraction of the way from the centroid towards a random point of the footprint (a Dirichlet mix of the vertices, or of the bar's corners for N = 2) |
| thickness, width | 0.03 m, 0.1 m | payload plate thickness; bar width for N = 2 |
| start, goal, speed, pe_duration, duration | two_bar's mission | the mission (world frame) |
| max_tries | 100 | draws rejected by `sim/scenario.validate` (too close, too heavy) before giving up |

    from coop_aerial_env.envs.random_family import RandomPayloadConfig, make_random_env
    env = make_random_env(config=RandomPayloadConfig(mass=(0.3, 0.6), team_sizes=(2, 3)), noise="paper")
    obs, infos = env.reset(seed=0)
    infos["drone_0"]["payload_draw"]  # the drawn PayloadSpec (the truth: not for the policy)

## Version History
- v0: initial release.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pettingzoo import ParallelEnv

from coop_aerial_env.envs.lifecycle import AgentSpaces, ReplayableEnv
from coop_aerial_env.envs.transport import CoopAerialParallelEnv, slice_layout
from coop_aerial_env.sim.scenario import (MAX_AGENTS, MIN_AGENTS, MIN_PAYLOAD_MASS, MissionSpec, PayloadSpec,
                                          Scenario, ScenarioError, validate)

__all__ = ["RandomPayloadConfig", "RandomPayloadParallelEnv", "make_random_env", "draw_payload", "family_slices",
           "family_padding", "pad_to_family", "FamilyPadder", "family_observation"]

_TWO_BAR_START = (0.0, 0.6, 0.6)
_TWO_BAR_GOAL = (1.2, 1.6, 0.6)


@dataclasses.dataclass(frozen=True)
class RandomPayloadConfig:
    """The ranges of the randomised payload family (see the module docstring's table). SI units."""

    team_sizes: tuple = (2, 3, 4)
    radius: tuple = (0.3, 0.5)
    angle_jitter: float = 0.25
    rotate: bool = True
    mass: tuple = (0.2, 1.0)
    com_fraction: tuple = (0.0, 0.6)
    thickness: float = 0.03
    width: float = 0.1
    start: tuple = _TWO_BAR_START
    goal: tuple = _TWO_BAR_GOAL
    speed: float = 0.1
    pe_duration: float = 5.0
    duration: float = 25.0
    max_tries: int = 100

    def __post_init__(self) -> None:
        sizes = tuple(int(n) for n in self.team_sizes)
        if not sizes or any(n != m for n, m in zip(sizes, self.team_sizes)) or \
                any(not MIN_AGENTS <= n <= MAX_AGENTS for n in sizes):
            raise ValueError(f"team_sizes must be integers in [{MIN_AGENTS}, {MAX_AGENTS}], currently {self.team_sizes!r}")
        for name in ("radius", "mass", "com_fraction"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise ValueError(f"{name} must be a (low, high) range with low <= high, currently {getattr(self, name)!r}")
        if self.radius[0] <= 0.05:
            raise ValueError(f"radius low must be > 0.05 m, currently {self.radius!r}")
        if not self.mass[0] >= MIN_PAYLOAD_MASS:  # validate() would refuse every lighter draw
            raise ValueError(f"mass low must be >= {MIN_PAYLOAD_MASS} kg (sim/scenario.py), currently {self.mass!r}")
        if not (0 <= self.com_fraction[0] and self.com_fraction[1] < 1):
            raise ValueError(f"com_fraction must lie in [0, 1), currently {self.com_fraction!r}")
        if not 0 <= self.angle_jitter < np.pi / max(sizes):
            raise ValueError(f"angle_jitter must be in [0, pi / max(team_sizes)), currently {self.angle_jitter!r}")
        if self.max_tries < 1:
            raise ValueError(f"max_tries must be >= 1, currently {self.max_tries!r}")

    @property
    def n_max(self) -> int:
        """M, the largest team of the family (the padded observation's team size)."""
        return max(int(n) for n in self.team_sizes)

    def mission(self) -> MissionSpec:
        return MissionSpec(start=np.asarray(self.start, dtype=float), goal=np.asarray(self.goal, dtype=float),
                           speed=float(self.speed), pe_duration=float(self.pe_duration),
                           duration=float(self.duration))


def _draw_once(rng: np.random.Generator, cfg: RandomPayloadConfig) -> PayloadSpec:
    n = int(rng.choice(np.asarray(cfg.team_sizes, dtype=int)))
    radius = rng.uniform(*cfg.radius)
    base = rng.uniform(-np.pi, np.pi) if cfg.rotate else 0.0
    ang = np.pi / 2 + base + 2 * np.pi * np.arange(n) / n + rng.uniform(-cfg.angle_jitter, cfg.angle_jitter, n)
    pts = np.column_stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(n)])
    pts[:, :2] -= pts[:, :2].mean(axis=0)  # about the centroid, as validate() asks
    mass = rng.uniform(*cfg.mass)
    frac = rng.uniform(*cfg.com_fraction)
    spec = PayloadSpec(grasp_points=pts, mass=mass, com=np.zeros(3), thickness=cfg.thickness, width=cfg.width)
    corners = spec.footprint()  # (K, 2), convex, contains the centroid
    target = rng.dirichlet(np.ones(len(corners))) @ corners
    com = np.array([frac * target[0], frac * target[1], 0.0])
    return dataclasses.replace(spec, com=com)


def draw_payload(rng: np.random.Generator, cfg: RandomPayloadConfig, name: str = "random") -> Scenario:
    """Draw one valid scenario of the family from `rng` (rejecting draws `validate` refuses)."""
    mission = cfg.mission()
    last = None
    for _ in range(cfg.max_tries):
        scen = Scenario(name=name, payload=_draw_once(rng, cfg), mission=mission)
        try:
            return validate(scen)
        except ScenarioError as err:
            last = err
    raise ValueError(f"no valid payload in {cfg.max_tries} draws from {cfg!r}; last refusal: {last}")


def check_family_faults(faults, config: "RandomPayloadConfig", action_mode: str = "thrust") -> None:
    """Check `faults` (as the env takes them; None: none) against the family's worst draw - its
    smallest team and its lightest payload - when the env is made: a later draw must not leave a mass
    step a payload lighter than 10 % of its mass (or a negative one), nor a rotor fault an agent
    the team does not have. FaultError naming the fault and the family's range."""
    from coop_aerial_env.sim.faults import FaultError, check_for_env, parse_faults

    if faults is None:
        return
    n, mass = min(config.team_sizes), float(config.mass[0])
    try:
        check_for_env(parse_faults(faults), n, mass, action_mode)
    except FaultError as err:
        raise FaultError(f"{err} (checked against the random family's worst draw: {n} agents, "
                         f"random_config.mass low {mass:g} kg)") from None


def _same_payload(a: PayloadSpec, b: PayloadSpec) -> bool:
    return (a.grasp_points.shape == b.grasp_points.shape and np.array_equal(a.grasp_points, b.grasp_points)
            and a.mass == b.mass and np.array_equal(a.com, b.com) and a.thickness == b.thickness
            and a.width == b.width)


class RandomPayloadParallelEnv(ReplayableEnv, AgentSpaces, ParallelEnv):
    """The randomised-payload family (module docstring). `core` is the current inner env."""

    metadata = {"name": "coop_aerial_random_v0", "render_modes": ["rgb_array", "human"], "render_fps": 30,
                "is_parallelizable": True}

    def __init__(self, config: RandomPayloadConfig | None = None, **env_kwargs):
        self._remember_init(dict(config=config, **env_kwargs))
        if "scenario" in env_kwargs:
            raise ValueError(f"the random family draws its own scenario; got scenario={env_kwargs['scenario']!r}")
        self.config = config or RandomPayloadConfig()
        check_family_faults(env_kwargs.get("faults"), self.config, env_kwargs.get("action_mode", "thrust"))
        self.env_kwargs = dict(env_kwargs)
        self.render_mode = env_kwargs.get("render_mode")
        self.n_max = self.config.n_max
        self.possible_agents = [f"drone_{i}" for i in range(self.n_max)]
        self.agents: list[str] = []
        self._rng = np.random.default_rng()
        # the first inner env is built from a fixed draw so that the spaces and dt exist before reset
        self.core: CoopAerialParallelEnv = CoopAerialParallelEnv(
            scenario=draw_payload(np.random.default_rng(0), self.config), **self.env_kwargs)
        self.action_mode = self.core.action_mode
        self.dt = self.core.dt
        self._act_dim = self.core.action_space(self.core.possible_agents[0]).shape[0]
        self.obs_slices = self._obs_slices()
        self._obs_dim = self.obs_slices["grasp_layout"].stop
        self.obs_dtype, self.infos_mode = self.core.obs_dtype, self.core.infos_mode
        self._build_spaces(self._obs_dim, self._act_dim, self.obs_dtype)
        self._core_obs: dict[str, np.ndarray] = {}
        self._padder = FamilyPadder(self.n_max)
        self.rebuilds = 0  # how many times reset() rebuilt the inner env

    # ------------------------------------------------------------ spaces
    def _obs_slices(self) -> dict[str, slice]:
        return family_slices(self.n_max)

    @property
    def n(self) -> int:
        """N, the current draw's team size."""
        return self.core.n

    @property
    def scenario(self) -> Scenario:
        return self.core.scenario

    @property
    def grasp_points(self) -> np.ndarray:
        return self.core.grasp_points

    # ------------------------------------------------------------ API
    def reset(self, seed: int | None = None, options: dict | None = None):
        self._check_open("reset")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._remember_reset(options)
        return self._replay_reset(options)

    def _replay_reset(self, options):
        """reset() from the current generator (`lifecycle.py`)."""
        scen = draw_payload(self._rng, self.config)
        inner_seed = int(self._rng.integers(2**31 - 1))
        if not _same_payload(scen.payload, self.core.scenario.payload):
            self.core.close()
            self.core = CoopAerialParallelEnv(scenario=scen, **self.env_kwargs)
            self.rebuilds += 1
        obs, infos = self.core.reset(seed=inner_seed, options=options)
        self.agents = list(self.core.agents)
        return self._pad_all(obs), self._infos(infos)

    def step(self, actions: dict):
        self._check_open("step")
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict {{agent: action}} over {self.agents}, "
                            f"currently a {type(actions).__name__}: {actions!r}"[:300])
        for name in actions:
            if name not in self.possible_agents:
                raise ValueError(f"unknown agent {name!r}; agents are {self.possible_agents}")
        inner = {a: actions[a] for a in self.core.possible_agents if a in actions}
        out = self._replay_step(inner)  # the inner env validates the actions before any physics
        # remembered once valid, as copies (a caller may refill its action buffers in place)
        self._remember_step({a: np.array(v, dtype=float) for a, v in inner.items()})
        return out

    def _replay_step(self, inner: dict):
        """step() with the drawn team's actions `inner` (`lifecycle.py`)."""
        obs, rew, term, trunc, infos = self.core.step(inner)
        self.agents = list(self.core.agents)
        return self._pad_all(obs), rew, term, trunc, self._infos(infos)

    def state(self) -> np.ndarray:
        """The inner env's global state (its size depends on the drawn team size)."""
        self._check_open("state")
        return self.core.state()

    def render(self):
        self._check_open("render")
        return self.core.render()

    def close(self):
        """Disconnect the simulation (idempotent); every later call but `close()` raises."""
        if not self._closed:
            self._closed = True
            self.agents = []
            self.core.close()

    def core_observations(self) -> dict[str, np.ndarray]:
        """The inner env's own (unpadded) observations of the last reset/step, for the estimators."""
        return self._core_obs

    # ------------------------------------------------------------ padding
    def _pad_all(self, obs: dict) -> dict:
        core = self.core.core_observations()  # float64 whatever obs_dtype is
        self._core_obs = {a: np.asarray(core[a]).copy() for a in obs}
        return {a: self._pad(i, core[a]).astype(self.obs_dtype, copy=False)
                for i, a in enumerate(self.core.possible_agents) if a in obs}

    def _pad(self, i: int, o: np.ndarray) -> np.ndarray:
        return self._padder(self.core, o, i)  # a new draw, a new core: its layout

    def _infos(self, infos: dict) -> dict:
        if self.infos_mode == "minimal":  # numeric arrays only (transport.py)
            return infos
        out = {}
        for a, info in infos.items():
            info = dict(info)
            info["obs_slices"] = dict(self.obs_slices)
            info["payload_draw"] = self.core.scenario.payload
            out[a] = info
        return out


def make_random_env(config: RandomPayloadConfig | None = None, **env_kwargs) -> RandomPayloadParallelEnv:
    """`coop_aerial_env.parallel_env(scenario="random", ...)`'s target: the randomised family."""
    return RandomPayloadParallelEnv(config=config, **env_kwargs)


def family_slices(m: int) -> dict[str, slice]:
    """The family's per-agent observation slices for M = m slots (module docstring)."""
    return slice_layout([("q", 8), ("qdot", 8), ("tau_applied", 8), ("others", 8 * (m - 1)),
                         ("payload_desired", 12), ("phase", 3), ("others_mask", m - 1), ("grasp_layout", 3 * m)])


def family_padding(obs_slices: dict, grasp_points, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The family's padded layout (M = m) of a transport env's observations (N <= m agents, its
    `obs_slices`, grasp points (N, 3) in the payload frame, m) as a gather: (src, dst, const) with
    agent i's padded row `out = const[i]; out[dst] = obs[src]` (on (..., D_N) rows at once): the
    transport slices, `others` zero-padded to m - 1 agents, `others_mask` (1 per present other
    agent) and `grasp_layout` (own grasp point, then the others', payload frame; zeros for absent
    slots)."""
    grasp = np.asarray(grasp_points, dtype=float)
    n = len(grasp)
    if n > m:
        raise ValueError(f"the env has N = {n} agents, more than the padded team size M = {m}")
    dst = family_slices(m)
    pairs = [(obs_slices[name], dst[name]) for name in ("q", "qdot", "tau_applied", "payload_desired", "phase")]
    pairs.append((obs_slices["others"], slice(dst["others"].start, dst["others"].start + 8 * (n - 1))))
    src_idx = np.concatenate([np.arange(a.start, a.stop) for a, _ in pairs])
    dst_idx = np.concatenate([np.arange(b.start, b.stop) for _, b in pairs])
    const = np.zeros((n, dst["grasp_layout"].stop))
    const[:, dst["others_mask"].start:dst["others_mask"].start + n - 1] = 1.0
    k = dst["grasp_layout"].start
    for i in range(n):
        order = [i] + [j for j in range(n) if j != i]
        const[i, k:k + 3 * n] = grasp[order].ravel()
    return src_idx, dst_idx, const


def pad_to_family(padding: tuple, obs, i: int | None = None) -> np.ndarray:
    """Observations in the family's padded layout by `padding` (`family_padding`'s): agent i's row
    (D_N,) -> (D_M,), or with i None every agent's rows (..., N, D_N) -> (..., N, D_M) at once."""
    src, dst, const = padding
    obs = np.asarray(obs, dtype=float)
    out = const[i].copy() if i is not None else np.broadcast_to(const, obs.shape[:-1] + const.shape[-1:]).copy()
    out[..., dst] = obs[..., src]
    return out


class FamilyPadder:
    """`family_observation` for a sequence of transport envs: the padding of the last env it was
    given kept until another one (a new draw's core) comes: `padder(core, obs, i)`."""

    def __init__(self, m: int):
        self.m, self._core, self._padding = int(m), None, None

    def __call__(self, core, obs, i: int) -> np.ndarray:
        if core is not self._core:
            self._core, self._padding = core, family_padding(core.obs_slices, core.grasp_points, self.m)
        return pad_to_family(self._padding, obs, i)


def family_observation(core: CoopAerialParallelEnv, m: int, i: int, obs) -> np.ndarray:
    """Agent i's observation `obs` of the transport env `core` (N <= m agents) in the family's
    padded layout with M = m (`family_padding`; an env padding every step keeps its padding)."""
    return pad_to_family(family_padding(core.obs_slices, core.grasp_points, m), obs, i)
