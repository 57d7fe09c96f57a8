"""A 10 s noise-free hover (TeamTracker(hold=True)): the rigid grasp holds, the payload's COM is
where the scenario puts it, and the grasp reaction forces of the ground truth balance the payload
(statics: sum f = m_o g, sum of moments about the COM = 0)."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker

pytestmark = pytest.mark.slow  # a hover flown per scenario and action mode in a module fixture (~65 s on the loaded 2-core machine)

SCENARIOS = ("two_bar", "three_triangle")
ACTION_MODES = ("thrust", "wrench")
G = 9.81                # m/s^2 (SPEC)
HOVER_S = 10.0          # s
STATICS_WINDOW_S = 1.0  # s, the last second of the hover
GRASP_TOL = 1e-3        # m
COM_TOL = 1e-3          # m
FORCE_REL_TOL = 0.01    # of m_o g
MOMENT_TOL = 0.005      # N m (measured residual <= 1e-4 N m; 1.6 N m with the torque in the wrong axes)


@pytest.fixture(scope="module", params=[(s, m) for s in SCENARIOS for m in ACTION_MODES],
                ids=lambda p: f"{p[0]}-{p[1]}")
def hover_record(request):
    """Fly the hover once per (scenario, action mode) and record, every step: the grasp errors, the
    COM error, the total grasp force and the total grasp moment about the payload COM."""
    scenario, mode = request.param
    env = coop_aerial_env.parallel_env(scenario=scenario, action_mode=mode, noise="none")
    try:
        env.reset(seed=0)
        tracker = TeamTracker(env, hold=True)
        com_local = np.asarray(env.scenario.payload.com, dtype=float)
        n = int(round(HOVER_S / env.dt))
        rec = {"grasp": [], "com": [], "force": [], "moment": [], "time": []}
        for k in range(n):
            _, _, terms, truncs, infos = env.step(tracker.act())
            assert not any(terms.values()) and not any(truncs.values()), \
                f"{scenario}/{mode}: hover ended at step {k}: crash={infos['drone_0'].get('crash')!r}"
            ps = env.world.payload_state()
            team = env.world.team_state()
            grasp_world = ps.position + env.grasp_points @ ps.rotation.T
            rec["grasp"].append(np.linalg.norm(team.gripper_position - grasp_world, axis=1))
            rec["com"].append(np.linalg.norm(ps.com_position - (ps.position + ps.rotation @ com_local)))
            w = infos["drone_0"]["ground_truth"].grasp_wrench  # (N, 6): force, moment about grasp point
            arm = grasp_world - ps.com_position
            rec["force"].append(w[:, :3].sum(axis=0))
            rec["moment"].append((np.cross(arm, w[:, :3]) + w[:, 3:]).sum(axis=0))
            rec["time"].append(infos["drone_0"]["time"])
        out = {k: np.array(v) for k, v in rec.items()}
        out.update(scenario=scenario, mode=mode, mass=float(env.scenario.payload.mass), dt=env.dt)
        yield out
    finally:
        env.close()


def test_grasp_holds_every_step(hover_record):
    worst = hover_record["grasp"].max()
    k, i = np.unravel_index(hover_record["grasp"].argmax(), hover_record["grasp"].shape)
    assert worst < GRASP_TOL, (f"{hover_record['scenario']}/{hover_record['mode']}: gripper of drone_{i} is "
                               f"{worst * 1e3:.3f} mm from its grasp point at t = {hover_record['time'][k]:.3f} s")


def test_payload_com_where_the_scenario_puts_it(hover_record):
    assert hover_record["com"].max() < COM_TOL


def _window(rec, key):
    n = int(round(STATICS_WINDOW_S / rec["dt"]))
    return rec[key][-n:].mean(axis=0)


def test_grasp_forces_carry_the_payload_weight(hover_record):
    """sum_i f_i = (0, 0, m_o g) in a steady hover, within 1% of m_o g (the last second's mean)."""
    f = _window(hover_record, "force")
    weight = hover_record["mass"] * G
    assert f[2] == pytest.approx(weight, rel=FORCE_REL_TOL), f"sum f_z = {f[2]:.4f} N, m_o g = {weight:.4f} N"
    assert np.linalg.norm(f[:2]) < FORCE_REL_TOL * weight, f"horizontal sum of grasp forces {f[:2]} N"


def test_grasp_moments_balance_about_the_com(hover_record):
    """sum_i (r_i - r_com) x f_i + m_i = 0 (tolerance 0.005 N m, the last second's mean): the
    constraint wrench is about the grasp point and the COM is where the scenario says."""
    m = _window(hover_record, "moment")
    assert np.linalg.norm(m) < MOMENT_TOL, f"total moment about the COM {m} N m"
