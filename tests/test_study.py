"""The learning study's pieces (agents/study.py): its statistics, its batched evaluation against the
ground truth (checked against the evaluation's own episode records), and a tiny run + report."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents import study  # noqa: E402

SHORT = str(Path(__file__).parent / "data" / "short_hover.toml")  # the two_bar payload, 2 s episodes


def test_probability_of_improvement():
    assert study.probability_of_improvement([3, 4], [1, 2]) == 1.0
    assert study.probability_of_improvement([1, 2], [3, 4]) == 0.0
    assert study.probability_of_improvement([1, 3], [2, 2]) == 0.5  # one win, one loss per pair
    assert study.probability_of_improvement([2], [2]) == 0.5  # a tie counts half
    lo, hi = study.bootstrap_poi([1.0, 2.0, 3.0, 4.0], [1.5, 2.5, 3.5, 0.5])
    p = study.probability_of_improvement([1.0, 2.0, 3.0, 4.0], [1.5, 2.5, 3.5, 0.5])
    assert 0.0 <= lo <= p <= hi <= 1.0 and hi > lo


def test_sample_efficiency_of_a_training_curve():
    """The training return at each budget fraction is the curve's last row at or before it, the
    area its mean; no row yet reads None; a distilled run (no curve) has none."""
    curve = [(100, 1.0), (200, 2.0), (300, 4.0), (400, 8.0)]
    eff = study.sample_efficiency(curve, 1000)
    assert eff["at"] == {"0.1": 1.0, "0.25": 2.0, "0.5": 8.0, "1": 8.0}  # 250 -> the row at 200; 100 exactly -> 100
    assert eff["auc"] == pytest.approx(15.0 / 4)
    assert study.sample_efficiency([(300, 4.0)], 1000)["at"]["0.1"] is None
    assert study.sample_efficiency([], 1000) is None
    runs = {"a": [{"team_steps": 1000}] * 2, "b": [{"team_steps": 1000}] * 2}
    lines, out = study._efficiency_table({"a": [curve, curve], "b": [[(100, 0.0), (400, 0.0)]] * 2}, runs)
    assert out["probability_of_improvement"]["a>b:auc"][0] == 1.0
    assert any(line.startswith("| a | 1.0 [1.0, 1.0] | 2.0 [2.0, 2.0] | 8.0 [8.0, 8.0] |") for line in lines)


@pytest.mark.parametrize("base", study.BASES)
def test_zero_residual_equals_the_evaluations_baseline_records(base):
    """The zero residual on the batched research loop is the base baseline (`paper`, `nominal`): its
    per-seed return, final error and tracking RMSE (from the simulator's ground truth) equal the
    evaluation's records of the baseline flown by `run_episode` on the single env with the same seeds."""
    from baselines.evaluation.runner import EvalConfig, fly_chunk

    recs = study.evaluate_batched(None, None, study.spec_of("plain", SHORT, base=base), [3, 4], zero_residual=True)
    ref = fly_chunk(EvalConfig(scenario=SHORT, policy=base, episodes=2, seed=3), 1, [0, 1])
    assert [r["seed"] for r in recs] == [3, 4] and all(r["steps"] == 240 for r in recs)
    for r, e in zip(recs, ref):
        assert r["crash"] is None and r["success"] == e.success
        assert r["final_error"] == pytest.approx(e.final_error, rel=1e-9, abs=1e-12)
        assert r["tracking_rmse"] == pytest.approx(e.tracking_rmse, rel=1e-9, abs=1e-12)
        assert r["return"] == pytest.approx(e.return_, rel=1e-7)  # the VecEnv's rewards are float32 (SB3)


def test_zero_residual_over_the_family_scores_the_family_chain():
    """The randomised family on the batched research loop (one baseline per team size, the teams of
    different sizes): the zero residual's per-seed return (the mean over the team's present agents),
    final error and tracking RMSE equal those of the ParallelEnv family chain flown with the same seed."""
    from coop_aerial_env.sim.mission import Mission
    from coop_aerial_env.wrappers.factory import EnvSpec

    spec = EnvSpec(scenario="random", observation="estimates", residual=True, random_config={"duration": 1.0, "pe_duration": 0.5})
    seeds = [5, 6, 7]
    recs = study.evaluate_batched(None, None, spec, seeds, zero_residual=True)
    sizes = set()
    for seed, r in zip(seeds, recs):
        env = spec.make()
        try:
            obs, _ = env.reset(seed=seed)
            sizes.add(len(env.agents))
            mission = Mission(env.unwrapped.core.scenario)
            ret, sq, steps, done = 0.0, 0.0, 0, False
            while not done:
                obs, rew, term, trunc, infos = env.step({a: np.zeros(6, np.float32) for a in env.agents})
                ret += float(np.mean(list(rew.values())))
                info = next(iter(infos.values()))
                pos = np.asarray(info["ground_truth"].payload_position, float)
                sq += float(np.sum((pos - np.asarray(mission.at(info["time"]).position, float)) ** 2))
                steps += 1
                done = any(term.values()) or any(trunc.values())
        finally:
            env.close()
        assert r["seed"] == seed and r["steps"] == steps == 120
        assert r["return"] == pytest.approx(ret, rel=1e-6)  # the VecEnv's rewards are float32 (SB3)
        assert r["final_error"] == pytest.approx(float(np.linalg.norm(pos - mission.goal)), rel=1e-9)
        assert r["tracking_rmse"] == pytest.approx(np.sqrt(sq / steps), rel=1e-9)
    assert len(sizes) > 1, sizes  # teams of several sizes in one batch


def test_a_tiny_run_and_its_report(tmp_path):
    """One run of a few hundred team steps: checkpoints evaluated, study.json written; the report
    aggregates it into the table, the curves PNG and the marl-eval JSON."""
    out = study.run("estimates", 0, 768, tmp_path / "runs", scenario=SHORT, n_teams=2, n_steps=64,
                    batch_size=128, n_curve=2, eval_episodes=2)
    r = json.loads((out / "study.json").read_text())
    assert r["condition"] == "estimates" and r["eval_seeds"] == [study.EVAL_SEED, study.EVAL_SEED + 1]
    assert [p["team_steps"] for p in r["curve"]] == [384, 768]  # a checkpoint every 3 rollouts of 2 x 2 x 64 slot steps
    assert all(len(p["episodes"]) == 2 and all(np.isfinite(e["final_error"]) for e in p["episodes"])
               for p in r["curve"])
    faulted = study.evaluate_fault(tmp_path / "runs", SHORT, eval_episodes=2)
    assert [p.name for p in faulted] == ["study_fault.json"] and study.evaluate_fault(tmp_path / "runs", SHORT) == []
    md = study.report(tmp_path / "runs", tmp_path / "docs", scenario=SHORT)
    assert "Through the fault" in md and "Sample efficiency" in md
    assert "| estimates | 1 (0) | 768 |" in md
    assert (tmp_path / "docs" / "curves_short_hover.png").stat().st_size > 1000
    marl = json.loads((tmp_path / "docs" / "marl_eval_short_hover.json").read_text())
    run0 = marl["coop_aerial"]["short_hover"]["estimates"]["run_0"]
    assert [run0[f"step_{j}"]["step_count"] for j in (0, 1)] == [384, 768] and len(run0["step_1"]["return"]) == 2
    assert run0["absolute_metrics"]["success"] == run0["step_1"]["success"]
    summary = json.loads((tmp_path / "docs" / "summary_short_hover.json").read_text())
    curve = summary["training_curves"]["estimates"][0]  # 240-step episodes end within the run
    assert curve and all(0 < t <= 768 and np.isfinite(r) for t, r in curve)
    with pytest.raises(ValueError, match="no runs"):
        study.report(tmp_path / "nothing", tmp_path / "docs2", scenario=SHORT)


def test_a_run_over_nominal_trained_through_drawn_mass_steps(tmp_path):
    """`run(base="nominal", train_faults=True)`: its arm's folder, the checkpoint's training env (the
    residual over `nominal`, `TRAIN_FAULT` among its faults), its study.json; the references over
    `nominal` (nominal and through `FAULT`) written beside `paper`'s, and the report's rows for both."""
    root = tmp_path / "runs"
    out = study.run("estimates", 0, 256, root, scenario=SHORT, n_teams=2, n_steps=64, batch_size=128, n_curve=1,
                    eval_episodes=1, base="nominal", train_faults=True)
    assert out.parent.name == "estimates_over_nominal_mass_faults" == study.arm_name("estimates", base="nominal",
                                                                                     train_faults=True)
    meta = json.loads((out / "coop_aerial.json").read_text())
    assert meta["env"]["residual_base"] == "nominal" and meta["env"]["faults"] == [study.TRAIN_FAULT]
    r = json.loads((out / "study.json").read_text())
    assert (r["residual_base"], r["train_faults"]) == ("nominal", [study.TRAIN_FAULT])
    for b in study.BASES:
        assert study.baseline_reference(SHORT, 1, root, b).name == study.baseline_file(b)
    study.evaluate_fault(root, SHORT, eval_episodes=1)
    folder = root / "short_hover"
    assert {f.name for f in folder.glob("baseline*.json")} == {"baseline.json", "baseline_fault.json",
                                                                "baseline_nominal.json", "baseline_nominal_fault.json"}
    nominal = json.loads((folder / "baseline_nominal.json").read_text())["episodes"]
    paper = json.loads((folder / "baseline.json").read_text())["episodes"]
    assert nominal[0]["return"] != paper[0]["return"]  # two different bases flown
    md = study.report(root, tmp_path / "docs", scenario=SHORT)
    assert "| estimates_over_nominal_mass_faults | 1 (0) | 256 |" in md
    assert md.count("zero residual (the `nominal` baseline)") == 2 and md.count("zero residual (the `paper` baseline)") == 2
    with pytest.raises(ValueError, match="residual base must be one of"):
        study.arm_name("plain", base="tracker")


def test_a_run_trained_from_randomised_starts_and_every_run_flown_from_them(tmp_path):
    """`run(train_starts=True)`: its arm's folder, the checkpoint's training env (the leaderboard v3's
    start perturbation, `STARTS`), its study.json, evaluated from the scenario's start; then
    `evaluate_stress("starts")` flies it and the zero residual from the randomised starts (episodes
    that differ from the nominal ones and from each other) and the report tables them."""
    from baselines.evaluation.leaderboard import START_PERTURBATION

    root = tmp_path / "runs"
    out = study.run("plain", 0, 256, root, scenario=SHORT, n_teams=2, n_steps=64, batch_size=128, n_curve=1,
                    eval_episodes=2, train_starts=True)
    assert out.parent.name == "plain_random_starts" == study.arm_name("plain", train_starts=True)
    meta = json.loads((out / "coop_aerial.json").read_text())
    assert tuple(meta["env"]["start_perturbation"]) == study.STARTS == START_PERTURBATION != (0.0, 0.0)
    r = json.loads((out / "study.json").read_text())
    assert r["train_starts"] == list(study.STARTS) and study._spec_of_run(r).start_perturbation == (0.0, 0.0)
    study.baseline_reference(SHORT, 2, root)
    assert study.main(["starts", "--runs", str(root), "--scenario", SHORT, "--eval-episodes", "2"]) == 0  # the command
    assert (out / "study_starts.json").is_file()
    assert study.evaluate_stress(root, "starts", SHORT, eval_episodes=2) == []  # done: skipped
    folder = root / "short_hover"
    nominal = json.loads((folder / "baseline.json").read_text())["episodes"]
    moved = json.loads((folder / study.baseline_file("paper", "starts")).read_text())["episodes"]
    assert (folder / "baseline_starts.json").is_file()
    for a, b in zip(nominal, moved):  # the same seeds (noise), the team moved from the start: another episode
        assert b["tracking_rmse"] != pytest.approx(a["tracking_rmse"], rel=1e-3)
        assert b["final_error"] != pytest.approx(a["final_error"], rel=1e-3)
    md = study.report(root, tmp_path / "docs", scenario=SHORT)
    assert md.count("| plain_random_starts | 1 (0) | 256 |") == 2 and "From randomised starts" in md
    summary = json.loads((tmp_path / "docs" / "summary_short_hover.json").read_text())
    assert summary["starts"]["start_perturbation"] == list(study.STARTS) and summary["fault"] is None
    assert summary["train_starts"] == {"plain_random_starts": list(study.STARTS)}
    with pytest.raises(ValueError, match="stress must be one of .*'wind'"):
        study.evaluate_stress(root, "wind", SHORT)
    with pytest.raises(ValueError, match="teacher_student distils .*train_starts=True"):
        study.grid(["teacher_student"], [0], 256, root, train_starts=True)


@pytest.mark.slow
def test_a_grid_distils_a_tiny_teacher_once_it_is_done(tmp_path):
    """`study grid` of privileged + teacher_student: DAgger of the (tiny) privileged run into an
    estimates student, started after its teacher finished; the student's observation is the estimates
    condition's, its labels the teacher's actions (fitted to a small MSE), it is written as a study
    run that the report tables as `teacher_student` and flown through the fault."""
    small = ["--n-teams", "2", "--n-steps", "64", "--batch-size", "128", "--n-curve", "1", "--eval-episodes", "1"]
    tiny = ["--n-teams", "2", "--iterations", "2", "--steps-per-iteration", "60", "--epochs", "20",
            "--eval-episodes", "1"]
    # the student listed first: the grid still starts it only after its teacher has finished
    done = study.grid(["teacher_student", "privileged"], [0], 256, tmp_path / "runs", lanes=2, scenario=SHORT,
                      run_args=small, distill_args=tiny, fault_episodes=1)
    assert done == [("privileged", 0, 0), ("teacher_student", 0, 0)]
    out = tmp_path / "runs" / "short_hover" / "teacher_student" / "seed_0"
    r = json.loads((out / "study.json").read_text())
    assert r["condition"] == "teacher_student" and [d["samples"] for d in r["distill"]] == [240, 480]
    assert r["teacher"] == str(tmp_path / "runs" / "short_hover" / "privileged" / "seed_0")
    assert len(json.loads((out / "study_fault.json").read_text())["episodes"]) == 1  # flown through FAULT
    assert r["distill"][0]["mse"] < 0.05 and len(r["curve"][-1]["episodes"]) == 1
    from baselines.evaluation.policies import load_sb3_model

    est = study.spec_of("estimates", SHORT)
    from agents.sb3_vector import BatchedSharedPolicyVecEnv

    shapes = BatchedSharedPolicyVecEnv.from_spec(est, n_teams=1)
    assert load_sb3_model(str(out / "model.zip")).observation_space == shapes.observation_space
    shapes.close()
    from baselines.evaluation.policies import make_policy

    env = study.spec_of("estimates", SHORT).make_base()  # the student as a checkpoint the evaluation flies
    try:
        obs, _ = env.reset(seed=0)
        pol = make_policy(f"sb3:{out / 'model.zip'}", env)
        pol.reset(0)
        act = pol.act(obs)
        assert set(act) == set(env.agents) and all(np.all(np.abs(a) <= 1) for a in act.values())
    finally:
        env.close()
    md = study.report(tmp_path / "runs", tmp_path / "docs", scenario=SHORT)
    assert "| teacher_student | 1 (0) |" in md and "| privileged | 1 (0) |" in md


def test_a_grid_runs_what_is_missing_in_lanes_and_resumes(tmp_path):
    """`study grid` of an arm (MAPPO from scratch): the missing (seed, condition) runs in two worker
    processes, each PPO with the centralised critic on the env's own actions in its arm's folder,
    evaluated with the team state in its slots, then the fault; a second call starts nothing (every
    run has its study.json); a failing run is named with its log; the report tables the arm."""
    from baselines.evaluation.policies import load_sb3_model

    small = ["--n-teams", "2", "--n-steps", "64", "--batch-size", "128", "--n-curve", "1", "--eval-episodes", "1"]
    kw = dict(lanes=2, scenario=SHORT, run_args=small, fault_episodes=1, learner="mappo", residual=False)
    done = study.grid(["estimates"], [0], 128, tmp_path / "runs", **kw)
    assert done == [("estimates", 0, 0)]
    for c in ("estimates",):
        folder = tmp_path / "runs" / "short_hover" / f"{c}_mappo_scratch" / "seed_0"
        assert folder.parent.name == study.arm_name(c, "mappo", False)
        r = json.loads((folder / "study.json").read_text())
        assert (r["arm"], r["learner"], r["residual"]) == (f"{c}_mappo_scratch", "mappo", False)
        meta = json.loads((folder / "coop_aerial.json").read_text())
        assert meta["central_critic"] is True and meta["env"]["residual"] is False
        assert type(load_sb3_model(str(folder / "model.zip")).policy).__name__ == "CentralCriticPolicy"
        assert np.isfinite(r["curve"][-1]["episodes"][0]["return"]) and (folder / "study_fault.json").is_file()
        assert (folder / "study_starts.json").is_file()  # and from the randomised starts
        assert (folder.parent / "seed_0.log").stat().st_size > 0
    assert study.grid(["estimates"], [0], 128, tmp_path / "runs", **kw) == []
    # two lanes at once, both failing at once (their arguments refused): each named with its log
    with pytest.raises(RuntimeError) as failed:
        study.grid(["plain", "estimates"], [1], 128, tmp_path / "runs", lanes=2, scenario=SHORT, learner="mappo",
                   residual=False, run_args=["--n-teams", "none"], fault=False)
    for c in ("plain", "estimates"):
        assert re.search(rf"{c}_mappo_scratch seed 1 \(exit 2, log [^;]*{c}_mappo_scratch/seed_1.log", str(failed.value))
    md = study.report(tmp_path / "runs", tmp_path / "docs", scenario=SHORT)
    assert "| estimates_mappo_scratch | 1 (0) | 128 |" in md
    # the report's order: by condition, the residual arms before the from-scratch ones, IPPO first
    arms = ["privileged", "plain_mappo_scratch", "estimates_mappo", "plain_scratch", "plain", "plain_mappo"]
    assert sorted(arms, key=study._arm_order) == ["plain", "plain_mappo", "plain_scratch", "plain_mappo_scratch",
                                                  "estimates_mappo", "privileged"]
    with pytest.raises(ValueError, match="learner must be one of"):
        study.arm_name("plain", "qmix")
    assert study.parse_seeds("0-2,7") == [0, 1, 2, 7]
    for bad in ("", "a-b", "1,1", "-1"):
        with pytest.raises(ValueError, match="seeds"):
            study.parse_seeds(bad)
    with pytest.raises(ValueError, match="conditions"):
        study.grid(["scripted"], [0], 256, tmp_path / "runs")
    with pytest.raises(ValueError, match="teacher_student distils an IPPO residual over paper"):
        study.grid(["privileged", "teacher_student"], [0], 256, tmp_path / "runs", learner="mappo")
    with pytest.raises(ValueError, match="needs the privileged runs .*privileged/seed_3"):
        study.grid(["teacher_student"], [3], 256, tmp_path / "runs", scenario=SHORT)
