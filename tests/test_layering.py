"""Package layering and declared dependencies.

The import contract (pyproject ``[tool.importlinter]``, run by ``lint-imports``): ``envs``
imports neither ``cbfqp`` nor ``models``; ``cbfqp`` imports neither, except ``cbfqp.cli`` and
``cbfqp.bench``; in ``cbfqp`` only ``cbfqp.wrappers`` imports gymnasium or pettingzoo. Also:
``import cbfqp`` and a filter call load none of the simulator's or the learning stack's
packages, every imported third-party package is declared, and the dependency groups add up to
the default dependencies.
"""

from __future__ import annotations

import ast
import json
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
FIRST_PARTY = {"cbfqp", "envs", "models", "tests"}
#: Import names whose distribution on PyPI is called otherwise.
DISTRIBUTION_OF = {"PIL": "pillow", "irsim": "ir-sim"}
#: submodules of a declared package that need another distribution (imported as the key)
NEEDS = {"torch.utils.tensorboard": "tensorboard"}


def _name(requirement: str) -> str:
    """Normalised distribution name of a requirement string (PEP 503)."""
    return re.sub(r"[-_.]+", "-", re.split(r"[\s<>=!~\[;]", requirement, maxsplit=1)[0]).lower()


def _group(name: str) -> set[str]:
    """Requirement strings of dependency group ``name``, included groups resolved."""
    out: set[str] = set()
    for item in PYPROJECT["dependency-groups"][name]:
        out |= _group(item["include-group"]) if isinstance(item, dict) else {item}
    return out


def _imported_top_level_names(paths: list[Path]) -> dict[str, str]:
    """Top-level module name -> first file importing it (absolute imports, lazy ones too)."""
    found: dict[str, str] = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                found.setdefault(name.split(".")[0], str(path.relative_to(ROOT)))
                if name in NEEDS:
                    found.setdefault(NEEDS[name], str(path.relative_to(ROOT)))
    return found


def test_import_contracts_hold() -> None:
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert exe is not None, "lint-imports not installed (pip install -e '.[test]')"
    run = subprocess.run([exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "3 kept, 0 broken" in run.stdout


def test_import_cbfqp_and_a_filter_call_load_no_simulator_or_learning_stack() -> None:
    code = """
import json, sys
import numpy as np
import cbfqp
costmap = np.zeros((4, 64, 64), np.float32)
costmap[-1, 23, 20:44] = 1.0
obs = {"costmap": costmap, "velocity": np.array([1.0, 0.0], np.float32)}
status = cbfqp.filter(obs, np.array([1.0, 0.3])).status
print(json.dumps([status, sorted({m.split(".")[0] for m in sys.modules})]))
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    status, loaded = json.loads(run.stdout.strip().splitlines()[-1])
    assert status != "unchanged"  # the filter did solve a QP
    heavy = {"envs", "models", "gymnasium", "pettingzoo", "pymunk", "torch", "matplotlib", "PIL"}
    assert not heavy & set(loaded), sorted(heavy & set(loaded))


def test_every_imported_package_is_declared() -> None:
    paths = [p for pkg in ("cbfqp", "envs", "models", "tests") for p in (ROOT / pkg).rglob("*.py")]
    imported = _imported_top_level_names(paths)
    third_party = {
        name: where
        for name, where in imported.items()
        if name not in sys.stdlib_module_names and name not in FIRST_PARTY | {"__future__"}
    }
    project = PYPROJECT["project"]
    declared = {_name(r) for r in project["dependencies"]}
    for extra in project["optional-dependencies"].values():
        declared |= {_name(r) for r in extra}
    missing = {
        name: where
        for name, where in third_party.items()
        if _name(DISTRIBUTION_OF.get(name, name)) not in declared
    }
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"
    assert {"numpy", "torch", "PIL", "pymunk", "gymnasium"} <= set(third_party)


def test_dependency_groups_add_up_to_the_default_dependencies() -> None:
    groups = set().union(*(_group(name) for name in PYPROJECT["dependency-groups"]))
    assert groups == set(PYPROJECT["project"]["dependencies"])


@pytest.mark.parametrize(
    ("group", "packages"),
    [
        ("core", {"numpy", "scipy", "qpsolvers", "daqp", "piqp", "clarabel"}),
        ("sim", {"gymnasium", "pettingzoo", "pillow", "imageio"}),
        ("models", {"torch", "gymnasium", "tqdm"}),
    ],
)
def test_groups_hold_what_their_part_needs(group: str, packages: set[str]) -> None:
    assert packages <= {_name(r) for r in _group(group)}


def test_core_group_covers_the_default_solver_chain() -> None:
    from cbfqp.config import FilterConfig

    core = {_name(r) for r in _group("core")}
    assert set(FilterConfig().solver_chain) <= core
