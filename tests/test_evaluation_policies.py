"""Policy specs of the evaluation (baselines/evaluation/policies.py) and the leaderboard's files."""

import json

import numpy as np
import pytest

import coop_aerial_env
from baselines.evaluation import leaderboard
from baselines.evaluation.policies import RandomPolicy, check_policy_spec, make_policy


@pytest.fixture(scope="module")
def env():
    e = coop_aerial_env.parallel_env("two_bar", noise="paper")
    yield e
    e.close()


def test_builtin_and_callable_specs(env):
    obs, _ = env.reset(seed=0)
    pol = make_policy("random", env)
    pol.reset(3)
    a = pol.act(obs)
    pol.reset(3)
    assert all(np.array_equal(a[k], v) for k, v in pol.act(obs).items())      # seeded by reset
    assert set(a) == set(env.possible_agents) and all(np.all(np.abs(v) <= 1) for v in a.values())
    hover = make_policy("hover", env)
    assert hover.privileged and set(hover.act(obs)) == set(env.possible_agents)
    assert isinstance(make_policy("baselines.evaluation.policies:RandomPolicy", env), RandomPolicy)
    for bad, word in (("", "non-empty"), ("nope", "nope"), ("math:nothing", "nothing"),
                      ("no_such_module_xyz:f", "no_such_module_xyz"), ("sb3:/nonexistent.zip", "does not exist"),
                      ("sb3:model.pkl", ".zip")):
        with pytest.raises(ValueError, match=word):
            check_policy_spec(bad)


@pytest.mark.slow
def test_sb3_checkpoint_acts_for_every_agent(env, tmp_path):
    gym = pytest.importorskip("gymnasium")
    sb3 = pytest.importorskip("stable_baselines3")

    class Shaped(gym.Env):   # only to give PPO the per-agent spaces
        observation_space = env.observation_space("drone_0")
        action_space = env.action_space("drone_0")

        def reset(self, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, True, False, {}

    model = sb3.PPO("MlpPolicy", Shaped(), n_steps=8, batch_size=8, seed=0, device="cpu")
    path = tmp_path / "agent.zip"
    model.save(path)
    pol = make_policy(f"sb3:{path}", env)
    obs, _ = env.reset(seed=0)
    pol.reset(0)
    act = pol.act(obs)
    expected, _ = model.predict(obs["drone_1"].astype(np.float32), deterministic=True)
    np.testing.assert_allclose(act["drone_1"], np.clip(expected, -1, 1), atol=1e-6)   # parameter sharing
    assert act["drone_0"].shape == (6,)


def test_entries_file_and_table(tmp_path):
    f = tmp_path / "entries.toml"
    f.write_text('[[entry]]\nname = "mine"\npolicy = "baselines.evaluation.policies:RandomPolicy"\n'
                 'description = "a test"\n')
    (e,) = leaderboard.load_entries(f)
    assert (e.name, e.policy, e.privileged) == ("mine", "baselines.evaluation.policies:RandomPolicy", False)
    f.write_text('[[entry]]\nname = "mine"\n')
    with pytest.raises(ValueError, match="policy"):
        leaderboard.load_entries(f)
    names = [x.name for x in leaderboard.builtin_entries()]
    assert names[:3] == ["random", "hover", "tracker"]
    task = leaderboard.task_id("two_bar", "paper")
    row = {"success_rate": 0.5, "tracking_rmse": {"mean": 0.1, "std": 0.01}, "crash_rate": 0.0, "wall_time_s": 3.0,
           "return": {"mean": 10.0, "std": 1.0, "iqm": 9.5, "iqm_ci95": [9.0, 10.0]}, "episodes": 10,
           "estimators": {"mass_paper": {"mass": {"E_ae": 0.02, "E_ae_std": 0.0, "E_me": 0.05}}}}
    board = {"task_set": {"version": "v1", "tasks": [task], "episodes": 10, "seeds": "0..9", "action_mode": "thrust",
                          "frames": "local"},
             "entries": {"hover": {"privileged": True, "tasks": {task: row}, "versions": {"numpy": "2"}}}}
    md = leaderboard.format_leaderboard(json.loads(json.dumps(board)))
    assert "hover (privileged)" in md and "| mass_paper | mass | 0.0200 |" in md


def test_entry_scenario_subset(tmp_path):
    f = tmp_path / "entries.toml"
    f.write_text('[[entry]]\nname = "bar_only"\npolicy = "random"\nscenarios = ["two_bar"]\n')
    (e,) = leaderboard.load_entries(f)
    assert e.scenarios == ("two_bar",)
    assert e.tasks == (("two_bar", "none"), ("two_bar", "paper"))
    assert leaderboard.Entry("all", "random").tasks == leaderboard.TASKS
    for bad in ('"two_bar"', '["five_star"]', "[]"):
        f.write_text(f'[[entry]]\nname = "x"\npolicy = "random"\nscenarios = {bad}\n')
        with pytest.raises(ValueError, match="scenarios"):
            leaderboard.load_entries(f)
    # the table names the subset
    task = leaderboard.task_id("two_bar", "none")
    row = {"success_rate": 1.0, "tracking_rmse": {"mean": 0.1, "std": 0.01}, "crash_rate": 0.0, "wall_time_s": 3.0,
           "return": {"mean": 10.0, "std": 1.0, "iqm": 9.5, "iqm_ci95": [9.0, 10.0]}, "episodes": 10, "estimators": {}}
    board = {"task_set": {"version": "v1", "tasks": [task], "episodes": 10, "seeds": "0..9", "action_mode": "thrust",
                          "frames": "local"},
             "entries": {"bar_only": {**e.as_dict(), "tasks": {task: row}}}}
    assert "| bar_only (two_bar only) |" in leaderboard.format_leaderboard(board)
