"""The batched wrappers over the randomised family (`wrappers/family_teams.py`): team k of
`vector_env("random", wrapper=, residual=)` sees what the ParallelEnv family chain reset with seed
s + k sees - its estimates padded to the family's M slots, its residual's base actions - through
autoresets that draw new payloads of other team sizes, in both autoreset modes."""

from __future__ import annotations

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.envs.layout import family_slices, transport_slices
from coop_aerial_env.envs.random_family import make_random_env
from coop_aerial_env.wrappers import EstimatesWrapper, ResidualActionWrapper
from coop_aerial_env.wrappers.family_teams import transport_rows

SEED = 11
K = 3
CYCLES = 60  # steps per episode: three or more episodes (payload draws) per team in STEPS
STEPS = 200


def _single_chain(wrapper, residual):
    env = make_random_env(noise="paper", infos="full", max_cycles=CYCLES)
    if residual:
        env = ResidualActionWrapper(env, base=residual)
    if wrapper:
        env = EstimatesWrapper(env, "paper")
    return env


def _rows(env, obs: dict, m: int, d: int) -> np.ndarray:
    out = np.zeros((m, d))
    for i, ag in enumerate(env.possible_agents):
        if ag in obs:
            out[i] = obs[ag]
    return out


@pytest.mark.parametrize("wrapper,residual,mode,K", [("estimates", "paper", "next_step", 6),
                                                     ("estimates", None, "next_step", K),
                                                     (None, "paper", "next_step", K),
                                                     ("estimates", "paper", "same_step", K)])
def test_team_k_sees_the_family_chain(wrapper, residual, mode, K):
    """Each team size's batched object (`family_teams`) holds several teams at K = 6 (their draws
    loaded mid-episode of the others: episodes end at different steps)."""
    venv = coop_aerial_env.vector_env("random", num_envs=K, wrapper=wrapper, residual=residual, infos="full",
                                      noise="paper", max_cycles=CYCLES, autoreset_mode=mode)
    singles = [_single_chain(wrapper, residual) for _ in range(K)]
    try:
        obs, infos = venv.reset(seed=SEED)
        m, d = venv.n_agents, obs.shape[-1]
        if wrapper:
            assert venv.obs_slices == singles[0].obs_slices
        sobs = [_rows(s, s.reset(seed=SEED + k)[0], m, d) for k, s in enumerate(singles)]
        rng = np.random.default_rng(0)
        worst, est_seen, sizes, ends = 0.0, 0, set(), 0
        pending = [False] * K  # next_step: the single's reset comes at the step after its end
        for t in range(STEPS):
            for k in range(K):
                d_k = np.abs(obs[k] - sobs[k]) / np.maximum(1.0, np.abs(sobs[k]))
                worst = max(worst, float(d_k.max()))
                if wrapper:
                    est_seen += int(np.count_nonzero(sobs[k][:, venv.obs_slices["est_rho"]]))
                sizes.add(int(infos["agent_mask"][k].sum()))
            # residual actions, or without a residual raw ones near hover (thrust mode): episodes fly and end
            a = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32) * 0.3
            if not residual:
                a[..., :4] += 0.25
            obs, rew, term, trunc, infos = venv.step(a)
            ended = (term | trunc).any(axis=1)
            for k, s in enumerate(singles):
                if pending[k]:
                    pending[k] = False
                    sobs[k] = _rows(s, s.reset()[0], m, d)
                    continue
                o, r, te, tr, _ = s.step({ag: a[k, i] for i, ag in enumerate(s.possible_agents) if ag in s.agents})
                end = any(te.values()) or any(tr.values())
                assert end == bool(ended[k]), f"team {k}: episode end differs at step {t}"
                if end:
                    ends += 1
                if end and mode == "same_step":
                    final = infos["final_obs"][k]
                    ref = _rows(s, o, m, d)
                    assert np.max(np.abs(final - ref) / np.maximum(1.0, np.abs(ref))) <= 1e-9, f"final obs, team {k}"
                    sobs[k] = _rows(s, s.reset()[0], m, d)
                elif end:
                    sobs[k] = _rows(s, o, m, d)
                    pending[k] = True
                else:
                    sobs[k] = _rows(s, o, m, d)
        assert worst <= 1e-9, worst
        assert ends >= 2 * K and len(sizes) > 1, (ends, sizes)  # redraws of other team sizes were flown
        assert not wrapper or est_seen > 0  # the estimates were compared while they held numbers
    finally:
        venv.close()
        for s in singles:
            s.close()


def test_transport_rows_cut_the_padding():
    m, n = 4, 3
    fam, tr = family_slices(m), transport_slices(n)
    obs = np.arange(m * fam["grasp_layout"].stop, dtype=float).reshape(m, -1)
    rows = transport_rows(obs, n, m)
    assert rows.shape == (n, tr["phase"].stop)
    for name in ("q", "qdot", "tau_applied", "payload_desired", "phase"):
        np.testing.assert_array_equal(rows[:, tr[name]], obs[:n, fam[name]])
    np.testing.assert_array_equal(rows[:, tr["others"]], obs[:n, fam["others"]][:, :8 * (n - 1)])


def test_uncertainty_over_the_family_is_refused():
    with pytest.raises(ValueError, match="uncertainty=True over the random family"):
        coop_aerial_env.vector_env("random", num_envs=2, wrapper="estimates", uncertainty=True)


def test_each_teams_estimates_are_its_own_pipelines():
    """`FamilyTeamPipelines.update` -> item k: team k's estimates (1, N_k), as a one-team pipeline
    built for its draw gives them; refused before a reset."""
    from coop_aerial_env.estimation.pipeline import BatchEstimationPipeline, PipelineConfig
    from coop_aerial_env.wrappers.family_teams import FamilyTeamPipelines, group_env

    k_teams, cfg = 4, PipelineConfig.paper()
    venv = coop_aerial_env.vector_env("random", num_envs=k_teams, noise="paper")
    try:
        fam = FamilyTeamPipelines(venv, lambda ge: BatchEstimationPipeline.for_env(ge, ge.num_envs, cfg))
        obs, _ = venv.reset(seed=SEED)
        with pytest.raises(RuntimeError, match=r"teams \[0, 1, 2, 3\] have not been reset yet"):
            fam.update(obs)
        fam.reset(obs, np.ones(k_teams, dtype=bool))
        sizes = [int(sc.n_agents) for sc in venv.team_scenarios]
        singles = [BatchEstimationPipeline.for_env(group_env(venv, [sc]), 1, cfg) for sc in venv.team_scenarios]
        for k, p in enumerate(singles):
            p.reset(transport_rows(obs[k], sizes[k], venv.n_agents)[None])
        worst = 0.0
        for _ in range(40):
            a = np.zeros(venv.action_space.shape, dtype=np.float32)
            a[..., :4] = 0.3
            obs, *_ = venv.step(a)
            est = fam.update(obs)
            for k, p in enumerate(singles):
                ref = p.update(transport_rows(obs[k], sizes[k], venv.n_agents)[None])
                assert est[k].mass.shape == (1, sizes[k])
                for f in ("mass", "com", "rho", "heading", "shares", "grasp_force"):
                    worst = max(worst, float(np.nanmax(np.abs(getattr(est[k], f) - getattr(ref, f)))))
                assert {q: v.tolist() for q, v in est[k].valid.items()} == {q: v.tolist() for q, v in ref.valid.items()}
        assert worst <= 1e-12 and len(set(sizes)) > 1, (worst, sizes)
    finally:
        venv.close()


def test_family_estimates_is_a_sequence_of_the_teams():
    """`FamilyEstimates`: K items, each team's rows of its size's batch (None without), slices and
    negative indices as a list's, an index out of range an IndexError."""
    from coop_aerial_env.estimation.pipeline import BatchEstimates
    from coop_aerial_env.wrappers.family_teams import FamilyEstimates

    def batch(k, n, v):
        a = np.full((k, n), v, dtype=float)
        return BatchEstimates(mass=a, com=np.zeros((k, n, 2)), rho=np.zeros((k, n, n, 3)), heading=np.zeros((k, n, n)),
                              shares=np.zeros((k, n, n)), centroid=np.zeros((k, n, 3)), grasp_force=np.zeros((k, n, 3)),
                              grasp_moment=np.zeros((k, n, 3)), valid={"mass": a > 0}, methods={"m": (a, a > 0)},
                              time=np.arange(k, dtype=float))
    two, three = batch(4, 2, 1.0), batch(4, 3, 2.0)
    two.mass[1] = 5.0
    e = FamilyEstimates(4, {2: (np.array([False, True, False, False]), two),
                            3: (np.array([True, False, False, True]), three)})
    assert len(e) == 4 and e[2] is None
    assert e[1].mass.tolist() == [[5.0, 5.0]] and e[1].time.tolist() == [1.0]
    assert e[-1].mass.shape == (1, 3) and e[-1].time.tolist() == [3.0]
    assert [x is None for x in e] == [False, False, True, False] and len(e[1:3]) == 2
    with pytest.raises(IndexError):
        e[4]
