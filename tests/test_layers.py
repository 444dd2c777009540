"""One-way layers: every module of src/uavnav imports only its own layer and the layers below it.

The layers, lowest first (a module may import its own layer and any layer below; never one above):

    0  bottom       uavnav.paths, uavnav.errors, uavnav.fileio       (import nothing from uavnav)
    1  sim          uavnav.sim                             (the world, sensors, scenarios, drawing)
    2  envs         uavnav.envs, and the package root ``uavnav/__init__.py``, which registers the env id and
                    re-exports ENV_ID / make_scenario (so ``import uavnav`` is an envs-level import);
                    uavnav.swarm, the multi-UAV envs (it imports sim and envs only)
    3  agents, planners
    4  eval, deploy deploy sits at the eval level: ``uavnav.eval.policy.load_policy`` flies an exported file
                    (``uavnav.deploy.policy``) and ``uavnav.deploy.check`` compares evaluations
                    (``uavnav.eval.evaluation``); both are function-level imports, neither package imports
                    the other at module level
    5  experiments
    6  api          uavnav.api, the library face the command line calls
    7  cli          uavnav.cli, the only place that builds argparse parsers or prints for the user

And no module outside ``uavnav.cli`` imports ``uavnav.cli``. The imports are read with ``ast`` from the
source files, function-level imports included; ``from uavnav import agents`` counts as importing
``uavnav.agents``. A new top-level module or package must be given a layer here (the test fails until it is).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

LAYERS: dict[str, int] = {
    "uavnav.paths": 0, "uavnav.errors": 0, "uavnav.fileio": 0,
    "uavnav.sim": 1,
    "uavnav": 2, "uavnav.envs": 2, "uavnav.swarm": 2,
    "uavnav.agents": 3, "uavnav.planners": 3,
    "uavnav.eval": 4, "uavnav.deploy": 4,
    "uavnav.experiments": 5,
    "uavnav.api": 6,
    "uavnav.cli": 7,
}
"""Layer of the root package and of each top-level module or subpackage of uavnav (everything in a subpackage
is at its layer)."""


def module_name(path: Path, root: Path = SRC) -> str:
    """The dotted name of a source file under ``root`` (a package's ``__init__.py``: the package)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def source_modules(root: Path = SRC) -> dict[str, tuple[str, bool]]:
    """{module name: (source text, is a package)} of every .py file of uavnav under ``root``."""
    return {module_name(p, root): (p.read_text(), p.name == "__init__.py")
            for p in sorted((root / "uavnav").rglob("*.py"))}


def imports_of(source: str, module: str, is_package: bool, known: set[str]) -> list[tuple[str, int]]:
    """(imported uavnav module, line) for every import statement in ``source``, at any depth.

    Relative imports are resolved against ``module``; ``from X import name`` imports ``X.name`` when that is a
    module in ``known``, else ``X``.
    """
    package = module if is_package else module.rpartition(".")[0]
    found: list[tuple[str, int]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for a in node.names:
                sub = f"{target}.{a.name}"
                found.append((sub if sub in known else target, node.lineno))
    return [(m, line) for m, line in found if m == "uavnav" or m.startswith("uavnav.")]


def layer_of(module: str) -> int:
    """The layer of a uavnav module: that of its longest prefix in LAYERS; KeyError if it has none."""
    parts = module.split(".")
    for n in range(len(parts), 0, -1):
        name = ".".join(parts[:n])
        if name in LAYERS and (n > 1 or module == "uavnav"):
            return LAYERS[name]
    raise KeyError(f"{module} has no layer: add it (or its top-level package) to LAYERS in tests/test_layers.py")


def _in_cli(module: str) -> bool:
    return module == "uavnav.cli" or module.startswith("uavnav.cli.")


def violations(modules: dict[str, tuple[str, bool]]) -> list[str]:
    """Every import that breaks the layering, as 'importer:line imports imported (why)'."""
    known = set(modules)
    bad: list[str] = []
    for name, (source, is_package) in sorted(modules.items()):
        mine = layer_of(name)
        for target, line in imports_of(source, name, is_package, known):
            if _in_cli(target) and not _in_cli(name):
                bad.append(f"{name}:{line} imports {target} (only uavnav.cli imports uavnav.cli)")
            elif layer_of(target) > mine:
                bad.append(f"{name}:{line} imports {target} (layer {layer_of(target)} above its own {mine})")
    return bad


# ------------------------------------------------------------------------------------------------ the rule
def test_no_module_imports_a_layer_above_it_or_the_cli():
    modules = source_modules()
    assert {"uavnav", "uavnav.api", "uavnav.cli", "uavnav.cli.main", "uavnav.eval.policy"} <= set(modules)
    for name in modules:
        layer_of(name)                          # every module has a layer
    assert violations(modules) == []


def test_the_old_command_modules_are_gone():
    for old in ("uavnav/cli.py", "uavnav/commands.py", "uavnav/agents/commands.py", "uavnav/eval/commands.py",
                "uavnav/experiments/commands.py", "uavnav/deploy/commands.py"):
        assert not (SRC / old).exists(), old


def test_the_bottom_layer_imports_nothing_from_uavnav():
    modules = source_modules()
    for name in ("uavnav.paths", "uavnav.errors", "uavnav.fileio"):
        source, is_package = modules[name]
        assert imports_of(source, name, is_package, set(modules)) == [], name


# ------------------------------------------------------------------------------ the checker on made-up code
FAKE = {
    "uavnav": ("", True),
    "uavnav.sim": ("", True),
    "uavnav.sim.world": ("import numpy as np\n", False),
    "uavnav.eval": ("", True),
    "uavnav.eval.runner": ("from uavnav.sim import world\n", False),
    "uavnav.experiments": ("", True),
    "uavnav.experiments.jobs": ("from ..eval.runner import *\n", False),
    "uavnav.api": ("from uavnav.experiments import jobs\n", False),
    "uavnav.cli": ("from uavnav import api\n", True),
}


def test_the_checker_passes_downward_imports():
    assert violations(FAKE) == []


@pytest.mark.parametrize("module, source, why", [
    ("uavnav.sim.world", "def f():\n    from uavnav.eval import runner\n", "layer 4 above its own 1"),
    ("uavnav.sim.world", "import uavnav.experiments.jobs\n", "layer 5 above its own 1"),
    ("uavnav.eval.runner", "from .. import api\n", "layer 6 above its own 4"),
    ("uavnav.experiments.jobs", "from uavnav.api import x\n", "layer 6 above its own 5"),
    ("uavnav.api", "def main():\n    from uavnav.cli import main\n", "only uavnav.cli imports uavnav.cli"),
    ("uavnav.experiments.jobs", "from uavnav import cli\n", "only uavnav.cli imports uavnav.cli"),
])
def test_the_checker_fails_an_import_of_a_higher_layer(module, source, why):
    fake = dict(FAKE, **{module: (source, FAKE[module][1])})
    (bad,) = violations(fake)
    assert bad.startswith(f"{module}:") and why in bad, bad


def test_a_module_without_a_layer_fails():
    with pytest.raises(KeyError, match="uavnav.newthing has no layer"):
        violations(dict(FAKE, **{"uavnav.newthing": ("", False)}))
