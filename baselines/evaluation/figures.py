"""Figures of an evaluation run, from the episodes' stored series (like the paper's Figs. 6-9).

- `flight.png`: the 3-D payload path of every episode against the desired path (world, m).
- `tracking_error.png`: payload position error |p_o - p_d| (m) over time, Monte Carlo mean and the
  10-90 % band over the episodes.
- `estimates_<quantity>.png`: every method's estimate by the leader (agent 0; for rho and heading
  its estimates of each other agent j, rho^0_j in its gripper frame) over time, Monte Carlo mean
  and +-1 std band, against the true value (dashed). Steps where an estimate is not valid are left out
  (NaN: a line starts where the estimate becomes valid). Headings (rad) are averaged on the circle
  (`metrics.circular_mean`, the band +- the circular std), so that +pi and -pi average to pi, not 0.

Every figure's title names the scenario, the policy, the noise, the grasp model and the seeds; the vertical lines are
labelled (dashed: the end of the PE phase; dotted: the metric window's start t_eval); the 3-D panel
has equal axes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from baselines.evaluation import metrics
from baselines.evaluation.episode import COMPONENTS

__all__ = ["write_figures", "estimate_series", "mark_phases", "set_equal_3d"]

_UNITS = {"mass": "kg", "com": "m", "rho": "m", "heading": "rad", "shares": "-"}


def _stack(series: list[np.ndarray], length: int) -> np.ndarray:
    """Pad the episodes' (K_e, ...) arrays with NaN to a common length (crashed episodes end early)."""
    shape = next((s.shape[1:] for s in series if s.ndim >= 1 and len(s)), ())
    out = np.full((len(series), length) + shape, np.nan)
    for k, s in enumerate(series):
        if len(s):
            out[k, :len(s)] = s
    return out


def _mean_spread(runs: np.ndarray, spread: str = "std", angle: bool = False):
    """(mean, lo, hi) over the runs (axis 0), NaN where no run has a value. angle: radians, the
    circular mean wrapped to (-pi, pi] and +- the circular std."""
    import warnings

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if angle:
            mean = metrics.circular_mean(runs, axis=0)
            sd = metrics.circular_std(runs, axis=0)
            return mean, mean - sd, mean + sd
        mean = np.nanmean(runs, axis=0)
        if spread == "std":
            sd = np.nanstd(runs, axis=0)
            return mean, mean - sd, mean + sd
        return mean, np.nanpercentile(runs, 10, axis=0), np.nanpercentile(runs, 90, axis=0)


def _band(ax, t, runs, color, label, spread="std", angle: bool = False):
    mean, lo, hi = _mean_spread(runs, spread, angle)
    ax.plot(t, mean, color=color, lw=1.2, label=label)
    ax.fill_between(t, lo, hi, color=color, alpha=0.2, lw=0)


def set_equal_3d(ax, *point_sets) -> None:
    """Equal scale on the three axes of a 3-D panel: a cube around every point of `point_sets`
    ((..., 3) arrays, m; non-finite rows ignored)."""
    pts = np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in point_sets])
    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts):
        return
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    mid, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 0.05)
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_box_aspect((1, 1, 1))


def mark_phases(ax, pe_duration: float, t_eval: "float | None" = None) -> None:
    """Labelled vertical lines: the end of the PE phase and, if given, the start of the metric window."""
    ax.axvline(pe_duration, color="k", lw=0.6, ls="--", label=f"end of PE phase ({pe_duration:g} s)")
    if t_eval is not None and abs(t_eval - pe_duration) > 1e-9:
        ax.axvline(t_eval, color="k", lw=0.6, ls=":", label=f"metric window from {t_eval:g} s")


def _seeds(records: list[dict]) -> str:
    seeds = sorted(int(r["seed"]) for r in records)
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {seeds[0]}..{seeds[-1]}"
    return "seeds " + ", ".join(map(str, seeds))


def write_figures(out: "str | Path", config, records: list[dict]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from baselines.evaluation.runner import load_series
    from coop_aerial_env.estimation import registry

    out = Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    series = [load_series(out, r["index"]) for r in records]
    if not series:
        return []
    longest = max(range(len(series)), key=lambda k: len(series[k]["t"]))
    t = series[longest]["t"]
    length = len(t)
    from baselines.evaluation.runner import FAMILY, config_mission

    pe = config_mission(config).pe_duration
    family = config.scenario == FAMILY  # a team of its own per episode: N differs
    title = (f"{Path(str(config.scenario)).stem}, policy {config.policy}, noise {config.noise}, "
             f"grasp {getattr(config, 'grasp', 'constraint')}, {len(series)} runs ({_seeds(records)})")
    written = []

    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*series[longest]["desired"].T, "r--", lw=1.5, label="desired")
    for k, s in enumerate(series):
        ax.plot(*s["payload"].T, color="tab:blue", lw=0.6, alpha=0.5, label="payload (each run)" if k == 0 else None)
    ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]"); ax.set_zlabel("z [m]")
    set_equal_3d(ax, series[longest]["desired"], *(s["payload"] for s in series))
    ax.set_title(f"3-D flight (equal axes)\n{title}", fontsize=9)  # two lines: a long title is not clipped
    ax.legend(fontsize=8)
    written.append(_save(fig, fig_dir / "flight.png", plt))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    err = _stack([np.linalg.norm(s["payload"] - s["desired"], axis=1) for s in series], length)
    _band(ax, t, err, "tab:blue", "|p_o - p_d| (mean, 10-90 %)", spread="pct")
    mark_phases(ax, pe, config.t_eval)
    ax.set_xlabel("t [s]"); ax.set_ylabel("payload position error [m]"); ax.grid(True); ax.legend(fontsize=8)
    ax.set_title(f"tracking error: {title}", fontsize=9)
    written.append(_save(fig, fig_dir / "tracking_error.png", plt))

    by_q: dict = {}
    for m in config.estimators:
        by_q.setdefault(registry.get(m).quantity, []).append(m)
    for q, methods in by_q.items():
        per_target = q in ("rho", "heading", "shares")  # a panel per other agent j; mass and COM: the leader's
        if family and per_target:
            continue  # the family's teams have different N
        comps = COMPONENTS[q]
        truth, ests = estimate_series(series, q, methods, length, errors=family)
        n_agents = truth.shape[2]
        # panels: (target j, component) for rho/heading/shares, components for mass/com
        if per_target:
            targets = [j for j in range(n_agents) if q == "shares" or j != 0]
        else:
            targets = [None]
        panels = [(j, c) for j in targets for c in comps]
        cols = len(comps)
        rows = len(targets)
        fig, axes = plt.subplots(rows, cols, figsize=(max(8.0, 4.2 * cols), 3.0 * rows + 0.6), squeeze=False)
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for (j, (comp, axis)), ax in zip(panels, axes.ravel()):
            def pick(a):   # a: (E, K, N, ...) -> (E, K), agent 0's value
                v = a[:, :, 0]
                if j is not None:
                    v = v[:, :, j]
                return v if axis is None else v[..., axis]
            for c, m in enumerate(methods):
                _band(ax, t, pick(ests[m]), colors[c % len(colors)], m, angle=(q == "heading"))
            ax.plot(t, _mean_spread(pick(truth), angle=(q == "heading"))[0], "r--", lw=1.0,
                    label="true" if not family else "no error")
            mark_phases(ax, pe, config.t_eval)
            name = comp if j is None else (f"{comp} (0->{j})" if q != "shares" else f"c_{j}")
            ax.set_title(name, fontsize=9)
            ax.set_xlabel("t [s]"); ax.set_ylabel(f"[{_UNITS[q]}]" if not family else f"estimate - true [{_UNITS[q]}]")
            ax.grid(True)
        axes.ravel()[0].legend(fontsize=7)
        what = f"{q} estimates" if not family else f"{q} estimate errors (each run's own payload)"
        fig.suptitle(f"{what} by the leader (mean +- std over runs)\n{title}", fontsize=9)
        written.append(_save(fig, fig_dir / f"estimates_{q}.png", plt))
    return written


def estimate_series(series: list, q: str, methods, length: int, errors: bool = False):
    """(truth, {method: estimates}) of quantity q over the runs, (E, K, N, ...) arrays stacked to
    `length` steps: every agent's for the per-target quantities (rho, heading, shares), the leader's
    (agent 0) for mass and COM. errors: each estimate minus its run's truth, and the truth 0 - the
    randomised family's runs each carry their own payload, so a band over their raw estimates would
    mix different masses; over their errors it says how well each run's own payload is estimated."""
    per_target = q in ("rho", "heading", "shares")
    lead = (lambda a: a) if per_target else (lambda a: a[:, :1])
    truth = _stack([lead(s[f"true/{q}"]) for s in series], length)
    ests = {m: _stack([lead(s[f"est/{m}"]) for s in series], length) for m in methods}
    if errors:
        ests = {m: e - truth for m, e in ests.items()}
        if q == "heading":
            ests = {m: (e + np.pi) % (2 * np.pi) - np.pi for m, e in ests.items()}
        truth = np.zeros_like(truth)
    return truth, ests


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)
    return path
