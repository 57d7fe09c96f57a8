"""`evaluate` when things break: a worker process that dies, damaged or stray episode records,
bad --workers, an unwritable --out, the files' mode, the worker processes' PyBullet banner.

Short episodes: tests/data/short_hover.toml (2 s) flown by the `random` policy with no estimator.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from baselines.evaluation import runner
from baselines.evaluation.cli import evaluate_main
from baselines.evaluation.runner import EvalConfig, load_episodes, run_evaluation, scan_episodes
from coop_aerial_env.cli import main as cli_main

DATA = Path(__file__).parent / "data"
REPO = Path(__file__).resolve().parents[1]
SHORT = str(DATA / "short_hover.toml")
KILL_SEED = "COOP_AERIAL_TEST_KILL_SEED"
RAISE_SEED = "COOP_AERIAL_TEST_RAISE_SEED"


class _FragilePolicy:
    """Random actions; in a worker process (never in the parent's preflight), the episode whose seed
    is $COOP_AERIAL_TEST_KILL_SEED SIGKILLs its own process, and the one whose seed is
    $COOP_AERIAL_TEST_RAISE_SEED raises a ValueError."""

    privileged = False

    def __init__(self, env):
        from baselines.evaluation.policies import RandomPolicy

        self.inner = RandomPolicy(env)

    def reset(self, seed: int) -> None:
        self.inner.reset(seed)
        if multiprocessing.parent_process() is not None:
            if str(seed) == os.environ.get(KILL_SEED):
                os.kill(os.getpid(), signal.SIGKILL)
            if str(seed) == os.environ.get(RAISE_SEED):
                raise ValueError(f"fragile policy: refusing seed {seed}")

    def act(self, observations):
        return self.inner.act(observations)


def fragile_policy(env):
    return _FragilePolicy(env)


def _evaluate_subprocess(out: Path, env_extra: dict, episodes: int = 4, workers: int = 2, timeout: float = 240):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parent), str(REPO)]), **env_extra)
    cmd = [sys.executable, "-m", "coop_aerial_env.cli", "evaluate", "--scenario", SHORT, "--policy",
           "test_evaluation_robust:fragile_policy", "--estimators", "none", "--episodes", str(episodes),
           "--seed", "10", "--workers", str(workers), "--t-eval", "1", "--out", str(out), "--no-progress"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=str(REPO))


@pytest.mark.slow
def test_dead_worker_is_reported_and_the_finished_episodes_resume(tmp_path):
    """Episode 2 (seed 12) SIGKILLs its worker: the command must end (it hung forever on
    multiprocessing.Pool), non-zero, naming the episode and the signal, with the finished episodes
    on disk; the same command then resumes and flies only the missing ones."""
    out = tmp_path / "run"
    proc = _evaluate_subprocess(out, {KILL_SEED: "12"})
    assert proc.returncode == 1, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1, proc.stderr                      # one line, no traceback
    assert "2 (seed 12)" in err[0] and "SIGKILL" in err[0] and "resume" in err[0]
    kept = [r["index"] for r in load_episodes(out)]
    assert 2 not in kept and {0, 1} <= set(kept)          # the other worker's episodes were finished and saved
    assert not (out / "results.json").exists()
    # the workers' pybullet banner does not reach the terminal (only the parent's own, at most)
    assert (proc.stdout + proc.stderr).count("pybullet build time") <= 1
    first = {r["index"]: r for r in load_episodes(out)}
    proc = _evaluate_subprocess(out, {})
    assert proc.returncode == 0, proc.stderr
    res = json.loads((out / "results.json").read_text())
    assert res["episodes"] == 4
    recs = load_episodes(out, 4, 10)
    assert [r["index"] for r in recs] == [0, 1, 2, 3] and [r["seed"] for r in recs] == [10, 11, 12, 13]
    for k, rec in first.items():                          # kept, not flown again
        assert recs[k]["wall_time"] == rec["wall_time"]


def test_exception_in_a_worker_is_one_line_exit_2(tmp_path):
    proc = _evaluate_subprocess(tmp_path / "run", {RAISE_SEED: "11"}, episodes=2)
    assert proc.returncode == 2, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "refusing seed 11" in err[0], proc.stderr


def _config(**kw):
    base = dict(scenario=SHORT, policy="random", estimators=(), episodes=3, noise="paper", seed=3, t_eval=1.0)
    base.update(kw)
    return EvalConfig(**base)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished 3-episode run (seeds 3, 4, 5), copied by each test that damages it."""
    out = tmp_path_factory.mktemp("eval") / "run"
    run_evaluation(_config(), out, workers=1, progress=False, figures=False)
    return out


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _rerun(out: Path, **kw):
    """Rerun in this process; (results, the indices flown, sorted: a batch saves its episodes in the
    order they end)."""
    flown = []
    res = run_evaluation(_config(**kw), out, workers=1, progress=False, on_episode=lambda rec: flown.append(rec.index))
    return res, sorted(flown)


def test_truncated_or_missing_npz_is_flown_again(finished_run, tmp_path, capsys):
    out = _copy(finished_run, tmp_path / "run")
    before = {r["index"]: r for r in load_episodes(out)}
    npz1 = out / "episodes" / "ep_00001.npz"
    npz1.write_bytes(npz1.read_bytes()[: npz1.stat().st_size // 2])   # truncated
    (out / "episodes" / "ep_00002.npz").unlink()                       # missing
    res, flown = _rerun(out)   # crashed in the figures (BadZipFile / FileNotFoundError) before
    assert flown == [1, 2] and res["episodes"] == 3
    err = capsys.readouterr().err
    assert "episode 1: damaged record (ep_00001.npz is unreadable" in err and "ep_00002.npz is missing" in err
    after = {r["index"]: r for r in load_episodes(out)}
    for k in (1, 2):   # seeded per episode: the re-flown episode is the same episode
        assert after[k]["return"] == before[k]["return"] and after[k]["steps"] == before[k]["steps"]


def test_unreadable_or_mismatched_json_is_flown_again(finished_run, tmp_path):
    out = _copy(finished_run, tmp_path / "run")
    eps = out / "episodes"
    (eps / "ep_00000.json").write_text('{"index": 0, "se')                         # truncated JSON
    one, two = (eps / "ep_00001.json").read_text(), (eps / "ep_00002.json").read_text()
    (eps / "ep_00001.json").write_text(two)                                         # swapped records: each
    (eps / "ep_00002.json").write_text(one)                                         # beside the other's npz
    res, flown = _rerun(out)   # the swapped pair counted as done, its records paired with the wrong series
    assert flown == [0, 1, 2] and res["episodes"] == 3
    # a record flown with another seed than its index's is damaged too
    rec1 = json.loads((eps / "ep_00001.json").read_text())
    rec1["seed"] = 99
    (eps / "ep_00001.json").write_text(json.dumps(rec1))
    (eps / "ep_00000.json").write_text("not json")
    records, damaged = scan_episodes(out, 3, 3)
    assert [r["index"] for r in records] == [2] and dict(damaged).keys() == {0, 1}
    assert "seed 99, not 4" in dict(damaged)[1] and "ep_00000.json is unreadable" in dict(damaged)[0]
    res, flown = _rerun(out)
    assert flown == [0, 1] and res["episodes"] == 3


def test_stray_copies_and_out_of_range_records_are_not_counted(finished_run, tmp_path):
    """A copy 'ep_00001 (copy).json' made --episodes 3 report 4; a record of index 7 is outside the run."""
    out = _copy(finished_run, tmp_path / "run")
    eps = out / "episodes"
    for name in ("ep_00001 (copy).json", "ep_1.json", "ep_000001.json"):
        (eps / name).write_text((eps / "ep_00001.json").read_text())
    seven = json.loads((eps / "ep_00001.json").read_text())
    seven.update(index=7, seed=10)
    (eps / "ep_00007.json").write_text(json.dumps(seven))
    assert [r["index"] for r in load_episodes(out, 3, 3)] == [0, 1, 2]
    res, flown = _rerun(out)
    assert flown == [] and res["episodes"] == 3
    assert json.loads((out / "results.json").read_text())["episodes"] == 3


def test_workers_below_one_are_refused(tmp_path, capsys):
    for bad in (0, -2):
        with pytest.raises(ValueError, match=f"workers must be an integer >= 1.*got {bad}"):
            run_evaluation(_config(episodes=1), tmp_path / "w", workers=bad, progress=False)
        assert cli_main(["evaluate", "--scenario", SHORT, "--policy", "random", "--workers", str(bad),
                         "--out", str(tmp_path / "w")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--workers: must be an integer >= 1, got {bad}" in err[0]
    assert not (tmp_path / "w").exists()


def test_unwritable_out_fails_before_the_preflight(tmp_path, monkeypatch, capsys):
    def no_flight(*a, **k):
        raise AssertionError("the preflight was flown before --out was checked")

    monkeypatch.setattr(runner, "_Evaluator", no_flight)
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert evaluate_main(["--scenario", SHORT, "--policy", "random", "--estimators", "none",
                          "--out", str(blocker / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(blocker) in err[0] and "is a file" in err[0]
    readonly = tmp_path / "ro"
    readonly.mkdir()
    readonly.chmod(0o555)
    try:
        if os.access(readonly, os.W_OK):
            pytest.skip("running as a user who can write into a read-only folder (root)")
        assert evaluate_main(["--scenario", SHORT, "--policy", "random", "--estimators", "none",
                              "--out", str(readonly / "out"), "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not writable" in err[0] and str(readonly) in err[0]
    finally:
        readonly.chmod(0o755)


def test_check_writable_dir_refuses_a_read_only_file_system(tmp_path):
    # /proc refuses new files even to root: the same check as a read-only mount
    with pytest.raises(ValueError, match="not writable"):
        runner.check_writable_dir("/proc/coop-aerial-test/out")


def test_output_files_honour_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        out = tmp_path / "run"
        run_evaluation(_config(episodes=1), out, workers=1, progress=False, figures=False)
    finally:
        os.umask(old)
    for path in (out / "run.json", out / "results.json", out / "results.md", out / "episodes" / "ep_00000.json",
                 out / "episodes" / "ep_00000.npz"):
        assert stat.S_IMODE(path.stat().st_mode) == 0o640, path   # 0o666 & ~0o027 (mkstemp gave 0o600)


def test_progress_redraws_at_every_episode(tmp_path, capsys):
    pytest.importorskip("tqdm")
    run_evaluation(_config(episodes=3), tmp_path / "run", workers=1, progress=True, figures=False)
    err = capsys.readouterr().err
    for k in (1, 2, 3):
        assert f"{k}/3" in err


def test_import_pybullet_quietly_silences_the_banner():
    code = "from baselines.evaluation.runner import import_pybullet_quietly as q; q(); import pybullet; print('ok')"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=str(REPO))
    assert proc.returncode == 0 and proc.stdout.strip() == "ok" and "pybullet build time" not in proc.stderr
