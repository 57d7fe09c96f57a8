"""Policy specs of the evaluation (baselines/evaluation/policies.py) and the leaderboard's files."""

import json
from pathlib import Path

import numpy as np
import pytest

import coop_aerial_env
from baselines.evaluation import leaderboard
from baselines.evaluation.policies import RandomPolicy, check_policy_spec, make_policy

REPO = Path(__file__).resolve().parents[1]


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


def test_leaderboard_task_set_v3_never_merges_a_v1_or_v2_file(tmp_path, capsys, monkeypatch):
    """Task set v3 is v2's tasks with randomised starts, v2 v1's tasks flown with grasp "tree"; the
    committed v1 file (grasp "constraint", no key) and a v2 record (no start_perturbation) are refused
    for a run of some entries (before anything is flown) and replaced by a run of all of them."""
    assert leaderboard.TASK_SET_VERSION == "v3" and leaderboard.GRASP == "tree"
    assert leaderboard.START_PERTURBATION == (0.1, 0.2)
    wanted = leaderboard.task_set()
    assert wanted["grasp"] == "tree" and wanted["version"] == "v3" and wanted["start_perturbation"] == [0.1, 0.2]
    assert leaderboard.RUNS_DIR.name == "v3"                     # v2's evaluation folders are not reused
    # release 0.1's committed v1 file
    v1 = json.loads((REPO / "tests" / "data" / "leaderboard_v1.json").read_text())
    assert v1["task_set"]["version"] == "v1" and "grasp" not in v1["task_set"]
    assert "grasp model `constraint`" in leaderboard.format_leaderboard(v1)
    board = tmp_path / "leaderboard.json"
    board.write_text(json.dumps(v1))
    def refuse(*a, **k):
        raise AssertionError("an env was built before the task set was checked")

    monkeypatch.setattr(coop_aerial_env, "parallel_env", refuse)
    with pytest.raises(ValueError, match=r"task set v1 \(grasp constraint.*not task set v3 \(grasp tree") as exc:
        leaderboard.run_leaderboard(["random"], out_dir=tmp_path, runs_dir=tmp_path / "runs", progress=False)
    assert "grasp: None there, 'tree' now" in str(exc.value) and "version: 'v1' there, 'v3' now" in str(exc.value)
    assert json.loads(board.read_text()) == v1 and not (tmp_path / "runs").exists()
    assert not (tmp_path / "LEADERBOARD.md").exists()
    # v2's record: the same tasks, grasp tree, no randomised starts
    v2 = {"task_set": {k: v for k, v in wanted.items() if k != "start_perturbation"} | {"version": "v2"},
          "entries": {"paper": {"tasks": {}}}}
    board.write_text(json.dumps(v2))
    with pytest.raises(ValueError, match=r"task set v2 \(grasp tree.*not task set v3") as exc:
        leaderboard.run_leaderboard(["random"], out_dir=tmp_path, runs_dir=tmp_path / "runs", progress=False)
    assert "start_perturbation: None there, [0.1, 0.2] now" in str(exc.value)
    board.write_text(json.dumps(v1))
    # the command line says it in one line, exit status 2
    from baselines.evaluation.cli import leaderboard_main

    assert leaderboard_main(["--entries", "random", "--out-dir", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "task set v1" in err[0] and "--out-dir" in err[0]
    # a run of every entry replaces it (said on stderr); a file of the same task set keeps its rows
    assert leaderboard._existing_entries(board, wanted, all_names=True) == {}
    assert "is replaced by task set v3" in capsys.readouterr().err
    same = {"task_set": wanted, "entries": {"random": {"tasks": {}}}}
    board.write_text(json.dumps(same))
    assert leaderboard._existing_entries(board, wanted, all_names=False) == same["entries"]
    md = leaderboard.format_leaderboard({"task_set": wanted, "entries": {}})
    assert "grasp model `tree`" in md and "randomised starts" in md and "up to 0.1 m on each axis and 0.2 rad" in md
    assert "the scenario's own start every episode" in leaderboard.format_leaderboard(v1)


def test_leaderboard_noise_free_seeds_differ(tmp_path, monkeypatch):
    """v3's point: with the randomised starts the seeds of a noise-free task fly different episodes
    (an interval of non-zero width); the same task without them flies one episode ten times over."""
    short = str(REPO / "tests" / "data" / "short_hover.toml")  # the two_bar payload, 2 s episodes
    monkeypatch.setattr(leaderboard, "TASKS", ((short, "none"),))
    monkeypatch.setattr(leaderboard, "SCENARIOS", (short,))
    monkeypatch.setattr(leaderboard, "EPISODES", 3)
    hover = leaderboard.Entry("hover", "hover", privileged=True)   # flies the patched task set's scenario
    monkeypatch.setattr(leaderboard, "all_entries", lambda: {"hover": hover})
    widths = {}
    for starts in ((0.0, 0.0), leaderboard.START_PERTURBATION):
        monkeypatch.setattr(leaderboard, "START_PERTURBATION", starts)
        board = leaderboard.run_leaderboard(["hover"], episodes=3, workers=1, out_dir=tmp_path / str(starts),
                                            runs_dir=tmp_path / str(starts) / "runs", progress=False, batch=3)
        (row,) = board["entries"]["hover"]["tasks"].values()
        returns = row["per_episode"]["return"]
        lo, hi = row["return"]["iqm_ci95"]
        widths[starts] = (hi - lo, max(returns) - min(returns))
    assert widths[(0.0, 0.0)] == (0.0, 0.0)
    assert min(widths[leaderboard.START_PERTURBATION]) > 0.1
