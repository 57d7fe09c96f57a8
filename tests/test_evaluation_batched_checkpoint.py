"""A checkpoint of `agents.train` flown K teams at once by the evaluation (`agents.policy.
BatchTrainedPolicy` on a vector env carrying the checkpoint's wrappers) gives the episodes the
single env gives it one at a time (`TrainedPolicy`): the same returns, tracking and final errors and
the side-by-side estimators' errors, from the simulator's ground truth."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

SHORT = str(Path(__file__).parent / "data" / "short_hover.toml")  # the two_bar payload, 2 s episodes


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A residual PPO agent with the estimates wrapper, a few hundred team steps on SHORT."""
    from agents.train import train_main

    out = tmp_path_factory.mktemp("ckpt") / "run"
    rc = train_main(["--algo", "ppo", "--scenario", SHORT, "--wrapper", "estimates", "--residual", "--noise", "paper",
                     "--timesteps", "512", "--seed", "3", "--out", str(out), "--n-envs", "2", "--batched", "yes",
                     "--n-steps", "64", "--batch-size", "128", "--eval-freq", "0", "--checkpoint-freq", "100000",
                     "--log-std-init", "0.0", "--no-progress"])
    assert rc == 0
    return out / "model.zip"


def _same_episodes(spec, methods=("mass_paper", "rho_paper"), scenario=SHORT):
    """The evaluation's batched episodes of `spec` and the single env's, TrainedPolicy one at a
    time (2 episodes, seeds 5 and 6): compared; returns the batched records."""
    import coop_aerial_env
    from baselines.evaluation.episode import EpisodeSettings, run_episode
    from baselines.evaluation.policies import has_batch_form, make_policy
    from baselines.evaluation.runner import EvalConfig, _Evaluator, make_batch_pipeline, pipeline_config
    from coop_aerial_env.estimation import registry

    assert has_batch_form(spec)
    cfg = EvalConfig(scenario=scenario, policy=spec, estimators=methods, episodes=2, seed=5, t_eval=0.5)
    ev = _Evaluator(cfg, batch=2)
    try:
        assert ev.batched
        batched = sorted(ev.run([0, 1]), key=lambda r: r.index)
    finally:
        ev.close()
    env = coop_aerial_env.parallel_env(scenario=scenario, noise="paper")
    policy = make_policy(spec, env)
    assert type(policy).__name__ == "TrainedPolicy"
    quantities = {m: registry.get(m).quantity for m in methods}
    pipe = make_batch_pipeline(env, 1, pipeline_config("paper", methods))
    single = [run_episode(env, policy, pipe, methods, quantities, i, 5 + i, EpisodeSettings(t_eval=0.5))
              for i in range(2)]
    env.close()
    moved = 0.0
    for b, s in zip(batched, single):
        assert (b.index, b.seed, b.steps, b.crash, b.success) == (s.index, s.seed, s.steps, s.crash, s.success)
        assert b.return_ == pytest.approx(s.return_, rel=1e-6)
        assert b.tracking_rmse == pytest.approx(s.tracking_rmse, rel=1e-6, abs=1e-9)
        assert b.final_error == pytest.approx(s.final_error, rel=1e-5, abs=1e-8)
        for m in methods:
            for comp, row in s.errors[m].items():
                assert row["samples"] > 0 and b.errors[m][comp]["samples"] == row["samples"], (m, comp)
                assert b.errors[m][comp]["E_ae"] == pytest.approx(row["E_ae"], rel=1e-5, abs=1e-9), (m, comp)
        moved = max(moved, abs(b.final_error - s.final_error))
    return batched, moved


def test_batched_checkpoint_flies_the_single_envs_episodes(checkpoint):
    from baselines.evaluation.runner import EvalConfig, _Evaluator

    batched, moved = _same_episodes(f"sb3:{checkpoint}")
    # the learned correction matters: the zero residual (the paper baseline) ends elsewhere
    base = _Evaluator(EvalConfig(scenario=SHORT, policy="paper", episodes=2, seed=5), batch=2)
    try:
        ref = sorted(base.run([0, 1]), key=lambda r: r.index)
    finally:
        base.close()
    assert max(abs(r.final_error - b.final_error) for r, b in zip(ref, batched)) > 1e-4 > 10 * moved


def test_batched_checkpoint_refuses_another_team(checkpoint):
    import coop_aerial_env
    from agents.policy import BatchTrainedPolicy

    venv = coop_aerial_env.vector_env("three_triangle", num_envs=2, autoreset_mode="disabled", wrapper="estimates",
                                      residual="paper", agent_index=True)
    try:
        with pytest.raises(ValueError, match="this env gives"):
            BatchTrainedPolicy(venv, checkpoint)
    finally:
        venv.close()


def test_which_checkpoints_have_a_batched_form(checkpoint, tmp_path):
    import shutil

    from baselines.evaluation.policies import batch_env_options, has_batch_form

    bare = tmp_path / "bare.zip"
    shutil.copy(checkpoint, bare)                    # no coop_aerial.json beside it
    assert not has_batch_form(f"sb3:{bare}") and batch_env_options(f"sb3:{bare}") == {}
    opts = batch_env_options(f"sb3:{checkpoint}")
    assert (opts["wrapper"], opts["residual"], opts["agent_index"]) == ("estimates", "paper", True)
    from agents.policy import batch_unsupported
    from coop_aerial_env.wrappers import EnvSpec

    assert batch_unsupported(EnvSpec(scenario="random")) is None   # padded to the family's layout
    assert "uncertainty" in batch_unsupported(EnvSpec(scenario="random", observation="estimates", uncertainty=True))
    assert "privileged" in batch_unsupported(EnvSpec(observation="privileged"))
    assert np.isfinite(opts["residual_scale"])


@pytest.mark.parametrize("name", ["random_est_s0", "random_plain_s0"])
def test_a_family_checkpoint_flies_a_fixed_team_batched(name):
    """A checkpoint trained on the random family (padded to M = 4 slots) flown K teams at once on a
    fixed team of 2: its rows - base observation, estimates and one-hot packed for N = 2 by the
    vector wrappers - padded to the family's layout as TrainedPolicy pads one agent's, the same
    episodes as the single env's."""
    checkpoint = Path(__file__).parents[1] / "agents" / "checkpoints" / name / "model.zip"
    _same_episodes(f"sb3:{checkpoint}")
