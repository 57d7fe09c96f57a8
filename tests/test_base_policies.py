"""The residual wrapper's injected base policy (coop_aerial_env/wrappers/base_policies.py): a policy
object, a factory or a name resolved by the registered resolvers / the entry points."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import coop_aerial_env
from coop_aerial_env.wrappers import ResidualActionWrapper
from coop_aerial_env.wrappers.base_policies import (_entry_points, build_base_policy, register_base_policy_resolver,
                                                    resolve_base_policy, unregister_base_policy_resolver)


class ConstantPolicy:
    """Every agent's action the constant `value` (normalised units); counts its resets."""

    def __init__(self, env=None, value: float = 0.1):
        self.agents = list(env.possible_agents) if env is not None else ["drone_0", "drone_1"]
        self.value, self.resets, self.env = value, [], env

    def reset(self, seed: int) -> None:
        self.resets.append(seed)

    def act(self, observations: dict) -> dict:
        return {a: np.full(6, self.value, np.float32) for a in self.agents}


@pytest.fixture
def two_bar():
    env = coop_aerial_env.parallel_env("two_bar", noise="none")
    yield env
    env.close()


def _step_zero(env):
    return env.step({a: np.zeros(6, np.float32) for a in env.agents})


def test_policy_object_is_used_as_given(two_bar):
    policy = ConstantPolicy(value=0.25)
    env = ResidualActionWrapper(two_bar, base=policy, scale=0.1)
    _, infos = env.reset(seed=4)
    assert env.base_policy is policy and policy.resets == [4]
    assert np.array_equal(infos["drone_0"]["base_action"], np.full(6, 0.25, np.float32))
    *_, infos = _step_zero(env)
    assert np.array_equal(infos["drone_1"]["base_action"], np.full(6, 0.25, np.float32))


def test_factory_is_called_with_the_transport_env(two_bar):
    env = ResidualActionWrapper(two_bar, base=ConstantPolicy, scale=0.1)  # a class is a factory
    env.reset(seed=0)
    assert isinstance(env.base_policy, ConstantPolicy) and env.base_policy.env is two_bar
    built = build_base_policy(lambda e: ConstantPolicy(e, 0.5), two_bar)
    assert built.value == 0.5


def test_a_copy_keeps_its_own_base_policy(two_bar):
    env = ResidualActionWrapper(two_bar, base=ConstantPolicy, scale=0.1)
    env.reset(seed=2)
    twin = copy.deepcopy(env)
    assert twin.base_policy is not env.base_policy and twin.base_policy.resets == [2]
    twin.close()


def test_bad_bases_are_refused_naming_them(two_bar):
    with pytest.raises(TypeError, match="42"):
        ResidualActionWrapper(two_bar, base=42)
    with pytest.raises(TypeError, match="no callable reset"):
        ResidualActionWrapper(two_bar, base=lambda e: "not a policy")
    with pytest.raises(ValueError, match="no_such_policy"):
        resolve_base_policy("no_such_policy", two_bar)


def test_registered_resolver_comes_before_the_entry_points(two_bar):
    def resolver(name, env):
        if name != "constant":
            raise ValueError(f"unknown policy {name!r}")
        return ConstantPolicy(env, 0.3)

    register_base_policy_resolver(resolver)
    try:
        assert resolve_base_policy("constant", two_bar).value == 0.3
        # a name the registered one does not know falls through to the entry points (the baselines)
        assert type(resolve_base_policy("tracker", two_bar)).__name__ == "TrackerPolicy"
        with pytest.raises(ValueError, match="no_such_policy") as err:
            resolve_base_policy("no_such_policy", two_bar)
        assert "no resolver built" in str(err.value)
    finally:
        unregister_base_policy_resolver(resolver)
    with pytest.raises(ValueError, match="not a registered"):
        unregister_base_policy_resolver(resolver)


def test_this_distribution_registers_the_baselines_resolver():
    """Found even with a stale egg-info of this package in the working directory (see `_entry_points`)."""
    values = [ep.value for ep in _entry_points()]
    assert "baselines.evaluation.policies:make_policy" in values
