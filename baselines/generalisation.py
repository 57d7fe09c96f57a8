"""Estimators that generalise (issue 17 item 5): every estimator on the randomised payload family
and on hand-made hard cases, scored against the simulator's truth, and what an excitation
manoeuvre buys.

What is flown. Payload p of the family (`envs/random_family.py`, `RandomPayloadConfig()`: N = 2-4,
radius 0.3-0.5 m, mass 0.2-1.0 kg, COM up to 60 % of the way to the footprint's edge, two_bar's
mission) is the p-th draw of `draw_payload` from `np.random.default_rng(seed)`; its episode is
seeded `seed + p` (noise, odometry frames). The hard cases (`HARD_CASES`, seeded `seed + 1000 + c`)
are a 1.0 m and a 1.4 m two-point bar whose COM is 5 cm off the grasp line, a long thin rectangle
(1.2 x 0.34 m, 4 points), a long thin triangle and regular 5-, 6- and 8-gons. Every payload flies
its mission once with the scripted baseline `improved` (thrust mode, the paper's noise, local
odometry frames, the tree grasp) and the side-by-side pipeline `improved` running every registered
heading, rho, mass and COM method on the same observations (`baselines/evaluation/episode.py`);
`--excitation NAME` flies each payload's mission with the manoeuvre `sim/mission.EXCITATIONS[NAME]`
instead of its own (the same payloads, the same seeds).

Errors. Per payload and method, E_ae per component (`metrics.window_errors`: mean over the window
t >= t_eval of |estimate - truth|, the truth of each step from the simulator's `GroundTruth`,
pooled over the agents or pairs; rho in each agent's gripper frame, COM in the payload frame, mass
in kg); t_eval = pe_duration + 5 s (10 s for the default mission). Over the payloads: the mean and
the 90th percentile (numpy's linear interpolation) of those E_ae, and how many payloads had a
finite value. A crashed episode's errors count as flown until the crash (listed in the JSON).

Cramer-Rao floors of rho, per payload, from the excitation actually flown (the payload's true
angular velocity, finite differences of the true attitude at every control step): for the
constraint v_j - v_i = w x rho^i_j in gripper i's frame, Fisher information I(t) = sum_{t_k <= t}
S(w_k)^T W^-1 S(w_k) with W = Sigma_vi + Sigma_vj + S(rho) Sigma_w S(rho)^T (the grippers' velocity
noise taken as the base-velocity noise, the gripper angular-rate noise as the body-rate noise plus
both arm joints' rate noise about the gripper's y; the arm's small lever-arm terms left out);
E_ae floor = sqrt(2 / pi) sigma averaged over the window (sigma(t) = sqrt(diag I(t)^-1)), mean over
the pairs (`rho_crlb`). For the known configuration (one angle per agent, rho = Rz(gamma) rho_0)
the angle's information is sum_j t_j^T I_j t_j with t_j = e_z x rho_0j, and the floor of each
axis |t_j,axis| sigma_gamma (before the team fusion of `rho_layout`, which can beat it).

    python -m baselines.generalisation --payloads 50 --seed 0 --excitation default
    python -m baselines.generalisation --payloads 50 --seed 0 --excitation tilt
    coop-aerial generalisation ...   (the same, as a subcommand)

Each run appends one JSON line per payload to OUT/generalisation/<excitation>.jsonl as it ends (a
rerun with the same seed and settings skips the payloads already there), then writes
OUT/generalisation/<excitation>.json (per payload and the summary) and regenerates
OUT/generalisation.md from every <excitation>.json present (the tables against the targets and the
before/after comparison on the payloads both runs flew).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["HARD_CASES", "TARGETS", "family_payloads", "hard_cases", "fly_payload", "rho_crlb", "summarise",
           "run", "write_markdown", "main"]

QUANTITIES = ("heading", "rho", "mass", "com")
POLICY = PIPELINE = "improved"
HARD_SEED_OFFSET = 1000

# issue 17 item 5's targets: (mean, p90) of the per-payload E_ae, per component
TARGETS = {
    "mass": {"mass": (0.01, 0.02)},
    "com": {"com_x": (0.02, 0.03), "com_y": (0.02, 0.03)},
    "rho_known": {"rho_x": (0.03, 0.05), "rho_y": (0.03, 0.05), "rho_z": (0.03, 0.05)},
    "rho_measured": {"rho_x": (0.05, 0.08), "rho_y": (0.05, 0.08), "rho_z": (0.05, 0.08)},
}


def _poly(n: int, r: float) -> np.ndarray:
    a = math.pi / 2 + 2 * math.pi * np.arange(n) / n
    p = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(n)])
    p[:, :2] -= p[:, :2].mean(axis=0)
    return p


def _hard_payloads() -> dict:
    from coop_aerial_env.sim.scenario import PayloadSpec

    tri = np.array([[0.0, 0.6, 0.0], [0.0, -0.6, 0.0], [0.3, 0.0, 0.0]])
    tri[:, :2] -= tri[:, :2].mean(axis=0)
    return {
        # two-point bars whose COM is 5 cm off the grasp line (the line is the payload's y axis)
        "bar_1.0m_com_off_line": PayloadSpec(np.array([[0.0, 0.5, 0.0], [0.0, -0.5, 0.0]]), 0.6,
                                             np.array([0.05, -0.15, 0.0]), 0.03, 0.2),
        "bar_1.4m_com_off_line": PayloadSpec(np.array([[0.0, 0.7, 0.0], [0.0, -0.7, 0.0]]), 0.8,
                                             np.array([0.05, -0.2, 0.0]), 0.03, 0.2),
        "thin_rectangle_4": PayloadSpec(np.array([[0.17, 0.6, 0.0], [-0.17, 0.6, 0.0], [-0.17, -0.6, 0.0],
                                                  [0.17, -0.6, 0.0]]), 0.8, np.array([0.05, 0.2, 0.0]), 0.03, 0.1),
        "thin_triangle_3": PayloadSpec(tri, 0.6, np.array([0.0, -0.2, 0.0]), 0.03, 0.1),
        "pentagon_5": PayloadSpec(_poly(5, 0.55), 0.8, np.array([0.1, -0.05, 0.0]), 0.03, 0.1),
        "hexagon_6": PayloadSpec(_poly(6, 0.6), 0.9, np.array([0.1, -0.08, 0.0]), 0.03, 0.1),
        "octagon_8": PayloadSpec(_poly(8, 0.8), 1.0, np.array([-0.1, 0.12, 0.0]), 0.03, 0.1),
    }


HARD_CASES = tuple(_hard_payloads())


def _mission(duration: float | None):
    from coop_aerial_env.envs.random_family import RandomPayloadConfig

    m = RandomPayloadConfig().mission()
    return m if duration is None else dataclasses.replace(m, duration=float(duration))


def shorten(scen, duration: float | None):
    """`scen` with the mission's duration set to `duration` s (None: unchanged); the PE phase shrinks
    to duration / 3 if it would not end before (smoke tests' short flights)."""
    if duration is None:
        return scen
    d = float(duration)
    pe = scen.mission.pe_duration if scen.mission.pe_duration < d else d / 3.0
    return scen.with_mission(duration=d, pe_duration=pe)


def default_t_eval(mission) -> float:
    """The metric window's start: pe_duration + 5 s (10 s on the default mission), or halfway
    between the PE phase's end and the mission's end if that is later than the end."""
    t = float(mission.pe_duration) + 5.0
    return t if t < mission.duration else 0.5 * (float(mission.pe_duration) + float(mission.duration))


def family_payloads(n: int, seed: int, duration: float | None = None) -> list:
    """[(label, Scenario, episode seed)] of the family's first n draws from default_rng(seed)."""
    from coop_aerial_env.envs.random_family import RandomPayloadConfig, draw_payload

    cfg = RandomPayloadConfig()
    rng = np.random.default_rng(seed)
    out = []
    for p in range(int(n)):
        scen = shorten(draw_payload(rng, cfg, name=f"family_{p:02d}"), duration)
        out.append((f"family_{p:02d}", scen, int(seed) + p))
    return out


def hard_cases(seed: int, names=None, duration: float | None = None) -> list:
    """[(label, Scenario, episode seed)] of the hard cases (all, or those named), two_bar's mission."""
    from coop_aerial_env.sim.scenario import Scenario, load_scenario

    pays = _hard_payloads()
    names = list(pays) if names is None else list(names)
    bad = [n for n in names if n not in pays]
    if bad:
        raise ValueError(f"unknown hard case(s) {bad}; valid: {list(pays)}")
    return [(n, shorten(load_scenario(Scenario(n, pays[n], _mission(None))), duration),
             int(seed) + HARD_SEED_OFFSET + c)
            for c, n in enumerate(pays) if n in names]


def methods() -> tuple:
    """Every registered method of the evaluated quantities (registry order)."""
    from coop_aerial_env.estimation import registry

    return tuple(n for n in registry.available() if registry.get(n).quantity in QUANTITIES)


def registry_quantity(name: str) -> str:
    """The registry quantity of method `name`."""
    from coop_aerial_env.estimation import registry

    return registry.get(name).quantity


def rho_class(name: str) -> str | None:
    """'rho_known' (uses the known grasp layout), 'rho_measured', or None (not a rho method)."""
    from coop_aerial_env.estimation import registry

    spec = registry.get(name)
    if spec.quantity != "rho":
        return None
    return "rho_known" if "known configuration" in spec.origin else "rho_measured"


class _TruthTap:
    """A vector env (one team) that also keeps, every step, the time and the payload's true attitude
    (world <- payload) for the Cramer-Rao floor; everything else is the wrapped env's."""

    def __init__(self, venv):
        self._venv = venv
        self.times: list = []
        self.rotations: list = []

    def __getattr__(self, name):
        return getattr(self._venv, name)

    def reset(self, *args, **kwargs):
        return self._venv.reset(*args, **kwargs)

    def step(self, actions):
        out = self._venv.step(actions)
        infos = out[-1]
        gt = infos["ground_truth"][0]
        if gt is not None:
            self.times.append(float(infos["time"][0]))
            self.rotations.append(np.array(gt.payload_rotation, dtype=float))
        return out


def angular_velocity(t: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t_mid (T-1,), omega (T-1, 3) rad/s world axes) from attitudes (T, 3, 3) world <- body:
    omega = vee(log(R_k+1 R_k^T)) / dt at the interval midpoints."""
    t = np.asarray(t, float)
    R = np.asarray(rotations, float)
    dR = np.matmul(R[1:], np.swapaxes(R[:-1], -1, -2))
    cos = np.clip((np.trace(dR, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    ang = np.arccos(cos)
    vee = 0.5 * np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], axis=1)
    scale = np.where(ang > 1e-9, ang / np.maximum(np.sin(ang), 1e-300), 1.0)
    dt = np.diff(t)
    return 0.5 * (t[1:] + t[:-1]), vee * (scale / dt)[:, None]


def _skew(w: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) with S(w) x = w x x."""
    S = np.zeros(w.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return S


def _axis_sigma(info: np.ndarray) -> np.ndarray:
    """(3,) sqrt(diag(info^-1)); inf for an axis not inside the excited (well-conditioned) subspace."""
    ev, V = np.linalg.eigh(info)
    good = ev > max(ev.max(), 1e-300) * 1e-9
    inv = (V[:, good] / ev[good]) @ V[:, good].T
    outside = np.linalg.norm(V[:, ~good], axis=1) if (~good).any() else np.zeros(3)
    return np.where(outside < 1e-3, np.sqrt(np.maximum(np.diag(inv), 0.0)), np.inf)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rho_crlb(t, rotations, layout, grasp_yaws, qdot_std, t_eval: float, t_end: float | None = None,
             n_points: int = 21) -> dict:
    """The Cramer-Rao E_ae floors of rho (module docstring) from the flown attitudes.

    t (T,) s and rotations (T, 3, 3) world <- payload (true, every control step); layout (N, 3)
    grasp points, payload frame, m; grasp_yaws (N,) rad (gripper i's yaw in the payload frame);
    qdot_std (8,) the velocity-noise stds of the paper-form state (m/s, rad/s); floors averaged at
    n_points times of [t_eval, t_end]. Returns {"measured": {rho_x, rho_y, rho_z}, "known":
    {rho_x, rho_y, rho_z}, "excitation": {...}} in m (inf where the information is singular) and
    the flown excitation integrals (rad^2/s) of the yaw rate and of the horizontal rates, before
    and after t_eval."""
    tm, w = angular_velocity(t, rotations)
    R = np.asarray(rotations, float)
    Rm = R[:-1]  # the attitude at the start of each interval (gripper axes of the sample)
    dt = np.diff(np.asarray(t, float))
    g = np.asarray(layout, float)
    n = len(g)
    qs = np.asarray(qdot_std, float)
    sig_v2 = qs[:3] ** 2
    sig_w2 = np.array([qs[3] ** 2, qs[4] ** 2 + qs[6] ** 2 + qs[7] ** 2, qs[5] ** 2])
    t_end = float(tm[-1]) if t_end is None else float(t_end)
    probes = np.linspace(t_eval, t_end, n_points)
    measured, known = [], []
    for i in range(n):
        Rz_i = _rot_z(float(grasp_yaws[i]))
        # omega in gripper i's axes: Rz_i^T R^T w
        w_i = np.einsum("ba,kcb,kc->ka", Rz_i, Rm, w)
        S = _skew(w_i)                                   # (T-1, 3, 3)
        cum_list, tangents = [], []
        for j in range(n):
            if j == i:
                continue
            rho = Rz_i.T @ (g[j] - g[i])
            Sr = _skew(rho)
            W = np.diag(2 * sig_v2) + Sr @ np.diag(sig_w2) @ Sr.T
            Wi = np.linalg.inv(W)
            info = np.einsum("kba,bc,kcd->kad", S, Wi, S)  # S^T W^-1 S per sample
            cum = np.cumsum(info, axis=0)
            cum_list.append(cum)
            tangents.append(np.cross([0.0, 0.0, 1.0], rho))
        idx = np.clip(np.searchsorted(tm, probes, side="right") - 1, 0, len(tm) - 1)
        for cum in cum_list:
            measured.append(np.sqrt(2 / np.pi) * np.mean([_axis_sigma(cum[k]) for k in idx], axis=0))
        # known configuration: one angle gamma_i, d rho_j / d gamma = t_j
        ang_info = np.array([sum(tj @ cum[k] @ tj for tj, cum in zip(tangents, cum_list)) for k in idx])
        sig_g = 1.0 / np.sqrt(np.maximum(ang_info, 1e-300))
        for tj in tangents:
            known.append(np.sqrt(2 / np.pi) * np.abs(tj)[None, :] * sig_g[:, None])
    meas = np.mean(measured, axis=0)
    kn = np.mean([k.mean(axis=0) for k in known], axis=0)
    pe = tm < t_eval
    wz2 = w[:, 2] ** 2 * dt
    wh2 = (w[:, 0] ** 2 + w[:, 1] ** 2) * dt
    return {"measured": dict(zip(("rho_x", "rho_y", "rho_z"), map(float, meas))),
            "known": dict(zip(("rho_x", "rho_y", "rho_z"), map(float, kn))),
            "excitation": {"yaw_rate_sq_integral_before_t_eval": float(wz2[pe].sum()),
                           "tilt_rate_sq_integral_before_t_eval": float(wh2[pe].sum()),
                           "yaw_rate_sq_integral_after_t_eval": float(wz2[~pe].sum()),
                           "tilt_rate_sq_integral_after_t_eval": float(wh2[~pe].sum()),
                           "peak_yaw_rate": float(np.abs(w[:, 2]).max()),
                           "peak_tilt_rate": float(np.hypot(w[:, 0], w[:, 1]).max())}}


def fly_payload(label: str, scenario, seed: int, excitation: str = "default", record_hz: float = 20.0,
                t_eval: float | None = None, keep_series: bool = False) -> dict:
    """Fly one payload (module docstring) and return its JSON-ready result: the payload, the
    outcome, every method's E_ae / E_me / coverage per component, the rho floors. t_eval: s, the
    window's start (None: `default_t_eval`). keep_series: also return the episode's series
    (`EpisodeRecord.series`, at record_hz) under "_series" (not JSON-ready)."""
    import coop_aerial_env
    from baselines.evaluation.episode import EpisodeSettings, run_episodes
    from baselines.evaluation.policies import make_batch_policy
    from baselines.evaluation.runner import _same_main, make_batch_pipeline, pipeline_config
    from baselines.planner import grasp_yaws
    from coop_aerial_env.estimation import registry
    from coop_aerial_env.sim.mission import with_excitation

    scen = with_excitation(scenario, excitation)
    m = scen.mission
    t_eval = default_t_eval(m) if t_eval is None else float(t_eval)
    if not 0.0 <= t_eval < m.duration:
        raise ValueError(f"t_eval must be in [0, duration = {m.duration} s), got {t_eval!r}")
    names = methods()
    quantities = {n: registry.get(n).quantity for n in names}
    t0, c0 = time.perf_counter(), time.process_time()
    venv = coop_aerial_env.vector_env(scen, num_envs=1, autoreset_mode="disabled", infos="full", noise="paper",
                                      action_mode="thrust", frames="local")
    try:
        tap = _TruthTap(venv)
        cfg = pipeline_config(PIPELINE, names)
        policy = make_batch_policy(POLICY, venv)
        shared = _same_main(cfg, policy.own_config)
        pipe = make_batch_pipeline(venv, 1, cfg)
        own = None if shared else make_batch_pipeline(venv, 1, policy.own_config)
        rec = run_episodes(tap, policy, pipe, names, quantities, [0], [int(seed)],
                           EpisodeSettings(t_eval=t_eval, record_hz=record_hz), shared=shared,
                           policy_pipeline=own)[0]
        qdot_std = np.asarray(venv.noise.qdot_std, float)
    finally:
        venv.close()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    p = scen.payload
    pts = np.asarray(p.grasp_points, float)
    out = {
        "label": label, "seed": int(seed), "excitation": excitation, "n_agents": int(len(pts)),
        "payload": {"grasp_points": pts.tolist(), "mass": float(p.mass), "com": np.asarray(p.com, float).tolist(),
                    "extent": float(np.max(np.linalg.norm(pts[:, None, :2] - pts[None, :, :2], axis=-1))),
                    "com_off_grasp_line": _off_line(pts, np.asarray(p.com, float)) if len(pts) == 2 else None},
        "mission": {f.name: (np.asarray(getattr(m, f.name)).tolist()) for f in dataclasses.fields(m)},
        "t_eval": t_eval, "crash": rec.crash, "success": bool(rec.success), "steps": int(rec.steps),
        "sim_time": float(rec.sim_time), "tracking_rmse": float(rec.tracking_rmse),
        "max_internal_force": float(rec.max_internal_force), "wall_time": float(wall), "cpu_time": float(cpu),
        "errors": rec.summary()["errors"],
        "truth": {"mass": _last_truth(rec.series, "mass"), "com": _last_truth(rec.series, "com")},
        "final_estimate": {n: _last_estimate(rec.series, n, quantities[n]) for n in names
                           if quantities[n] in ("mass", "com")},
    }
    times, rots = np.asarray(tap.times), np.asarray(tap.rotations)
    if len(times) > 2 and times[-1] > t_eval:
        out["rho_floor"] = _finite(rho_crlb(times, rots, pts, grasp_yaws(scen), qdot_std, t_eval))
    else:
        out["rho_floor"] = None
    if keep_series:
        out["_series"] = rec.series
    return out


def _off_line(pts: np.ndarray, com: np.ndarray) -> float:
    d = pts[1, :2] - pts[0, :2]
    d = d / np.linalg.norm(d)
    v = com[:2] - pts[0, :2]
    return float(abs(d[0] * v[1] - d[1] * v[0]))


def _last_truth(series: dict, q: str):
    v = series.get(f"true/{q}")
    if v is None or not len(v):
        return None
    x = np.asarray(v[-1], float)[0]   # agent 0's row (every agent's truth is the same)
    return x.tolist() if x.ndim else float(x)


def _last_estimate(series: dict, name: str, q: str):
    v = np.asarray(series.get(f"est/{name}", []), float)
    if not len(v):
        return None
    x = v[-1].mean(axis=0)   # mean over the agents
    return None if not np.all(np.isfinite(x)) else (x.tolist() if x.ndim else float(x))


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# ------------------------------------------------------------------ summaries
def summarise(results: list) -> dict:
    """{method: {component: {"mean", "p90", "n", "max"}}} over the payloads' E_ae (finite ones), and
    the floors {"rho_floor": {"measured"|"known": {component: {...}}}}."""
    out: dict = {}
    for r in results:
        for m, comps in r["errors"].items():
            for c, e in comps.items():
                out.setdefault(m, {}).setdefault(c, []).append(e["E_ae"])
    summ = {m: {c: _stats(v) for c, v in comps.items()} for m, comps in out.items()}
    floors: dict = {}
    for r in results:
        fl = r.get("rho_floor") or {}
        for kind in ("measured", "known"):
            for c, v in (fl.get(kind) or {}).items():
                floors.setdefault(kind, {}).setdefault(c, []).append(v)
    summ["_rho_floor"] = {k: {c: _stats(v) for c, v in comps.items()} for k, comps in floors.items()}
    return summ


def _stats(values) -> dict:
    v = np.array([np.nan if x is None else float(x) for x in values], float)
    f = v[np.isfinite(v)]
    if not len(f):
        return {"mean": None, "p90": None, "max": None, "n": 0, "of": int(len(v))}
    return {"mean": float(f.mean()), "p90": float(np.percentile(f, 90)), "max": float(f.max()), "n": int(len(f)),
            "of": int(len(v))}


def _groups(results: list) -> dict:
    """The payload groups reported apart: family by N, and each hard case."""
    g: dict = {}
    for r in results:
        if r["label"].startswith("family_"):
            g.setdefault("family (all)", []).append(r)
            g.setdefault(f"family N={r['n_agents']}", []).append(r)
        else:
            g.setdefault(r["label"], []).append(r)
    return g


# ------------------------------------------------------------------ the run
def _key(r: dict) -> tuple:
    return (r["label"], r["seed"], r["excitation"], round(float(r["mission"]["duration"]), 6))


def run(payloads: int, seed: int, excitation: str, out_dir: Path, hard: bool = True, duration: float | None = None,
        hard_names=None, record_hz: float = 20.0, progress=print) -> dict:
    """Fly (or resume) the payloads and write OUT/generalisation/<excitation>.json(l); returns the
    JSON document."""
    from coop_aerial_env.sim.mission import EXCITATIONS

    if excitation not in EXCITATIONS:
        raise ValueError(f"excitation must be one of {tuple(EXCITATIONS)}, got {excitation!r}")
    if int(payloads) != payloads or payloads < 0:
        raise ValueError(f"payloads must be an integer >= 0, got {payloads!r}")
    folder = Path(out_dir) / "generalisation"
    folder.mkdir(parents=True, exist_ok=True)
    jl = folder / f"{excitation}.jsonl"
    todo = family_payloads(payloads, seed, duration) + (hard_cases(seed, hard_names, duration) if hard else [])
    done = {}
    if jl.is_file():
        for line in jl.read_text().splitlines():
            try:
                r = json.loads(line)
                done[_key(r)] = r
            except (json.JSONDecodeError, KeyError):
                continue
    results = []
    t0 = time.perf_counter()
    for k, (label, scen, s) in enumerate(todo):
        from coop_aerial_env.sim.mission import with_excitation

        key = (label, s, excitation, round(float(with_excitation(scen, excitation).mission.duration), 6))
        if key in done:
            results.append(done[key])
            continue
        r = fly_payload(label, scen, s, excitation, record_hz=record_hz)
        with jl.open("a") as f:
            f.write(json.dumps(r) + "\n")
        results.append(r)
        progress(f"[{k + 1}/{len(todo)}] {label} N={r['n_agents']} {excitation}: {r['wall_time']:.0f} s wall, "
                 f"{r['cpu_time']:.0f} s CPU, "
                 f"crash {r['crash']}, total {time.perf_counter() - t0:.0f} s")
    # the JSON holds every payload of this excitation flown so far with this seed (earlier runs too)
    have = {_key(r) for r in results}
    results += [r for k, r in done.items() if k not in have and _same_seed_family(r, seed)]
    results.sort(key=lambda r: (not r["label"].startswith("family_"), r["label"]))
    doc = {"excitation": excitation, "excitation_fields": dict(EXCITATIONS[excitation]), "seed": int(seed),
           "payloads": int(payloads), "hard_cases": bool(hard), "duration_override": duration,
           "policy": POLICY, "pipeline": PIPELINE, "noise": "paper", "frames": "local", "action_mode": "thrust",
           "targets": TARGETS, "results": results,
           "summary": {g: summarise(rs) for g, rs in _groups(results).items()}}
    (folder / f"{excitation}.json").write_text(json.dumps(doc, indent=1))
    return doc


def _same_seed_family(r: dict, seed: int) -> bool:
    """A stored record flown with this run's seed (family payload p: seed + p; hard case c: seed +
    HARD_SEED_OFFSET + c)."""
    if r["label"].startswith("family_"):
        return r["seed"] == int(seed) + int(r["label"].split("_")[1])
    return r["label"] in HARD_CASES and r["seed"] == int(seed) + HARD_SEED_OFFSET + HARD_CASES.index(r["label"])


# ------------------------------------------------------------------ Markdown
def _fmt(x, digits=3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _met(stat: dict, target) -> str:
    if stat["mean"] is None:
        return "no value"
    ok = stat["mean"] <= target[0] and stat["p90"] <= target[1]
    return "yes" if ok else "no"


def _target_of(method: str, q: str, comp: str):
    if q == "mass":
        return TARGETS["mass"]["mass"]
    if q == "com":
        return TARGETS["com"][comp]
    if q == "rho":
        return TARGETS[rho_class(method)][comp]
    return None


def write_markdown(out_dir: Path, docs: dict | None = None) -> Path:
    """OUT/generalisation.md from every OUT/generalisation/<excitation>.json."""
    from coop_aerial_env.estimation import registry

    folder = Path(out_dir) / "generalisation"
    if docs is None:
        docs = {p.stem: json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))}
    lines = ["# Estimators that generalise (issue 17 item 5)", "",
             "Generated by `python -m baselines.generalisation` (`baselines/generalisation.py`, whose docstring "
             "defines every number below); the measured runs, their commands and wall times, and the reading are "
             "in the section *Runs* at the end. Errors: per payload, E_ae over t >= t_eval against the "
             "simulator's truth (rho per axis in each agent's gripper frame, COM per axis in the payload frame, "
             "mass); over the payloads, mean / p90 (90th percentile). Targets (mean / p90): mass 0.01 / 0.02 kg, "
             "COM 0.02 / 0.03 m per axis, rho known configuration 0.03 / 0.05 m, rho measurement-only "
             "0.05 / 0.08 m per axis.", ""]
    for exc, doc in docs.items():
        groups = list(doc["summary"])
        lines += [f"## Excitation `{exc}` ({doc['excitation_fields'] or 'the mission unchanged'})", "",
                  f"Seed {doc['seed']}; policy `{doc['policy']}`, pipeline `{doc['pipeline']}`, paper noise, local "
                  "frames, thrust"
                  + (f", duration override {doc['duration_override']} s" if doc.get("duration_override") else "")
                  + ". Payloads flown:", ""]
        for g in groups:
            lines.append(f"- {g}: " + _group_line(doc["results"], g))
        lines += ["", "E_ae over the payloads, mean / p90 (one payload: its value); `met` is the family's "
                  "(all N) against the target.", "",
                  "| method | component | target | " + " | ".join(groups) + " | met |",
                  "|---|---|---|" + "---|" * len(groups) + "---|"]
        first = doc["summary"][groups[0]]
        for m, comps in first.items():
            if m.startswith("_"):
                continue
            spec = registry.get(m)
            for c in comps:
                tgt = _target_of(m, spec.quantity, c)
                cells = []
                for g in groups:
                    st = doc["summary"][g].get(m, {}).get(c)
                    cells.append("-" if st is None else _pair(st))
                fam = doc["summary"].get("family (all)", {}).get(m, {}).get(c)
                lines.append(f"| {m} | {c} | " + (f"{tgt[0]} / {tgt[1]}" if tgt else "-") + " | " + " | ".join(cells)
                             + " | " + (_met(fam, tgt) if (tgt and fam) else "-") + " |")
        for kind in ("measured", "known"):
            for c in ("rho_x", "rho_y", "rho_z"):
                cells = []
                for g in groups:
                    st = (doc["summary"][g].get("_rho_floor") or {}).get(kind, {}).get(c)
                    cells.append("-" if st is None else _pair(st))
                lines.append(f"| Cramer-Rao floor, {kind} | {c} | - | " + " | ".join(cells) + " | - |")
        lines.append("")
    lines += _comparison(docs)
    if (Path(out_dir) / "generalisation.png").is_file() or docs:
        lines += ["![mean E_ae per method and excitation](generalisation.png)", ""]
    path = Path(out_dir) / "generalisation.md"
    old = path.read_text() if path.is_file() else ""
    keep = old[old.index("## Runs"):] if "## Runs" in old else "## Runs\n\n(to be filled in with the measured runs)\n"
    path.write_text("\n".join(lines) + "\n" + keep)
    return path


def _pair(st: dict) -> str:
    if st["mean"] is None:
        return "-"
    return _fmt(st["mean"], 4) if st["n"] == 1 else f"{_fmt(st['mean'], 4)} / {_fmt(st['p90'], 4)}"


def _group_line(results: list, group: str) -> str:
    if not group.startswith("family"):
        r = next(r for r in results if r["label"] == group)
        p = r["payload"]
        return (f"N = {r['n_agents']}, {p['mass']:.3f} kg, COM ({p['com'][0]:+.3f}, {p['com'][1]:+.3f}) m, extent "
                f"{p['extent']:.2f} m" + (f", COM {p['com_off_grasp_line']:.3f} m off the grasp line"
                                          if p.get("com_off_grasp_line") else "")
                + f"; crash {r['crash']}, success {r['success']}, tracking RMSE {r['tracking_rmse']:.3f} m, "
                f"max internal force {r['max_internal_force']:.1f} N, {r['wall_time']:.0f} s wall"
                + (f" / {r['cpu_time']:.0f} s CPU" if "cpu_time" in r else ""))
    rs = [r for r in results if r["label"].startswith("family_")]
    if group != "family (all)":
        n = int(group.split("=")[1])
        rs = [r for r in rs if r["n_agents"] == n]
    crashes = sum(r["crash"] is not None for r in rs)
    succ = sum(bool(r["success"]) for r in rs)
    return (f"{len(rs)} payloads (N: " + ", ".join(f"{n} x {sum(r['n_agents'] == n for r in rs)}"
                                                  for n in sorted({r['n_agents'] for r in rs}))
            + f"); success {succ}/{len(rs)}, crashes {crashes}; tracking RMSE mean "
            f"{np.mean([r['tracking_rmse'] for r in rs]):.3f} m.")


def _comparison(docs: dict) -> list:
    if "default" not in docs or len(docs) < 2:
        return []
    from coop_aerial_env.estimation import registry

    base = {(r["label"], r["seed"]): r for r in docs["default"]["results"]}
    lines = ["## What the excitation buys (before / after, the same payloads and seeds)", ""]
    for exc, doc in docs.items():
        if exc == "default":
            continue
        pairs = [(base[(r["label"], r["seed"])], r) for r in doc["results"] if (r["label"], r["seed"]) in base]
        fam = [(a, b) for a, b in pairs if a["label"].startswith("family_")]
        hard = [(a, b) for a, b in pairs if not a["label"].startswith("family_")]
        lines += [f"### `default` -> `{exc}`", "",
                  f"{len(fam)} family payloads and {len(hard)} hard cases flown by both. Success "
                  f"{sum(a['success'] for a, _ in pairs)} -> {sum(b['success'] for _, b in pairs)} of {len(pairs)}; "
                  f"tracking RMSE mean {np.mean([a['tracking_rmse'] for a, _ in pairs]):.3f} -> "
                  f"{np.mean([b['tracking_rmse'] for _, b in pairs]):.3f} m.", ""]
        for title, sub in (("family", fam), ("hard cases", hard)):
            if not sub:
                continue
            A, B = summarise([a for a, _ in sub]), summarise([b for _, b in sub])
            lines += [f"{title}: mean / p90 of E_ae", "", "| method | component | default | " + exc + " |",
                      "|---|---|---|---|"]
            for m, comps in A.items():
                if m.startswith("_") or registry.get(m).quantity == "heading":
                    continue
                for c, st in comps.items():
                    sb = B.get(m, {}).get(c)
                    lines.append(f"| {m} | {c} | {_fmt(st['mean'], 4)} / {_fmt(st['p90'], 4)} | "
                                 f"{_fmt(sb and sb['mean'], 4)} / {_fmt(sb and sb['p90'], 4)} |")
            for kind in ("measured", "known"):
                fa, fb = A["_rho_floor"].get(kind, {}), B["_rho_floor"].get(kind, {})
                for c in fa:
                    lines.append(f"| Cramer-Rao floor ({kind}) | {c} | {_fmt(fa[c]['mean'], 4)} / {_fmt(fa[c]['p90'], 4)} | "
                                 f"{_fmt(fb.get(c, {}).get('mean'), 4)} / {_fmt(fb.get(c, {}).get('p90'), 4)} |")
            lines.append("")
    return lines


def write_figure(out_dir: Path, docs: dict | None = None) -> Path | None:
    """OUT/generalisation.png: per excitation, the mean E_ae of each rho/mass/COM method and component
    over the payloads every excitation flew (log scale), with the targets; None without matplotlib."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    from coop_aerial_env.estimation import registry

    folder = Path(out_dir) / "generalisation"
    if docs is None:
        docs = {p.stem: json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))}
    if not docs:
        return None
    common = set.intersection(*({(r["label"], r["seed"]) for r in d["results"]} for d in docs.values()))
    if not common:
        return None
    summ = {e: summarise([r for r in d["results"] if (r["label"], r["seed"]) in common]) for e, d in docs.items()}
    first = next(iter(summ.values()))
    rows = [(m, c) for m, comps in first.items() if not m.startswith("_") and registry.get(m).quantity != "heading"
            for c in comps if not (m == "rho_layout" and c == "rho_z")]
    fig, ax = plt.subplots(figsize=(12, 4.5))
    width = 0.8 / len(summ)
    for k, (e, sm) in enumerate(summ.items()):
        vals = [sm.get(m, {}).get(c, {}).get("mean") or np.nan for m, c in rows]
        ax.bar(np.arange(len(rows)) + k * width, vals, width, label=e)
    for x, (m, c) in enumerate(rows):
        tgt = _target_of(m, registry.get(m).quantity, c)
        ax.plot([x - width / 2, x + 0.8 - width / 2], [tgt[0], tgt[0]], color="k", lw=1.5)
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(rows)) + 0.4 - width / 2)
    ax.set_xticklabels([f"{m}\n{c}" for m, c in rows], rotation=90, fontsize=7)
    ax.set_ylabel("mean E_ae over the payloads (kg or m)")
    ax.set_title(f"{len(common)} payloads flown with every excitation; black: the target mean")
    ax.legend()
    fig.tight_layout()
    path = Path(out_dir) / "generalisation.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    from coop_aerial_env.sim.mission import EXCITATIONS

    ap = argparse.ArgumentParser(prog="coop-aerial generalisation", description=__doc__.split("\n\n")[0])
    ap.add_argument("--payloads", type=int, default=50, help="family payloads (default 50)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--excitation", default="default", choices=tuple(EXCITATIONS))
    ap.add_argument("--no-hard-cases", action="store_true", help="fly only the family")
    ap.add_argument("--hard-cases", nargs="*", default=None, metavar="NAME", help=f"a subset of {list(HARD_CASES)}")
    ap.add_argument("--duration", type=float, default=None, help="override the mission's duration (s; smoke tests)")
    ap.add_argument("--out-dir", default="docs", help="writes OUT/generalisation.md and OUT/generalisation/")
    ap.add_argument("--markdown-only", action="store_true", help="only regenerate the Markdown from the JSONs")
    a = ap.parse_args(argv)
    out = Path(a.out_dir)
    if not a.markdown_only:
        t0 = time.perf_counter()
        run(a.payloads, a.seed, a.excitation, out, hard=not a.no_hard_cases, duration=a.duration,
            hard_names=a.hard_cases, progress=lambda s: print(s, file=sys.stderr, flush=True))
        print(f"{a.excitation}: {time.perf_counter() - t0:.0f} s wall", file=sys.stderr)
    print(write_markdown(out))
    fig = write_figure(out)
    if fig is not None:
        print(fig)
    return 0


if __name__ == "__main__":
    sys.exit(main())
