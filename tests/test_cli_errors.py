"""Every `coop-aerial` subcommand answers a bad argument with one stderr line naming the bad value and
exit status 2 - never a traceback - before flying anything; a missing optional dependency names the
extra to install (checked up front; simulated by a None entry in sys.modules, so the tests run in the
full venv)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from coop_aerial_env import cli

DATA = Path(__file__).parent / "data"
SHORT = str(DATA / "short_hover.toml")


def _one_line_error(capsys, argv, *needles, status=2):
    code = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == status, (argv, err)
    assert len(err) == 1, (argv, err)
    for n in needles:
        assert n in err[0], (argv, err[0], n)
    return err[0]


@pytest.fixture
def no_flight(monkeypatch):
    """Fail the test if an env is built: the errors must come before any flight."""
    import coop_aerial_env

    def refuse(*a, **k):
        raise AssertionError("an env was built before the arguments were checked")

    monkeypatch.setattr(coop_aerial_env, "parallel_env", refuse)


@pytest.fixture
def a_file(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("")
    return f


def test_demo_bad_arguments(capsys, tmp_path, a_file, no_flight):
    out = ["--out", str(tmp_path / "demo")]
    _one_line_error(capsys, ["demo", "--scenario", "two_barr", *out], "two_barr")
    _one_line_error(capsys, ["demo", "--noise", "loud", *out], "loud")
    _one_line_error(capsys, ["demo", "--noise", "-1", *out], "-1")
    _one_line_error(capsys, ["demo", "--fps", "0", *out], "--fps", "0")
    _one_line_error(capsys, ["demo", "--fps", "nan", *out], "--fps", "nan")
    _one_line_error(capsys, ["demo", "--seed", "-3", *out], "--seed", "-3")
    _one_line_error(capsys, ["demo", "--out", str(a_file / "sub")], str(a_file), "is a file")
    _one_line_error(capsys, ["demo", "--action-mode", "force", *out], "'force'")
    _one_line_error(capsys, ["demo", "--scenario"], "--scenario")
    _one_line_error(capsys, ["demo", "--grasp", "glue", *out], "'glue'", "'tree'")
    assert not (tmp_path / "demo").exists()


def test_bench_bad_arguments(capsys, tmp_path, a_file):
    _one_line_error(capsys, ["bench", "--sections", "nosuch"], "'nosuch'", "env, reset")
    _one_line_error(capsys, ["bench", "--scenarios", "two_barr"], "two_barr")
    _one_line_error(capsys, ["bench", "--action-modes", "force"], "'force'")
    _one_line_error(capsys, ["bench", "--grasps", "glue"], "'glue'")
    _one_line_error(capsys, ["bench", "--steps", "0"], "steps", "0")
    _one_line_error(capsys, ["bench", "--out", str(a_file / "b.json")], str(a_file))
    _one_line_error(capsys, ["bench", "--steps", "many"], "'many'")


def test_observer_study_bad_arguments(capsys, a_file):
    _one_line_error(capsys, ["observer-study", "--quick", "--scenarios", "two_barr"], "two_barr")
    _one_line_error(capsys, ["observer-study", "--quick", "--noises", "loud"], "loud")
    _one_line_error(capsys, ["observer-study", "--quick", "--fo-gains", "-1"], "fo_gains", "-1")
    _one_line_error(capsys, ["observer-study", "--quick", "--seeds", "-1"], "seeds", "-1")
    _one_line_error(capsys, ["observer-study", "--quick", "--out-dir", str(a_file)], str(a_file))
    _one_line_error(capsys, ["observer-study", "--quick", "--grasp", "glue"], "'glue'")


def test_mission_check_bad_arguments_are_caught_before_the_pool(capsys, tmp_path, a_file):
    # these were raised inside the pool's workers: up to 42 lines of two tracebacks
    _one_line_error(capsys, ["mission-check", "--episodes", "1", "--scenarios", "two_barr"], "two_barr")
    _one_line_error(capsys, ["mission-check", "--episodes", "1", "--variants", "fancy"], "'fancy'")
    _one_line_error(capsys, ["mission-check", "--episodes", "1", "--noise", "loud"], "loud")
    _one_line_error(capsys, ["mission-check", "--episodes", "0"], "episodes", "0")
    _one_line_error(capsys, ["mission-check", "--workers", "0"], "workers", "0")
    _one_line_error(capsys, ["mission-check", "--log", str(a_file / "log.jsonl")], str(a_file))
    _one_line_error(capsys, ["mission-check", "--from-log", str(tmp_path / "none.jsonl")], "none.jsonl")
    _one_line_error(capsys, ["mission-check", "--bench", "-5"], "--bench", "-5")
    _one_line_error(capsys, ["mission-check", "--episodes", "1", "--grasp", "glue"], "'glue'")


def test_evaluate_table2_leaderboard_bad_arguments(capsys, tmp_path, a_file, no_flight):
    out = ["--out", str(tmp_path / "ev")]
    _one_line_error(capsys, ["evaluate", "--scenario", "two_barr", *out], "two_barr")
    _one_line_error(capsys, ["evaluate", "--workers", "0", *out], "--workers", "0")
    _one_line_error(capsys, ["evaluate", "--episodes", "0", "--scenario", SHORT, "--policy", "random", *out],
                    "episodes", "0")
    _one_line_error(capsys, ["evaluate", "--scenario", SHORT, "--policy", "random", "--estimators", "none",
                             "--out", str(a_file / "x")], str(a_file), "is a file")
    _one_line_error(capsys, ["table2", "--workers", "0", "--scenarios", "two_bar", "--out", str(tmp_path / "t2")],
                    "workers", "0")
    _one_line_error(capsys, ["leaderboard", "--entries", "nobody", "--out-dir", str(tmp_path)], "nobody")
    _one_line_error(capsys, ["evaluate", "--grasp", "glue", *out], "'glue'")
    _one_line_error(capsys, ["table2", "--grasp", "glue", "--out", str(tmp_path / "t2")], "'glue'")
    assert not (tmp_path / "ev").exists() and not (tmp_path / "t2").exists()


def test_train_bad_arguments(capsys, tmp_path, a_file):
    out = ["--out", str(tmp_path / "tr")]
    _one_line_error(capsys, ["train", "--timesteps", "0", *out], "--timesteps", "0")
    _one_line_error(capsys, ["train", "--n-envs", "0", *out], "--n-envs", "0")
    _one_line_error(capsys, ["train", "--noise", "loud", *out], "loud")
    _one_line_error(capsys, ["train", "--pipeline", "magic", *out], "magic")
    _one_line_error(capsys, ["train", "--random-config", "{oops", *out], "{oops")
    _one_line_error(capsys, ["train", "--scenario", "two_barr", *out], "two_barr")
    _one_line_error(capsys, ["train", "--out", str(a_file / "x")], str(a_file))
    _one_line_error(capsys, ["train"], "--out")
    assert not (tmp_path / "tr").exists()


def test_unknown_subcommand(capsys):
    _one_line_error(capsys, ["flyy"], "'flyy'")


# ------------------------------------------------------------------ optional dependencies
def test_demo_checks_the_plot_and_video_extras_before_flying(capsys, monkeypatch, tmp_path, no_flight):
    out = ["--out", str(tmp_path / "demo")]
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    _one_line_error(capsys, ["demo", *out], "matplotlib", "pip install 'coop-aerial-env[plot]'", "--no-plot")
    monkeypatch.setitem(sys.modules, "imageio", None)
    _one_line_error(capsys, ["demo", "--no-plot", *out], "imageio", "pip install 'coop-aerial-env[video]'",
                    "--no-video")
    assert not (tmp_path / "demo").exists()
    # with both skipped, nothing optional is needed: the checks pass (and the flight would start)
    args = cli.main.__globals__["argparse"].Namespace(scenario="two_bar", noise="paper", seed=0, video=False, fps=10.0,
                                                      out=str(tmp_path / "demo"), plot=False)
    cli._check_demo_args(args)


def test_train_names_the_rl_extra(capsys, monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "torch", None)
    _one_line_error(capsys, ["train", "--out", str(tmp_path / "tr")], "torch", "pip install 'coop-aerial-env[rl]'")
    assert not (tmp_path / "tr").exists()


def test_evaluate_sb3_policy_names_the_rl_extra(capsys, monkeypatch, tmp_path, no_flight):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    _one_line_error(capsys, ["evaluate", "--policy", "sb3:agents/checkpoints/x.zip", "--out", str(tmp_path / "e")],
                    "pip install 'coop-aerial-env[rl]'")


def test_evaluate_without_matplotlib_does_not_claim_figures(capsys, monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    out = tmp_path / "ev"
    code = cli.main(["evaluate", "--scenario", SHORT, "--policy", "random", "--estimators", "none", "--episodes", "1",
                     "--workers", "1", "--t-eval", "1", "--out", str(out), "--no-progress"])
    cap = capsys.readouterr()
    assert code == 0
    assert "pip install 'coop-aerial-env[plot]'" in cap.err
    wrote = [line for line in cap.out.splitlines() if line.startswith("wrote")]
    assert len(wrote) == 1 and "figures/" not in wrote[0] and "no figures" in wrote[0]
    assert not (out / "figures").exists() or not any((out / "figures").iterdir())
    assert json.loads((out / "results.json").read_text())["episodes"] == 1
