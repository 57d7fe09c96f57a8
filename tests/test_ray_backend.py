"""The Ray backend of the episode-parallel commands (issue 19, `baselines/evaluation/backends.py`).

- `evaluate --backend ray` writes the same per-episode records (bit for bit: JSON and series), the
  same results.json (its timing and worker-count keys aside) and the same progress lines as the
  local backend, and resumes a folder the same way; `mission-check`'s rows are the same too, and
  so are `degradation`'s episode files (their wall time aside), degradation.json and degradation.md.
- A Ray worker process killed mid-job is retried (`max_retries`); one that dies on every try is
  reported (WorkerDied naming the job) while the other jobs' results are kept; a job that hangs is
  given up after `task_timeout` - never waited on forever.
- Bad input is one line naming the bad value: an unknown --backend, --address without --backend
  ray, a negative --task-timeout, and --backend ray without Ray installed (naming the extra).

The Ray tests skip where Ray is absent (`.ci/run` runs them in the RLlib venv, which has it): a
local Ray of 2 CPUs, no dashboard, loopback addresses; the episodes are tests/data/short_hover.toml
(2 s). The bad-input tests need no Ray and run everywhere.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_degradation import episode_records

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

from coop_aerial_env.cli import main as cli_main  # noqa: E402

DATA = Path(__file__).parent / "data"
SHORT = str(DATA / "short_hover.toml")
# results.json keys that say how long the run took and on how many workers, not what it measured
TIMING_KEYS = ("wall_time_s", "episode_wall_time_s", "workers")


# ------------------------------------------------------------------ bad input (no Ray needed)
COMMANDS = {"evaluate": ["--scenario", SHORT, "--episodes", "1"], "table2": ["--episodes", "1"],
            "leaderboard": [], "mission-check": ["--scenarios", SHORT, "--episodes", "1"],
            "degradation": ["--scenario", SHORT, "--sweeps", "wind", "--seeds", "1"]}
WITH_OUT = ("evaluate", "table2", "degradation")   # the commands whose output folder is --out


def _one_line_error(capsys, argv, *words) -> str:
    assert cli_main(argv) == 2, argv
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in err, (w, err)
    return err


@pytest.mark.parametrize("command", list(COMMANDS))
def test_an_unknown_backend_is_named(capsys, tmp_path, command):
    out = tmp_path / "out"
    where = ["--out", str(out)] if command in WITH_OUT else []
    _one_line_error(capsys, [command, *COMMANDS[command], *where, "--backend", "foo"], "--backend", "'foo'", "ray")
    _one_line_error(capsys, [command, *COMMANDS[command], *where, "--address", "10.0.0.1:6379"],
                    "--address", "'10.0.0.1:6379'", "--backend ray")
    _one_line_error(capsys, [command, *COMMANDS[command], *where, "--backend", "ray", "--task-timeout", "-1"],
                    "--task-timeout", "-1")
    assert not out.exists()


def test_backend_ray_without_ray_names_the_extra(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)   # `import ray` raises ImportError, as without the package
    out = tmp_path / "out"
    _one_line_error(capsys, ["evaluate", *COMMANDS["evaluate"], "--out", str(out), "--backend", "ray"],
                    "--backend ray", "pip install 'coop-aerial-env[ray]'")
    _one_line_error(capsys, ["mission-check", *COMMANDS["mission-check"], "--backend", "ray"],
                    "pip install 'coop-aerial-env[ray]'")
    _one_line_error(capsys, ["degradation", *COMMANDS["degradation"], "--out", str(out), "--backend", "ray"],
                    "--backend ray", "pip install 'coop-aerial-env[ray]'")
    assert not out.exists()


def _kill_seven(job: int) -> int:
    if job == 7:
        os.kill(os.getpid(), signal.SIGKILL)
    return job


def test_the_local_pool_reports_a_dead_worker_process():
    """The local pool behind mission-check (and the backend-less commands to come): a worker process
    killed by a signal is WorkerDied naming its job, not a hang."""
    from baselines.evaluation.backends import LocalPool
    from baselines.evaluation.runner import WorkerDied

    got = {}
    with pytest.raises(WorkerDied, match=r"a worker process died .*job 7"):
        LocalPool(2).map(_kill_seven, [5, 7], got.__setitem__, describe=lambda j: f"job {j}")
    assert set(got) <= {5}
    got.clear()
    LocalPool(2).map(_kill_seven, [1, 2, 3], got.__setitem__)
    assert got == {1: 1, 2: 2, 3: 3}


# ------------------------------------------------------------------ on a local Ray
@pytest.fixture(scope="module")
def local_ray():
    """A Ray of this process: 2 CPUs, no dashboard, loopback addresses; the backends join it."""
    ray = pytest.importorskip("ray")
    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
                 _node_ip_address="127.0.0.1")
    # the jobs below are functions of this test module, which the workers cannot import: send them by value
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def _episode_files(out: Path) -> dict:
    return {p.name: p for p in sorted((out / "episodes").iterdir()) if p.name.startswith("ep_")}


def assert_same_run(a: Path, b: Path) -> None:
    """The same episode records (JSON, wall time aside; series bit for bit) and results.json."""
    fa, fb = _episode_files(a), _episode_files(b)
    assert fa.keys() == fb.keys() and fa
    for name in fa:
        if name.endswith(".json"):
            ra, rb = json.loads(fa[name].read_text()), json.loads(fb[name].read_text())
            ra.pop("wall_time"), rb.pop("wall_time")
            assert ra == rb, name
        else:
            with np.load(fa[name]) as za, np.load(fb[name]) as zb:
                assert za.files == zb.files, name
                for k in za.files:
                    np.testing.assert_array_equal(za[k], zb[k], err_msg=f"{name} {k}")
    res_a, res_b = (json.loads((d / "results.json").read_text()) for d in (a, b))
    for res in (res_a, res_b):
        for k in TIMING_KEYS:
            res.pop(k)
    assert res_a == res_b


def test_evaluate_on_ray_equals_the_local_backend_and_resumes(capsys, tmp_path):
    pytest.importorskip("ray")
    common = ["evaluate", "--scenario", SHORT, "--policy", "paper", "--estimators", "mass_paper,rho_lsq,com_eq33", "--episodes", "3",
              "--t-eval", "1", "--seed", "5", "--batch", "2", "--no-figures"]  # 3 runs' figures: ~10 s, not the point
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert cli_main(common + ["--workers", "1", "--no-progress", "--out", str(local)]) == 0
    capsys.readouterr()
    # Ray not initialised here: the command starts a Ray of 2 CPUs and shuts it down
    assert cli_main(common + ["--workers", "2", "--backend", "ray", "--out", str(on_ray)]) == 0
    err = capsys.readouterr().err
    assert "3/3" in err, err   # the progress bar (tqdm's, or the text lines where tqdm is absent)
    assert_same_run(local, on_ray)
    assert json.loads((on_ray / "results.json").read_text())["workers"] == 2   # two chunks: 0..1 and 2
    # resume: a lost record is flown again on Ray, the others are kept
    (on_ray / "episodes" / "ep_00001.json").unlink()
    kept = (on_ray / "episodes" / "ep_00000.json").stat().st_mtime_ns
    assert cli_main(common + ["--workers", "2", "--backend", "ray", "--no-progress", "--out", str(on_ray)]) == 0
    assert (on_ray / "episodes" / "ep_00000.json").stat().st_mtime_ns == kept
    assert_same_run(local, on_ray)


def test_mission_check_on_ray_equals_the_local_pool(local_ray):
    from baselines.evaluation.backends import RayBackend
    from baselines.mission_check import run_check

    kw = dict(scenarios=[SHORT], episodes=2, variants=("paper",), seed0=3, batch=1)
    local = run_check(workers=1, **kw)
    with RayBackend(workers=2) as backend:
        on_ray = run_check(workers=2, backend=backend, **kw)
    for rows in (local, on_ray):
        for r in rows:
            r.pop("wall_time_per_episode")
    assert local == on_ray and local[0]["episodes"] == 2


# a 0.8 s mission, its mass step at 0.4 s; the records compared as tests/test_degradation.py compares them
DEGRADATION_SCENARIO = (DATA / "short_mass_step.toml").read_text()


def test_degradation_on_ray_equals_the_local_backend_and_resumes(local_ray, capsys, tmp_path, monkeypatch):
    from baselines import degradation as D

    scenario = tmp_path / "short.toml"
    scenario.write_text(DEGRADATION_SCENARIO)
    monkeypatch.setattr(D, "FAULT_TIME", 0.4)   # the driver's; the Ray workers get the faults it makes
    common = ["degradation", "--scenario", str(scenario), "--sweeps", "payload_mass", "--levels", "0.25",
              "--variants", "paper", "--seeds", "2", "--t-eval", "0.2"]
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    ray_args = ["--batch", "1", "--workers", "2", "--backend", "ray", "--out", str(on_ray)]
    # local: in this process, the point's 2 seeds on one vector env of 2 teams
    assert cli_main(common + ["--batch", "2", "--out", str(local)]) == 0, capsys.readouterr().err
    # Ray: 2 jobs of one seed each (--batch 1), side by side on the module's Ray of 2 CPUs
    assert cli_main(common + ray_args) == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    assert "2 episode(s) of 1 point(s) in 2 job(s), ray backend, 2 at once" in err, err
    files = episode_records(local)
    assert len(files) == 2 and files == episode_records(on_ray)
    assert any('"settle_time": {"mass_paper"' in text for text in files.values())   # the mass step was flown
    for name in ("degradation.json", "degradation.md"):
        assert (local / name).read_text() == (on_ray / name).read_text(), name
    # resume: a lost episode is flown again on Ray, the others are kept
    lost = next((on_ray / "episodes").rglob("seed_1.json"))
    kept = {p: p.stat().st_mtime_ns for p in (on_ray / "episodes").rglob("seed_*.json") if p != lost}
    lost.unlink()
    assert cli_main(common + ray_args) == 0, capsys.readouterr().err
    assert "1 episode(s) of 1 point(s) in 1 job(s)" in capsys.readouterr().err
    assert {p: p.stat().st_mtime_ns for p in kept} == kept
    assert episode_records(on_ray) == files


def _kill_once(marker_dir: str, job: int):
    """Kill this worker process the first time `job` runs; (result, pid) after."""
    marker = Path(marker_dir) / f"job_{job}.killed"
    if not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return job * 10, os.getpid()


def _sleep(job: float) -> float:
    time.sleep(job)
    return job


def test_a_killed_worker_is_retried(local_ray, tmp_path):
    from baselines.evaluation.backends import RayBackend

    got = {}
    with RayBackend(task_timeout=120, max_retries=2) as backend:
        backend.map(functools.partial(_kill_once, str(tmp_path)), [1, 2, 3], got.__setitem__)
    assert {j: r for j, (r, _) in got.items()} == {1: 10, 2: 20, 3: 30}
    for j, (_, pid) in got.items():   # each job's process died once; its retry ran in another
        assert int((tmp_path / f"job_{j}.killed").read_text()) != pid


def test_a_worker_that_dies_every_time_is_reported_not_hung_on(local_ray):
    from baselines.evaluation.backends import RayBackend
    from baselines.evaluation.runner import WorkerDied

    got = {}
    t0 = time.monotonic()
    with pytest.raises(WorkerDied, match=r"1 Ray job\(s\) lost after 1 retries \(WorkerCrashedError.*: job 7"):
        with RayBackend(task_timeout=120, max_retries=1) as backend:
            backend.map(_kill_seven, [5, 7, 9], got.__setitem__, describe=lambda j: f"job {j}")
    assert got == {5: 5, 9: 9}   # the other jobs' results were handed over before the report
    assert time.monotonic() - t0 < 100


def test_a_stuck_job_is_given_up_after_the_timeout(local_ray):
    from baselines.evaluation.backends import RayBackend
    from baselines.evaluation.runner import WorkerDied

    t0 = time.monotonic()
    with pytest.raises(WorkerDied, match=r"no Ray task finished in 2 s.*cancelled 1 job\(s\): sleep 600"):
        with RayBackend(task_timeout=2) as backend:
            backend.map(_sleep, [600], lambda j, r: None, describe=lambda j: f"sleep {j}")
    assert time.monotonic() - t0 < 30
