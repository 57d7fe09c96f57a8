"""Estimator registry (coop_aerial_env/estimation/registry.py): names, metadata, factories.

Every registered method is built from one context and fed the same synthetic data of its
quantity: a rigid 3-grasp payload rotating about two axes (exact twists and attitudes, noise
added) and its exact static grasp wrenches (noise added).
"""

from __future__ import annotations

import numpy as np
import pytest

from coop_aerial_env.estimation import registry
from coop_aerial_env.sim.rotations import matrix_to_euler, rot_z, skew
from coop_aerial_env.sim.vehicle import GRAVITY

DT = 1.0 / 48.0
N = 3
LAYOUT = np.array([[-0.2309, -0.4, 0.0], [-0.2309, 0.4, 0.0], [0.4619, 0.0, 0.0]])
GAMMAS = np.array([0.2, -0.5, 1.0])
COM = np.array([0.1, 0.1, 0.0])
MASS = 0.5
REQUIRED = ("heading_paper", "heading_lsq", "rho_paper", "rho_ref10", "rho_lsq", "mass_paper",
            "mass_first_order", "mass_ref4", "mass_accel", "mass_rls", "com_eq33", "com_moment",
            "com_full_wrench")


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _samples(T=3.0, seed=0):
    """Per step a dict with every quantity's inputs for agent 0 (and the team's wrenches)."""
    rng = np.random.default_rng(seed)
    r = LAYOUT - (LAYOUT.mean(axis=0) + COM)
    G = np.zeros((6, 6 * N))
    for j in range(N):
        G[:3, 6 * j:6 * j + 3] = np.eye(3)
        G[3:, 6 * j:6 * j + 3] = skew(r[j])
        G[3:, 6 * j + 3:6 * j + 6] = np.eye(3)
    w = (np.linalg.pinv(G) @ np.r_[0.0, 0.0, MASS * GRAVITY, 0.0, 0.0, 0.0]).reshape(N, 6)
    out = []
    for t in np.arange(int(round(T / DT))) * DT:
        a, ad = 0.3 + 0.5 * np.sin(1.26 * t), 0.5 * 1.26 * np.cos(1.26 * t)
        b, bd = 0.05 + 0.2 * np.sin(1.57 * t), 0.2 * 1.57 * np.cos(1.57 * t)
        RP = rot_z(a) @ _rot_x(b)
        om_w = np.array([0.0, 0.0, ad]) + bd * (rot_z(a) @ np.array([1.0, 0.0, 0.0]))
        x0d = -np.cross(om_w, RP @ LAYOUT[0])
        Re = np.array([RP @ rot_z(g) for g in GAMMAS])
        v = np.array([Re[j].T @ (x0d + np.cross(om_w, RP @ LAYOUT[j])) for j in range(N)])
        om = np.array([Re[j].T @ om_w for j in range(N)])
        v += rng.normal(size=v.shape) * 0.1
        om += rng.normal(size=om.shape) * 0.05
        tilts = np.array([matrix_to_euler(R)[:2] for R in Re]) + rng.normal(size=(N, 2)) * 0.01
        f = w[:, :3] + rng.normal(size=(N, 3)) * 0.2
        m = w[:, 3:] + rng.normal(size=(N, 3)) * 0.02
        out.append({"R": Re[0], "tilts": tilts, "v": v, "om": om, "psi": GAMMAS - GAMMAS[0],
                    "f": f, "m": m, "vz": rng.normal(size=N) * 0.05})
    return out


def _feed(est, quantity, s):
    if quantity == "heading":
        est.update(s["R"], s["tilts"], DT)
    elif quantity == "rho":
        est.update(s["v"][0], s["om"][0], s["v"], s["om"], s["psi"], DT, rho_others=None,
                   omega_cov=0.05 ** 2)
    elif quantity == "mass":
        est.update(s["f"][:, 2], DT, vel_z=s["vz"])
    elif quantity == "com":
        est.update(s["f"], s["m"], DT)
    else:
        est.update(s["f"][:, 2], DT)


CTX = registry.EstimatorContext(n_agents=N, agent_index=0, layout=LAYOUT, omega_cov=0.05 ** 2)


def test_available_lists_every_required_name_and_filters_by_quantity():
    names = registry.available()
    assert set(REQUIRED) <= set(names)
    # every spec keeps its own name (a duplicate in the spec list would silently shadow the first;
    # `available()` lists the keys of a dict, unique by construction)
    spec_names = [s.name for s in registry._SPECS]
    assert len(spec_names) == len(set(spec_names)) and spec_names == names
    for q in registry.QUANTITIES:
        sub = registry.available(q)
        assert sub and all(registry.get(n).quantity == q for n in sub)
    assert sum(len(registry.available(q)) for q in registry.QUANTITIES) == len(names)
    with pytest.raises(ValueError, match="quantity"):
        registry.available("velocity")


def test_unknown_name_raises_value_error_listing_valid_names():
    with pytest.raises(ValueError, match="rho_lsq") as err:
        registry.get("rho_magic")
    assert "rho_magic" in str(err.value) and all(n in str(err.value) for n in REQUIRED)
    with pytest.raises(ValueError):
        registry.create("mass_guess", CTX)


def test_metadata():
    for name in registry.available():
        spec = registry.get(name)
        assert spec.name == name and spec.description and spec.origin
        assert spec.quantity in registry.QUANTITIES
        assert spec.inputs.startswith("update(")
        if spec.quantity in ("heading", "rho"):
            assert spec.observer is None
        else:
            assert spec.observer in ("sosm", "first_order")
    assert registry.get("mass_paper").observer == "sosm"
    assert registry.get("mass_first_order").observer == "first_order"
    with pytest.raises(TypeError):
        registry.get("mass_rls").presets["intercept"] = True  # presets are read-only


def test_every_method_runs_side_by_side_on_the_same_data():
    ests = registry.create_many(registry.available(), CTX)
    data = _samples()
    for s in data:
        for name, e in ests.items():
            _feed(e, registry.get(name).quantity, s)
    for name, e in ests.items():
        assert np.all(np.isfinite(np.asarray(e.estimate, dtype=float))), name
        assert isinstance(e.valid, bool), name
    # eq. 29 corrected on the last sample (no smoothing): sum_j f_jz / g, no division by N
    last_fz = data[-1]["f"][:, 2]
    assert ests["mass_paper"].estimate == pytest.approx(last_fz.sum() / GRAVITY, rel=1e-12)
    assert abs(ests["mass_paper"].estimate - MASS) < 4 * 0.2 * np.sqrt(N) / GRAVITY  # 4 sigma of the f_z noise
    assert abs(ests["mass_rls"].estimate - MASS) < 0.05
    assert np.all(np.abs(ests["com_full_wrench"].estimate - COM[:2]) < 0.01)  # LS over samples
    assert np.all(np.abs(np.rad2deg(ests["heading_lsq"].estimate - (GAMMAS - GAMMAS[0]))) < 1.0)
    for name, e in ests.items():
        e.reset()
        if registry.get(name).quantity != "shares":
            assert not e.valid, name


def test_options_context_and_errors():
    e = registry.create("rho_lsq", CTX, compensate=False, forgetting=0.999)
    assert e.compensate is False and e.forgetting == 0.999
    assert registry.create("rho_lsq", CTX).compensate is True
    assert registry.create("mass_rls_intercept", CTX).intercept is True
    e = registry.create("heading_lsq", {"n_agents": 2, "agent_index": 1, "attitude_noise": 0.02})
    assert e.n_agents == 2 and e.agent_index == 1 and e.attitude_noise == 0.02
    with pytest.raises(ValueError, match="bad option"):
        registry.create("mass_paper", CTX, not_an_option=1)
    with pytest.raises(ValueError, match="layout"):
        registry.create("com_moment", registry.EstimatorContext(n_agents=3))
    with pytest.raises(ValueError, match="layout"):
        registry.EstimatorContext(n_agents=2, layout=LAYOUT)
    with pytest.raises(ValueError, match="agent_index"):
        registry.EstimatorContext(n_agents=2, agent_index=2)
    with pytest.raises(ValueError, match="not requested"):
        registry.create_many(["mass_paper"], CTX, options={"mass_rls": {}})
    with pytest.raises(ValueError, match="context"):
        registry.create("mass_paper", 3)
