"""`sim.truth.derived_batch`: the grasp-wrench bookkeeping of K teams' ground truths in one pass
(what the batched privileged wrapper reads) is, bit for bit, what each truth computes on its own."""

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.sim import truth as T


@pytest.mark.parametrize("scenario", ["two_bar", "three_triangle"])
def test_batch_equals_each_truth_computed_alone(scenario):
    venv = coop_aerial_env.vector_env(scenario, num_envs=4, infos="full", noise="paper")
    try:
        venv.reset(seed=3)
        rng = np.random.default_rng(0)
        for step in range(12):
            *_, info = venv.step(rng.uniform(-0.2, 0.6, venv.action_space.shape).astype(np.float32))
            truths = list(info["ground_truth"])
            alone = [T._derived_fields(*t.__dict__["_pending"]) for t in truths]
            if step == 5:
                truths[2].rho  # noqa: B018 - one truth already read: taken as it is, not recomputed
            out = T.derived_batch(truths)
            for k, (t, ref) in enumerate(zip(truths, alone)):
                for name in T._DERIVED:
                    np.testing.assert_array_equal(np.asarray(t.__dict__[name]), np.asarray(ref[name]), err_msg=name)
                    np.testing.assert_array_equal(out[name][k], np.asarray(ref[name]), err_msg=name)
                assert "_pending" not in t.__dict__
            assert out["rho"].shape == (4, venv.n_agents, venv.n_agents, 3) and out["internal_force"].shape == (4,)
            assert np.all(np.isfinite(out["grasp_wrench"])) and np.any(out["grasp_wrench"] != 0)
    finally:
        venv.close()
    with pytest.raises(ValueError, match="at least one"):
        T.derived_batch([])
