"""Figures and videos: GIF frame delays, circular means of headings, estimates plotted from when
they are valid, titles naming scenario / policy / noise / seed, labelled phase lines, equal 3-D axes,
and the two named tracking RMSEs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"
REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("fps,delay_ms", [(10.0, 100), (4, 250), (50.0, 20)])
def test_gif_frame_delays_follow_fps(tmp_path, fps, delay_ms):
    """imageio reads `duration` in milliseconds: 1/fps seconds gave every frame a delay of 0."""
    pytest.importorskip("imageio")
    from PIL import Image

    from coop_aerial_env.envs.rendering import write_video

    frames = [np.full((6, 8, 3), 40 * k, np.uint8) for k in range(4)]
    path = write_video(frames, tmp_path / "v.gif", fps=fps)
    with Image.open(path) as im:
        delays = []
        for k in range(im.n_frames):
            im.seek(k)
            delays.append(im.info["duration"])
    assert delays == [delay_ms] * 4


@pytest.mark.parametrize("fps", [0, -1.0, float("nan"), float("inf"), True])
def test_write_video_refuses_a_bad_fps(tmp_path, fps):
    pytest.importorskip("imageio")
    from coop_aerial_env.envs.rendering import write_video

    with pytest.raises(ValueError, match="fps must be a finite number > 0"):
        write_video([np.zeros((4, 4, 3), np.uint8)], tmp_path / "v.gif", fps=fps)


# ------------------------------------------------------------------ figures of a run, and demo's
SHORT = str(DATA / "short_hover.toml")


@pytest.fixture
def captured_figures(monkeypatch):
    """Every matplotlib figure saved during the test (Figure.savefig still writes the file)."""
    pytest.importorskip("matplotlib")
    from matplotlib.figure import Figure

    figs = []
    original = Figure.savefig

    def savefig(self, *a, **k):
        figs.append(self)
        return original(self, *a, **k)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return figs


def _titles(fig) -> str:
    return " ".join([fig._suptitle.get_text() if fig._suptitle else ""] + [ax.get_title() for ax in fig.axes])


def _legend_texts(ax) -> list[str]:
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg else []


def _assert_equal_3d(fig):
    ax3 = [ax for ax in fig.axes if ax.name == "3d"]
    assert ax3, "no 3-D panel"
    for ax in ax3:
        spans = [np.diff(ax.get_xlim())[0], np.diff(ax.get_ylim())[0], np.diff(ax.get_zlim())[0]]
        assert spans == pytest.approx([spans[0]] * 3)
        assert tuple(ax.get_box_aspect() / ax.get_box_aspect()[0]) == pytest.approx((1, 1, 1))


def test_circular_mean_and_std():
    from baselines.evaluation import metrics

    assert abs(metrics.circular_mean([np.pi - 0.1, -np.pi + 0.1])) == pytest.approx(np.pi)
    assert metrics.circular_mean([0.2, 0.4, np.nan]) == pytest.approx(0.3)
    runs = np.array([[np.pi - 0.05, 0.1], [-np.pi + 0.05, np.nan]])
    np.testing.assert_allclose(np.abs(metrics.circular_mean(runs, axis=0)), [np.pi, 0.1])
    assert metrics.circular_std([0.1, -0.1]) == pytest.approx(0.1, rel=0.01)
    assert np.isnan(metrics.circular_mean([np.nan]))


def _fake_run(out: Path, heading_true: list[float], heading_est: list[float]):
    """A finished two-episode folder whose series are synthetic: 2 agents, 11 samples over 2 s."""
    from baselines.evaluation.runner import EvalConfig, _atomic_npz

    (out / "episodes").mkdir(parents=True)
    t = np.linspace(0.0, 2.0, 11)
    records = []
    for k, (true, est) in enumerate(zip(heading_true, heading_est)):
        h_true = np.zeros((len(t), 2, 2)); h_true[:, 0, 1] = true
        h_est = np.full((len(t), 2, 2), np.nan); h_est[3:, 0, 1] = est   # valid from sample 3
        pay = np.column_stack([t, 0.1 * t, 0.6 + 0 * t])
        _atomic_npz(out / "episodes" / f"ep_{k:05d}.npz",
                    {"t": t, "payload": pay, "desired": pay + 0.01, "est/heading_paper": h_est,
                     "true/heading": h_true})
        records.append({"index": k, "seed": 7 + k})
    config = EvalConfig(scenario=SHORT, policy="random", estimators=("heading_paper",), episodes=2, seed=7,
                        t_eval=1.5)
    return config, records


def test_evaluate_figures_average_headings_on_the_circle(tmp_path, captured_figures):
    """Two runs whose true heading is +pi - 0.05 and -pi + 0.05 rad: the mean is pi, not 0."""
    from baselines.evaluation.figures import write_figures

    out = tmp_path / "run"
    config, records = _fake_run(out, [np.pi - 0.05, -np.pi + 0.05], [np.pi - 0.1, -np.pi + 0.1])
    write_figures(out, config, records)
    fig = next(f for f in captured_figures if "heading" in _titles(f))
    ax = fig.axes[0]
    lines = {ln.get_label(): np.asarray(ln.get_ydata(), float) for ln in ax.get_lines()}
    np.testing.assert_allclose(np.abs(lines["true"]), np.pi, atol=1e-9)
    est = lines["heading_paper"]
    assert np.isnan(est[:3]).all()                                   # not valid yet: not drawn (not 0)
    np.testing.assert_allclose(np.abs(est[3:]), np.pi, atol=1e-9)


def test_evaluate_figures_titles_lines_and_3d_aspect(tmp_path, captured_figures):
    from baselines.evaluation.figures import write_figures

    out = tmp_path / "run"
    config, records = _fake_run(out, [0.1, 0.2], [0.1, 0.2])
    written = write_figures(out, config, records)
    assert {p.name for p in written} == {"flight.png", "tracking_error.png", "estimates_heading.png"}
    assert len(captured_figures) == 3
    for fig in captured_figures:
        text = _titles(fig)
        for needle in ("short_hover", "policy random", "noise paper", "seeds 7..8"):
            assert needle in text, (needle, text)
    _assert_equal_3d(captured_figures[0])
    legend = _legend_texts(captured_figures[1].axes[0])
    assert "end of PE phase (1 s)" in legend and "metric window from 1.5 s" in legend


def test_demo_plots_estimates_from_when_valid_and_names_both_rmses(tmp_path, captured_figures, capsys):
    """The leader's mass estimate is NaN (not drawn) until its estimator reports it valid; it was drawn
    as 0 kg. The figure's title names scenario, policy, noise and seed; 3-D axes equal; PE line labelled."""
    from coop_aerial_env import cli

    code = cli.main(["demo", "--scenario", SHORT, "--noise", "none", "--seed", "3", "--no-video",
                     "--out", str(tmp_path / "demo")])
    printed = capsys.readouterr().out
    assert code == 0
    assert "over the whole episode" in printed and "after the PE phase (t >= 1 s" in printed
    fig = next(f for f in captured_figures if f._suptitle is not None)
    title = fig._suptitle.get_text()
    for needle in ("short_hover", "policy paper", "noise none", "seed 3"):
        assert needle in title, (needle, title)
    _assert_equal_3d(fig)
    mass_ax = next(ax for ax in fig.axes if ax.get_ylabel() == "payload mass [kg]")
    assert "end of PE phase (1 s)" in _legend_texts(mass_ax)
    mass = np.asarray(mass_ax.get_lines()[0].get_ydata(), float)
    assert np.isnan(mass[0]) and np.isfinite(mass[-1]) and abs(mass[-1] - 0.5) < 0.05
    assert not np.any(mass[np.isfinite(mass)] == 0.0)               # never plotted as 0 kg
    assert (tmp_path / "demo" / "flight.png").stat().st_size > 1000


def test_tracking_rmse_is_named_in_every_table():
    from baselines.evaluation.leaderboard import format_leaderboard
    from baselines.evaluation.results import markdown_table
    from baselines.mission_check import markdown

    board = json.loads((REPO / "leaderboard.json").read_text())   # the committed results still read
    assert "tracking RMSE, whole episode [m]" in format_leaderboard(board)
    res = {"scenario": "two_bar", "policy": "p", "action_mode": "thrust", "noise": "paper", "episodes": 1, "seed": 0,
           "estimators": {}, "tracking_rmse": {"mean": 0.1, "std": 0.0}, "success_rate": 1.0,
           "return": {"mean": 1.0, "std": 0.0}}
    assert "payload tracking RMSE (whole episode) 0.1000" in markdown_table(res)
    assert "tracking RMSE after PE (m)" in markdown([])


def test_every_table_names_its_grasp_model(tmp_path):
    """Each tool's output says which grasp model flew it; results written before the option existed
    (no grasp key) read as "constraint", release 0.1's default."""
    from baselines import mission_check, observer_study
    from baselines.evaluation import table2
    from baselines.evaluation.results import markdown_table

    res = {"scenario": "two_bar", "policy": "p", "action_mode": "thrust", "noise": "paper", "episodes": 1, "seed": 0,
           "estimators": {}, "tracking_rmse": {"mean": 0.1, "std": 0.0}, "success_rate": 1.0,
           "return": {"mean": 1.0, "std": 0.0}}
    assert "/ grasp constraint /" in markdown_table(res)
    assert "/ grasp tree /" in markdown_table({**res, "grasp": "tree"})
    meta = {"episodes": 30, "noise": "paper", "action_mode": "thrust", "policy": "improved", "frames": "local",
            "t_eval": 10.0, "wall_time_s": 1.0, "workers": 2, "machine": {"processor": "cpu", "cpus": 2}}
    assert "grasp constraint" in table2.format_table([], meta).splitlines()[0]
    assert "grasp tree" in table2.format_table([], {**meta, "grasp": "tree"}).splitlines()[0]
    # mission-check: release 0.1's log (no grasp key; its first rows kept in tests/data) reads as
    # constraint, the committed re-run (issue 16) as tree; a new row names its model
    old = mission_check.load_log(REPO / "tests" / "data" / "mission_check_v1.jsonl")
    assert {r.grasp for r in old} == {"constraint"} and len(old) == 4
    assert {r.grasp for r in mission_check.load_log(REPO / "docs" / "mission_check_30.jsonl")} == {"tree"}
    rows = mission_check.summarise(old[:1] + [dataclasses.replace(old[0], grasp="tree")])
    assert [r["grasp"] for r in rows] == ["constraint", "tree"]         # the models are never pooled
    table = mission_check.markdown(rows)
    assert "| variant | grasp |" in table and "| constraint |" in table and "| tree |" in table
    settings = observer_study.StudySettings()
    assert settings.grasp == "tree"
    empty = observer_study.StudyResult([], [], settings, 0.0, {}, {})
    assert observer_study.format_table(empty).startswith("Grasp model `tree`.")
    with pytest.raises(ValueError, match="grasp"):
        observer_study.StudySettings(grasp="glue")
