"""MAPPO for SB3 (agents/mappo.py): the team state in the slots, an actor that cannot see it, a critic
that does, and `coop-aerial train --central-critic` end to end."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import coop_aerial_env  # noqa: E402
from agents.sb3_vector import BatchedSharedPolicyVecEnv  # noqa: E402

SHORT = str(Path(__file__).parent / "data" / "short_hover.toml")


def test_slots_carry_the_team_state_and_the_terminal_state():
    """Slot k N + j = [agent j's observation + one-hot | team k's state()]; at an episode's end the
    terminal observation carries the state of the ending step (the same teams flown with autoreset
    disabled give it), the next observation the new episode's."""
    vec = BatchedSharedPolicyVecEnv(n_teams=2, scenario="two_bar", max_cycles=3, seed=4, central_state=True)
    ref = coop_aerial_env.vector_env("two_bar", num_envs=2, max_cycles=3, autoreset_mode="disabled")
    try:
        assert vec.state_dim == 16 * 2 + 13 and vec.observation_space.shape == (vec.local_dim + vec.state_dim,)
        obs = vec.reset()
        ref.reset(seed=4)
        st = obs[:, vec.local_dim:].reshape(2, 2, -1)
        assert np.array_equal(st[:, 0], st[:, 1]) and np.array_equal(st[:, 0], ref.state().astype(np.float32))
        a = np.random.default_rng(0).uniform(-0.2, 0.2, (3, 4, 6)).astype(np.float32)
        for t in range(3):
            obs, _, done, infos = vec.step(a[t])
            ref.step(a[t].reshape(2, 2, 6))
        assert done.all()
        final = np.array([i["terminal_observation"][vec.local_dim:] for i in infos]).reshape(2, 2, -1)
        assert np.array_equal(final[:, 0], ref.state().astype(np.float32))
        assert np.array_equal(obs[:, vec.local_dim:].reshape(2, 2, -1)[:, 0], vec.vector_env.state().astype(np.float32))
    finally:
        vec.close(), ref.close()


def test_the_actor_ignores_the_state_and_the_critic_reads_it():
    import torch
    from stable_baselines3 import PPO

    from agents.mappo import CentralCriticPolicy, mappo_policy_kwargs

    torch.set_num_threads(1)
    vec = BatchedSharedPolicyVecEnv(n_teams=2, scenario="two_bar", central_state=True)
    try:
        model = PPO(CentralCriticPolicy, vec, n_steps=8, batch_size=32, seed=0, device="cpu",
                    policy_kwargs=mappo_policy_kwargs(vec, net_arch=[16, 16]))
        obs = vec.reset()
        other = obs.copy()
        other[:, vec.local_dim:] = np.random.default_rng(1).normal(size=other[:, vec.local_dim:].shape)
        a1, _ = model.predict(obs, deterministic=True)
        a2, _ = model.predict(other, deterministic=True)
        assert np.array_equal(a1, a2)  # the state never reaches the actor
        local = obs.copy()
        local[:, 0] += 1.0
        assert not np.array_equal(model.predict(local, deterministic=True)[0], a1)  # its own entries do
        with torch.no_grad():
            v1 = model.policy.predict_values(torch.as_tensor(obs))
            v2 = model.policy.predict_values(torch.as_tensor(other))
        assert not torch.equal(v1, v2)  # the critic reads the state
    finally:
        vec.close()


def test_train_central_critic_end_to_end(tmp_path):
    """`coop-aerial train --central-critic` (SB3): the batched route, the in-training evaluation on
    the per-team env (the actor with zeros for the state), a checkpoint that reloads as MAPPO."""
    from agents.mappo import CentralCriticPolicy
    from agents.train import train_main
    from baselines.evaluation.policies import load_sb3_model

    out = tmp_path / "run"
    rc = train_main(["--algo", "ppo", "--central-critic", "--scenario", SHORT, "--wrapper", "estimates", "--residual",
                     "--timesteps", "512", "--n-envs", "2", "--n-steps", "64", "--batch-size", "128",
                     "--eval-freq", "512", "--eval-episodes", "1", "--checkpoint-freq", "0", "--seed", "0",
                     "--out", str(out), "--no-progress"])
    assert rc == 0
    meta = json.loads((out / "coop_aerial.json").read_text())
    assert meta["central_critic"] and meta["state_dim"] == 45 and meta["batched"]
    model = load_sb3_model(str(out / "model.zip"))
    assert isinstance(model.policy, CentralCriticPolicy) and model.policy.local_dim == model.observation_space.shape[0] - 45
    assert (out / "eval.csv").read_text().count("\n") >= 2
    # the checkpoint on the bare env (evaluate / leaderboard: sb3:DIR), its estimates and residual rebuilt
    from agents.policy import TrainedPolicy
    from coop_aerial_env.envs.transport import CoopAerialParallelEnv

    env = CoopAerialParallelEnv(scenario=SHORT)
    try:
        obs, _ = env.reset(seed=0)
        pol = TrainedPolicy(env, out)
        pol.reset(0)
        for _ in range(3):
            act = pol.act(obs)
            assert set(act) == set(env.agents) and all(np.all(np.abs(a) <= 1) for a in act.values())
            obs, *_ = env.step(act)
    finally:
        env.close()
    # its batched form (agents.policy.BatchTrainedPolicy: zeros for the state) flies the same episode
    import coop_aerial_env
    from baselines.evaluation.episode import run_episode
    from baselines.evaluation.policies import make_policy
    from baselines.evaluation.runner import EvalConfig, _Evaluator

    ev = _Evaluator(EvalConfig(scenario=SHORT, policy=f"sb3:{out / 'model.zip'}", episodes=1, seed=2), batch=1)
    try:
        assert ev.batched and type(ev._rig(1).policy).__name__ == "BatchTrainedPolicy"
        (batched,) = ev.run([0])
    finally:
        ev.close()
    env = coop_aerial_env.parallel_env(scenario=SHORT)
    try:
        single = run_episode(env, make_policy(f"sb3:{out / 'model.zip'}", env), None, (), {}, 0, 2)
    finally:
        env.close()
    assert batched.steps == single.steps and batched.return_ == pytest.approx(single.return_, rel=1e-6)
    assert batched.final_error == pytest.approx(single.final_error, rel=1e-5, abs=1e-8)
    with pytest.raises(ValueError, match="batched"):
        train_main(["--algo", "ppo", "--central-critic", "--batched", "no", "--scenario", SHORT,
                    "--out", str(tmp_path / "x")])
    with pytest.raises(ValueError, match="sac"):
        train_main(["--algo", "sac", "--central-critic", "--scenario", SHORT, "--out", str(tmp_path / "y")])
