"""`coop-aerial train --framework rllib` (issue 19, `agents/rllib_train.py`): a short PPO run saves a
checkpoint that `coop-aerial evaluate --policy rllib:DIR` flies - and flies it as the training's own
evaluation did (the same return on the same seed, so the evaluation rebuilds the wrappers the policy
was trained with: estimates, residual base, agent one-hot) - with the default critic and with the
centralised critic on `state()`; the global state the critic reads is padded to the random family's
slots; bad RLlib arguments are one line naming the value.

The training tests skip where ray[rllib] is absent (`.ci/run` runs them in the RLlib venv): one PPO
iteration of 128 env steps (256 agent steps) on tests/data/short_hover.toml (2 s), one evaluation
episode.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

from coop_aerial_env.cli import main as cli_main  # noqa: E402
from coop_aerial_env.wrappers import EnvSpec  # noqa: E402

SHORT = str(Path(__file__).parent / "data" / "short_hover.toml")
EVAL_SEED = 10_000


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray (2 CPUs, no dashboard, loopback) for the module's training runs, which join it
    instead of starting one each (~10 s apiece)."""
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.rllib")
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
                 _node_ip_address="127.0.0.1")
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def _train(out: Path, *extra: str) -> int:
    return cli_main(["train", "--framework", "rllib", "--scenario", SHORT, "--timesteps", "256", "--n-steps", "128",
                     "--batch-size", "64", "--eval-freq", "1", "--eval-episodes", "1", "--eval-seed", str(EVAL_SEED),
                     "--checkpoint-freq", "0", "--no-progress", "--out", str(out), *extra])


@pytest.mark.parametrize("extra", [(), ("--central-critic", "--wrapper", "estimates", "--residual")],
                         ids=["plain", "central-critic+estimates+residual"])
def test_an_rllib_checkpoint_flies_in_evaluate(local_ray, tmp_path, capsys, extra):
    from agents.rllib_policy import module_path, read_meta

    run = tmp_path / "run"
    assert _train(run, *extra) == 0
    meta = read_meta(run)
    assert meta["central_critic"] == ("--central-critic" in extra)
    assert EnvSpec.from_dict(meta["env"]).residual == ("--residual" in extra)
    assert module_path(run / meta["checkpoint"]).is_dir()
    with open(run / "eval.csv") as f:
        final = list(csv.DictReader(f))[-1]
    progress = list(csv.DictReader(open(run / "progress.csv")))
    assert int(progress[-1]["agent_steps"]) >= 256
    _check_actor_is_the_mean(run)
    capsys.readouterr()
    ev = tmp_path / "eval"
    assert cli_main(["evaluate", "--scenario", SHORT, "--policy", f"rllib:{run}", "--episodes", "1", "--seed",
                     str(EVAL_SEED), "--t-eval", "1", "--estimators", "none", "--workers", "1", "--no-progress",
                     "--out", str(ev)]) == 0
    res = json.loads((ev / "results.json").read_text())
    assert res["episodes"] == 1
    # the bare env + the policy's own wrappers fly as the training's wrapped env did
    assert res["return"]["mean"] == pytest.approx(float(final["mean_return"]), rel=1e-9, abs=1e-9)


def _check_actor_is_the_mean(run: Path) -> None:
    """The loaded actor's action: the first half of the module's distribution inputs (the Gaussian's
    mean; the second half is its log std), clipped to [-1, 1]."""
    import torch
    from ray.rllib.core.columns import Columns

    from agents.rllib_policy import load_actor

    actor, _, _ = load_actor(run)
    rng = np.random.default_rng(0)
    obs = {f"drone_{i}": rng.normal(0.0, 3.0, actor.obs_dim) for i in range(2)}
    got = actor.act(obs)
    x = torch.as_tensor(np.stack([obs["drone_0"], obs["drone_1"]]), dtype=torch.float32)
    inputs = {"obs": x, "state": torch.zeros((2, actor.state_dim))} if actor.central else x
    with torch.no_grad():
        logits = actor.module.forward_inference({Columns.OBS: inputs})[Columns.ACTION_DIST_INPUTS].numpy()
    a = logits.shape[1] // 2
    for i, name in enumerate(("drone_0", "drone_1")):
        np.testing.assert_allclose(got[name], np.clip(logits[i, :a], -1, 1), rtol=1e-6, atol=1e-7)


def test_bad_rllib_arguments_are_named(capsys, tmp_path):
    out = str(tmp_path / "run")
    for argv, words in ((["--framework", "rllib", "--algo", "sac"], ("--algo", "'sac'")),
                        (["--framework", "rllib", "--env-runners", "-1"], ("--env-runners", "-1")),
                        (["--framework", "tf"], ("'tf'",)),
                        (["--env-runners", "2"], ("--env-runners", "--framework rllib"))):
        assert cli_main(["train", *argv, "--out", out]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and all(w in err for w in words), (argv, err)


def test_evaluate_names_a_folder_that_is_no_rllib_run(capsys, tmp_path):
    assert cli_main(["evaluate", "--scenario", SHORT, "--episodes", "1", "--policy", f"rllib:{tmp_path}",
                     "--out", str(tmp_path / "ev")]) == 2
    err = capsys.readouterr().err
    from coop_aerial_env.cli import has_modules

    if has_modules("ray.rllib", "torch"):
        assert str(tmp_path) in err and "coop_aerial.json" in err, err
    else:   # without RLlib the missing extra is named first
        assert "pip install 'coop-aerial-env[rllib]'" in err, err


def test_the_critic_state_is_padded_to_the_random_family_slots():
    from agents.rllib_env import PAYLOAD_STATE, make_parallel_env, padded_state

    env = make_parallel_env({"spec": EnvSpec(scenario="random").to_dict(), "central_state": True})
    try:
        obs, _ = env.reset(seed=1)
        m = env.m
        for a, o in obs.items():
            assert env.observation_space(a).contains(o), a
            assert o["state"].shape == (16 * m + PAYLOAD_STATE,)
        raw = np.asarray(env._base.state(), np.float32)   # the random family's: its drawn team of n
        n = (raw.shape[0] - PAYLOAD_STATE) // 16
        s = next(iter(obs.values()))["state"]
        np.testing.assert_array_equal(s[:16 * n], raw[:16 * n])
        np.testing.assert_array_equal(s[16 * n:16 * m], 0.0)
        np.testing.assert_array_equal(s[16 * m:], raw[16 * n:])
        assert n < m, "seed 1 should draw a team smaller than the family's M (the padding is then tested)"
    finally:
        env.close()
    with pytest.raises(ValueError, match="length 30"):
        padded_state(np.zeros(30), 3)
