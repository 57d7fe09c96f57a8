"""The evaluate command end to end: results.json per scenario, resume, clean failures.

Shortened scenarios (tests/data/eval_*.toml: 2 s PE, 2.5 s transport, window t >= 2.5 s) flown by the privileged
`tracker` reference (the scripted baseline is tested by its own suite); every registered
estimator runs side by side, and their errors are checked against the simulator's ground truth.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from baselines.evaluation.cli import evaluate_main
from baselines.evaluation.results import validate_results
from baselines.evaluation.runner import EvalConfig, load_episodes, load_series, resolve_estimators, run_evaluation
from coop_aerial_env.estimation import registry

DATA = Path(__file__).parent / "data"


@pytest.mark.slow
@pytest.mark.parametrize("scenario,workers", [("eval_two_bar", 1), ("eval_three_triangle", 2)])
def test_two_episode_run_writes_valid_results(tmp_path, scenario, workers):
    out = tmp_path / scenario
    status = evaluate_main(["--scenario", str(DATA / f"{scenario}.toml"), "--policy", "tracker", "--episodes", "2",
                            "--noise", "paper", "--t-eval", "2.5", "--workers", str(workers), "--out", str(out),
                            "--no-progress"])
    assert status == 0
    res = validate_results(json.loads((out / "results.json").read_text()))
    assert res["episodes"] == 2 and res["policy"] == "tracker" and res["privileged"] is True
    assert set(res["estimators"]) == set(registry.available())
    # the true mass is 0.5 kg. Measured E_ae of eq. 29 on these two episodes: 0.019 kg (two_bar) and
    # 0.080 kg (three_triangle: 2 s after its short swing the super-twisting observer still lags);
    # eq. 29 as printed (divided by N) gives 0.248 and 0.307 kg, which the tolerance must refuse
    # (`coop-aerial evaluate --scenario tests/data/S.toml --policy tracker --episodes 2 --noise paper
    # --t-eval 2.5 --estimators mass_paper`, docs/fidelity.md)
    mass = res["estimators"]["mass_paper"]["mass"]
    tol = {"eval_two_bar": 0.06, "eval_three_triangle": 0.15}[scenario]
    assert mass["E_ae"]["n"] == 2 and 0.0 < mass["E_ae"]["mean"] < tol, mass["E_ae"]
    assert res["crash_rate"] == 0.0
    for name in ("flight", "tracking_error", "estimates_mass", "estimates_rho", "estimates_com"):
        assert (out / "figures" / f"{name}.png").stat().st_size > 1000
    assert (out / "results.md").read_text().count("| mass_paper |") == 1
    # per-episode records, and the stored series hold the truth the errors were taken against
    recs = load_episodes(out)
    assert [r["index"] for r in recs] == [0, 1] and [r["seed"] for r in recs] == [0, 1]
    s = load_series(out, 0)
    n = 2 if "two" in scenario else 3
    assert s["true/rho"].shape[1:] == (n, n, 3) and s["est/rho_paper"].shape[1:] == (n, n, 3)
    np.testing.assert_allclose(s["true/mass"], 0.5)
    assert np.allclose(np.linalg.norm(s["true/rho"][:, 0, 1], axis=1), 0.8, atol=0.01)   # grasp points 0.8 m apart


def _config(**kw):
    base = dict(scenario=str(DATA / "short_hover.toml"), policy="random", estimators=("mass_paper", "rho_paper"),
                episodes=3, noise="paper", seed=5, t_eval=1.0)
    base.update(kw)
    return EvalConfig(**base)


@pytest.mark.slow
def test_resume_after_interruption_runs_only_missing_episodes(tmp_path):
    out = tmp_path / "run"
    cfg = _config(policy="hover")
    seen = []

    def interrupt(rec):
        seen.append(rec.index)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_evaluation(cfg, out, workers=1, progress=False, on_episode=interrupt)
    assert seen == [0] and [r["index"] for r in load_episodes(out)] == [0]
    assert not (out / "results.json").exists()
    first = load_episodes(out)[0]
    seen.clear()
    res = run_evaluation(cfg, out, workers=1, progress=False, on_episode=lambda rec: seen.append(rec.index),
                         figures=False)
    assert seen == [1, 2]                           # only the missing episodes ran
    assert res["episodes"] == 3 and load_episodes(out)[0] == first   # the kept one untouched
    validate_results(json.loads((out / "results.json").read_text()))
    # seeded per episode: episode 0 flown alone elsewhere gives the same record
    alone = run_evaluation(_config(policy="hover", episodes=1), tmp_path / "alone", workers=1, progress=False, figures=False)
    rec = load_episodes(tmp_path / "alone")[0]
    assert rec["errors"] == first["errors"] and rec["return"] == first["return"]
    assert alone["estimators"]["mass_paper"]["mass"]["E_ae"]["n"] == 1
    # a different identity in the same folder is refused, naming the key
    with pytest.raises(ValueError, match="noise"):
        run_evaluation(_config(policy="hover", noise="none"), out, workers=1, progress=False, figures=False)


def test_results_say_which_code_flew_which_episodes(tmp_path, monkeypatch):
    """flown.json: one line per invocation that flew episodes, naming its git commit; results.json's
    `flown_with` counts the episodes per commit (a resumed run flown by two commits names both, an
    episode flown again counts for its last flight); a run without the file says None."""
    from baselines.evaluation import results, runner

    out = tmp_path / "run"
    cfg = _config(estimators=(), episodes=2)
    monkeypatch.setattr(results, "versions", lambda: {"git": "aaaaaaa"})
    assert run_evaluation(cfg, out, workers=1, progress=False, figures=False)["flown_with"] == {"aaaaaaa": 2}
    monkeypatch.setattr(results, "versions", lambda: {"git": "bbbbbbb"})
    res = run_evaluation(dataclasses.replace(cfg, episodes=3), out, workers=1, progress=False, figures=False)
    assert res["flown_with"] == {"aaaaaaa": 2, "bbbbbbb": 1}  # the third episode by the second commit
    assert res["flown_with"] == json.loads((out / "results.json").read_text())["flown_with"]
    log = json.loads((out / runner.FLOWN).read_text())
    assert [(x["git"], x["episodes"]) for x in log] == [("aaaaaaa", [0, 1]), ("bbbbbbb", [2])]
    (out / "episodes" / "ep_00000.json").write_text("{")  # damaged: flown again, by a third commit
    monkeypatch.setattr(results, "versions", lambda: {"git": "ccccccc"})
    res = run_evaluation(dataclasses.replace(cfg, episodes=3), out, workers=1, progress=False, figures=False)
    assert res["flown_with"] == {"ccccccc": 1, "aaaaaaa": 1, "bbbbbbb": 1}
    assert run_evaluation(dataclasses.replace(cfg, episodes=3), out, workers=1, progress=False,
                          figures=False)["flown_with"] == res["flown_with"]  # nothing flown: nothing added
    (out / runner.FLOWN).unlink()
    assert runner.flown_with(out, 3) is None


def test_evaluate_over_the_family_flies_each_seeds_own_team(tmp_path):
    """`--scenario random`: episode k flies the team the family env draws for seed + k (here 4 agents
    carrying 0.78 kg, then 3 carrying 0.86 kg), the batched baseline one episode at a time; its
    ground truth is that draw's, the mass estimate converges to it, and the figures show the leader's
    mass (the rho figure, per other agent, is left out: the teams differ in size)."""
    import coop_aerial_env

    cfg = EvalConfig(scenario="random", policy="paper", estimators=("mass_paper", "rho_layout"), episodes=2, seed=0)
    out = tmp_path / "family"
    res = run_evaluation(cfg, out, workers=1, progress=False)
    validate_results(res)
    assert res["scenario"] == "random" and res["success_rate"] == 1.0
    sizes = []
    for k in range(2):
        fam = coop_aerial_env.parallel_env(scenario="random")
        try:
            fam.reset(seed=k)
            scen = fam.unwrapped.scenario
        finally:
            fam.close()
        s = load_series(out, k)
        sizes.append(s["true/mass"].shape[1])
        assert sizes[-1] == scen.n_agents and s["true/rho"].shape[1:] == (scen.n_agents, scen.n_agents, 3)
        np.testing.assert_allclose(s["true/mass"], scen.payload.mass)
        late = s["t"] >= cfg.t_eval
        assert abs(np.mean(s["est/mass_paper"][late]) - scen.payload.mass) < 0.05  # measured 0.02 kg E_ae
    assert sizes == [4, 3]
    assert res["estimators"]["mass_paper"]["mass"]["E_ae"]["mean"] < 0.05
    assert json.loads((out / "run.json").read_text())["family"]["team_sizes"] == [2, 3, 4]
    figs = {f.name for f in (out / "figures").glob("*.png")}
    assert {"flight.png", "tracking_error.png", "estimates_mass.png"} <= figs and "estimates_rho.png" not in figs
    # the mass figure draws each run's error against its own payload (the two runs carry 0.78 and 0.86 kg)
    from baselines.evaluation.figures import estimate_series

    runs = [load_series(out, k) for k in range(2)]
    length = max(len(r["t"]) for r in runs)
    truth, est = estimate_series(runs, "mass", ["mass_paper"], length, errors=True)
    raw_truth, raw = estimate_series(runs, "mass", ["mass_paper"], length)
    assert np.all(truth == 0.0) and raw_truth.shape == (2, length, 1)
    np.testing.assert_allclose(raw_truth[:, 0, 0], [0.78, 0.86], atol=0.005)
    np.testing.assert_array_equal(est["mass_paper"], raw["mass_paper"] - raw_truth)
    late = runs[0]["t"] >= cfg.t_eval
    assert np.all(np.abs(np.nanmean(est["mass_paper"][:, :len(late)][:, late], axis=1)) < 0.05)
    with pytest.raises(ValueError, match="the family .* rigid eq. 38 reading"):
        run_evaluation(dataclasses.replace(cfg, mission_reading="printed_pivot"), tmp_path / "x", workers=1, progress=False)


def test_a_constraint_folder_refuses_the_tree_default_naming_the_grasp_key(tmp_path, capsys):
    """A folder flown with grasp="constraint" (release 0.1's default: its run.json has no grasp key) resumes
    only with grasp="constraint"; a rerun with the default (tree) is refused, naming the key, before flying."""
    assert EvalConfig(scenario="two_bar", policy="random").grasp == "tree"
    assert "grasp" not in _config(grasp="constraint").identity()          # the identity of release 0.1's folders
    assert _config().identity()["grasp"] == "tree"
    out = tmp_path / "constraint_run"
    cfg = _config(grasp="constraint", estimators=(), episodes=1)
    res = run_evaluation(cfg, out, workers=1, progress=False, figures=False)
    assert res["grasp"] == "constraint" and "grasp constraint" in (out / "results.md").read_text()
    assert "grasp" not in json.loads((out / "run.json").read_text())
    with pytest.raises(ValueError, match=r"grasp: None there, 'tree' asked"):
        run_evaluation(dataclasses.replace(cfg, grasp="tree"), out, workers=1, progress=False, figures=False)
    # the command line's default is the tree too: refused with one line naming the key, status 2
    argv = ["--scenario", cfg.scenario, "--policy", "random", "--estimators", "none", "--episodes", "1",
            "--noise", "paper", "--seed", "5", "--t-eval", "1", "--out", str(out), "--no-progress"]
    assert evaluate_main(argv) == 2
    err = capsys.readouterr().err
    assert "grasp" in err and "'tree' asked" in err
    # the same folder resumes with the constraint model (nothing flown again) and is unchanged
    flown = []
    again = run_evaluation(cfg, out, workers=1, progress=False, on_episode=lambda rec: flown.append(rec.index),
                           figures=False)
    assert flown == [] and again["grasp"] == "constraint"
    with pytest.raises(ValueError, match="grasp must be one of"):
        run_evaluation(_config(grasp="glue"), tmp_path / "glue", workers=1, progress=False, figures=False)
    assert not (tmp_path / "glue").exists()


def test_bad_scenario_or_policy_fails_cleanly(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((DATA / "short_hover.toml").read_text().replace("mass = 0.5", "mass = 0.5\ncolour = 'red'"))
    out = tmp_path / "out_bad_scenario"
    assert evaluate_main(["--scenario", str(bad), "--policy", "hover", "--out", str(out), "--no-progress"]) == 2
    assert "colour" in capsys.readouterr().err and not out.exists()
    out = tmp_path / "out_bad_policy"
    assert evaluate_main(["--scenario", "two_bar", "--policy", "no_such_policy", "--out", str(out)]) == 2
    assert "no_such_policy" in capsys.readouterr().err and not out.exists()
    assert evaluate_main(["--scenario", "two_bar", "--policy", "math:no_such_fn", "--out", str(out)]) == 2
    assert "no_such_fn" in capsys.readouterr().err and not out.exists()
    assert evaluate_main(["--scenario", "two_bar", "--policy", "hover", "--estimators", "mass_magic",
                          "--out", str(out)]) == 2
    assert "mass_magic" in capsys.readouterr().err and not out.exists()


def test_policy_built_by_a_callable_fails_in_preflight_without_files(tmp_path, capsys):
    # a 'module:callable' whose object lacks act(): refused before the folder exists
    out = tmp_path / "out"
    assert evaluate_main(["--scenario", str(DATA / "short_hover.toml"), "--policy", "builtins:id",
                          "--estimators", "none", "--out", str(out)]) == 2
    assert "reset()" in capsys.readouterr().err and not out.exists()


def test_callable_policy_spec_and_estimator_names(tmp_path):
    assert resolve_estimators("all") == tuple(registry.available())
    assert resolve_estimators("none") == ()
    assert resolve_estimators("mass_rls, rho_lsq") == ("mass_rls", "rho_lsq")
    cfg = _config(policy="baselines.evaluation.policies:RandomPolicy", estimators=(), episodes=1)
    res = run_evaluation(cfg, tmp_path / "cb", workers=1, progress=False, figures=False)
    assert res["estimators"] == {} and res["privileged"] is False


@pytest.mark.slow
def test_baseline_sharing_the_side_by_side_pipeline_changes_no_number():
    """The scripted baseline acts on the evaluation's side-by-side pipeline when its own estimator is
    that pipeline's main configuration: one update per step instead of two, and every figure of the
    episodes (return, flight, every method's errors) identical to two separate pipelines."""
    import coop_aerial_env
    from baselines.evaluation.episode import run_episodes
    from baselines.evaluation.policies import make_batch_policy
    from baselines.evaluation.runner import _Rig, make_batch_pipeline, pipeline_config

    methods = ("mass_first_order", "rho_lsq", "com_full_wrench")
    quantities = {m: registry.get(m).quantity for m in methods}
    records = []
    for share in (False, True):
        venv = coop_aerial_env.vector_env(str(DATA / "eval_two_bar.toml"), num_envs=2, noise="paper",
                                          autoreset_mode="disabled", infos="full")
        try:
            policy = make_batch_policy("paper", venv)
            pipeline = make_batch_pipeline(venv, 2, pipeline_config("paper", methods))
            own = None if share else make_batch_pipeline(venv, 2, policy.own_config)
            records.append(sorted(run_episodes(venv, policy, pipeline, methods, quantities, [0, 1], [3, 4],
                                               shared=share, policy_pipeline=own), key=lambda r: r.index))
        finally:
            venv.close()
    for separate, together in zip(*records):
        assert together.steps == separate.steps > 100
        assert together.return_ == separate.return_
        assert together.errors == separate.errors
        np.testing.assert_array_equal(together.series["payload"], separate.series["payload"])
    # the evaluation shares only a pipeline of the policy's own main configuration
    cfg = EvalConfig(scenario=str(DATA / "eval_two_bar.toml"), policy="paper", estimators=methods, episodes=1)
    for preset, shared in (("paper", True), ("improved", False)):
        rig = _Rig(dataclasses.replace(cfg, pipeline=preset), 1, methods)
        try:
            assert rig.shared == shared and (rig.own is None) == shared
        finally:
            rig.close()


def test_no_figures_writes_the_results_without_the_figures(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["--scenario", str(DATA / "short_hover.toml"), "--policy", "random", "--estimators", "mass_paper",
            "--episodes", "1", "--t-eval", "1", "--out", str(out), "--no-progress"]
    assert evaluate_main(argv + ["--no-figures"]) == 0
    assert (out / "results.json").is_file() and not list(out.glob("figures/*.png"))
    assert "figures/" not in capsys.readouterr().out
    assert evaluate_main(argv) == 0                      # the same folder, with them: nothing flown again
    assert (out / "figures" / "tracking_error.png").is_file()
