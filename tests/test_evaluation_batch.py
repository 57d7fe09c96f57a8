"""The evaluation flown in batches (issue 16): a batch's records equal those of the same seeds flown
one at a time - also when a team crashes mid-batch and its slot is refilled while the others fly on
- a resumed interrupted batch flies only the missing episodes, and bad --batch values are refused.

Short episodes: tests/data/short_hover.toml (2 s, 1 s PE swing; metric window t >= 1 s) flown by
the scripted baseline (every estimator side by side) and by `random` (crashes within ~0.3 s).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from baselines.evaluation.episode import BatchPolicy, run_episode, run_episodes
from baselines.evaluation.runner import (EvalConfig, _Evaluator, _Rig, chunks, load_episodes, resolve_estimators,
                                         run_evaluation)
from coop_aerial_env.cli import main as cli_main

DATA = Path(__file__).parent / "data"
SHORT = str(DATA / "short_hover.toml")
REL = 1e-9


def _close(a, b, where: str) -> None:
    if a is None or b is None or (isinstance(a, float) and math.isnan(a)):
        assert (a is None or math.isnan(a)) and (b is None or math.isnan(b)), (where, a, b)
    else:
        assert abs(a - b) <= REL * max(abs(a), abs(b)), (where, a, b)


def assert_same_records(batch: list, alone: list) -> None:
    """Identical index, seed, steps, crash, success, sample counts and coverage; every metric and
    series value within 1e-9 relative."""
    assert sorted(r.index for r in batch) == sorted(r.index for r in alone)
    alone = {r.index: r for r in alone}
    for r in batch:
        o = alone[r.index]
        assert (r.seed, r.steps, r.crash, r.success) == (o.seed, o.steps, o.crash, o.success), r.index
        for key in ("sim_time", "return_", "tracking_rmse", "final_error", "max_internal_force"):
            _close(getattr(r, key), getattr(o, key), f"episode {r.index} {key}")
        assert r.errors.keys() == o.errors.keys()
        for m, comps in r.errors.items():
            for comp, w in comps.items():
                v = o.errors[m][comp]
                assert (w["samples"], w["coverage"]) == (v["samples"], v["coverage"]), (r.index, m, comp)
                for stat in ("E_ae", "E_me"):
                    _close(w[stat], v[stat], f"episode {r.index} {m} {comp} {stat}")
        assert r.series.keys() == o.series.keys()
        for key, arr in r.series.items():
            np.testing.assert_allclose(arr, o.series[key], rtol=REL, atol=0, equal_nan=True, err_msg=key)


def _config(**kw) -> EvalConfig:
    base = dict(scenario=SHORT, policy="paper", estimators=resolve_estimators("all"), episodes=3, noise="paper",
                seed=7, t_eval=1.0)
    base.update(kw)
    return EvalConfig(**base)


def _fly(config: EvalConfig, batch: int) -> list:
    ev = _Evaluator(config, batch)
    try:
        return ev.run(list(range(config.episodes)))
    finally:
        ev.close()


def test_a_batch_of_three_equals_the_episodes_flown_one_at_a_time():
    cfg = _config()
    batch, alone = _fly(cfg, 3), _fly(cfg, 1)
    assert_same_records(batch, alone)
    assert all(r.crash is None and r.steps == 240 for r in batch)
    assert all(w["samples"] > 0 for r in batch for comps in r.errors.values() for w in comps.values()
               if not w["E_ae"] is None and w["coverage"] > 0)
    # the batch's wall time is shared by its episodes
    assert all(r.wall_time > 0 for r in batch)


class _CrashSeed(BatchPolicy):
    """A batched policy whose team flying seed `seed` cuts every rotor (action -1) from its 20th step
    on: that episode crashes while the others of its batch fly on."""

    def __init__(self, inner, seed: int):
        self.inner, self.seed = inner, seed
        self.seeds = None
        self.steps = None

    def reset(self, seeds, teams) -> None:
        self.inner.reset(seeds, teams)
        if self.seeds is None:
            self.seeds, self.steps = np.array(seeds), np.zeros(len(seeds), dtype=int)
        self.seeds[teams], self.steps[teams] = np.asarray(seeds)[teams], 0

    def act(self, obs, estimates=None):
        a = np.array(self.inner.act(obs, estimates))
        self.steps += 1
        cut = (self.seeds == self.seed) & (self.steps >= 20)
        a[cut, :, :4] = -1.0
        return a


def _fly_crashing(cfg: EvalConfig, k: int, seeds: list, crash_seed: int) -> list:
    rig = _Rig(cfg, k, cfg.estimators)
    try:
        policy = _CrashSeed(rig.policy, crash_seed)
        ev = _Evaluator(cfg, k)
        recs = run_episodes(rig.venv, policy, rig.pipeline, cfg.estimators, ev.quantities, range(len(seeds)), seeds,
                            ev.settings, shared=rig.shared, policy_pipeline=rig.own)
    finally:
        rig.close()
    return recs


def test_a_crash_mid_batch_refills_its_slot_and_changes_no_record():
    """Episode 1 crashes at ~0.2 s; episode 2 then starts in its slot while episode 0 flies on (a reset
    of one team's env, policy and pipeline rows mid-batch): every record equals the episode alone."""
    cfg = _config(estimators=("mass_paper", "rho_lsq", "heading_lsq", "com_eq33", "shares_paper"))
    seeds = [7, 8, 9]
    batch = _fly_crashing(cfg, 2, seeds, 8)
    alone = [r for j in range(3) for r in _fly_crashing(cfg, 1, [seeds[j]], 8)]
    for j, r in enumerate(alone):
        r.index = j
    assert [r.index for r in batch] == [1, 0, 2]            # the crash ends first, the refilled slot last
    crashed = next(r for r in batch if r.index == 1)
    assert crashed.crash is not None and crashed.steps < 120 and not crashed.success
    assert_same_records(batch, alone)


def test_random_batches_with_refills_equal_the_single_env():
    """`random` crashes each episode at its own step: 5 episodes through 2 slots (each freed slot
    refilled) equal run_episode on the single env, one episode at a time."""
    import coop_aerial_env
    from baselines.evaluation.policies import RandomPolicy
    from coop_aerial_env.estimation import registry
    from baselines.evaluation.runner import make_batch_pipeline, pipeline_config

    cfg = _config(policy="random", estimators=("mass_paper", "rho_paper"), episodes=5, seed=3)
    ev = _Evaluator(cfg, 2)
    try:
        batch = ev.run(range(5))
    finally:
        ev.close()
    env = coop_aerial_env.parallel_env(SHORT, noise="paper")
    try:
        q = {m: registry.get(m).quantity for m in cfg.estimators}
        pipe = make_batch_pipeline(env, 1, pipeline_config("paper", cfg.estimators))
        alone = [run_episode(env, RandomPolicy(env), pipe, cfg.estimators, q, j, 3 + j, ev.settings) for j in range(5)]
    finally:
        env.close()
    assert len({r.steps for r in batch}) > 1 and all(r.crash for r in batch)
    assert_same_records(batch, alone)


def test_resume_after_an_interrupted_batch(tmp_path):
    cfg = _config(policy="random", estimators=("mass_paper", "rho_paper"), episodes=4, seed=3)
    out = tmp_path / "run"
    seen = []

    def interrupt(rec):
        seen.append(rec.index)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_evaluation(cfg, out, workers=1, batch=4, progress=False, on_episode=interrupt)
    kept = [r["index"] for r in load_episodes(out)]
    assert kept == seen and len(kept) == 1 and not (out / "results.json").exists()
    first = load_episodes(out)[0]
    seen.clear()
    # resumed 2 episodes at once: only the missing episodes fly
    res = run_evaluation(cfg, out, workers=1, batch=2, progress=False, on_episode=lambda rec: seen.append(rec.index),
                         figures=False)
    assert sorted(seen) == sorted(set(range(4)) - set(kept)) and res["episodes"] == 4
    recs = load_episodes(out)
    assert recs[kept[0]] == first                              # the kept record untouched
    # the same records as an uninterrupted run at batch 1
    run_evaluation(cfg, tmp_path / "whole", workers=1, batch=1, progress=False, figures=False)
    for a, b in zip(recs, load_episodes(tmp_path / "whole")):
        a.pop("wall_time"), b.pop("wall_time")
        assert a == b
    assert json.loads((out / "results.json").read_text())["episodes"] == 4


def test_chunks_share_the_missing_episodes_among_the_workers():
    assert chunks(range(30), 16, 2) == [list(range(15)), list(range(15, 30))]
    assert chunks(range(30), 8, 2) == [list(range(0, 8)), list(range(8, 16)), list(range(16, 24)), list(range(24, 30))]
    assert chunks([4, 9], 16, 1) == [[4, 9]] and chunks([], 4, 2) == []
    assert chunks(range(3), 1, 2) == [[0], [1], [2]]


@pytest.mark.parametrize("bad", ["0", "-1", "x"])
def test_bad_batch_values_are_refused_naming_the_value(tmp_path, capsys, bad):
    out = tmp_path / "out"
    commands = {"evaluate": ["--scenario", SHORT, "--policy", "random", "--out", str(out)],
                "table2": ["--out", str(out)], "leaderboard": ["--out-dir", str(out)],
                "mission-check": ["--scenarios", SHORT], "observer-study": ["--quick"]}
    for command, argv in commands.items():
        assert cli_main([command, *argv, "--batch", bad]) == 2, command
        err = capsys.readouterr().err.strip().splitlines()
        expected = f"got {bad!r}" if bad == "x" else f"got {bad}"
        assert len(err) == 1 and "--batch" in err[0] and expected in err[0], (command, err)
    assert not out.exists()
    with pytest.raises(ValueError, match=f"batch must be an integer >= 1, got {bad if bad != 'x' else repr(bad)}"):
        run_evaluation(_config(policy="random", estimators=()), out, batch=int(bad) if bad != "x" else bad)
    assert not out.exists()
