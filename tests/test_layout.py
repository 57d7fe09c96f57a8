"""Layout: the simulation core, the dynamics model, the estimators, the controllers, the envs and the
wrappers import no RL library and nothing from `baselines/` or `agents/` (the base policy of the
residual wrapper is injected: `coop_aerial_env/wrappers/base_policies.py`); the core (sim,
dynamics, estimation, control) imports neither Gymnasium nor PettingZoo, the env API. The
command-line tools beside them (`cli.py`, `bench.py`, ...) may import the baselines inside their
command functions, never at module level.

Read from the source (ast): every `import` / `from ... import` (inside functions too; relative ones
resolved) and every `importlib.import_module("...")` / `__import__("...")` with a literal name.
Nothing is imported, so the test takes well under a second.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "coop_aerial_env"
LIBRARY = ("sim", "dynamics", "estimation", "control", "envs", "wrappers")
CORE = ("sim", "dynamics", "estimation", "control")
POLICY_PACKAGES = ("baselines", "agents")
RL_LIBRARIES = ("stable_baselines3", "torch", "ray", "torchrl", "tianshou", "supersuit", "agilerl")
ENV_API = ("gymnasium", "pettingzoo")
_FUNCTION_SCOPES = (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)


def imports(source: str, module: str) -> list[tuple[int, str, bool]]:
    """(line, absolute module name, at module level) of every import in `source`, the text of the
    module `module` (dotted; a package's `__init__` is the package's name)."""
    is_package = module.endswith(".__init__")
    package = module.split(".")[:-1]  # the package a relative import starts from
    if is_package:
        module = module[: -len(".__init__")]
    found = []

    def visit(node, in_function: bool) -> None:
        if isinstance(node, ast.Import):
            found.extend((node.lineno, a.name, not in_function) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                found.append((node.lineno, node.module, not in_function))
            else:
                base = package[: len(package) - (node.level - 1)]
                found.append((node.lineno, ".".join(base + ([node.module] if node.module else [])), not in_function))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else (f.id if isinstance(f, ast.Name) else "")
            if name in ("import_module", "__import__"):
                found.append((node.lineno, node.args[0].value, not in_function))
        inner = in_function or isinstance(node, _FUNCTION_SCOPES)
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(ast.parse(source), False)
    return found


def _modules(subpackages):
    for sub in subpackages:
        for path in sorted((PACKAGE / sub).rglob("*.py")):
            rel = path.relative_to(PACKAGE.parent).with_suffix("")
            yield path, ".".join(rel.parts)


def _violations(subpackages, forbidden, module_level_only: bool = False) -> list[str]:
    bad = []
    for path, module in _modules(subpackages):
        for line, name, top in imports(path.read_text(encoding="utf-8"), module):
            if name.split(".")[0] in forbidden and (top or not module_level_only):
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {name}")
    return bad


@pytest.mark.parametrize("sub", LIBRARY)
def test_library_imports_no_policy_package_and_no_rl_library(sub):
    files = list(_modules([sub]))
    assert files, f"no modules found under {PACKAGE / sub}"
    bad = _violations([sub], POLICY_PACKAGES + RL_LIBRARIES)
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("sub", CORE)
def test_core_imports_no_env_api(sub):
    bad = _violations([sub], ENV_API)
    assert not bad, "\n".join(bad)


def test_tools_import_policy_packages_only_inside_functions():
    """`cli.py`, `bench.py`, `soak.py`, `__init__.py` (the package's top-level modules)."""
    tops = sorted(PACKAGE.glob("*.py"))
    assert any(p.name == "cli.py" for p in tops)
    bad = []
    for path in tops:
        module = "coop_aerial_env." + path.stem
        for line, name, top in imports(path.read_text(encoding="utf-8"), module):
            if top and name.split(".")[0] in POLICY_PACKAGES + RL_LIBRARIES:
                bad.append(f"{path.name}:{line} imports {name} at module level")
    assert not bad, "\n".join(bad)


def test_the_scan_sees_every_form_of_import():
    """What the checks above rely on: nested, relative and literal dynamic imports are all found."""
    src = '''
import numpy as np, torch.nn
from . import sibling
from ..envs import transport


class K:
    from baselines import policy


def f():
    from agents.train import main
    import importlib
    importlib.import_module("stable_baselines3.ppo")
    return lambda: __import__("ray")
'''
    got = imports(src, "coop_aerial_env.wrappers.residual")
    assert [(n, top) for _, n, top in got] == [
        ("numpy", True), ("torch.nn", True), ("coop_aerial_env.wrappers", True), ("coop_aerial_env.envs", True),
        ("baselines", True), ("agents.train", False), ("importlib", False), ("stable_baselines3.ppo", False),
        ("ray", False)]
    assert [n for _, n, _ in imports("from . import x\nfrom .rho import y\n", "coop_aerial_env.estimation.__init__")] \
        == ["coop_aerial_env.estimation", "coop_aerial_env.estimation.rho"]
