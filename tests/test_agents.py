"""SB3 agents: the parameter-sharing vector env (in-process and subprocess), a training smoke run
that writes a checkpoint, and the checkpoint acting on the bare env exactly as on the wrapped env
it was trained on. Episodes use the 2 s `short_hover` scenario (tests/data) to stay fast."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.policy import TrainedPolicy, WrappedEnvPolicy, load_model  # noqa: E402
from agents.sb3_adaptor import SharedPolicyVecEnv  # noqa: E402
from agents.train import train_main  # noqa: E402
from coop_aerial_env.wrappers import EnvSpec  # noqa: E402


@pytest.fixture(scope="module")
def short(request):
    from pathlib import Path

    return str(Path(request.fspath).parent / "data" / "short_hover.toml")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, short):
    out = tmp_path_factory.mktemp("run")
    rc = train_main(["--algo", "ppo", "--scenario", short, "--wrapper", "estimates", "--residual",
                     "--residual-base", "tracker", "--timesteps", "1024", "--n-steps", "128", "--batch-size", "128",
                     "--eval-freq", "512", "--eval-episodes", "1", "--checkpoint-freq", "512", "--seed", "1",
                     "--out", str(out), "--no-progress"])
    assert rc == 0
    return out


def test_smoke_run_writes_checkpoint_logs_and_evaluations(trained):
    for name in ("model.zip", "obs_norm.npz", "coop_aerial.json", "eval.csv", "progress.csv", "throughput.json",
                 "checkpoints/step_512.zip", "checkpoints/step_512_obs_norm.npz", "best/model.zip"):
        assert (trained / name).is_file(), name
    assert list(trained.glob("events.out.tfevents.*"))  # TensorBoard
    meta = json.loads((trained / "coop_aerial.json").read_text())
    assert meta["algo"] == "ppo" and meta["env"]["observation"] == "estimates" and meta["env"]["residual"]
    rows = list(csv.DictReader(open(trained / "eval.csv")))
    assert [int(r["timesteps"]) for r in rows] == [512, 1024]
    # tracker base + small residual: the 2 s hover episode is flown to its end
    assert all(float(r["mean_length"]) == 240 for r in rows)
    model, norm, spec, _ = load_model(trained / "checkpoints" / "step_512.zip")
    assert norm.mean.shape == model.observation_space.shape


def test_checkpoint_acts_on_bare_env_as_on_wrapped_env(trained):
    """TrainedPolicy on the bare env rebuilds the wrapped observation (estimates, agent index) and
    adds the base action: the two twins fly bit-identical episodes."""
    model, norm, spec, _ = load_model(trained)
    wrapped, bare = spec.make(), spec.make_base()
    try:
        inner = WrappedEnvPolicy(None, True, model, norm)
        pol = TrainedPolicy(bare, trained)
        assert pol.privileged  # residual over the tracker, which reads the true state
        ow, _ = wrapped.reset(seed=4)
        ob, _ = bare.reset(seed=4)
        inner.reset(4), pol.reset(4)
        steps = 0
        while wrapped.agents:
            aw = inner.act({a: ow[a] for a in wrapped.agents})
            ab = pol.act({a: ob[a] for a in bare.agents})
            ow, *_ = wrapped.step(aw)
            ob, *_ = bare.step(ab)
            for a in ob:
                assert np.array_equal(ow[a][:len(ob[a])], ob[a])
            steps += 1
        assert steps == 240 and not bare.agents
    finally:
        wrapped.close(), bare.close()


@pytest.mark.parametrize("subproc", [False, True])
def test_shared_policy_vec_env(subproc, short):
    spec = EnvSpec(scenario=short, observation="privileged", residual=True, residual_base="tracker")
    venv = SharedPolicyVecEnv(spec, n_envs=2, subproc=subproc, seed=3)
    try:
        assert venv.num_envs == 4 and venv.observation_space.shape == (47 + 16 + 2,)  # true_* as est_*
        obs = venv.reset()
        assert obs.shape == (4, 65) and np.array_equal(obs[[0, 2], -2:], [[1, 0], [1, 0]])  # agent one-hot
        n = 240 if not subproc else 3  # the full episode in-process; subprocess: the same code path, briefly
        for k in range(n):
            obs, rew, done, infos = venv.step(np.zeros((4, 6), np.float32))
            assert rew.shape == (4,) and np.all(np.isfinite(obs))
            if k < 239:
                assert not done.any()
        if subproc:
            return
        assert done.all()
        assert all("terminal_observation" in i for i in infos)
        assert [("episode" in i) for i in infos] == [True, False, True, False]
        assert infos[0]["episode"]["l"] == 240
    finally:
        venv.close()
