"""Policies the evaluation can fly, and how to name them on the command line.

The policy protocol (what `evaluate` and the leaderboard call; a submission implements it):

    class MyPolicy:
        def reset(self, seed: int) -> None: ...            # start of every episode
        def act(self, observations: dict) -> dict: ...     # {agent: obs (D,)} -> {agent: action (A,)}

Actions are the env's normalised actions in [-1, 1] (`env.action_space(agent)`), observations the
env's per-agent observations (`coop_aerial_env/envs/transport.py` docstring). An optional
attribute `privileged = True` marks a policy that reads the simulator's true state (reported so on
the leaderboard). A policy is built from a spec string by `make_policy(spec, env)`:

| spec | policy |
|---|---|
| `random` | uniform random actions in [-1, 1], seeded by `reset(seed)` |
| `hover` | `TeamTracker(env, hold=True)`: holds the start pose from the TRUE state (privileged reference) |
| `tracker` | `TeamTracker(env)`: flies the mission from the TRUE state (privileged reference) |
| `paper`, `first_order`, `improved`, `nominal`, ... | the scripted baseline `baselines.policy.make_policy(name, env)` |
| `module:callable` | `callable(env)` returns an object with `reset(seed)` and `act(observations)` |
| `rllib:DIR` | the output folder of `coop-aerial train --framework rllib` (`agents.rllib_policy.RLlibTrainedPolicy`: the shared RLlib policy's mean action, on the wrappers it was trained with) |
| `sb3:PATH.zip` | a Stable-Baselines3 model acting for every agent on its own observation (parameter sharing); if the zip sits in an `agents.train` checkpoint folder (beside `coop_aerial.json`), `agents.policy.TrainedPolicy(env, folder)` - the normalisation and estimate wrappers it was trained with |

`check_policy_spec(spec)` resolves a spec without an env (so that a bad name fails before anything
is written); `make_policy(spec, env)` builds it. Unknown names raise ValueError listing the valid ones.

Batched forms (`has_batch_form`, `make_batch_policy(spec, venv)`): `random` (`BatchRandomPolicy`),
`hover` and `tracker` (`BatchTrackerPolicy`: one `TeamTracker` per team of the vector env, on its
world) and the scripted baseline's variants (`BatchBaselinePolicy` of `baselines.batch_policy`) also fly
K teams of a vector env at once (`episode.BatchPolicy`: `reset(seeds, teams)`, `act(obs (K, N, D),
estimates) -> (K, N, A)`), each team exactly as the per-team policy with its seed; the evaluation
flies them in batches (`--batch`). So does an `sb3:` checkpoint of `agents.train` without privileged
observations (`agents.policy.BatchTrainedPolicy`: the vector env is built with the checkpoint's
wrappers, `batch_env_options(spec)`, and the model acts on all K x N observations in one call; a
random-family checkpoint on a fixed team gets its rows padded to the family's layout). The others
(`module:callable`, a bare `sb3:` zip, `rllib:`, privileged checkpoints or a family checkpoint with
the estimates' uncertainty) act on one team's observation dict of the single env: they fly one
episode at a time on it.
"""

from __future__ import annotations

import importlib
import os
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

__all__ = ["Policy", "PolicySpec", "BUILTIN_POLICIES", "check_policy_spec", "make_policy",
           "RandomPolicy", "TrackerPolicy", "SB3Policy", "baseline_variants", "BatchRandomPolicy",
           "BatchTrackerPolicy", "TeamView", "has_batch_form", "batch_env_options", "make_batch_policy"]

BUILTIN_POLICIES = ("random", "hover", "tracker")


@runtime_checkable
class Policy(Protocol):
    def reset(self, seed: int) -> None: ...

    def act(self, observations: dict) -> dict: ...


class PolicySpec:
    """A resolved policy spec: kind ("builtin" | "baseline" | "callable" | "sb3"), the spec text,
    and for "callable" the factory, for "sb3" the checkpoint path."""

    def __init__(self, kind: str, text: str, factory: Callable | None = None, path: str | None = None):
        self.kind, self.text, self.factory, self.path = kind, text, factory, path

    def __repr__(self) -> str:
        return f"PolicySpec({self.kind!r}, {self.text!r})"


class RandomPolicy:
    """Uniform random actions in [-1, 1] for every agent, from a generator seeded by `reset`."""

    privileged = False

    def __init__(self, env):
        self.agents = list(env.possible_agents)
        self.shape = {a: env.action_space(a).shape for a in self.agents}
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observations: dict) -> dict:
        return {a: self.rng.uniform(-1.0, 1.0, self.shape[a]).astype(np.float32) for a in self.agents}


class BatchRandomPolicy:
    """`RandomPolicy` for K teams of a vector env: team k's actions are those of a `RandomPolicy`
    reset with the seed of team k's episode (`reset(seeds, teams)`; one generator per team, the same
    draws in the same order)."""

    privileged = False
    own_config = None   # acts without estimates

    def __init__(self, venv):
        self.k, self.n = int(venv.num_envs), int(venv.n_agents)
        self.a = int(venv.single_action_space.shape[-1])
        self.rngs = [np.random.default_rng(0) for _ in range(self.k)]

    def reset(self, seeds, teams) -> None:
        for k in np.flatnonzero(teams):
            self.rngs[k] = np.random.default_rng(int(seeds[k]))

    def act(self, obs, estimates=None) -> np.ndarray:
        return np.stack([rng.uniform(-1.0, 1.0, (self.n, self.a)) for rng in self.rngs]).astype(np.float32)


class _BatchBaseline:
    """`BatchBaselinePolicy` as an `episode.BatchPolicy` (its seed is unused: it is deterministic).
    own_config: the `PipelineConfig` whose estimates it acts on (None: `nominal`, no estimation);
    `stats` (saturated, tilt (K, N)) of the last step."""

    privileged = False

    def __init__(self, policy, own_config):
        self.policy, self.own_config = policy, own_config

    @property
    def stats(self) -> dict:
        return self.policy.stats

    def reset(self, seeds, teams) -> None:
        self.policy.reset(np.asarray(teams, dtype=bool))

    def act(self, obs, estimates=None) -> np.ndarray:
        return self.policy.act(obs, estimates)


class TeamView:
    """Team k of a vector env with the attributes `TeamTracker` reads of a single env: world (the
    team's `World`, slot-relative), vehicle, scenario, mission, grasp_points, model, action_mode,
    possible_agents, offsets (its odometry frames)."""

    def __init__(self, venv, k: int, mission=None):
        from coop_aerial_env.sim.mission import Mission

        self._core, self._k = venv.core, int(k)
        self.world = venv.core.batch.worlds[self._k]
        self.vehicle, self.scenario, self.model = venv.vehicle, venv.scenario, venv.model
        self.grasp_points, self.action_mode = venv.grasp_points, venv.action_mode
        self.possible_agents = list(venv.possible_agents)
        self.mission = mission if mission is not None else Mission(venv.scenario)

    @property
    def offsets(self):
        return self._core.offsets(self._k)


class BatchTrackerPolicy:
    """`TrackerPolicy` (`hover` with hold=True, `tracker`) for K teams of a vector env: one
    `TeamTracker` per team on its `TeamView` (privileged: it reads the true state); team k's
    actions are those of the single env's tracker on the same state."""

    privileged = True
    own_config = None

    def __init__(self, venv, hold: bool = False):
        from coop_aerial_env.control.tracking import TeamTracker
        from coop_aerial_env.sim.mission import Mission

        mission = Mission(venv.scenario)
        self.trackers = [TeamTracker(TeamView(venv, k, mission), hold=hold) for k in range(venv.num_envs)]
        self.agents = list(venv.possible_agents)

    def reset(self, seeds, teams) -> None:
        for k in np.flatnonzero(teams):
            self.trackers[k].reset()

    def act(self, obs=None, estimates=None) -> np.ndarray:
        return np.array([[a[name] for name in self.agents] for a in (t.act() for t in self.trackers)],
                        dtype=np.float32)


def batch_baseline_class():
    """`BatchBaselinePolicy` (baselines.batch_policy, or baselines.policy), or None if not installed."""
    for module in ("baselines.batch_policy", "baselines.policy"):
        try:
            cls = getattr(importlib.import_module(module), "BatchBaselinePolicy", None)
        except ImportError:
            cls = None
        if cls is not None:
            return cls
    return None


def _checkpoint_spec(ps: PolicySpec):
    """The EnvSpec an `sb3:` spec's agents.train checkpoint was trained on (None: a bare zip)."""
    from pathlib import Path

    if ps.kind != "sb3" or not (Path(ps.path).parent / "coop_aerial.json").is_file():
        return None
    from agents.policy import read_meta
    from coop_aerial_env.wrappers import EnvSpec

    return EnvSpec.from_dict(read_meta(ps.path)["env"])


def has_batch_form(spec: "str | PolicySpec") -> bool:
    """True for the policies that fly K teams of a vector env at once (the built-ins `random`,
    `hover`, `tracker`, the baseline's variants, and `agents.train` checkpoints without privileged
    observations: `agents.policy.batch_unsupported`); the others (`module:callable`, a bare `sb3:` zip, `rllib:`,
    the other checkpoints) fly one episode at a time on the single env."""
    ps = spec if isinstance(spec, PolicySpec) else check_policy_spec(spec)
    if ps.kind == "sb3":
        cs = _checkpoint_spec(ps)
        if cs is None:
            return False
        from agents.policy import batch_unsupported

        return batch_unsupported(cs) is None
    return ps.kind in ("builtin", "baseline")


def batch_env_options(spec: "str | PolicySpec") -> dict:
    """The `vector_env` arguments the batched form of `spec` needs on its vector env: a checkpoint's
    wrappers (`agents.policy.batch_env_options`), {} for the others."""
    ps = spec if isinstance(spec, PolicySpec) else check_policy_spec(spec)
    cs = _checkpoint_spec(ps) if ps.kind == "sb3" else None
    if cs is None:
        return {}
    from agents.policy import batch_env_options as options

    return options(cs)


def make_batch_policy(spec: "str | PolicySpec", venv, **kwargs):
    """The batched form of `spec` for the K teams of `venv` (an `episode.BatchPolicy` with
    `own_config`: the `PipelineConfig` of the estimates it acts on - the caller runs that pipeline
    and passes its estimates to `act` - None for none); ValueError for a spec without one
    (`has_batch_form`). kwargs: the baseline's options (`BatchBaselinePolicy`'s: kinematics, gains, ...)."""
    ps = spec if isinstance(spec, PolicySpec) else check_policy_spec(spec)
    if not has_batch_form(ps):
        raise ValueError(f"policy {ps.text!r} has no batched form; it flies on the single env")
    if ps.kind == "builtin":
        if kwargs:
            raise ValueError(f"policy {ps.text!r} takes no options, got {sorted(kwargs)}")
        return BatchRandomPolicy(venv) if ps.text == "random" else BatchTrackerPolicy(venv, hold=ps.text == "hover")
    if ps.kind == "sb3":
        from agents.policy import BatchTrainedPolicy

        if kwargs:
            raise ValueError(f"policy {ps.text!r} takes no options, got {sorted(kwargs)}")
        return BatchTrainedPolicy(venv, ps.path)
    from baselines.policy import VARIANTS

    make_cfg = VARIANTS[ps.text]
    own = make_cfg() if make_cfg is not None else None
    cls = batch_baseline_class()
    if cls is None:
        raise ValueError(f"policy {ps.text!r} needs the batched scripted baseline (baselines.batch_policy)")
    return _BatchBaseline(cls(venv, ps.text, n_teams=venv.num_envs, **kwargs), own)


class TrackerPolicy:
    """The test tool `TeamTracker` as a policy. It reads the TRUE state from the simulator (not the
    observations): a privileged reference, not a fair entry. hold=True hovers at the start pose."""

    privileged = True

    def __init__(self, env, hold: bool = False):
        from coop_aerial_env.control.tracking import TeamTracker

        self.tracker = TeamTracker(env, hold=hold)

    def reset(self, seed: int) -> None:
        self.tracker.reset()

    def act(self, observations: dict) -> dict:
        return self.tracker.act()


class SB3Policy:
    """A Stable-Baselines3 model shared by all agents: each agent's action is
    `model.predict(obs_agent, deterministic=True)`, batched over the agents. The model's observation
    and action spaces must match the env's per-agent spaces."""

    privileged = False

    def __init__(self, env, path: str, deterministic: bool = True):
        self.model = load_sb3_model(path)
        self.agents = list(env.possible_agents)
        obs_shape = env.observation_space(self.agents[0]).shape
        act_shape = env.action_space(self.agents[0]).shape
        if tuple(self.model.observation_space.shape) != tuple(obs_shape):
            raise ValueError(f"sb3:{path}: the model's observation shape {self.model.observation_space.shape} "
                             f"does not match the env's per-agent observation shape {obs_shape}")
        if tuple(self.model.action_space.shape) != tuple(act_shape):
            raise ValueError(f"sb3:{path}: the model's action shape {self.model.action_space.shape} "
                             f"does not match the env's per-agent action shape {act_shape}")
        self.deterministic = deterministic

    def reset(self, seed: int) -> None:
        self.model.set_random_seed(seed)

    def act(self, observations: dict) -> dict:
        batch = np.stack([np.asarray(observations[a], dtype=np.float32) for a in self.agents])
        actions, _ = self.model.predict(batch, deterministic=self.deterministic)
        actions = np.clip(np.asarray(actions, dtype=np.float32), -1.0, 1.0)
        return {a: actions[i] for i, a in enumerate(self.agents)}


def load_sb3_model(path: str):
    """Load an SB3 checkpoint (.zip) with the algorithm class its policy belongs to."""
    try:
        import stable_baselines3 as sb3
        from stable_baselines3.common.save_util import load_from_zip_file
    except ImportError as exc:
        raise ValueError("sb3: policies need stable-baselines3: pip install 'coop-aerial-env[rl]'") from exc
    if not os.path.isfile(path):
        raise ValueError(f"sb3: checkpoint {path!r} does not exist")
    try:
        data, _, _ = load_from_zip_file(path, device="cpu", load_data=True)
    except Exception as exc:  # a corrupt zip raises several types
        raise ValueError(f"sb3: cannot read checkpoint {path!r}: {exc}") from None
    # stable_baselines3.<algo>.policies for SAC/TD3/DDPG/DQN; stable_baselines3.common.policies
    # (ActorCriticPolicy) for PPO and A2C, whose loading and predict() are the same
    parts = getattr(data.get("policy_class"), "__module__", "").split(".")
    family = parts[1] if len(parts) > 1 else ""
    algo = {"sac": sb3.SAC, "td3": sb3.TD3, "ddpg": sb3.DDPG, "dqn": sb3.DQN}.get(family, sb3.PPO)
    return algo.load(path, device="cpu")


def baseline_variants() -> tuple[str, ...]:
    """Names `baselines.policy.make_policy` accepts (its VARIANTS, if it lists them), or () if the
    scripted baseline is not installed."""
    try:
        mod = importlib.import_module("baselines.policy")
    except ImportError:
        return ()
    names = getattr(mod, "VARIANTS", None) or getattr(mod, "POLICY_VARIANTS", None)
    if isinstance(names, dict):
        names = tuple(names)
    return tuple(names) if names else ("paper", "first_order", "improved", "nominal")


def check_policy_spec(spec: str) -> PolicySpec:
    """Resolve a spec without building the policy; ValueError naming the bad spec otherwise."""
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"policy must be a non-empty string, got {spec!r}")
    if spec in BUILTIN_POLICIES:
        return PolicySpec("builtin", spec)
    if spec.startswith("sb3:"):
        path = spec[4:]
        if not path.endswith(".zip"):
            raise ValueError(f"policy {spec!r}: an SB3 checkpoint must be a .zip file")
        if not os.path.isfile(path):
            raise ValueError(f"policy {spec!r}: checkpoint {path!r} does not exist")
        return PolicySpec("sb3", spec, path=path)
    if spec.startswith("rllib:"):
        path = spec[6:]
        if not os.path.isfile(os.path.join(path, "coop_aerial.json")):
            raise ValueError(f"policy {spec!r}: {path!r} is not a `coop-aerial train --framework rllib` output "
                             "folder (no coop_aerial.json in it)")
        return PolicySpec("rllib", spec, path=path)
    if ":" in spec:
        module_name, _, attr = spec.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise ValueError(f"policy {spec!r}: cannot import module {module_name!r}: {exc}") from None
        obj = module
        for part in attr.split("."):
            obj = getattr(obj, part, None)
            if obj is None:
                raise ValueError(f"policy {spec!r}: module {module_name!r} has no attribute {attr!r}")
        if not callable(obj):
            raise ValueError(f"policy {spec!r}: {attr!r} is not callable")
        return PolicySpec("callable", spec, factory=obj)
    variants = baseline_variants()
    if spec in variants:
        return PolicySpec("baseline", spec)
    if not variants:
        raise ValueError(
            f"unknown policy {spec!r}: not one of the built-ins {', '.join(BUILTIN_POLICIES)}, and the scripted "
            f"baseline (baselines.policy, for 'paper', 'first_order', 'improved', 'nominal') is not installed; "
            f"or give 'module:callable' or 'sb3:PATH.zip'")
    raise ValueError(f"unknown policy {spec!r}; valid names: {', '.join(BUILTIN_POLICIES + variants)}, "
                     f"or 'module:callable', or 'sb3:PATH.zip'")


def _check_protocol(policy: Any, spec: str):
    for name in ("reset", "act"):
        if not callable(getattr(policy, name, None)):
            raise ValueError(f"policy {spec!r} built an object without a callable {name}(): {policy!r}")
    return policy


def make_policy(spec: "str | PolicySpec", env) -> Policy:
    """Build the policy `spec` (see the module docstring) for `env`."""
    ps = spec if isinstance(spec, PolicySpec) else check_policy_spec(spec)
    if ps.kind == "builtin":
        if ps.text == "random":
            return RandomPolicy(env)
        return TrackerPolicy(env, hold=(ps.text == "hover"))
    if ps.kind == "sb3":
        from pathlib import Path

        if (Path(ps.path).parent / "coop_aerial.json").is_file():   # a checkpoint of agents.train
            try:
                from agents.policy import TrainedPolicy
            except ImportError as exc:
                raise ValueError(f"policy {ps.text!r} is an agents.train checkpoint, and agents.policy "
                                 f"cannot be imported: {exc}") from None
            return _check_protocol(TrainedPolicy(env, ps.path), ps.text)  # that zip, its folder's wrappers
        return SB3Policy(env, ps.path)
    if ps.kind == "rllib":
        try:
            from agents.rllib_policy import RLlibTrainedPolicy
        except ImportError as exc:
            raise ValueError(f"policy {ps.text!r} needs ray[rllib] and torch: pip install 'coop-aerial-env[rllib]' "
                             f"({exc})") from None
        return _check_protocol(RLlibTrainedPolicy(env, ps.path), ps.text)
    if ps.kind == "callable":
        try:
            built = ps.factory(env)
        except Exception as exc:   # any failure of user code: report it as a bad policy spec
            raise ValueError(f"policy {ps.text!r}: calling it with the env raised "
                             f"{type(exc).__name__}: {exc}") from exc
        return _check_protocol(built, ps.text)
    try:
        from baselines.policy import make_policy as make_baseline
    except ImportError as exc:
        raise ValueError(f"policy {ps.text!r} needs the scripted baseline baselines.policy: {exc}") from None
    return _check_protocol(make_baseline(ps.text, env), ps.text)


def is_privileged(policy) -> bool:
    """True for a policy that reads the simulator's true state (its `privileged` attribute)."""
    return bool(getattr(policy, "privileged", False))
