"""baselines/generalisation.py: the output's structure, errors measured against the simulator's
truth, the rho floor's arithmetic; sim/mission.py's excitation options (the default unchanged, the
smooth swing's rates continuous, the batched planner equal to the mission)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from baselines import generalisation as gen
from baselines.planner import PayloadPlanner
from coop_aerial_env.sim.mission import EXCITATIONS, Mission, SmoothSwingSpec, swing_envelope, with_excitation
from coop_aerial_env.sim.scenario import load_scenario

SHORT = 3.0   # s, the smoke flight (PE 1 s, window from 2 s)


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """One two-point family payload (the seed's first N = 2 draw), flown SHORT s, every step
    recorded (record_hz = the control rate), and the same through `run`."""
    seed = next(s for s in range(50) if gen.family_payloads(1, s)[0][1].n_agents == 2)
    label, scen, ep_seed = gen.family_payloads(1, seed, duration=SHORT)[0]
    one = gen.fly_payload(label, scen, ep_seed, record_hz=120.0, keep_series=True)
    out = tmp_path_factory.mktemp("gen")
    doc = gen.run(1, seed, "default", out, hard=False, duration=SHORT, record_hz=120.0, progress=lambda s: None)
    return scen, one, doc, out


def test_output_structure(flown):
    scen, one, doc, out = flown
    saved = json.loads((out / "generalisation" / "default.json").read_text())
    assert saved["excitation"] == "default" and len(saved["results"]) == 1
    r = saved["results"][0]
    assert set(r["errors"]) == set(gen.methods())
    for m, comps in r["errors"].items():
        for c, e in comps.items():
            assert set(e) == {"E_ae", "E_me", "samples", "coverage"}
    assert set(saved["summary"]) == {"family (all)", "family N=2"}
    s = saved["summary"]["family (all)"]["mass_paper"]["mass"]
    assert s["n"] == 1 and s["mean"] == pytest.approx(r["errors"]["mass_paper"]["mass"]["E_ae"])
    assert set(r["rho_floor"]) == {"measured", "known", "excitation"}
    md = gen.write_markdown(out).read_text()
    assert "| mass_paper |" in md and "family N=2" in md
    # a rerun resumes: nothing is flown again
    again = gen.run(1, saved["seed"], "default", out, hard=False, duration=SHORT, record_hz=120.0,
                    progress=lambda s: pytest.fail(f"flew again: {s}"))
    assert again["results"] == saved["results"]


def test_errors_are_against_the_simulators_truth(flown):
    """The reported E_ae equal mean |estimate - truth| recomputed from the stored series, with the
    truth the drawn payload's mass and COM (what the simulator flies) and the true rho."""
    scen, one, doc, out = flown
    ser = one["_series"]
    t = ser["t"]
    win = t >= one["t_eval"]
    assert win.sum() > 10
    assert one["truth"]["mass"] == scen.payload.mass
    assert one["truth"]["com"] == pytest.approx(list(scen.payload.com[:2]))
    checked = []
    for m in gen.methods():
        q = {"mass": "mass", "com": "com", "rho": "rho"}.get(gen.registry_quantity(m))
        if q is None:
            continue
        est = ser[f"est/{m}"][win]
        if q == "mass":
            err = {"mass": est - scen.payload.mass}
        elif q == "com":
            err = {"com_x": est[..., 0] - scen.payload.com[0], "com_y": est[..., 1] - scen.payload.com[1]}
        else:
            true = ser["true/rho"][win]
            off = ~np.eye(scen.n_agents, dtype=bool)
            d = (est - true)[:, off]
            err = {"rho_x": d[..., 0], "rho_y": d[..., 1], "rho_z": d[..., 2]}
        for c, e in err.items():
            a = np.abs(e)[np.isfinite(e)]
            rep = one["errors"][m][c]["E_ae"]
            if not len(a):
                assert rep is None
                continue
            assert rep == pytest.approx(float(a.mean()), rel=1e-9, abs=1e-12), (m, c)
            checked.append(f"{m}/{c}")
    # several mass methods and at least one method of COM and of rho were valid in the window
    assert sum(c.startswith("mass_") for c in checked) >= 3, checked
    assert any(c.startswith("com_") for c in checked) and any(c.startswith("rho_") for c in checked), checked


def test_rho_floor_arithmetic():
    """A constant yaw rate w about z over k samples: I = k S(w)^T W^-1 S(w), so the floor of each
    horizontal axis is sqrt(2/pi) sqrt(W_other / k) / w, and rho_z is unobservable."""
    dt, T, w = 0.01, 4.0, 0.5
    t = np.arange(0.0, T + dt / 2, dt)
    R = np.array([[[math.cos(w * x), -math.sin(w * x), 0], [math.sin(w * x), math.cos(w * x), 0], [0, 0, 1]]
                  for x in t])
    layout = np.array([[0.0, 0.4, 0.0], [0.0, -0.4, 0.0]])
    qs = np.array([0.4, 0.4, 0.2, 0.02, 0.02, 0.02, 0.2, 0.2])
    f = gen.rho_crlb(t, R, layout, np.array([0.0, 0.0]), qs, t_eval=T, t_end=T, n_points=1)
    k = len(t) - 1
    # rho = (0, -0.8, 0); S(rho) Sigma_w S(rho)^T adds 0.64 sigma_wz^2 on x, 0.64 sigma_wx^2 on z
    var_x = 2 * 0.16 + 0.64 * 0.02 ** 2
    var_y = 2 * 0.16
    # w = w e_z: S(w) rho = w (-rho_y, rho_x, 0), so rho_x is read on the y velocity and vice versa
    assert f["measured"]["rho_x"] == pytest.approx(math.sqrt(2 / math.pi) * math.sqrt(var_y / k) / w, rel=1e-6)
    assert f["measured"]["rho_y"] == pytest.approx(math.sqrt(2 / math.pi) * math.sqrt(var_x / k) / w, rel=1e-6)
    assert f["measured"]["rho_z"] == math.inf   # yaw only: rho_z unobservable
    assert f["excitation"]["yaw_rate_sq_integral_before_t_eval"] == pytest.approx(w * w * T, rel=1e-6)


def test_default_excitation_is_the_mission_unchanged():
    for name in ("two_bar", "three_triangle"):
        scen = load_scenario(name)
        assert with_excitation(name, "default") is scen
        assert type(with_excitation(name, "tilt").mission).__name__ == "MissionSpec"
    with pytest.raises(ValueError, match="excitation must be one of"):
        with_excitation("two_bar", "wobble")
    with pytest.raises(ValueError, match="pe_ramp must be in"):
        SmoothSwingSpec(start=np.zeros(3) + 0.6, goal=np.ones(3), pe_ramp=3.0)
    assert EXCITATIONS["default"] == {}


@pytest.mark.parametrize("name", ["two_bar", "three_triangle"])
def test_smooth_swing_starts_and_ends_at_rest(name):
    smooth = with_excitation(load_scenario(name).with_mission(pe_tilt_amplitude=0.17), "smooth")
    assert isinstance(smooth.mission, SmoothSwingSpec)
    m, plain = Mission(smooth), Mission(load_scenario(name).with_mission(pe_tilt_amplitude=0.17))
    T = smooth.mission.pe_duration
    for t in (0.0, T - 1e-9):
        assert np.abs(m.at(t).angular_velocity).max() < 1e-6
    assert np.abs(plain.at(0.0).angular_velocity).max() > 0.5   # the default swing starts at its peak rate
    # between the ramps, the smooth swing is the plain one
    mid = 0.5 * T
    assert np.allclose(m.at(mid).rotation, plain.at(mid).rotation, atol=1e-12)
    # rates and accelerations are the derivatives of the pose (central differences)
    h = 1e-5
    for t in np.linspace(0.05, T - 0.05, 23):
        a, b = m.at(t - h), m.at(t + h)
        assert np.allclose((b.position - a.position) / (2 * h), m.at(t).linear_velocity, atol=1e-5)
        assert np.allclose((b.linear_velocity - a.linear_velocity) / (2 * h), m.at(t).linear_acceleration, atol=1e-4)
    # the batched planner's reference equals the mission time by time
    t = np.linspace(0.0, smooth.mission.duration - 0.01, 301)
    ref = PayloadPlanner(smooth).reference(t)
    for k, x in enumerate(t):
        r = m.at(float(x))
        assert np.allclose(ref.rotation[k], r.rotation, atol=1e-14) and np.allclose(ref.position[k], r.position, atol=1e-14)
        assert np.allclose(ref.angular_velocity[k], r.angular_velocity, atol=1e-13)


def test_swing_envelope_derivatives():
    t = np.linspace(0.0, 5.0, 2001)
    e, de, dde = swing_envelope(t, 5.0, 1.0)
    assert e[0] == 0.0 and e[-1] == 0.0 and de[0] == 0.0 and abs(de[-1]) < 1e-12 and np.all(e[(t > 1) & (t < 4)] == 1)
    inner = slice(1, -1)   # np.gradient is one-sided at the ends
    assert np.allclose(np.gradient(e, t)[inner], de[inner], atol=2e-3)
    assert np.allclose(np.gradient(de, t)[inner], dde[inner], atol=5e-2)   # the jerk steps at the ramp ends
