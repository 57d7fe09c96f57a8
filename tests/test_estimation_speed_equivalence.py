"""A row of the batched estimation pipeline gives what the methods' public `update`s give alone on
the same inputs.

The pipeline runs every agent as a row of one `AgentBatch` (estimation/pipeline.py): one batched
model pass (`BatchRobotModel`) for both momentum observers, one batched call of each method for
all rows, the rows of a method fed under masks. Here agent 1 of a three-agent team (paper noise, so
the covariance terms are in play; agent 1 so that rho_paper's consensus reads rho_others) is run
by the pipeline on a TeamTracker flight while a second set of the same registry methods, built
alone and unbatched, is fed through the public `update`s with agent 1's inputs of that step (the
pipeline's measurement row): every estimate, validity and PE eigenvalue must be equal bit for bit.
The observers alone are fed from Pinocchio (`RobotModel`) instead of the batched model: their
outputs agree to the models' rounding (1e-9 relative).
"""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.control.tracking import TeamTracker
from coop_aerial_env.dynamics.robot_model import RobotModel
from coop_aerial_env.estimation import registry
from coop_aerial_env.estimation.observers import MomentumObserver, SuperTwistingObserver
from coop_aerial_env.estimation.pipeline import EstimationPipeline, PipelineConfig

pytestmark = pytest.mark.slow  # a flown mission replayed through every estimator (~30 s on the loaded 2-core machine)

FLIGHT_S = 4.0
AGENT = 1
HEADINGS = ("heading_lsq", "heading_paper")
RHOS = ("rho_layout", "rho_paper", "rho_ref10", "rho_lsq", "rho_lsq_plain", "rho_lsq_filtered")


@pytest.fixture(scope="module")
def run():
    env = coop_aerial_env.parallel_env("three_triangle", noise="paper", frames="local")
    try:
        obs, _ = env.reset(seed=2)
        tracker = TeamTracker(env)
        # rho_paper gated on "partial" excitation, so that its gradient steps run within the flight
        opts = {"rho_paper": {"gate": "partial"}}
        pipe = EstimationPipeline(env, PipelineConfig.improved(extra=HEADINGS + RHOS + ("mass_first_order",),
                                                               options=opts))
        pipe.reset(obs)
        ag = pipe.batch.agents  # rows = agents 0..N-1
        ctx = registry.EstimatorContext(n_agents=env.n, agent_index=AGENT, layout=env.grasp_points,
                                        attitude_noise=ag.methods["heading_lsq"].attitude_noise)
        ref = {name: registry.create(name, ctx, **opts.get(name, {})) for name in HEADINGS + RHOS}
        model = RobotModel(env.model.urdf_path)
        ref_obs = {"sosm": SuperTwistingObserver(model), "first_order": MomentumObserver(model)}
        sl = env.obs_slices
        name = pipe.agent_names[AGENT]

        def state(o):
            o = np.asarray(o, dtype=float)
            q, v = model.from_paper(o[sl["q"]], o[sl["qdot"]])
            return q, v, o[sl["tau_applied"]]

        q, v, _ = state(obs[name])
        for ob in ref_obs.values():
            ob.reset(q, v)
        mismatches, checked, pe_reached = [], 0, False
        for k in range(int(round(FLIGHT_S / env.dt))):
            obs, _, term, _, infos = env.step(tracker.act())
            assert not any(term.values()), infos["drone_0"].get("crash")
            pipe.update(obs)
            m = ag._meas
            q, v, tau = state(obs[name])
            for kind, ob in ref_obs.items():
                mine, theirs = ob.update(q, v, tau, env.dt), ag._observers[kind].tau_ext_hat[AGENT]
                if not np.allclose(mine, theirs, rtol=1e-9, atol=1e-9):
                    mismatches.append((k, kind))
            R_e, tilts = m.R_e[AGENT], m.tilts[AGENT]
            for h in HEADINGS:
                ref[h].update(R_e, tilts, env.dt)
            psi = ref[pipe.config.heading].estimate
            for r in RHOS:
                ro = np.array([msg.rho[r][AGENT] if j != AGENT else np.full(3, np.nan)
                               for j, msg in enumerate(pipe.messages)])
                kw = {"omega_vel_cov": m.omega_vel_cov[AGENT]} if r in ("rho_lsq", "rho_lsq_plain", "rho_lsq_filtered") else {}
                ref[r].update(m.v_e[AGENT], m.w_e[AGENT], m.v_others[AGENT], m.w_others[AGENT], psi, env.dt,
                              rho_others=ro, omega_cov=m.omega_cov[AGENT], **kw)
            for n in HEADINGS + RHOS:
                a, b = ref[n], ag.methods[n]
                if not (np.array_equal(a.estimate, b.estimate[AGENT]) and a.valid == b.valid[AGENT]):
                    mismatches.append((k, n))
            for r in RHOS:
                if ref[r].pe.eigenvalues.tolist() != ag.methods[r].pe.eigenvalues[AGENT].tolist():
                    mismatches.append((k, r + ".pe"))
            pe_reached = pe_reached or ag.methods["rho_paper"].pe.reached[AGENT]
            checked += 1
        yield {"mismatches": mismatches, "checked": checked, "ag": ag, "ref": ref, "pe_reached": pe_reached}
    finally:
        env.close()


def test_every_estimate_equal_bit_for_bit(run):
    assert run["checked"] > 400
    assert run["mismatches"] == [], run["mismatches"][:10]


def test_the_comparison_is_not_vacuous(run):
    """The fits moved off their priors and the estimates differ between methods, so equality
    above compares real numbers, not zeros."""
    ag = run["ag"]
    for r in ("rho_paper", "rho_ref10", "rho_lsq", "rho_lsq_filtered"):
        assert np.any(ag.methods[r].estimate[AGENT] != 0.0), r
    assert not np.array_equal(ag.methods["rho_lsq"].estimate, ag.methods["rho_lsq_plain"].estimate)
    assert np.all(ag.methods["rho_paper"].steps > 0)
    assert np.any(ag._observers["sosm"].tau_ext_hat != ag._observers["first_order"].tau_ext_hat)


def test_fits_in_the_same_state_hold_equal_prefilters(run):
    """rho_lsq_filtered and rho_layout's inner fit (same tau, same samples) end each step with equal
    prefiltered states, in the pipeline and stand-alone. (The pipeline no longer shares the very
    arrays between them: the batched prefilter is a handful of (B, ...) array operations.)"""
    ag, ref = run["ag"], run["ref"]
    for a, b in ((ag.methods["rho_lsq_filtered"], ag.methods["rho_layout"].fit),
                 (ref["rho_lsq_filtered"], ref["rho_layout"].fit)):
        assert np.array_equal(a._wf, b._wf) and np.array_equal(a._cf, b._cf) and np.array_equal(a._P, b._P)
