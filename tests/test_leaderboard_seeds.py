"""Learned leaderboard entries of several training seeds (`training_seeds`, a policy with `{seed}`):
each seed's checkpoint flies the task as its own run, the row pools them with an interval over the
runs, and the marl-eval export gives each seed its own run."""

import json
from pathlib import Path

import numpy as np
import pytest

from baselines.evaluation import leaderboard

SHORT = str(Path(__file__).parent / "data" / "short_hover.toml")  # the two_bar payload, 2 s episodes


def test_entry_training_seeds_are_checked(tmp_path):
    e = leaderboard.Entry("x", "sb3:ck/seed_{seed}/model.zip", training_seeds=[3, 1])
    assert e.policies() == [(3, "sb3:ck/seed_3/model.zip"), (1, "sb3:ck/seed_1/model.zip")]
    assert leaderboard.Entry("y", "paper").policies() == [(None, "paper")]
    for seeds, match in (([], "non-empty"), ([1, 1], "distinct"), ([-1], ">= 0"), (["0"], "integers")):
        with pytest.raises(ValueError, match="training_seeds"):
            leaderboard.Entry("x", "sb3:ck/seed_{seed}/model.zip", training_seeds=seeds)
    with pytest.raises(ValueError, match="'\\{seed\\}'"):
        leaderboard.Entry("x", "sb3:ck/model.zip", training_seeds=[0])
    with pytest.raises(ValueError, match="no training_seeds"):
        leaderboard.Entry("x", "sb3:ck/seed_{seed}/model.zip")
    f = tmp_path / "entries.toml"
    f.write_text('[[entry]]\nname = "s"\npolicy = "sb3:ck/seed_{seed}/model.zip"\ntraining_seeds = [0, 2]\n')
    (loaded,) = leaderboard.load_entries(f)
    assert loaded.training_seeds == (0, 2)


def _fake_checkpoint(root: Path, seed: int, trained_seed: int, steps: int) -> None:
    d = root / f"seed_{seed}"
    d.mkdir(parents=True)
    (d / "coop_aerial.json").write_text(json.dumps({"format": "coop_aerial_sb3/1", "seed": trained_seed,
                                                    "timesteps": steps}))


def test_entry_metadata_of_several_seeds(tmp_path):
    for s in (0, 1):
        _fake_checkpoint(tmp_path / "ck", s, s, 1000)
    policy = f"sb3:{tmp_path}/ck/seed_{{seed}}/model.zip"
    m = leaderboard.entry_metadata(policy, (0, 1))
    assert m["training_seeds"] == [0, 1] and m["training_timesteps"] == 1000
    assert m["checkpoint"].endswith("ck/seed_{seed}")
    _fake_checkpoint(tmp_path / "ck", 2, 7, 1000)
    with pytest.raises(ValueError, match="training seed 2 was trained with seed 7"):
        leaderboard.entry_metadata(policy, (0, 2))
    with pytest.raises(ValueError, match=r"training seed\(s\) \[5\]"):
        leaderboard.entry_metadata(policy, (0, 5))


def _row(returns, success):
    r = np.asarray(returns, float)
    return {"success_rate": float(np.mean(success)), "tracking_rmse": {"mean": 0.1, "std": 0.0},
            "return": {"mean": float(r.mean()), "std": float(r.std())}, "crash_rate": 0.0,
            "estimators": {"mass_paper": {"mass": {"E_ae": float(r.mean()) / 1e4, "E_ae_std": 0.0, "E_me": 1.0}}},
            "wall_time_s": 2.0, "episodes": len(r),
            "per_episode": {"seed": list(range(len(r))), "return": r.tolist(), "success": list(success),
                            "tracking_rmse": [0.1] * len(r)}}


def test_pooled_row_keeps_the_spread_between_training_runs():
    rows = {0: _row([10.0, 10.5, 11.0, 10.2], [True] * 4), 1: _row([20.0, 19.5, 21.0, 20.2], [True, False, True, True]),
            2: _row([15.0, 15.5, 14.0, 15.2], [True] * 4)}
    row = leaderboard._pooled_row(rows)
    assert row["episodes"] == 12 and row["success_rate"] == pytest.approx(11 / 12)
    pooled = [v for r in rows.values() for v in r["per_episode"]["return"]]
    assert row["return"]["iqm"] == pytest.approx(leaderboard.metrics.iqm(pooled))
    lo, hi = row["return"]["iqm_ci95"]
    # resampling the runs: the interval reaches towards the lowest and highest run, wider than
    # an interval over the pooled episodes as if they were independent
    naive = leaderboard.metrics.bootstrap_ci(pooled)
    assert lo < 12.5 and hi > 17.5 and (hi - lo) > 1.3 * (naive[1] - naive[0])
    assert row["per_episode"]["training_seed"] == [0] * 4 + [1] * 4 + [2] * 4
    assert list(row["runs"]) == ["0", "1", "2"] and row["runs"]["1"]["success_rate"] == 0.75
    assert row["estimators"]["mass_paper"]["mass"]["E_ae"] == pytest.approx(np.mean([10.425, 20.175, 14.925]) / 1e4)


def test_marl_eval_export_gives_each_training_seed_its_run():
    rows = {0: _row([1.0, 2.0], [True, True]), 4: _row([3.0, 5.0], [True, False])}
    task = leaderboard.task_id("two_bar", "none")
    board = {"task_set": {"tasks": [task]},
             "entries": {"multi": {"training_seeds": [0, 4], "training_timesteps": 100,
                                   "tasks": {task: leaderboard._pooled_row(rows)}},
                         "scripted": {"tasks": {task: _row([2.0, 2.5], [True, True])}}}}
    data, notes = leaderboard.marl_eval_export(board)
    runs = data["coop_aerial_two_bar_2runs"][leaderboard.marl_eval_task(task)]["multi"]
    assert list(runs) == ["run_0", "run_1"]
    assert runs["run_1"]["absolute_metrics"]["return"] == [3.0, 5.0]
    assert runs["run_1"]["absolute_metrics"]["success_rate"] == [0.5] and runs["run_1"]["step_0"]["step_count"] == 100
    assert list(data["coop_aerial_two_bar"][leaderboard.marl_eval_task(task)]["scripted"]) == ["run_0"]
    assert any("different numbers of runs" in n for n in notes)


def test_a_multi_seed_entry_flies_each_seeds_checkpoint(tmp_path, monkeypatch):
    """Two tiny checkpoints (training seeds 0 and 1) entered as one entry on a one-task set: each
    flies the task's episodes (batched) into its own folder; the row pools them."""
    pytest.importorskip("stable_baselines3")
    from agents.train import train_main

    for s in (0, 1):
        assert train_main(["--algo", "ppo", "--scenario", SHORT, "--wrapper", "plain", "--residual", "--noise", "none",
                           "--timesteps", "256", "--seed", str(s), "--out", str(tmp_path / "ck" / f"seed_{s}"),
                           "--n-envs", "2", "--batched", "yes", "--n-steps", "64", "--batch-size", "128",
                           "--eval-freq", "0", "--checkpoint-freq", "100000", "--log-std-init", "0.0",
                           "--no-progress"]) == 0
    entry = leaderboard.Entry("multi", f"sb3:{tmp_path}/ck/seed_{{seed}}/model.zip", training_seeds=[0, 1])
    monkeypatch.setattr(leaderboard, "TASKS", ((SHORT, "none"),))
    monkeypatch.setattr(leaderboard, "SCENARIOS", (SHORT,))
    entry.scenarios = (SHORT,)
    monkeypatch.setattr(leaderboard, "all_entries", lambda: {"multi": entry})
    monkeypatch.setattr(leaderboard, "EPISODES", 3)   # a task of 3 episodes, for the test's time
    board = leaderboard.run_leaderboard(["multi"], episodes=3, workers=1, out_dir=tmp_path / "out",
                                        runs_dir=tmp_path / "runs", progress=False, batch=3)
    row = board["entries"]["multi"]
    assert row["training_seeds"] == [0, 1] and row["checkpoint"].endswith("ck/seed_{seed}")
    (task_row,) = row["tasks"].values()
    assert task_row["episodes"] == 6 and list(task_row["runs"]) == ["0", "1"]
    from baselines.evaluation.results import versions

    assert row["flown_with"] == task_row["flown_with"] == {versions()["git"]: 6}  # both runs' episodes, this code
    for s in (0, 1):
        recs = [json.loads(f.read_text()) for f in sorted((tmp_path / "runs" / "multi").glob(f"*/seed_{s}/episodes/*.json"))]
        assert len(recs) == 3
        assert task_row["runs"][str(s)]["per_episode"]["return"] == [r["return"] for r in recs]
    # the two training runs fly differently (their networks differ), so the runs are not copies
    assert task_row["runs"]["0"]["per_episode"]["return"] != task_row["runs"]["1"]["per_episode"]["return"]
    assert "(2 training seeds)" in (tmp_path / "out" / "LEADERBOARD.md").read_text()


def test_the_page_shows_each_study_entrys_own_study_curves():
    """An entry's `study` names the folder whose curves the page shows for it: two entries from two
    studies get two figures (each once, however many entries share it); none without a `study`."""
    from baselines.evaluation.leaderboard_html import _figures

    task = leaderboard.task_id("two_bar", "none")
    row = leaderboard._pooled_row({0: _row([1.0, 2.0], [True, True]), 1: _row([3.0, 4.0], [True, True])})
    multi = {"training_seeds": [0, 1], "scenarios": ["two_bar"], "checkpoint": "nowhere/seed_{seed}", "tasks": {task: row}}
    board = {"task_set": {"tasks": [task]},
             "entries": {"a": {**multi, "study": "docs/learning_study"}, "b": {**multi, "study": "docs/learning_study"},
                         "c": {**multi, "study": "docs/learning_study/budget_3e6"}, "d": dict(multi)}}
    figs = [(src, name, cap) for _, fs in _figures(board, leaderboard.REPO_ROOT) for src, name, cap in fs]
    studies = {name: (src, cap) for src, name, cap in figs if "learning_study" in name}
    assert set(studies) == {"learning_study_two_bar.png", "learning_study_budget_3e6_two_bar.png"}
    assert studies["learning_study_budget_3e6_two_bar.png"][0] == \
        leaderboard.REPO_ROOT / "docs/learning_study/budget_3e6/curves_two_bar.png"
    assert "that a, b come from" in studies["learning_study_two_bar.png"][1]
    assert "that c comes from" in studies["learning_study_budget_3e6_two_bar.png"][1]
    with pytest.raises(ValueError, match="study must be a folder of the repository.*'docs/nowhere'"):
        leaderboard.Entry("x", "sb3:a/seed_{seed}/model.zip", training_seeds=[0], study="docs/nowhere")
