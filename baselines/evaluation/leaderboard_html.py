"""The leaderboard as one static HTML page: `coop-aerial leaderboard --html DIR`.

Renders a leaderboard dict (`leaderboard.load_board` of the committed `leaderboard.json`; nothing is
flown) into `DIR/index.html` with the figures copied into `DIR/figures/`. The page needs no server
and no network (opened as file://): its CSS and its sorting script (plain JavaScript, a click on a
column header sorts the rows; a second click reverses) are inline.

Sections: the task set; the entries (policy, estimators, scenarios, and for learned entries their
checkpoint, training seeds and training timesteps); one table a task with every entry's control
metrics (success rate, tracking RMSE [m], team return mean/std/IQM with its 95 % bootstrap interval,
crash rate, wall time [s]) and, beside them, the E_ae of the entry's estimators (one column a
component, in its unit: mass kg, com/rho m, heading rad, shares -; the method in the cell); the
figures: the agents' learning curves (docs/learning_curves.png, and a curve a learned entry drawn
from its checkpoint's eval.csv), the Table 2 re-run's estimate plots (docs/table2/<scenario>/,
shown when an entry estimates) and the observer study (docs/observer_study.png, when an entry runs
a mass observer). The figures other than the checkpoint curves come from their own runs (their
captions say which), not from the leaderboard's episodes.
"""

from __future__ import annotations

import csv
import html
import json
import shutil
from pathlib import Path

from baselines.evaluation.leaderboard import describe_starts

__all__ = ["render_html", "write_html", "entry_kind"]

REPO_ROOT = Path(__file__).resolve().parents[2]
UNITS = {"mass": "kg", "com_x": "m", "com_y": "m", "rho_x": "m", "rho_y": "m", "rho_z": "m", "heading": "rad",
         "shares": "-"}
COMPONENT_ORDER = ("mass", "com_x", "com_y", "rho_x", "rho_y", "rho_z", "heading", "shares")
MASS_OBSERVERS = ("mass_paper", "mass_first_order")


def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _num(x, digits: int) -> tuple[str, str]:
    """(data-v, shown text) of a number or None."""
    if x is None or isinstance(x, bool) or not isinstance(x, (int, float)):
        return "", "&ndash;"
    return repr(float(x)), f"{x:.{digits}f}"


def _td(x, digits: int, extra: str = "") -> str:
    v, text = _num(x, digits)
    return f'<td class="num" data-v="{v}">{text}{extra}</td>'


def _td_text(text, sort_value=None) -> str:
    sv = text if sort_value is None else sort_value
    return f'<td data-v="{_e(sv)}">{_e(text)}</td>'


def entry_kind(e: dict) -> str:
    if e.get("privileged"):
        return "privileged reference"
    if e.get("training_seeds"):
        return "learned"
    return "scripted" if e.get("policy") not in ("random",) else "random"


def _sortable(table_id: str, headers: list[tuple[str, str, str]], rows: list[str], caption: str = "") -> str:
    """headers: (label, type 'number'|'text', title)."""
    ths = "".join(f'<th data-type="{t}" title="{_e(title or label)}" tabindex="0">{_e(label)}</th>'
                  for label, t, title in headers)
    cap = f"<caption>{caption}</caption>" if caption else ""
    return (f'<div class="wrap"><table class="sortable" id="{_e(table_id)}">{cap}<thead><tr>{ths}</tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table></div>')


def _entries_table(board: dict) -> str:
    headers = [("entry", "text", ""), ("kind", "text", "learned / scripted / random / privileged reference"),
               ("description", "text", ""), ("policy", "text", "the policy spec"),
               ("estimators", "text", "registry names scored for the entry"), ("scenarios", "text", ""),
               ("training seeds", "text", "from the checkpoint's coop_aerial.json"),
               ("training timesteps", "number", "SB3 timesteps (slot steps), from coop_aerial.json"),
               ("checkpoint", "text", ""), ("evaluated", "text", "UTC"),
               ("wall time [s]", "number", "sum of the episodes' wall times over the entry's tasks"),
               ("git", "text", "the commit the entry was evaluated at")]
    rows = []
    for i, (name, e) in enumerate(board["entries"].items()):
        seeds = e.get("training_seeds")
        rows.append(f'<tr data-i="{i}" data-entry="{_e(name)}">' + "".join([
            _td_text(name), _td_text(entry_kind(e)), _td_text(e.get("description", "")), _td_text(e.get("policy", "")),
            _td_text(", ".join(e.get("estimators", [])) or "-"), _td_text(", ".join(e.get("scenarios", [])) or "-"),
            _td_text(", ".join(str(s) for s in seeds) if seeds else "-", ",".join(str(s) for s in seeds or [])),
            _td(e.get("training_timesteps"), 0), _td_text(e.get("checkpoint") or "-", e.get("checkpoint") or ""),
            _td_text(e.get("evaluated_at", "-")), _td(e.get("wall_time_s"), 0),
            _td_text((e.get("versions") or {}).get("git") or "-")]) + "</tr>")
    return _sortable("entries", headers, rows)


def _task_table(board: dict, task: str, k: int) -> str:
    entries = board["entries"]
    rows_in = [(n, e, e["tasks"][task]) for n, e in entries.items() if task in e["tasks"]]
    rows_in.sort(key=lambda r: (-r[2]["success_rate"], -(r[2]["return"].get("iqm") or -1e9)))
    comps = [c for c in COMPONENT_ORDER if any(c in cs for _, _, r in rows_in for cs in r["estimators"].values())]
    comps += sorted({c for _, _, r in rows_in for cs in r["estimators"].values() for c in cs} - set(comps))
    ci = "IQM: 95 % seeded bootstrap interval"
    headers = [("entry", "text", ""),
               ("success", "number", "payload within 0.1 m of the goal at the end, no crash"),
               ("RMSE [m]", "number", "tracking RMSE: payload position error, RMS over the whole flown episode; "
                "mean over episodes"),
               ("RMSE std", "number", "tracking RMSE [m], std over episodes"),
               ("return", "number", "team return: sum over steps of the mean reward over agents; mean over episodes"),
               ("return std", "number", "std over episodes"),
               ("IQM", "number", "return: interquartile mean over episodes"),
               ("CI low", "number", ci), ("CI high", "number", ci), ("crash", "number", "crash rate"),
               ("wall [s]", "number", "sum of the episodes' wall times (a shared machine: it measures the load too)")]
    headers += [(f"E_ae {c} [{UNITS.get(c, '?')}]", "number",
                 f"mean over episodes of the absolute error of {c}, t >= t_eval; the method is named in the cell")
                for c in comps]
    rows = []
    for i, (n, e, r) in enumerate(rows_in):
        label = n + (" (privileged)" if e.get("privileged") else "")
        ret, rmse = r["return"], r["tracking_rmse"]
        ci = ret.get("iqm_ci95") or [None, None]
        cells = [_td_text(label, n), _td(r["success_rate"], 2), _td(rmse.get("mean"), 3), _td(rmse.get("std"), 3),
                 _td(ret.get("mean"), 1), _td(ret.get("std"), 1), _td(ret.get("iqm"), 1), _td(ci[0], 1),
                 _td(ci[1], 1), _td(r.get("crash_rate"), 2), _td(r.get("wall_time_s"), 0)]
        for c in comps:
            found = [(m, cs[c]) for m, cs in r["estimators"].items() if c in cs]
            if not found:
                cells.append('<td class="num" data-v="">&ndash;</td>')
                continue
            m, v = found[0]
            more = "".join(f'<br><span class="method">{_e(m2)}: {_num(v2.get("E_ae"), 4)[1]}</span>'
                           for m2, v2 in found[1:])
            cells.append(_td(v.get("E_ae"), 4, f'<br><span class="method">{_e(m)}</span>{more}'))
        rows.append(f'<tr data-i="{i}" data-entry="{_e(n)}">{"".join(cells)}</tr>')
    return _sortable(f"task-{k}", headers, rows)


# ------------------------------------------------------------------ figures
def _curve_svg(eval_csv: Path, title: str) -> str | None:
    """An SVG of a checkpoint's evaluation curve (eval.csv: timesteps, mean_return +- std_return), or
    None if the file has no usable rows."""
    try:
        with open(eval_csv, newline="") as f:
            pts = [(float(r["timesteps"]), float(r["mean_return"]), float(r.get("std_return") or 0.0))
                   for r in csv.DictReader(f)]
    except (OSError, KeyError, ValueError):
        return None
    if not pts:
        return None
    W, H, L, R, T, B = 480, 300, 70, 20, 34, 46
    xs = [p[0] for p in pts]
    lo = min(p[1] - p[2] for p in pts)
    hi = max(p[1] + p[2] for p in pts)
    x0, x1 = 0.0, max(xs) * 1.05 or 1.0
    pad = (hi - lo) * 0.15 or max(abs(hi), 1.0) * 0.05
    y0, y1 = lo - pad, hi + pad

    def X(x):
        return L + (x - x0) / (x1 - x0) * (W - L - R)

    def Y(y):
        return H - B - (y - y0) / (y1 - y0) * (H - T - B)

    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" '
             'font-family="sans-serif" font-size="11">',
             f'<rect width="{W}" height="{H}" fill="white"/>',
             f'<text x="{W / 2}" y="18" text-anchor="middle" font-size="13">{_e(title)}</text>',
             f'<line x1="{L}" y1="{H - B}" x2="{W - R}" y2="{H - B}" stroke="black"/>',
             f'<line x1="{L}" y1="{T}" x2="{L}" y2="{H - B}" stroke="black"/>']
    for k in range(5):
        yv = y0 + (y1 - y0) * k / 4
        parts.append(f'<line x1="{L - 4}" y1="{Y(yv):.1f}" x2="{L}" y2="{Y(yv):.1f}" stroke="black"/>'
                     f'<text x="{L - 6}" y="{Y(yv) + 4:.1f}" text-anchor="end">{yv:.0f}</text>')
        xv = x0 + (x1 - x0) * k / 4
        parts.append(f'<line x1="{X(xv):.1f}" y1="{H - B}" x2="{X(xv):.1f}" y2="{H - B + 4}" stroke="black"/>'
                     f'<text x="{X(xv):.1f}" y="{H - B + 16}" text-anchor="middle">{xv:.0f}</text>')
    parts.append(f'<text x="{(L + W - R) / 2}" y="{H - 8}" text-anchor="middle">training timesteps (slot steps)</text>')
    parts.append(f'<text x="14" y="{(T + H - B) / 2}" text-anchor="middle" '
                 f'transform="rotate(-90 14 {(T + H - B) / 2})">eval team return (mean +- std)</text>')
    parts.append('<polyline fill="none" stroke="#1f77b4" stroke-width="2" points="'
                 + " ".join(f"{X(x):.1f},{Y(m):.1f}" for x, m, _ in pts) + '"/>')
    for x, m, s in pts:
        parts.append(f'<line x1="{X(x):.1f}" y1="{Y(m - s):.1f}" x2="{X(x):.1f}" y2="{Y(m + s):.1f}" stroke="#1f77b4"/>'
                     f'<circle cx="{X(x):.1f}" cy="{Y(m):.1f}" r="3.5" fill="#1f77b4"/>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def _table2_caption(scen_dir: Path) -> str:
    try:
        r = json.loads((scen_dir / "results.json").read_text())
        return (f"Table 2 re-run, {r.get('scenario')}: policy {r.get('policy')}, pipeline {r.get('pipeline')}, "
                f"noise {r.get('noise')}, grasp {r.get('grasp')}, {r.get('episodes')} episodes "
                "(docs/table2/TABLE2.md; its own runs, not the leaderboard's episodes)")
    except (OSError, ValueError, AttributeError):
        return f"Table 2 re-run, {scen_dir.name} (docs/table2/TABLE2.md; its own runs)"


def study_figure_name(study: str, scenario: str) -> str:
    """The page's file name of a study folder's curves: 'docs/learning_study/budget_3e6', 'two_bar' ->
    'learning_study_budget_3e6_two_bar.png'."""
    slug = Path(study).as_posix().removeprefix("docs/").strip("/").replace("/", "_")
    return f"{slug}_{scenario}.png"


def _figures(board: dict, repo_root: Path) -> list[tuple[str, list[tuple[Path | str, str, str]]]]:
    """[(section title, [(source file or SVG text, name in figures/, caption)])]. Files that do not
    exist are left out."""
    entries = board["entries"]
    sections = []
    learned = [(n, e) for n, e in entries.items() if e.get("training_seeds")]
    figs = []
    if learned and (repo_root / "docs/learning_curves.png").is_file():
        figs.append((repo_root / "docs/learning_curves.png", "learning_curves.png",
                     "Learning curves of the residual PPO agents against the baseline they correct "
                     "(docs/learning_curves.png, agents/compare.py plot; docs/agents.md)"))
    for n, e in learned:
        ck = e.get("checkpoint")
        if not ck:
            continue
        eval_csv = (repo_root / ck if not Path(ck).is_absolute() else Path(ck)) / "eval.csv"
        svg = _curve_svg(eval_csv, f"{n}: evaluation during training")
        if svg:
            seeds = ", ".join(str(s) for s in e["training_seeds"])
            figs.append((svg, f"curve_{n}.svg", f"{n}: evaluation return during training, from {ck}/eval.csv "
                         f"(training seed {seeds}; its evaluation episodes, not the leaderboard's)"))
    # entries from a learning study (their `study`): each study's own curves and final scores, once
    studied: dict = {}
    for n, e in learned:
        for sc in e.get("scenarios", []) if e.get("study") else []:
            studied.setdefault((e["study"], sc), []).append(n)
    for (study, sc), names in studied.items():
        png = repo_root / study / f"curves_{sc}.png"
        if png.is_file():
            figs.append((png, study_figure_name(study, sc), f"The learning study on {sc} that {', '.join(names)} "
                         f"come{'s' if len(names) == 1 else ''} from ({study}/table_{sc}.md): training return per "
                         "arm, IQM over the training seeds with 95 % intervals, and each seed's final scores on the "
                         "study's own evaluation seeds"))
    if figs:
        sections.append(("Learning curves", figs))
    estimating = [e for e in entries.values() if e.get("estimators")]
    figs = []
    if estimating:
        scenarios = list(dict.fromkeys(t.split("/")[0] for t in board["task_set"]["tasks"]))
        for sc in scenarios:
            d = repo_root / "docs/table2" / sc
            if not d.is_dir():
                continue
            cap = _table2_caption(d)
            for q in ("mass", "rho", "com"):
                if (d / f"estimates_{q}.png").is_file():
                    figs.append((d / f"estimates_{q}.png", f"table2_{sc}_estimates_{q}.png", f"{q} estimates. {cap}"))
            if (d / "tracking_error.png").is_file():
                figs.append((d / "tracking_error.png", f"table2_{sc}_tracking_error.png", f"tracking error. {cap}"))
    if any(m in MASS_OBSERVERS for e in estimating for m in e.get("estimators", [])) \
            and (repo_root / "docs/observer_study.png").is_file():
        figs.append((repo_root / "docs/observer_study.png", "observer_study.png",
                     "Observer study: first-order vs super-twisting momentum observer, payload-mass error "
                     "(docs/observer_study.md; its own runs)"))
    if figs:
        sections.append(("Estimates", figs))
    return sections


CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.2em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 3px 6px; vertical-align: top; }
th { background: #eef; cursor: pointer; user-select: none; white-space: nowrap; }
th:hover { background: #dde; }
th[aria-sort="ascending"]::after { content: " \\25B2"; }
th[aria-sort="descending"]::after { content: " \\25BC"; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tbody tr:nth-child(even) { background: #f7f7f7; }
.method { color: #777; font-size: 0.85em; }
.wrap { overflow-x: auto; max-width: 100%; }
#entries td:nth-child(3) { min-width: 24em; }
.note { color: #555; max-width: 60em; }
figure { display: inline-block; margin: 0.5em 1em 1em 0; max-width: 46em; vertical-align: top; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.85em; color: #444; }
"""

SCRIPT = """
(function () {
  function sortTable(table, col, th) {
    var dir = th.getAttribute('aria-sort') === 'ascending' ? 'descending' : 'ascending';
    var ths = table.tHead.rows[0].cells;
    for (var k = 0; k < ths.length; k++) { ths[k].removeAttribute('aria-sort'); }
    th.setAttribute('aria-sort', dir);
    var numeric = th.getAttribute('data-type') === 'number';
    var body = table.tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    rows.sort(function (a, b) {
      var x = a.cells[col].getAttribute('data-v'), y = b.cells[col].getAttribute('data-v');
      var ia = +a.getAttribute('data-i'), ib = +b.getAttribute('data-i');
      var xm = (x === null || x === ''), ym = (y === null || y === '');
      if (xm || ym) { return xm && ym ? ia - ib : (xm ? 1 : -1); }   // missing values last
      var c = numeric ? parseFloat(x) - parseFloat(y) : (x < y ? -1 : (x > y ? 1 : 0));   // code-point order
      if (c === 0) { return ia - ib; }
      return dir === 'ascending' ? c : -c;
    });
    for (var i = 0; i < rows.length; i++) { body.appendChild(rows[i]); }
  }
  var tables = document.querySelectorAll('table.sortable');
  for (var t = 0; t < tables.length; t++) {
    (function (table) {
      var ths = table.tHead.rows[0].cells;
      for (var c = 0; c < ths.length; c++) {
        (function (th, col) {
          th.addEventListener('click', function () { sortTable(table, col, th); });
          th.addEventListener('keydown', function (ev) {
            if (ev.key === 'Enter' || ev.key === ' ') { ev.preventDefault(); sortTable(table, col, th); }
          });
        })(ths[c], c);
      }
    })(tables[t]);
  }
})();
"""


def render_html(board: dict, figures: list | None = None, source: str = "leaderboard.json") -> str:
    """The page's HTML text. figures: `_figures` sections with names under figures/ (None: none)."""
    ts = board["task_set"]
    tasks = ts["tasks"]
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>coop-aerial leaderboard (task set {_e(ts.get('version', '?'))})</title>",
           f"<style>{CSS}</style></head><body>",
           f"<h1>coop-aerial leaderboard (task set {_e(ts.get('version', '?'))})</h1>",
           '<p class="note">Rendered from <code>' + _e(source) + "</code> by <code>coop-aerial leaderboard "
           "--html</code>, nothing re-run. Tasks: " + ", ".join(f"<code>{_e(t)}</code>" for t in tasks)
           + f"; {_e(ts.get('action_mode', '?'))} mode, {_e(ts.get('frames', '?'))} odometry frames, grasp model "
           f"<code>{_e(ts.get('grasp', 'constraint'))}</code>, {_e(describe_starts(ts))}{_e(ts.get('episodes', '?'))} "
           "episodes a task "
           f"(seeds {_e(ts.get('seeds', '?'))}), estimator window t &ge; {_e(ts.get('t_eval', '?'))} s. "
           "Success: payload within 0.1 m of the goal at the end and no crash. Entries marked (privileged) "
           "read the simulator's true state: references, not fair entries. Click a column header to sort "
           "(again to reverse); a missing value (&ndash;) sorts last.</p>",
           "<h2>Entries</h2>", _entries_table(board)]
    for k, task in enumerate(tasks):
        out += [f'<h2 id="h-task-{k}">{_e(task)}</h2>', _task_table(board, task, k)]
    for title, figs in figures or []:
        out.append(f"<h2>{_e(title)}</h2>")
        for _, name, cap in figs:
            out.append(f'<figure><a href="figures/{_e(name)}"><img src="figures/{_e(name)}" alt="{_e(cap)}"></a>'
                       f"<figcaption>{_e(cap)}</figcaption></figure>")
    out += [f"<script>{SCRIPT}</script>", "</body></html>"]
    return "\n".join(out) + "\n"


def write_html(board: dict, out_dir: Path, source: Path | str = "leaderboard.json",
               repo_root: Path = REPO_ROOT) -> Path:
    """Write out_dir/index.html and copy (or draw) its figures into out_dir/figures/; return the page's path."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"--html {out_dir} is a file, not a folder")
    sections = _figures(board, Path(repo_root))
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    for _, figs in sections:
        for src, name, _ in figs:
            if isinstance(src, Path):
                shutil.copyfile(src, fig_dir / name)
            else:
                (fig_dir / name).write_text(src)
    try:
        shown = Path(source).resolve().relative_to(Path(repo_root).resolve()).as_posix()
    except ValueError:
        shown = str(source)
    page = out_dir / "index.html"
    page.write_text(render_html(board, sections, shown))
    return page
