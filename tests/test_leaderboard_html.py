"""The leaderboard's static page (`coop-aerial leaderboard --html`), its marl-eval export
(`--marl-eval`) and the learned entries' metadata (`--refresh-metadata`), all from the committed
leaderboard.json without flying; and the page driven in a real headless Chromium (Selenium), which
skips where /usr/bin/chromium, /usr/bin/chromedriver or selenium is absent."""

from __future__ import annotations

import html
import json
import shutil
import tempfile
from html.parser import HTMLParser
from pathlib import Path

import pytest

from baselines.evaluation import leaderboard
from baselines.evaluation.leaderboard_html import study_figure_name, write_html
from coop_aerial_env.cli import main as cli_main

REPO = Path(__file__).resolve().parents[1]
BOARD = REPO / "leaderboard.json"
CHROMIUM, CHROMEDRIVER = Path("/usr/bin/chromium"), Path("/usr/bin/chromedriver")


@pytest.fixture(scope="module")
def board():
    return leaderboard.load_board(BOARD)


@pytest.fixture(scope="module")
def site(board, tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    return write_html(board, out, source=BOARD)


class _Tables(HTMLParser):
    """{table id: {"headers": [...], "rows": [[(data-v, text), ...]], "entries": [data-entry]}} and the img srcs."""

    def __init__(self):
        super().__init__()
        self.tables, self.imgs, self.scripts, self._t, self._cell, self._in_th = {}, [], [], None, None, False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table":
            self._t = self.tables.setdefault(a.get("id"), {"headers": [], "rows": [], "entries": []})
        elif tag == "tr" and self._t is not None and "data-entry" in a:
            self._t["rows"].append([])
            self._t["entries"].append(a["data-entry"])
        elif tag == "th" and self._t is not None:
            self._in_th, self._cell = True, ""
        elif tag == "td" and self._t is not None:
            self._t["rows"][-1].append(a.get("data-v"))
        elif tag == "img":
            self.imgs.append(a.get("src"))
        elif tag in ("script", "link"):
            self.scripts.append((tag, a))

    def handle_data(self, data):
        if self._in_th:
            self._cell += data

    def handle_endtag(self, tag):
        if tag == "th" and self._in_th:
            self._t["headers"].append(self._cell.strip())
            self._in_th = False
        elif tag == "table":
            self._t = None


def _parse(page: Path) -> _Tables:
    p = _Tables()
    p.feed(page.read_text())
    return p


def _default_order(board, task):
    rows = [(n, e["tasks"][task]) for n, e in board["entries"].items() if task in e["tasks"]]
    rows.sort(key=lambda r: (-r[1]["success_rate"], -(r[1]["return"].get("iqm") or -1e9)))
    return [n for n, _ in rows]


# ------------------------------------------------------------------ the page, parsed (no browser)
def test_page_shows_every_entry_with_its_metrics(board, site):
    parsed = _parse(site)
    assert parsed.tables["entries"]["entries"] == list(board["entries"])
    tasks = board["task_set"]["tasks"]
    for k, task in enumerate(tasks):
        t = parsed.tables[f"task-{k}"]
        assert t["entries"] == _default_order(board, task), task
        h = t["headers"]
        for n, cells in zip(t["entries"], t["rows"]):
            row = board["entries"][n]["tasks"][task]
            assert float(cells[h.index("success")]) == row["success_rate"]
            assert float(cells[h.index("RMSE [m]")]) == row["tracking_rmse"]["mean"]
            assert float(cells[h.index("IQM")]) == row["return"]["iqm"]
            # the estimator errors beside the control metrics, one column a component
            for m, comps in row["estimators"].items():
                for c, v in comps.items():
                    col = next(i for i, x in enumerate(h) if x.startswith(f"E_ae {c} ["))
                    assert float(cells[col]) == v["E_ae"], (n, m, c)
            if not row["estimators"]:
                assert all(cells[i] == "" for i, x in enumerate(h) if x.startswith("E_ae"))
    # the task set's starts, as LEADERBOARD.md says them
    from baselines.evaluation.leaderboard import describe_starts

    assert html.escape(describe_starts(board["task_set"]).strip(", ")) in site.read_text()
    # learned entries carry their training seeds
    learned = [n for n, e in board["entries"].items() if e.get("training_seeds")]
    assert learned, "the committed leaderboard has no learned entry with training_seeds"
    t = parsed.tables["entries"]
    col = t["headers"].index("training seeds")
    for n, cells in zip(t["entries"], t["rows"]):
        assert cells[col] == ",".join(str(s) for s in board["entries"][n].get("training_seeds") or []), n


def test_page_is_self_contained_and_its_figures_are_copied(board, site):
    parsed = _parse(site)
    # no CDN, no external stylesheet: one inline script
    assert [t for t, a in parsed.scripts] == ["script"] and not parsed.scripts[0][1].get("src")
    text = site.read_text()
    assert "http://" not in text.replace('xmlns="http://www.w3.org/2000/svg"', "") and "https://" not in text
    assert parsed.imgs and len(set(parsed.imgs)) == len(parsed.imgs)
    for src in parsed.imgs:
        assert src.startswith("figures/") and (site.parent / src).stat().st_size > 0, src
    names = {Path(s).name for s in parsed.imgs}
    assert "learning_curves.png" in names                                   # learned entries are on the board
    assert {"table2_two_bar_estimates_mass.png", "observer_study.png"} <= names   # estimating entries too
    for n, e in board["entries"].items():
        if len(e.get("training_seeds") or ()) > 1:                          # a study's runs: its own study's figure
            assert e.get("study"), n
            assert all(study_figure_name(e["study"], sc) in names for sc in e["scenarios"]), n
        elif e.get("training_seeds"):                                        # one checkpoint: its eval.csv
            assert f"curve_{n}.svg" in names, n
    copied = (site.parent / "figures/learning_curves.png").read_bytes()
    assert copied == (REPO / "docs/learning_curves.png").read_bytes()
    three = study_figure_name("docs/learning_study/budget_3e6", "two_bar")  # the 3 x 10^6 study's, not the 10^6 one's
    assert three == "learning_study_budget_3e6_two_bar.png" and "learning_study_two_bar.png" in names
    assert (site.parent / "figures" / three).read_bytes() == (REPO / "docs/learning_study/budget_3e6/curves_two_bar.png").read_bytes()


def test_missing_or_malformed_board_is_named(tmp_path, capsys):
    missing = tmp_path / "nope" / "leaderboard.json"
    with pytest.raises(ValueError, match="no such leaderboard file"):
        leaderboard.load_board(missing)
    bad = tmp_path / "leaderboard.json"
    for text, what in [("{not json", "not a readable leaderboard"), ("[1, 2]", "top level is a list"),
                       ('{"task_set": {"tasks": ["a"]}, "entries": {"x": {}}}', "entry 'x' has no 'tasks'"),
                       ('{"task_set": {"tasks": ["a"]}, "entries": {"x": {"tasks": {"b": {}}}}}', "task 'b'"),
                       ('{"task_set": {"tasks": ["a"]}, "entries": {"x": {"tasks": {"a": {"success_rate": 1}}}}}',
                        "a row needs")]:
        bad.write_text(text)
        with pytest.raises(ValueError, match=what) as exc:
            leaderboard.load_board(bad)
        assert str(bad) in str(exc.value)
    # the command line: one line naming the path, exit status 2, nothing written
    for argv in (["--html", str(tmp_path / "site")], ["--marl-eval", str(tmp_path / "m.json")]):
        assert cli_main(["leaderboard", *argv, "--board", str(missing)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(missing) in err and "Traceback" not in err, err
    assert not (tmp_path / "site").exists() and not (tmp_path / "m.json").exists()


# ------------------------------------------------------------------ marl-eval export
def test_marl_eval_export_follows_its_raw_data_format(board, tmp_path):
    out = tmp_path / "marl_eval.json"
    assert cli_main(["leaderboard", "--marl-eval", str(out), "--board", str(BOARD)]) == 0
    data = json.loads(out.read_text())
    scenarios = list(dict.fromkeys(t.split("/")[0] for t in board["task_set"]["tasks"]))
    # one environment a scenario, and one more for the entries of R > 1 training seeds (R runs each)
    multi = {len(e["training_seeds"]) for e in board["entries"].values() if len(e.get("training_seeds") or ()) > 1}
    assert set(data) == {f"coop_aerial_{sc}" for sc in scenarios} | {f"coop_aerial_two_bar_{r}runs" for r in multi}
    assert "two_bar_noise_paper" in data["coop_aerial_two_bar"]
    metric_sets, step_counts = set(), set()
    for env, tasks in data.items():
        run_counts = set()
        for task, algos in tasks.items():
            assert task == task.lower()
            src = next(t for t in board["task_set"]["tasks"] if leaderboard.marl_eval_task(t) == task)
            for algo, runs in algos.items():
                e = board["entries"][algo]
                assert src in e["tasks"]
                seeds = e.get("training_seeds") or [0]
                assert list(runs) == [f"run_{k}" for k in range(len(seeds) if len(seeds) > 1 else 1)], algo
                run_counts.add(len(runs))
                _check_runs(runs, e, src, metric_sets, step_counts)
        assert len(run_counts) == 1, env                        # marl-eval: the same runs in an environment
    every = {(n, t) for n, e in board["entries"].items() for t in e["tasks"]}
    exported = {(a, src) for env in data.values() for task, algos in env.items() for a in algos
                for src in board["task_set"]["tasks"] if leaderboard.marl_eval_task(src) == task}
    assert exported == every
    # what marl-eval's DiagnoseData checks: the same metrics and steps everywhere
    assert metric_sets == {tuple(sorted(leaderboard.MARL_EVAL_METRICS))}
    assert len(step_counts) == 1


def _check_runs(runs, e, src, metric_sets, step_counts):
    """One exported entry's runs of task `src` against its leaderboard row (a multi-seed entry's run k:
    its k-th training seed's own row)."""
    row = e["tasks"][src]
    for k, steps in enumerate(runs.values()):
        rr = list(row["runs"].values())[k] if row.get("runs") else row
        assert list(steps)[-1] == "absolute_metrics"             # marl-eval reads the last step as it
        step_counts.add(len(steps))
        for step, metrics in steps.items():
            if step != "absolute_metrics":
                assert step.startswith("step_") and isinstance(metrics["step_count"], int)
                assert metrics["step_count"] == (e.get("training_timesteps") or 0)
            values = {key: v for key, v in metrics.items() if key != "step_count"}
            metric_sets.add(tuple(sorted(values)))
            assert all(isinstance(v, list) and v and all(isinstance(x, float) for x in v)
                       for v in values.values()), (src, step)
        am = steps["absolute_metrics"]
        assert am["success_rate"] == [rr["success_rate"]] and am["crash_rate"] == [rr["crash_rate"]]
        per = rr.get("per_episode")                               # the rows written since they are kept
        assert am["return"] == (per["return"] if per else [rr["return"]["mean"]])
        assert am["tracking_rmse"] == ([v for v in per["tracking_rmse"] if v is not None] if per
                                       else [rr["tracking_rmse"]["mean"]])


def test_marl_eval_export_reads_in_marl_eval(board):
    """marl-eval's own checks and processing, where it is importable (not a project dependency:
    `pip install --no-deps --target DIR id-marl-eval colorama`, then PYTHONPATH=DIR)."""
    pytest.importorskip("marl_eval", reason="marl-eval (id-marl-eval) is not installed")
    from marl_eval.utils import data_processing_utils as dpu
    from marl_eval.utils.diagnose_data_errors import DiagnoseData

    raw, _ = leaderboard.marl_eval_export(board)
    report = DiagnoseData(json.loads(json.dumps(raw))).check_data()
    assert set(report) == set(raw)
    for env, checks in report.items():
        assert all(checks.values()), (env, checks)
    proc = dpu.data_process_pipeline(raw_data=json.loads(json.dumps(raw)), metrics_to_normalize=["return"])
    assert "extra" in proc, "marl-eval's pipeline refused the export"
    for env in raw:  # create_matrices_for_rliable rewrites the processed data's "extra" for its env
        proc = dpu.data_process_pipeline(raw_data=json.loads(json.dumps(raw)), metrics_to_normalize=["return"])
        by_metric, _ = dpu.create_matrices_for_rliable(data_dictionary=proc, environment_name=env,
                                                       metrics_to_normalize=["return"])
        tasks = [t for t in board["task_set"]["tasks"] if leaderboard.marl_eval_task(t) in raw[env]]
        success = by_metric["mean_success_rate"]
        assert set(success) == set(raw[env][leaderboard.marl_eval_task(tasks[0])])
        for n, m in success.items():
            row = {t: board["entries"][n]["tasks"][t] for t in tasks}
            runs = [list(r["runs"].values()) if r.get("runs") else [r] for r in row.values()]
            assert m.shape == (len(runs[0]), len(tasks))                   # runs x tasks
            assert m.T.tolist() == [[rr["success_rate"] for rr in per_task] for per_task in runs], n


def test_marl_eval_export_lists_the_episodes_where_the_row_has_them(board):
    b = json.loads(json.dumps(board))
    task = b["task_set"]["tasks"][0]
    name = next(iter(b["entries"]))
    row = b["entries"][name]["tasks"][task]
    row["per_episode"] = {"seed": [0, 1, 2], "return": [1.0, 2.5, 3.0], "success": [True, False, True],
                          "tracking_rmse": [0.1, None, 0.3]}
    data, notes = leaderboard.marl_eval_export(b)
    (run,) = data[f"coop_aerial_{task.split('/')[0]}"][leaderboard.marl_eval_task(task)][name].values()
    assert run["absolute_metrics"]["return"] == [1.0, 2.5, 3.0]
    assert run["absolute_metrics"]["tracking_rmse"] == [0.1, 0.3]           # a None is left out
    assert run["absolute_metrics"]["success_rate"] == [row["success_rate"]]
    assert not any("per-episode" in n for n in notes)
    del b["entries"][name]["tasks"][task]
    assert any(repr(name) in n and task in n for n in leaderboard.marl_eval_export(b)[1])


def test_task_row_keeps_the_episodes_values():
    res = {"success_rate": 0.5, "tracking_rmse": {"mean": 0.2, "std": 0.1}, "return": {"mean": 2.0, "std": 1.0},
           "crash_rate": 0.5, "estimators": {}, "episode_wall_time_s": 3.0, "episodes": 2}
    recs = [{"index": 0, "return": 1.0, "success": True, "tracking_rmse": 0.1},
            {"index": 1, "return": 3.0, "success": False, "tracking_rmse": 0.3}]
    row = leaderboard._task_row(res, recs)
    assert row["per_episode"] == {"seed": [0, 1], "return": [1.0, 3.0], "success": [True, False],
                                  "tracking_rmse": [0.1, 0.3]}
    assert "per_episode" not in leaderboard._task_row(res)


# ------------------------------------------------------------------ training seeds
def test_checkpoint_metadata_of_the_shipped_agents():
    m = leaderboard.checkpoint_metadata("agents.entries:random_residual_ppo_plain")
    assert m["checkpoint"] == "agents/checkpoints/random_plain_s0" and m["training_seeds"] == [0]
    meta = json.loads((REPO / "agents/checkpoints/random_plain_s0/throughput.json").read_text())
    assert m["training_timesteps"] == meta["timesteps"]
    m = leaderboard.checkpoint_metadata("sb3:agents/checkpoints/two_bar_est_s1/model.zip")
    assert m["checkpoint"] == "agents/checkpoints/two_bar_est_s1" and m["training_seeds"] == [1]
    assert leaderboard.checkpoint_metadata("agents.entries:two_bar_residual_ppo_plain_seed1")["training_seeds"] == [1]
    for scripted in ("paper", "random", "baselines.evaluation.policies:RandomPolicy"):
        assert leaderboard.checkpoint_metadata(scripted) == {}


def test_refresh_metadata_adds_only_the_metadata_and_the_committed_file_is_up_to_date(tmp_path):
    committed = BOARD.read_text()
    f = tmp_path / "leaderboard.json"
    f.write_text(committed)
    _, changed = leaderboard.refresh_metadata(f)
    assert changed == [] and f.read_text() == committed                 # already refreshed: nothing moves
    # the file as it was before: no metadata keys (no study folders); refreshing restores the committed file byte for byte
    old = json.loads(committed)
    assert "study" in leaderboard.METADATA_KEYS and any(e.get("study") for e in old["entries"].values())
    for e in old["entries"].values():
        for k in leaderboard.METADATA_KEYS:
            e.pop(k, None)
    f.write_text(json.dumps(old, indent=1))
    _, changed = leaderboard.refresh_metadata(f)
    assert changed and set(changed) == {n for n, e in json.loads(committed)["entries"].items()
                                        if e.get("training_seeds")}
    assert f.read_text() == committed
    first = f.read_bytes()
    assert leaderboard.refresh_metadata(f)[1] == [] and f.read_bytes() == first


# ------------------------------------------------------------------ the page in a real browser
def _driver(user_data_dir: str):
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (the test extra)")
    from selenium.webdriver.chrome.service import Service

    for p in (CHROMIUM, CHROMEDRIVER):
        if not p.is_file():
            pytest.skip(f"{p} is absent (Debian packages chromium, chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for a in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--window-size=1400,1000", f"--user-data-dir={user_data_dir}"):
        opts.add_argument(a)
    # the driver's path given: Selenium Manager downloads nothing
    return webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)


def test_the_page_in_headless_chromium(board, site, monkeypatch):
    monkeypatch.setenv("SE_OFFLINE", "true")
    from_js = ("return Array.from(document.querySelectorAll(arguments[0]))"
               ".map(function (r) {return r.getAttribute('data-entry');});")
    udd = tempfile.mkdtemp(prefix="coop-aerial-chromium-")
    try:
        drv = _driver(udd)
        try:
            drv.get(site.as_uri())
            assert drv.execute_script("return document.readyState") == "complete"
            assert drv.title.startswith("coop-aerial leaderboard")
            assert drv.execute_script(from_js, "#entries tbody tr") == list(board["entries"])
            for k, task in enumerate(board["task_set"]["tasks"]):
                rows = f"#task-{k} tbody tr"
                shown = drv.execute_script(from_js, rows)
                assert shown == _default_order(board, task)
                assert set(shown) == {n for n, e in board["entries"].items() if task in e["tasks"]}
            # click a header: the rows sort by it; again: reversed
            from selenium.webdriver.common.by import By

            task = board["task_set"]["tasks"][1]
            ths = drv.find_elements(By.CSS_SELECTOR, "#task-1 thead th")
            col = [t.text.strip() for t in ths].index("return")
            by_return = sorted(_default_order(board, task),
                               key=lambda n: board["entries"][n]["tasks"][task]["return"]["mean"])
            before = drv.execute_script(from_js, "#task-1 tbody tr")
            assert before != by_return
            ths[col].click()
            assert drv.execute_script(from_js, "#task-1 tbody tr") == by_return
            assert ths[col].get_attribute("aria-sort") == "ascending"
            ths[col].click()
            assert drv.execute_script(from_js, "#task-1 tbody tr") == by_return[::-1]
            ths[0].click()                                                       # a text column
            assert drv.execute_script(from_js, "#task-1 tbody tr") == sorted(before)
            # every image loaded
            imgs = drv.execute_script("return Array.from(document.images).map(function (i) "
                                      "{return [i.getAttribute('src'), i.complete, i.naturalWidth];});")
            assert len(imgs) == len(_parse(site).imgs) > 0
            assert all(done and width > 0 for _, done, width in imgs), [i for i in imgs if not (i[1] and i[2] > 0)]
        finally:
            drv.quit()
    finally:
        shutil.rmtree(udd, ignore_errors=True)
