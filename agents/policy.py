"""A trained agent as a policy: the checkpoint format, and acting from it.

Checkpoint directory (written by `agents.train`):

| file | content |
|---|---|
| `model.zip` | the Stable-Baselines3 model (PPO or SAC; per-agent observation (D,), action (A,)) |
| `obs_norm.npz` | observation normalisation: `mean` (D,), `var` (D,), `clip` (), `epsilon` (); the model sees clip((obs - mean) / sqrt(var + epsilon), -clip, clip) |
| `coop_aerial.json` | `{"format": "coop_aerial_sb3/1", "algo": ..., "env": EnvSpec.to_dict(), ...}`: the env and wrappers the model was trained on (`coop_aerial_env/wrappers/factory.py`) |

`WrappedEnvPolicy(model_dir)` acts on the observations of `EnvSpec.make()` (the wrapped env:
what the model was trained on), returning the model's actions (for a residual agent: the
correction, which the env's `ResidualActionWrapper` adds to the base policy's).

`TrainedPolicy(env, model_dir)` is the leaderboard form: the evaluation's `reset(seed)` /
`act(observations)` protocol on the BARE env's observations (a `CoopAerialParallelEnv` or the
random family). It rebuilds inside itself exactly what the wrappers append (random-family
padding comes from the env itself; estimates from its own `EstimationPipeline`; the agent index)
and, for a residual agent, returns base + scale x correction, clipped to [-1, 1].

A checkpoint trained on the random family (`scenario="random"`, padded to M agents) also flies a
fixed scenario of N <= M agents (e.g. the leaderboard's `two_bar` and `three_triangle`): its
observations are padded exactly as the family pads its own (`family_padding`; in the batched form
too, `BatchTrainedPolicy`: every team's rows in one gather). A checkpoint
trained on a fixed scenario flies only envs with that scenario's observation size (ValueError
otherwise).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from coop_aerial_env.envs.random_family import FamilyPadder, family_padding, family_slices, pad_to_family
from coop_aerial_env.envs.transport import CoopAerialParallelEnv
from coop_aerial_env.wrappers import EnvSpec, pipeline_config
from coop_aerial_env.wrappers import _layout
from coop_aerial_env.wrappers._base import base_env, core_env, n_slots

FORMAT = "coop_aerial_sb3/1"
SPEC_FILE, NORM_FILE, MODEL_FILE = "coop_aerial.json", "obs_norm.npz", "model.zip"


class ObsNorm:
    """Observation normalisation of a checkpoint (see the module docstring)."""

    def __init__(self, mean, var, clip=10.0, epsilon=1e-8):
        self.mean, self.var = np.asarray(mean, dtype=np.float64), np.asarray(var, dtype=np.float64)
        self.clip, self.epsilon = float(clip), float(epsilon)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((obs - self.mean) / np.sqrt(self.var + self.epsilon), -self.clip, self.clip).astype(np.float32)

    def save(self, path) -> None:
        np.savez(path, mean=self.mean, var=self.var, clip=self.clip, epsilon=self.epsilon)

    @classmethod
    def load(cls, path) -> "ObsNorm":
        d = np.load(path)
        return cls(d["mean"], d["var"], float(d["clip"]), float(d["epsilon"]))


def write_meta(out, algo: str, spec: EnvSpec, seed: int, timesteps: int, n_envs: int, subproc: bool, batched: bool,
               slots_per_team: int, central_critic: bool = False, state_dim: int = 0, argv=None, **extra) -> Path:
    """`out/coop_aerial.json`, the checkpoint's description (`read_meta` reads it): FORMAT, the algorithm,
    the env spec it acts on, the training run's figures, and `extra` keys."""
    meta = {"format": FORMAT, "algo": algo, "env": spec.to_dict(), "seed": int(seed), "timesteps": int(timesteps),
            "n_envs": int(n_envs), "subproc": bool(subproc), "batched": bool(batched),
            "slots_per_team": int(slots_per_team), "central_critic": bool(central_critic), "state_dim": int(state_dim),
            "argv": list(argv) if argv is not None else None, **extra}
    path = Path(out) / SPEC_FILE
    path.write_text(json.dumps(meta, indent=2))
    return path


def model_dir_of(path) -> Path:
    """The checkpoint directory of `DIR` or `DIR/model.zip` (or a checkpoint zip beside its norm)."""
    p = Path(path)
    return p.parent if p.suffix == ".zip" else p


def read_meta(path, fmt: str = FORMAT, what: str = "a coop-aerial SB3 checkpoint directory",
              zip_form: bool = True) -> dict:
    """The `coop_aerial.json` of a checkpoint folder, checked to be of format `fmt`. path: the
    folder, or with `zip_form` also `DIR/<name>.zip` (`model_dir_of`). ValueError naming the folder
    and `what` it is not (no such file), or the file and its format. `agents.rllib_policy.read_meta`
    is this with the RLlib route's format, for its output folder itself (no zip form)."""
    d = model_dir_of(path) if zip_form else path
    f = Path(d) / SPEC_FILE
    if not f.is_file():
        raise ValueError(f"{d}: no {SPEC_FILE} (not {what})")
    meta = json.loads(f.read_text())
    if meta.get("format") != fmt:
        raise ValueError(f"{f}: format {meta.get('format')!r}, expected {fmt!r}")
    return meta


def load_model(path, algo: str | None = None):
    """(SB3 model, ObsNorm, EnvSpec, meta) of a checkpoint `DIR` or `DIR/<name>.zip`."""
    import stable_baselines3 as sb3

    p = Path(path)
    zip_path = p if p.suffix == ".zip" else p / MODEL_FILE
    meta = read_meta(zip_path)
    algo = algo or meta["algo"]
    cls = {"ppo": sb3.PPO, "sac": sb3.SAC}.get(algo)
    if cls is None:
        raise ValueError(f"{zip_path}: unknown algo {algo!r}")
    model = cls.load(str(zip_path), device="cpu")
    norm_path = zip_path.with_name(zip_path.stem + "_" + NORM_FILE) if zip_path.name != MODEL_FILE else None
    if norm_path is None or not norm_path.is_file():
        norm_path = zip_path.parent / NORM_FILE
    return model, ObsNorm.load(norm_path), EnvSpec.from_dict(meta["env"]), meta


class WrappedEnvPolicy:
    """Acts on the wrapped env's observations (`EnvSpec.make()`), one model for every agent."""

    privileged = False

    def __init__(self, path, deterministic: bool = True, model=None, norm=None):
        if model is None:
            model, norm, self.spec, self.meta = load_model(path)
        self.model, self.norm, self.deterministic = model, norm, deterministic

    def reset(self, seed: int) -> None:
        self.model.set_random_seed(int(seed))

    def act(self, observations: dict) -> dict:
        names = list(observations)
        batch = self.norm(np.stack([np.asarray(observations[a], dtype=np.float64) for a in names]))
        act, _ = self.model.predict(batch, deterministic=self.deterministic)
        act = np.clip(np.asarray(act, dtype=np.float32), -1.0, 1.0)
        return {a: act[k] for k, a in enumerate(names)}


class TrainedPolicy:
    """A checkpoint acting on the BARE env's observations (module docstring).

    env: the env the evaluation flies (`CoopAerialParallelEnv` of the checkpoint's scenario, or
    the random family for `scenario="random"`); its per-agent observation shape must be the
    checkpoint's base shape. Call `reset(seed)` at every episode start, after `env.reset`.
    """

    def __init__(self, env, path, deterministic: bool = True):
        self.model, self.norm, self.spec, self.meta = load_model(path)
        inner = WrappedEnvPolicy(path, deterministic, self.model, self.norm)
        state_dim = int(self.meta.get("state_dim", 0)) if self.meta.get("central_critic") else 0
        if state_dim:  # MAPPO (agents/mappo.py): the actor masks the team state out; zeros stand in for it
            from agents.mappo import LocalActorPolicy

            inner = LocalActorPolicy(inner, state_dim)
        self._setup(env, path, inner, self.norm.mean.shape[0] - state_dim)

    def _setup(self, env, path, inner, obs_dim: int) -> None:
        """Everything but the model: `inner` acts on the wrapped env's observations of `obs_dim`
        entries (`agents.rllib_policy` gives its own)."""
        self.inner = inner
        if "privileged" in self.spec.observation:
            raise ValueError(f"{path}: trained on privileged observations; evaluate it on EnvSpec.make() instead")
        self.privileged = self.spec.residual and self.spec.residual_base in ("tracker", "hover")
        self.env = env
        # a random-family checkpoint on a fixed scenario: pad to the family's M, as the family does
        self.pad = self.spec.scenario == "random" and isinstance(base_env(env), CoopAerialParallelEnv)
        if self.pad:
            self.m = self.spec.random().n_max
            if core_env(env).n > self.m:
                raise ValueError(f"{path}: trained on teams of at most {self.m}; the env has {core_env(env).n} agents")
            base_dim = family_slices(self.m)["grasp_layout"].stop
        else:
            self.m = n_slots(env)
            base_dim = env.observation_space(env.possible_agents[0]).shape[0]
        want = base_dim + (sum(k for _, k in _layout.layout("est", self.m)) if "estimates" in self.spec.observation
                           else 0) + (self.m if self.spec.agent_index else 0)
        if want != obs_dim:
            raise ValueError(f"{path}: trained on scenario {self.spec.scenario!r} (observation {obs_dim}"
                             f" entries); this env gives {want} (another team size or layout)")
        self._pipe_core, self.pipeline = None, None
        self._base_core, self.base_policy = None, None
        self._fresh, self._seed = True, 0
        self._padder = FamilyPadder(self.m) if self.pad else None  # a random-family checkpoint on a fixed scenario

    def reset(self, seed: int) -> None:
        self._fresh, self._seed = True, int(seed)
        self.inner.reset(seed)

    def _core_obs(self, observations):
        b = self.env
        return b.core_observations() if hasattr(b, "core_observations") else observations

    def act(self, observations: dict) -> dict:
        core = core_env(self.env)
        core_obs = self._core_obs(observations)
        spec = self.spec
        extra = {a: [] for a in observations}
        if spec.residual:
            from coop_aerial_env.wrappers.base_policies import resolve_base_policy

            if self.base_policy is None or self._base_core is not core:
                self.base_policy, self._base_core = resolve_base_policy(spec.residual_base, core), core
            if self._fresh:
                self.base_policy.reset(self._seed)
            base = self.base_policy.act(dict(core_obs))
        if "estimates" in spec.observation:
            from coop_aerial_env.estimation.pipeline import EstimationPipeline

            if self.pipeline is None or self._pipe_core is not core:
                self.pipeline, self._pipe_core = EstimationPipeline(core, pipeline_config(spec.pipeline)), core
            if self._fresh:
                self.pipeline.reset(core_obs)
                est = None
            else:
                est = self.pipeline.update(core_obs)
            for a in observations:
                i = self.env.possible_agents.index(a)
                if est is None:
                    extra[a].append(_layout.zeros(self.m))
                else:
                    e = est.agents[i]
                    extra[a].append(_layout.pack(i, self.m, e.mass, e.com, e.shares[i], e.centroid, e.rho,
                                                 e.heading, e.valid))
        if spec.agent_index:
            for a in observations:
                onehot = np.zeros(self.m)
                onehot[self.env.possible_agents.index(a)] = 1.0
                extra[a].append(onehot)
        self._fresh = False
        if self.pad:
            observations = {a: self._padder(core, o, self.env.possible_agents.index(a))
                            for a, o in observations.items()}
        full = {a: np.concatenate([np.asarray(o, dtype=float)] + extra[a]) for a, o in observations.items()}
        act = self.inner.act(full)
        if spec.residual:
            act = {a: np.clip(np.asarray(base[a], dtype=np.float32) + spec.residual_scale * act[a], -1.0, 1.0)
                   for a in act}
        return act


# ------------------------------------------------------------------ the batched form (K teams at once)
def batch_unsupported(spec: EnvSpec) -> str | None:
    """Why a checkpoint trained on `spec` has no batched evaluation form (None: it has one)."""
    if spec.scenario == "random" and spec.uncertainty:
        return "trained on the random family with the estimates' uncertainty (no padded layout for it)"
    if "privileged" in spec.observation:
        return "trained on privileged observations"
    return None


def batch_env_options(spec: EnvSpec) -> dict:
    """The `coop_aerial_env.vector_env` arguments that put a checkpoint's wrappers (`spec`: its
    EnvSpec) on the evaluation's vector env: its observations are then the model's (the agent
    one-hot appended last, as `agents/sb3_vector.py` appends it in training), its actions the
    model's (the residual wrapper adds the base policy's)."""
    return dict(wrapper=None if spec.observation == "plain" else spec.observation,
                residual=spec.residual_base if spec.residual else None, residual_scale=spec.residual_scale,
                pipeline=spec.pipeline, agent_index=spec.agent_index, uncertainty=spec.uncertainty)


class BatchTrainedPolicy:
    """A checkpoint acting for the K teams of a vector env that carries its wrappers
    (`batch_env_options`): the batched form of `TrainedPolicy` (`episode.BatchPolicy`: `reset(seeds,
    teams)`, `act(obs (K, N, D), estimates) -> (K, N, A)`; its estimates come from the wrappers, so
    `own_config` is None). Deterministic actions. A MAPPO checkpoint's actor gets zeros in place of
    the team state (its first layer masks that part out: `agents/mappo.py`)."""

    privileged = False
    own_config = None

    def __init__(self, venv, path):
        self.model, self.norm, self.spec, self.meta = load_model(path)
        reason = batch_unsupported(self.spec)
        if reason is not None:
            raise ValueError(f"{path}: no batched form: {reason}")
        self.state_dim = int(self.meta.get("state_dim", 0)) if self.meta.get("central_critic") else 0
        self.k, self.n = int(venv.num_envs), int(venv.n_agents)
        width = int(venv.single_observation_space.shape[-1])
        base = getattr(venv, "unwrapped", venv)
        self._pad = None
        if self.spec.scenario == "random" and not getattr(base, "family", False):
            width = self._padding(path, base, width)
        if width + self.state_dim != self.norm.mean.shape[0]:
            raise ValueError(f"{path}: trained on scenario {self.spec.scenario!r} (observation "
                             f"{self.norm.mean.shape[0] - self.state_dim} entries); this env gives {width} "
                             "(another team size or layout)")

    def _padding(self, path, base, width: int) -> int:
        """A random-family checkpoint on a fixed team of N <= M: the gather that puts the wrapped
        vector env's rows (base observation, estimates packed for N, one-hot of N) in the family's
        layout for M (`family_padding`, `_layout.repad_index`), as `TrainedPolicy` pads one agent's;
        returns the padded width."""
        m = self.spec.random().n_max
        if self.n > m:
            raise ValueError(f"{path}: trained on teams of at most {m}; the env has {self.n} agents")
        d_n = max(sl.stop for sl in base.obs_slices.values())
        src, dst, const = family_padding(base.obs_slices, base.grasp_points, m)
        d_m = const.shape[1]
        parts_src, parts_dst, a, b = [src], [dst], d_n, d_m
        if "estimates" in self.spec.observation:
            es, ed = _layout.repad_index(self.n, m)
            parts_src.append(a + es)
            parts_dst.append(b + ed)
            a, b = a + len(_layout.zeros(self.n)), b + len(_layout.zeros(m))
        if self.spec.agent_index:
            parts_src.append(a + np.arange(self.n))
            parts_dst.append(b + np.arange(self.n))
            a, b = a + self.n, b + m
        if a != width:
            raise ValueError(f"{path}: the env's rows have {width} entries, not the {a} of a team of {self.n} "
                             "with this checkpoint's wrappers")
        full = np.zeros((self.n, b))
        full[:, :d_m] = const
        self._pad = (np.concatenate(parts_src), np.concatenate(parts_dst), full)
        return b

    def reset(self, seeds, teams) -> None:
        """Nothing to reset: the actions are deterministic and the wrappers hold the estimators."""

    def act(self, obs, estimates=None) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if self._pad is not None:
            obs = pad_to_family(self._pad, obs)
        flat = obs.reshape(self.k * self.n, -1)
        if self.state_dim:
            flat = np.concatenate([flat, np.zeros((len(flat), self.state_dim))], axis=1)
        act, _ = self.model.predict(self.norm(flat), deterministic=True)
        return np.clip(np.asarray(act, dtype=np.float32), -1.0, 1.0).reshape(self.k, self.n, -1)
