"""A policy trained by `coop-aerial train --framework rllib`, as the evaluation flies it (`rllib:DIR`).

Output folder of the RLlib route (`agents/rllib_train.py`):

| file | content |
|---|---|
| `coop_aerial.json` | `{"format": "coop_aerial_rllib/1", "algo": "ppo", "env": EnvSpec.to_dict(), "central_critic": bool, "policy_id": "shared", "checkpoint": "checkpoint", ...}` |
| `checkpoint/` | RLlib's algorithm checkpoint (`Algorithm.save_to_path`; `Algorithm.from_checkpoint` resumes it); the shared policy's RLModule is `checkpoint/learner_group/learner/rl_module/shared` |
| `checkpoints/step_<t>/` | the same every --checkpoint-freq agent steps |
| `progress.csv`, `eval.csv`, `throughput.json` | per iteration, per evaluation, the run's totals |

`ModuleActor(module, central)` acts deterministically (the mean of RLlib's diagonal Gaussian, clipped
to [-1, 1]) for every agent on the wrapped env's observations (`EnvSpec.make()`); for a
centralised-critic module the actor reads the agent's observation only (the state it is given is
zeros: the critic alone reads it, in training). `RLlibTrainedPolicy(env, DIR)` is the evaluation's
`reset(seed)` / `act(observations)` protocol on the BARE env's observations: it rebuilds the
wrappers' extra entries as `agents.policy.TrainedPolicy` does (estimates from its own pipeline,
the agent one-hot, random-family padding, the residual base). RLlib's PPO here normalises no
observation (no connector), so there is no normaliser to load.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.policy import TrainedPolicy
from agents.policy import read_meta as _read_meta
from coop_aerial_env.wrappers import EnvSpec

FORMAT = "coop_aerial_rllib/1"
POLICY_ID = "shared"
CHECKPOINT_DIR = "checkpoint"

__all__ = ["FORMAT", "POLICY_ID", "CHECKPOINT_DIR", "ModuleActor", "RLlibTrainedPolicy", "read_meta", "load_actor",
           "module_path"]


def read_meta(path) -> dict:
    """The output folder's `coop_aerial.json`, of this route's format (`agents.policy.read_meta`)."""
    return _read_meta(path, FORMAT, "a `coop-aerial train --framework rllib` output folder", zip_form=False)


def module_path(checkpoint, policy_id: str = POLICY_ID) -> Path:
    """The RLModule of `policy_id` inside an algorithm checkpoint folder."""
    return Path(checkpoint) / "learner_group" / "learner" / "rl_module" / policy_id


class ModuleActor:
    """Deterministic actions of an RLModule for every agent (module docstring)."""

    privileged = False

    def __init__(self, module, central: bool, obs_dim: int, state_dim: int = 0):
        self.module, self.central = module, bool(central)
        self.obs_dim, self.state_dim = int(obs_dim), int(state_dim)

    def reset(self, seed: int) -> None:
        pass   # deterministic

    def act(self, observations: dict) -> dict:
        import torch
        from ray.rllib.core.columns import Columns

        names = list(observations)
        x = torch.as_tensor(np.stack([np.asarray(observations[a], dtype=np.float32) for a in names]))
        inputs = {"obs": x, "state": torch.zeros((len(names), self.state_dim))} if self.central else x
        with torch.no_grad():
            out = self.module.forward_inference({Columns.OBS: inputs})
            dist = self.module.get_inference_action_dist_cls().from_logits(out[Columns.ACTION_DIST_INPUTS])
            mean = dist.to_deterministic().sample().numpy()   # the diagonal Gaussian's mean
        act = np.clip(mean, -1.0, 1.0).astype(np.float32)
        return {a: act[k] for k, a in enumerate(names)}


def load_actor(path, checkpoint: str | None = None) -> tuple[ModuleActor, EnvSpec, dict]:
    """(actor, EnvSpec, meta) of the output folder `path` (its final checkpoint, or the checkpoint
    folder `checkpoint` relative to it, e.g. "checkpoints/step_4096")."""
    import torch
    from ray.rllib.core.rl_module.rl_module import RLModule

    torch.set_num_threads(1)
    meta = read_meta(path)
    ckpt = Path(path) / (checkpoint or meta.get("checkpoint", CHECKPOINT_DIR))
    mod_dir = module_path(ckpt, meta.get("policy_id", POLICY_ID))
    if not mod_dir.is_dir():
        raise ValueError(f"{path}: no RLModule checkpoint at {mod_dir}")
    module = RLModule.from_checkpoint(str(mod_dir))
    module.eval()
    space = module.observation_space
    central = bool(meta.get("central_critic"))
    obs_dim = int(space["obs"].shape[0] if central else space.shape[0])
    state_dim = int(space["state"].shape[0]) if central else 0
    return ModuleActor(module, central, obs_dim, state_dim), EnvSpec.from_dict(meta["env"]), meta


class RLlibTrainedPolicy(TrainedPolicy):
    """The RLlib route's checkpoint acting on the BARE env's observations (module docstring)."""

    def __init__(self, env, path, checkpoint: str | None = None):
        actor, self.spec, self.meta = load_actor(path, checkpoint)
        self.model, self.norm = actor.module, None
        self._setup(env, path, actor, actor.obs_dim)
