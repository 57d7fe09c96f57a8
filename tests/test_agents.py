"""SB3 agents: the parameter-sharing vector env (in-process and subprocess), a training smoke run
that writes a checkpoint, and the checkpoint acting on the bare env exactly as on the wrapped env
it was trained on. Episodes use the 2 s `short_hover` scenario (tests/data) to stay fast."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.policy import TrainedPolicy, WrappedEnvPolicy, load_model  # noqa: E402
from agents.sb3_adaptor import SharedPolicyVecEnv  # noqa: E402
from agents.train import train_main  # noqa: E402
from coop_aerial_env.wrappers import EnvSpec  # noqa: E402

pytestmark = pytest.mark.slow  # PPO training runs and SB3 checkpoints (~80 s on the loaded 2-core machine)


@pytest.fixture(scope="module")
def short(request):
    from pathlib import Path

    return str(Path(request.fspath).parent / "data" / "short_hover.toml")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, short):
    out = tmp_path_factory.mktemp("run")
    rc = train_main(["--algo", "ppo", "--scenario", short, "--wrapper", "estimates", "--residual",
                     "--residual-base", "tracker", "--timesteps", "1024", "--n-steps", "128", "--batch-size", "128",
                     "--eval-freq", "512", "--eval-episodes", "1", "--checkpoint-freq", "512", "--seed", "1",
                     "--out", str(out), "--no-progress"])
    assert rc == 0
    return out


def test_smoke_run_writes_checkpoint_logs_and_evaluations(trained):
    for name in ("model.zip", "obs_norm.npz", "coop_aerial.json", "eval.csv", "progress.csv", "throughput.json",
                 "checkpoints/step_512.zip", "checkpoints/step_512_obs_norm.npz", "best/model.zip"):
        assert (trained / name).is_file(), name
    assert list(trained.glob("events.out.tfevents.*"))  # TensorBoard
    meta = json.loads((trained / "coop_aerial.json").read_text())
    assert meta["algo"] == "ppo" and meta["env"]["observation"] == "estimates" and meta["env"]["residual"]
    rows = list(csv.DictReader(open(trained / "eval.csv")))
    assert [int(r["timesteps"]) for r in rows] == [512, 1024]
    # tracker base + small residual: the 2 s hover episode is flown to its end
    assert all(float(r["mean_length"]) == 240 for r in rows)
    model, norm, spec, _ = load_model(trained / "checkpoints" / "step_512.zip")
    assert norm.mean.shape == model.observation_space.shape
    # the last row evaluates the saved final model (after the last policy update), and so does
    # the best checkpoint's row: re-evaluating them gives the logged returns exactly
    from agents.train import evaluate

    model, norm, spec, _ = load_model(trained)
    assert evaluate(model, norm, spec, [10_000])["mean_return"] == float(rows[-1]["mean_return"])
    best = max(rows, key=lambda r: float(r["mean_return"]))
    model, norm, spec, _ = load_model(trained / "best" / "model.zip")
    assert evaluate(model, norm, spec, [10_000])["mean_return"] == float(best["mean_return"])
    thr = json.loads((trained / "throughput.json").read_text())
    assert thr["cpu_s"] > 0 and thr["cpu_s_children"] == 0.0 and thr["eval_cpu_s"] <= thr["cpu_s"]


def test_checkpoint_acts_on_bare_env_as_on_wrapped_env(trained):
    """TrainedPolicy on the bare env rebuilds the wrapped observation (estimates, agent index) and
    adds the base action: the two twins fly bit-identical episodes."""
    model, norm, spec, _ = load_model(trained)
    wrapped, bare = spec.make(), spec.make_base()
    try:
        inner = WrappedEnvPolicy(None, True, model, norm)
        pol = TrainedPolicy(bare, trained)
        assert pol.privileged  # residual over the tracker, which reads the true state
        ow, _ = wrapped.reset(seed=4)
        ob, _ = bare.reset(seed=4)
        inner.reset(4), pol.reset(4)
        steps = 0
        while wrapped.agents:
            aw = inner.act({a: ow[a] for a in wrapped.agents})
            ab = pol.act({a: ob[a] for a in bare.agents})
            ow, *_ = wrapped.step(aw)
            ob, *_ = bare.step(ab)
            for a in ob:
                assert np.array_equal(ow[a][:len(ob[a])], ob[a])
            steps += 1
        assert steps == 240 and not bare.agents
    finally:
        wrapped.close(), bare.close()


@pytest.mark.parametrize("subproc", [False, True])
def test_shared_policy_vec_env(subproc, short):
    spec = EnvSpec(scenario=short, observation="privileged", residual=True, residual_base="tracker")
    venv = SharedPolicyVecEnv(spec, n_envs=2, subproc=subproc, seed=3)
    try:
        assert venv.num_envs == 4 and venv.observation_space.shape == (47 + 16 + 2,)  # true_* as est_*
        obs = venv.reset()
        assert obs.shape == (4, 65) and np.array_equal(obs[[0, 2], -2:], [[1, 0], [1, 0]])  # agent one-hot
        n = 240 if not subproc else 3  # the full episode in-process; subprocess: the same code path, briefly
        for k in range(n):
            obs, rew, done, infos = venv.step(np.zeros((4, 6), np.float32))
            assert rew.shape == (4,) and np.all(np.isfinite(obs))
            if k < 239:
                assert not done.any()
        if subproc:
            return
        assert done.all()
        assert all("terminal_observation" in i for i in infos)
        assert [("episode" in i) for i in infos] == [True, False, True, False]
        assert infos[0]["episode"]["l"] == 240
    finally:
        venv.close()


def test_family_observation_equals_the_family_padding():
    """A fixed scenario's observation padded by `family_observation` is the random family's own
    observation of the same inner env (reset and after a step), for N = 2, 3 and 4."""
    from coop_aerial_env.envs.random_family import family_observation
    from coop_aerial_env.envs.random_family import make_random_env

    fam = make_random_env(noise="paper")
    try:
        sizes = set()
        for seed in range(12):
            obs, _ = fam.reset(seed=seed)
            if fam.n in sizes:
                continue
            sizes.add(fam.n)
            with pytest.raises(ValueError, match=f"N = {fam.n}"):
                family_observation(fam.core, fam.n - 1, 0, fam.core_observations()["drone_0"])
            for k in range(2):
                core = fam.core_observations()
                for i, a in enumerate(fam.agents):
                    assert np.array_equal(family_observation(fam.core, fam.n_max, i, core[a]), obs[a])
                obs, *_ = fam.step({a: np.zeros(6, np.float32) for a in fam.agents})
        assert sizes == {2, 3, 4}
    finally:
        fam.close()


def test_random_family_checkpoint_flies_a_fixed_scenario(tmp_path):
    """A checkpoint trained on the random family acts on a fixed transport env with the family's
    padding: on a twin of one family draw (same payload, same inner seed) it flies bit for bit
    the episode it flies on the family itself. A fixed-scenario checkpoint refuses another team size."""
    from coop_aerial_env.envs.random_family import draw_payload
    from coop_aerial_env.envs.transport import CoopAerialParallelEnv

    out = tmp_path / "rand"
    rc = train_main(["--algo", "ppo", "--scenario", "random", "--wrapper", "estimates", "--residual",
                     "--residual-base", "paper", "--timesteps", "512", "--n-steps", "128", "--batch-size", "128",
                     "--eval-freq", "0", "--checkpoint-freq", "0", "--seed", "0", "--out", str(out), "--no-progress",
                     "--random-config", '{"team_sizes": [2, 3], "duration": 1.0, "pe_duration": 0.5}'])
    assert rc == 0
    spec = load_model(out)[2]
    fam = spec.make_base()
    seed = 5
    rng = np.random.default_rng(seed)
    scen = draw_payload(rng, spec.random())
    inner_seed = int(rng.integers(2**31 - 1))
    twin = CoopAerialParallelEnv(scenario=scen, **fam.env_kwargs)
    try:
        of, _ = fam.reset(seed=seed)
        ot, _ = twin.reset(seed=inner_seed)
        assert fam.n == twin.n == len(scen.payload.grasp_points)
        pf, pt = TrainedPolicy(fam, out), TrainedPolicy(twin, out)
        assert pt.pad and not pf.pad and pt.m == pf.m == 3
        pf.reset(seed), pt.reset(seed)
        for _ in range(40):
            af, at = pf.act({a: of[a] for a in fam.agents}), pt.act({a: ot[a] for a in twin.agents})
            assert sorted(af) == sorted(at) and all(np.array_equal(af[a], at[a]) for a in af)
            of, *_ = fam.step(af)
            ot, *_ = twin.step(at)
    finally:
        fam.close(), twin.close()


def test_fixed_scenario_checkpoint_refuses_another_team_size(trained):
    from coop_aerial_env.envs.transport import CoopAerialParallelEnv

    env = CoopAerialParallelEnv(scenario="three_triangle", noise="paper")
    try:
        with pytest.raises(ValueError, match="another team size"):
            TrainedPolicy(env, trained)
    finally:
        env.close()
