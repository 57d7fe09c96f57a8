"""`coop-aerial degradation` (issue 18) on a 1 s mission: episodes saved one file each, resumed
(a rerun flies nothing), the table and the figures written; the statistics it reports."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from baselines import degradation as D

SHORT = (Path(__file__).parent / "data" / "short_mass_step.toml").read_text()  # a 0.8 s mission


def test_sweep_writes_resumes_and_aggregates(tmp_path, monkeypatch):
    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT)
    monkeypatch.setattr(D, "FAULT_TIME", 0.4)
    out = tmp_path / "deg"
    table = D.run(out, str(scenario), sweeps=["payload_mass"], variants=["nominal", "paper"], seeds=2, batch=2,
                  t_eval=0.2, progress=False, levels=[0.0, 0.25])
    files = sorted(p.relative_to(out / "episodes").as_posix() for p in (out / "episodes").rglob("*.json"))
    assert len(files) == 8 and sum(f.startswith("nominal/") for f in files) == 4
    rows = table["sweeps"]["payload_mass"]["variants"]["paper"]
    assert [r["level"] for r in rows] == [0.0, 0.25] and all(r["episodes"] == 2 for r in rows)
    assert "mass_paper" in rows[1]["errors"] and "settle_time" in rows[1]
    assert table["sweeps"]["payload_mass"]["variants"]["nominal"][1]["errors"] == {}
    saved = json.loads((out / "degradation.json").read_text())["sweeps"]
    # the nominal episodes are every sweep's no-fault level (flown once); gusts' zero is a 2 m/s wind
    assert "gusts" not in saved and "wind" not in saved  # only their nominal level was flown
    assert (out / "payload_mass.png").stat().st_size > 1000
    # a rerun flies nothing
    monkeypatch.setattr(D, "fly_point", lambda *a, **k: pytest.fail("resumed run flew an episode"))
    again = D.run(out, str(scenario), sweeps=["payload_mass"], variants=["nominal", "paper"], seeds=2, batch=2,
                  t_eval=0.2, progress=False, levels=[0.0, 0.25])
    assert json.dumps(again["sweeps"], default=D._plain) == json.dumps(table["sweeps"], default=D._plain)
    with pytest.raises(ValueError, match="other"):
        D.run(out, "two_bar", sweeps=["payload_mass"], variants=["nominal"], seeds=1, progress=False)


def episode_records(out):
    """Every episode file's record, its wall time aside, as JSON text (NaN kept: equal means equal);
    also tests/test_ray_backend.py's."""
    recs = {}
    for path in sorted((out / "episodes").rglob("seed_*.json")):
        r = json.loads(path.read_text())
        r.pop("wall_time")
        recs[path.relative_to(out).as_posix()] = json.dumps(r, sort_keys=True)
    return recs


def test_a_backend_flies_the_same_records_as_this_process(tmp_path, monkeypatch):
    """The backend path (`Job`s of one seed each, `fly_job`, saved by the driver) on the local pool
    of one worker (in this process) writes the records of the point-by-point path; the Ray backend's
    test is in tests/test_ray_backend.py."""
    from baselines.evaluation.backends import LocalPool

    scenario = tmp_path / "short.toml"
    scenario.write_text(SHORT)
    monkeypatch.setattr(D, "FAULT_TIME", 0.4)
    kw = dict(sweeps=["payload_mass"], variants=["paper"], seeds=2, t_eval=0.2, progress=False, figures=False,
              levels=[0.25])
    D.run(tmp_path / "here", str(scenario), batch=2, **kw)
    jobs, fly_job = [], D.fly_job

    def spy(job):
        jobs.append(job)
        return fly_job(job)

    monkeypatch.setattr(D, "fly_job", spy)
    D.run(tmp_path / "jobs", str(scenario), batch=1, backend=LocalPool(1), **kw)
    assert [j.seeds for j in jobs] == [(0,), (1,)]
    here = episode_records(tmp_path / "here")
    assert len(here) == 2 and here == episode_records(tmp_path / "jobs")
    assert '"settle_time": {"mass_paper"' in next(iter(here.values()))
    assert (tmp_path / "here" / "degradation.md").read_text() == (tmp_path / "jobs" / "degradation.md").read_text()



def test_settle_time():
    t = np.arange(0.0, 10.0, 0.5)
    true = np.where(t >= 2.0, 1.0, 0.5)
    est = np.where(t >= 4.0, 0.98, 0.5)[:, None] * np.ones((1, 2))
    assert D.settle_time(t, est, true, 2.0, 0.5) == pytest.approx(2.0)
    est[-1, 1] = 0.5  # leaves the band at the end: never settled
    assert math.isnan(D.settle_time(t, est, true, 2.0, 0.5))
    est[:, :] = np.where(t >= 9.0, 0.98, 0.5)[:, None]  # in the band only for the last 0.5 s: not settled
    assert math.isnan(D.settle_time(t, est, true, 2.0, 0.5))
    est[:, :] = np.where(t >= 8.5, 0.98, 0.5)[:, None]  # for the last SETTLE_HOLD = 1 s: settled
    assert D.settle_time(t, est, true, 2.0, 0.5) == pytest.approx(6.5)


def test_entry_time():
    t = np.arange(0.0, 10.0, 0.5)
    true = np.where(t >= 2.0, 1.0, 0.5)
    est = np.where((t >= 3.0) & (t < 4.0), 0.98, 0.5)
    assert D.entry_time(t, est, true, 2.0, 0.5) == pytest.approx(1.0)  # entered once, left again
    assert math.isnan(D.settle_time(t, est, true, 2.0, 0.5))
    assert math.isnan(D.entry_time(t, np.full_like(t, 0.5), true, 2.0, 0.5))


def test_wilson_and_conditions_shared():
    lo, hi = D.wilson(3, 3)
    assert hi == 1.0 and 0.4 < lo < 0.5
    assert all(math.isnan(v) for v in D.wilson(0, 0))
    sw = D.SWEEPS
    assert D.point_key(sw["wind"], 0.0) == D.point_key(sw["rotor"], 1.0) == "nominal"
    assert D.point_key(sw["wind"], 2.0) == D.point_key(sw["gusts"], 0.0) != "nominal"


@pytest.mark.parametrize("argv, message", [
    (["--sweeps", "hail"], "--sweeps: unknown ['hail']"),
    (["--variants", "best"], "--variants: unknown ['best']"),
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--levels", "1,2"], "--levels needs exactly one --sweeps name"),
])
def test_cli_errors(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as info:
        D.main(["--out", str(tmp_path / "x"), *argv])
    assert info.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
