"""The ablation of Table 2's paper setting (issue 17 item 2): which change moves a far row toward the
paper's figure.

    coop-aerial table2 --ablation [--episodes 4] [--workers 1] [--batch 4] [--out out/table2_ablation]
                       [--cells base,noise_free,...] [--base DIR]

Every cell is the paper setting of `table2 --setting paper` (`table2.paper_config`: wrench mode, the
paper's closed loop, eq. 38 in the `printed_pivot` reading, the `paper_setting` pipeline) on
`two_bar` (the paper's Table 2 scenario), `--episodes` runs (seeds 0...), with ONE change (`CELLS`):

| cell | change |
|---|---|
| base | none (the paper setting) |
| noise_free | no measurement noise; the rho methods' PE monitors latch (mark valid) on any excitation, `pe_threshold=1e-9`: noise-free the yaw-only swing never makes eq. 18 hold (rank 2), so with the default threshold nothing is ever valid and scored |
| only_<channel> | the paper's noise on that channel alone (`runner.NOISE_CHANNELS`: pos, att, joint = q's position, attitude, joint angles; linrate, angrate, jointrate = qdot's) |
| only_<channel>_latched | that channel alone with the PE monitors latching on any excitation (as noise_free): where eq. 18 never holds under the channel's noise (angrate, linrate), nothing is scored otherwise |
| gate_full | eq. 17 steps only while the PE check (eq. 18) holds, as `--setting ours` runs it |
| heading_lsq | the tilt-weighted LSQ heading instead of eq. 12 feeds the paper's rho law (and plans) |
| cross_cov_off | the compensated LSQ without its omega-v cross-covariance term (only rho_lsq changes) |
| pe_amp60 | the PE swing's amplitude 60 deg (30 printed) |
| pe_len15 | the PE phase 15 s (5 printed; the episode and the window start 10 s later) |

The estimators scored in every cell (`ABLATION_METHODS`) are the paper's main chain - the one that
flies the closed loop, so a cell's flight is that of the full paper setting with its change - and
the rho / heading forms compared on the same flights (ref. [10], plain and compensated LSQ). `ABLATION.md` and
`ablation.json` in --out (`ABLATION_TABLE.md` there; docs/table2_paper/ABLATION.md quotes it): E_ae (std) of the rows that stay far from the paper (ratio > 2 on E_ae in
the paper setting, `FAR_ROWS`) and of the LSQ rows, per cell. `--base DIR`: the base cell's episodes
are read from DIR (e.g. the `--setting paper` run's `printed_pivot/two_bar`) when its identity
matches, instead of flying them again.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

__all__ = ["CELLS", "FAR_ROWS", "run_ablation", "format_ablation"]

SCENARIO = "two_bar"
READING = "printed_pivot"

# (name, what changes, EvalConfig overrides); "scenario_mission": mission fields of a TOML copy
CELLS = (
    ("base", "the paper setting", {}),
    ("noise_free", "no noise (PE monitors latch on any excitation)",
     {"noise": "none", "pipeline": "paper_setting:pe_threshold=1e-9"}),
    ("only_pos", "position noise alone", {"noise": "channels:pos"}),
    ("only_att", "attitude noise alone", {"noise": "channels:att"}),
    ("only_joint", "joint-angle noise alone", {"noise": "channels:joint"}),
    ("only_linrate", "linear-rate noise alone", {"noise": "channels:linrate"}),
    ("only_angrate", "body angular-rate noise alone", {"noise": "channels:angrate"}),
    ("only_jointrate", "joint-rate noise alone", {"noise": "channels:jointrate"}),
    ("only_angrate_latched", "body angular-rate noise alone, PE monitors latch on any excitation",
     {"noise": "channels:angrate", "pipeline": "paper_setting:pe_threshold=1e-9"}),
    ("only_linrate_latched", "linear-rate noise alone, PE monitors latch on any excitation",
     {"noise": "channels:linrate", "pipeline": "paper_setting:pe_threshold=1e-9"}),
    ("only_pos_latched", "position noise alone, PE monitors latch on any excitation",
     {"noise": "channels:pos", "pipeline": "paper_setting:pe_threshold=1e-9"}),
    ("only_att_latched", "attitude noise alone, PE monitors latch on any excitation",
     {"noise": "channels:att", "pipeline": "paper_setting:pe_threshold=1e-9"}),
    ("gate_full", "eq. 17 gated by the PE check", {"pipeline": "paper_setting:gate=full"}),
    ("heading_lsq", "LSQ heading feeds eq. 17", {"pipeline": "paper_setting:heading=heading_lsq"}),
    ("cross_cov_off", "compensated LSQ without the cross term", {"pipeline": "paper_setting:cross_cov=off"}),
    ("pe_amp60", "PE swing 60 deg", {"scenario_mission": {"pe_yaw_amplitude": 1.0471975511965976}}),
    ("pe_len15", "PE phase 15 s", {"scenario_mission": {"pe_duration": 15.0, "duration": 35.0}, "t_eval": 20.0}),
)
# the rows shown: the paper's rho rows (far from the paper in the paper setting) and our LSQ forms
FAR_ROWS = (("rho_paper", "rho_x"), ("rho_paper", "rho_y"), ("rho_paper", "rho_z"),
            ("rho_ref10", "rho_x"), ("rho_ref10", "rho_y"), ("rho_ref10", "rho_z"),
            ("rho_lsq_plain", "rho_x"), ("rho_lsq_plain", "rho_y"),
            ("rho_lsq", "rho_x"), ("rho_lsq", "rho_y"),
            ("heading_paper", "heading"), ("heading_lsq", "heading"),
            ("com_eq33", "com_y"), ("mass_paper", "mass"))


# the methods scored in a cell: the paper's main chain (which flies the closed loop: the flight is
# that of the full paper setting) and the rho / heading forms compared; fewer than the table's, to
# save CPU (the side-by-side pipeline is ~30 % of an episode's)
ABLATION_METHODS = ("mass_paper", "rho_paper", "rho_ref10", "rho_lsq_plain", "rho_lsq", "com_eq33", "heading_paper",
                    "heading_lsq")


def _toml_value(v) -> str:
    import numpy as np

    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return repr(float(a))
    if a.ndim == 1:
        return "[" + ", ".join(repr(float(x)) for x in a) + "]"
    return "[" + ", ".join(_toml_value(r) for r in a) + "]"


def scenario_toml(name: str, changes: dict) -> str:
    """The built-in scenario `name` as TOML, with mission fields replaced by `changes`."""
    import dataclasses

    from coop_aerial_env.sim.scenario import load_scenario

    scen = load_scenario(name)
    p, m = scen.payload, dataclasses.replace(scen.mission, **changes)
    lines = [f'name = "{scen.name}"', "[payload]"]
    lines += [f"{k} = {_toml_value(getattr(p, k))}" for k in ("grasp_points", "mass", "com", "thickness", "width")]
    lines.append("[mission]")
    lines += [f"{f.name} = {_toml_value(getattr(m, f.name))}" for f in dataclasses.fields(m)]
    return "\n".join(lines) + "\n"


def _cell_config(cell, args, out: Path):
    import dataclasses

    from baselines.evaluation.table2 import paper_config

    _, _, over = cell
    over = dict(over)
    scen = SCENARIO
    if "scenario_mission" in over:
        path = out / f"{cell[0]}.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(scenario_toml(SCENARIO, over.pop("scenario_mission")))
        scen = str(path)
    cfg = paper_config(scen, READING, args, estimators=ABLATION_METHODS)
    return dataclasses.replace(cfg, **over)


def _seed_base(base_dir: Path, dest: Path, config, episodes: int) -> int:
    """Copy the first `episodes` finished episodes of `base_dir` into `dest` if its run has the
    same identity; returns how many were copied."""
    from baselines.evaluation.runner import atomic_write_text

    run = base_dir / "run.json"
    if not run.is_file() or json.loads(run.read_text()) != json.loads(json.dumps(config.identity())):
        return 0
    (dest / "episodes").mkdir(parents=True, exist_ok=True)
    if not (dest / "run.json").exists():
        atomic_write_text(dest / "run.json", run.read_text())
    n = 0
    for k in range(episodes):
        for ext in (".json", ".npz"):
            src = base_dir / "episodes" / f"ep_{k:05d}{ext}"
            if src.is_file() and not (dest / "episodes" / src.name).exists():
                shutil.copy2(src, dest / "episodes" / src.name)
        n += (dest / "episodes" / f"ep_{k:05d}.json").is_file()
    return n


FIXED_POINT_NOISE = ("paper", "channels:jointrate", "channels:angrate", "channels:linrate")


def noise_fixed_point(noise: str = "paper", scenario: str = SCENARIO) -> list:
    """Where the gradient law goes on noise alone: rho_noise = B^+ E[n_w x n_v] (m, gripper frame of
    each agent), B = tr(Sigma_w) I - Sigma_w, from the pipeline's gripper-twist noise covariances
    (`pipeline.AgentBatch._twist_cov`: Sigma_w = E[n_w n_w^T], C = E[n_w n_v^T] of the own twist, the
    qdot noise pushed through the gripper Jacobian) at the scenario's first step, wrench mode.

    Why: with omega~ = omega + n_w and c~ = c - n_v (c = R v_j - v_i, n_v the own linear-rate noise),
    E[S(omega~)^T S(omega~)] = S^T S + B and E[S(omega~)^T c~] = S^T S rho + E[n_w x n_v], so the
    law's fixed point is (A + B)^-1 (A rho + E[n_w x n_v]) with A the mean excitation S^T S: where
    A << B (the transport phase, the ungated law's whole window) it is rho_noise, the point the
    noisy rotation rates make the gripper seem to turn about - whatever the true rho.
    Returns one dict per agent: sigma_w (3,) rad/s, rho_noise (3,) m, eig_B (3,) rad^2/s^2."""
    import numpy as np

    import coop_aerial_env
    from baselines.evaluation.runner import noise_model
    from coop_aerial_env.estimation.pipeline import BatchEstimationPipeline, PipelineConfig

    env = coop_aerial_env.parallel_env(scenario, noise=noise_model(noise), action_mode="wrench")
    try:
        obs, _ = env.reset(seed=0)
        pipe = BatchEstimationPipeline.for_env(env, 1, PipelineConfig.paper_setting())
        st = np.stack([obs[a] for a in env.possible_agents])[None]
        pipe.reset(st)
        pipe.update(st)
        m = pipe.agents._meas
        out = []
        for i in range(len(env.possible_agents)):
            if m.omega_cov is None:
                out.append({"sigma_w": [0.0] * 3, "rho_noise": [0.0] * 3, "eig_B": [0.0] * 3})
                continue
            sw, c = m.omega_cov[i], m.omega_vel_cov[i]
            beta = np.array([c[1, 2] - c[2, 1], c[2, 0] - c[0, 2], c[0, 1] - c[1, 0]])  # E[n_w x n_v]
            B = np.trace(sw) * np.eye(3) - sw
            out.append({"sigma_w": np.sqrt(np.diag(sw)).tolist(), "rho_noise": (np.linalg.pinv(B) @ beta).tolist(),
                        "eig_B": np.linalg.eigvalsh(B).tolist()})
        return out
    finally:
        env.close()


def format_ablation(cells: list[dict], meta: dict) -> str:
    from baselines.evaluation.table2 import PAPER_TABLE2

    def f(x, d=4):
        return "-" if x is None else f"{x:.{d}f}"

    head = ["cell", "change"] + [f"{m} {c}" for m, c in FAR_ROWS]
    lines = [f"Ablation cells: {meta['episodes']} runs each (seeds {meta['seed']}-{meta['seed'] + meta['episodes'] - 1}), "
             f"two_bar, eq. 38 `{READING}`, wrench mode, the paper's closed loop; E_ae mean (std) over runs, "
             f"window t >= 10 s (pe_len15: t >= 20 s), m / rad / kg.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    pub = ["paper", "as printed"] + [f(PAPER_TABLE2[k][0]) if k in PAPER_TABLE2 else "-" for k in FAR_ROWS]
    lines.append("| " + " | ".join(pub) + " |")
    for c in cells:
        vals = []
        for m, comp in FAR_ROWS:
            e = c["errors"].get(f"{m}/{comp}")
            vals.append("-" if e is None else f"{f(e['E_ae'])} ({f(e['E_ae_std'])})")
        lines.append("| " + " | ".join([c["cell"], c["change"]] + vals) + " |")
    lines += ["", "Flight per cell (success rate, tracking RMSE m, wall s):", ""]
    lines += [f"- {c['cell']}: success {f(c['success_rate'], 2)}, RMSE {f(c['tracking_rmse'])}, "
              f"{c['wall_time_s']:.0f} s" for c in cells]
    fp = meta.get("fixed_point") or {}
    if fp:
        lines += ["", "The gradient law's noise-only fixed point rho_noise = B^+ E[n_w x n_v] (`noise_fixed_point`, "
                  "gripper frame, agent 0 / agent 1):", ""]
        for noise, agents in fp.items():
            lines.append(f"- noise {noise}: sigma_w " + " / ".join(str([round(x, 3) for x in a['sigma_w']]) for a in agents)
                         + " rad/s; rho_noise " + " / ".join(str([round(x, 3) for x in a['rho_noise']]) for a in agents)
                         + " m")
    lines.append("")
    lines.append(f"Total wall time of this invocation: {meta['wall_time_s']:.0f} s ({meta['workers']} worker(s), "
                 f"batch {meta['batch']}; machine {meta['machine']['processor']}, {meta['machine']['cpus']} cpus).")
    return "\n".join(lines) + "\n"


def run_ablation(args, backend) -> int:
    """`table2 --ablation`: fly every cell of `--cells` (default all), write the table."""
    import contextlib

    from baselines.evaluation.results import machine
    from baselines.evaluation.runner import atomic_write_text, check_batch, run_evaluation

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    wanted = getattr(args, "cells", None)
    names = [c[0] for c in CELLS]
    chosen = names if not wanted else [c.strip() for c in wanted.split(",") if c.strip()]
    bad = [c for c in chosen if c not in names]
    if bad:
        raise ValueError(f"--cells: unknown cell(s) {bad}; valid: {', '.join(names)}")
    cells = []
    t0 = time.perf_counter()
    workers = None
    with backend or contextlib.nullcontext():
        by_name = {c[0]: c for c in CELLS}
        for cell in (by_name[c] for c in chosen):   # in the order asked
            cfg = _cell_config(cell, args, out)
            if cell[0] == "base" and getattr(args, "base", None):
                _seed_base(Path(args.base), out / cell[0], cfg, args.episodes)
            t1 = time.perf_counter()
            res = run_evaluation(cfg, out / cell[0], workers=args.workers, progress=args.progress, batch=args.batch,
                                 backend=backend)
            workers = res.get("workers")
            errors = {}
            for m, comp in FAR_ROWS:
                row = res["estimators"].get(m, {}).get(comp)
                if row is not None:
                    errors[f"{m}/{comp}"] = {"E_ae": row["E_ae"]["mean"], "E_ae_std": row["E_ae"]["std"],
                                             "E_me": row["E_me"]["mean"], "E_me_std": row["E_me"]["std"]}
            cells.append({"cell": cell[0], "change": cell[1], "errors": errors,
                          "success_rate": res.get("success_rate"),
                          "tracking_rmse": (res.get("tracking_rmse") or {}).get("mean"),
                          "wall_time_s": time.perf_counter() - t1})
            atomic_write_text(out / "ablation.json", json.dumps({"meta": {"partial": True}, "cells": cells}, indent=1))
    fixed = {noise: noise_fixed_point(noise) for noise in FIXED_POINT_NOISE}
    meta = {"episodes": args.episodes, "seed": args.seed, "wall_time_s": time.perf_counter() - t0, "workers": workers,
            "fixed_point": fixed,
            "batch": check_batch(args.batch), "machine": machine(), "scenario": SCENARIO, "reading": READING}
    text = format_ablation(cells, meta)
    atomic_write_text(out / "ABLATION_TABLE.md", text)
    atomic_write_text(out / "ablation.json", json.dumps({"meta": meta, "cells": cells}, indent=1))
    print(text)
    return 0
