"""Base policies of `ResidualActionWrapper`: what can be injected, and how a name is resolved.

The wrappers import no policy package (`baselines/`, `agents/`): the base policy is injected.
`ResidualActionWrapper(env, base=...)` and `build_base_policy(base, core_env)` take

| base | the base policy |
|---|---|
| an object with `reset(seed)` and `act(observations) -> {agent: action (A,)}` | that object, for every inner env |
| a callable `factory(core_env) -> policy` (a class too) | its result; called again when the random family rebuilds its inner env |
| a name (str) | `resolve_base_policy(name, core_env)` |

Actions are the transport env's normalised actions in [-1, 1]; observations its per-agent
observations (`coop_aerial_env/envs/transport.py` docstring). A policy built for one transport
env may not fit another (team size, grasp layout): over the random family give a factory or a name.

Names are resolved by resolvers, `resolver(name, core_env) -> policy`, which raise ValueError
naming the value for a name they do not know: those registered with
`register_base_policy_resolver(resolver)`, then those of the entry-point group
`coop_aerial_env.base_policies` (loaded on the first name resolved), in that order; the first
that builds a policy wins. This distribution's `pyproject.toml` registers
`baselines.evaluation.policies:make_policy` there (`paper`, `first_order`, `improved`, `nominal`,
`random`, `tracker`, `hover`, `module:callable`, `sb3:PATH.zip`; see its docstring), so
`EnvSpec(residual=True, residual_base="paper")` and `coop-aerial train --residual` resolve
the baseline without this package importing it.
"""

from __future__ import annotations

from importlib import metadata
from typing import Any, Callable, Protocol, runtime_checkable

__all__ = ["ENTRY_POINT_GROUP", "BasePolicy", "build_base_policy", "check_base", "is_policy",
           "register_base_policy_resolver", "resolve_base_policy", "unregister_base_policy_resolver"]

ENTRY_POINT_GROUP = "coop_aerial_env.base_policies"

Resolver = Callable[[str, Any], Any]


@runtime_checkable
class BasePolicy(Protocol):
    def reset(self, seed: int) -> None: ...

    def act(self, observations: dict) -> dict: ...


_registered: list[Resolver] = []
_from_entry_points: list[tuple[str, Resolver | Exception]] | None = None  # loaded once, on first use


def register_base_policy_resolver(resolver: Resolver) -> Resolver:
    """Add `resolver(name, core_env) -> policy`, tried before the entry points (latest first)."""
    if not callable(resolver):
        raise TypeError(f"a base-policy resolver must be callable, got {resolver!r}")
    _registered.insert(0, resolver)
    return resolver


def unregister_base_policy_resolver(resolver: Resolver) -> None:
    """Remove a resolver added by `register_base_policy_resolver` (ValueError if it was not)."""
    if resolver not in _registered:
        raise ValueError(f"{resolver!r} is not a registered base-policy resolver")
    _registered.remove(resolver)


def _entry_points() -> list:
    """The group's entry points of every distribution on sys.path, sorted by (name, value).

    Not `metadata.entry_points(group=...)`: that reads only the first distribution of each name,
    and a stale `coop_aerial_env.egg-info` in the working directory (a build's left-over, first on
    sys.path) would hide the installed package's entry points."""
    found = {}
    for dist in metadata.distributions():
        for ep in dist.entry_points:
            if ep.group == ENTRY_POINT_GROUP:
                found.setdefault((ep.name, ep.value), ep)
    return [found[k] for k in sorted(found)]


def _entry_point_resolvers() -> list[tuple[str, Resolver | Exception]]:
    """(entry-point value, resolver or the error its loading raised), sorted by entry-point name."""
    global _from_entry_points
    if _from_entry_points is None:
        loaded = []
        for ep in _entry_points():
            try:
                loaded.append((ep.value, ep.load()))
            except Exception as exc:  # a broken plugin: reported if no other resolver knows the name
                loaded.append((ep.value, exc))
        _from_entry_points = loaded
    return _from_entry_points


def is_policy(obj) -> bool:
    """An object (not a class) with callable `reset` and `act`."""
    return not isinstance(obj, type) and all(callable(getattr(obj, m, None)) for m in ("reset", "act"))


def _checked(policy, source):
    if not is_policy(policy):
        raise TypeError(f"base policy {source!r} gave {policy!r}, which has no callable reset(seed) and "
                        f"act(observations)")
    return policy


def resolve_base_policy(name: str, env) -> BasePolicy:
    """The policy the first resolver builds for the name `name` and the transport env `env`."""
    resolvers = [(repr(r), r) for r in _registered] + _entry_point_resolvers()
    if not resolvers:
        raise ValueError(f"base policy {name!r} is a name, and no resolver of names is registered (the "
                         f"entry-point group {ENTRY_POINT_GROUP!r} is empty: is coop-aerial-env installed, "
                         f"`pip install -e .`?); pass a policy object or a factory(core_env) instead")
    errors = []
    for where, resolver in resolvers:
        if isinstance(resolver, Exception):
            errors.append(f"{where} cannot be loaded: {type(resolver).__name__}: {resolver}")
            continue
        try:
            return _checked(resolver(name, env), name)
        except ValueError as exc:
            if len(resolvers) == 1:
                raise
            errors.append(f"{where}: {exc}")
    raise ValueError(f"no resolver built the base policy {name!r}: " + "; ".join(errors))


def check_base(base) -> None:
    """TypeError naming `base` unless it is a name, a policy object or a factory (the table above)."""
    if not (isinstance(base, str) or is_policy(base) or callable(base)):
        raise TypeError(f"base must be a policy name (str), an object with reset(seed) and act(observations), "
                        f"or a factory(core_env) -> policy; got {base!r}")


def build_base_policy(base, env) -> BasePolicy:
    """The base policy `base` (a name, a policy object or a factory: the table above) for the
    transport env `env`."""
    check_base(base)
    if isinstance(base, str):
        return resolve_base_policy(base, env)
    if is_policy(base):
        return base
    return _checked(base(env), base)
