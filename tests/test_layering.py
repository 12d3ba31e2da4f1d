"""Package layering and declared dependencies.

The import contracts (pyproject ``[tool.importlinter]``, run by ``lint-imports``): ``envs``
imports ``models`` never and of ``cbfqp`` only its numpy-only grid and observation modules (and
what they import); ``cbfqp`` imports neither, without exceptions; in
``cbfqp`` only ``cbfqp.wrappers`` imports gymnasium or pettingzoo; ``models``' rooms import only
the rooms below them. The tests run ``lint-imports`` (its exit status and the contracts it
names) and check the same facts again on grimp's import graph. Also: ``import cbfqp`` and a
filter call load none of the simulator's or the learning stack's packages, every imported
third-party package is declared, and the extras hold what their parts import.
(``tests/test_core_install.py`` installs the core alone into a fresh venv.)
"""

from __future__ import annotations

import ast
import json
import re
import shutil
import subprocess
import sys
import tomllib
from functools import cache
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
CONTRACTS = {c["id"]: c for c in PYPROJECT["tool"]["importlinter"]["contracts"]}
FIRST_PARTY = {"cbfqp", "envs", "models", "tests"}
#: Import names whose distribution on PyPI is called otherwise.
DISTRIBUTION_OF = {"PIL": "pillow", "irsim": "ir-sim", "IPython": "ipython"}
#: submodules of a declared package that need another distribution (imported as the key)
NEEDS = {"torch.utils.tensorboard": "tensorboard"}
CORE = {"numpy", "numba", "llvmlite", "scipy", "qpsolvers", "daqp", "piqp", "clarabel"}


def _name(requirement: str) -> str:
    """Normalised distribution name of a requirement string (PEP 503)."""
    return re.sub(r"[-_.]+", "-", re.split(r"[\s<>=!~\[;]", requirement, maxsplit=1)[0]).lower()


def _extra(name: str) -> set[str]:
    """Requirement strings of extra ``name``, ``cbfqp[...]`` (other extras) resolved."""
    out: set[str] = set()
    for requirement in PYPROJECT["project"]["optional-dependencies"][name]:
        match = re.fullmatch(r"cbfqp\[([\w,\s-]+)\]", requirement)
        if match:
            for other in match.group(1).split(","):
                out |= _extra(other.strip())
        else:
            out.add(requirement)
    return out


def _names(requirements: set[str] | list[str]) -> set[str]:
    return {_name(r) for r in requirements}


def _imports(paths: list[Path], module_level_only: bool = False) -> dict[str, str]:
    """Top-level module name -> first file importing it (absolute imports; lazy ones too,
    unless ``module_level_only``)."""
    found: dict[str, str] = {}
    for path in paths:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in tree.body if module_level_only else ast.walk(tree):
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


def _third_party(imported: dict[str, str]) -> dict[str, str]:
    """Distribution name -> importing file, of the third-party names in ``imported``."""
    return {
        _name(DISTRIBUTION_OF.get(name, name)): where
        for name, where in imported.items()
        if name not in sys.stdlib_module_names and name not in FIRST_PARTY | {"__future__"}
    }


def _py(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


@cache
def _graph() -> grimp.ImportGraph:
    return grimp.build_graph("cbfqp", "envs", "models", cache_dir=None)


# --- the import contracts ----------------------------------------------------------------------


def test_lint_imports_keeps_every_contract() -> None:
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert exe is not None, "lint-imports not installed (pip install -e '.[test]')"
    run = subprocess.run([exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    for contract in CONTRACTS.values():
        assert contract["name"] in run.stdout, contract["name"]
    assert "warning" not in run.stdout.lower(), run.stdout


#: the modules of cbfqp the simulator may import: the numpy-only grid and observation builder
#: and what they import (pyproject.toml says why)
SIMULATOR_MAY_IMPORT = {"cbfqp.grid", "cbfqp.observation", "cbfqp.specs", "cbfqp.exceptions"}


def test_the_filter_and_the_simulator_stand_alone_without_exceptions() -> None:
    for key in ("filter-stands-alone", "simulator-stands-alone"):
        assert not CONTRACTS[key].get("ignored_imports", CONTRACTS[key].get("ignore_imports"))
    graph = _graph()
    for source, forbidden in (("cbfqp", ("envs", "models")), ("envs", ("models",))):
        for module in graph.find_descendants(source) | {source}:
            bad = {
                m
                for m in graph.find_modules_directly_imported_by(module)
                if m.split(".")[0] in forbidden
            }
            assert not bad, f"{module} imports {sorted(bad)}"
    reached = set()
    for module in graph.find_descendants("envs") | {"envs"}:
        reached |= {
            m for m in graph.find_modules_directly_imported_by(module) if m.startswith("cbfqp")
        }
    closure = set(reached)
    for module in reached:
        closure |= {m for m in graph.find_upstream_modules(module) if m.startswith("cbfqp")}
    assert closure <= SIMULATOR_MAY_IMPORT, sorted(closure - SIMULATOR_MAY_IMPORT)
    assert "cbfqp.observation" in closure  # the simulator rasterises with the builder's code


def test_the_application_rooms_import_only_the_rooms_below_them() -> None:
    contract = CONTRACTS["application-rooms"]
    assert contract["type"] == "layers" and contract["containers"] == ["models"]
    assert contract.get("exhaustive") and "ignored_imports" not in contract
    rank = {
        f"models.{room.strip()}": level
        for level, layer in enumerate(contract["layers"])
        for room in layer.split("|")
    }
    graph = _graph()
    rooms = {m for m in graph.find_children("models")}
    assert rooms == set(rank), "every room of models/ is named in the layers contract"

    def room(module: str) -> str | None:
        return next((r for r in rank if module == r or module.startswith(r + ".")), None)

    for module in graph.find_descendants("models"):
        for imported in graph.find_modules_directly_imported_by(module):
            a, b = room(module), room(imported)
            if a and b and a != b:
                assert rank[a] < rank[b], f"{module} -> {imported}: {b} is not below {a}"


# --- what `import cbfqp` loads -------------------------------------------------------------------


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


# --- declared dependencies -----------------------------------------------------------------------


def test_every_imported_package_is_declared() -> None:
    paths = [p for pkg in ("cbfqp", "envs", "models", "tests") for p in _py(pkg)]
    third_party = _third_party(_imports(paths))
    project = PYPROJECT["project"]
    declared = _names(project["dependencies"])
    for extra in project["optional-dependencies"]:
        declared |= _names(_extra(extra))
    missing = {name: where for name, where in third_party.items() if name not in declared}
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"
    assert {"numpy", "torch", "pillow", "pymunk", "gymnasium"} <= set(third_party)


def test_the_core_install_is_the_filter_and_its_default_solver_chain() -> None:
    from cbfqp.config import FilterConfig

    core = _names(PYPROJECT["project"]["dependencies"])
    assert core == CORE
    assert set(FilterConfig().solve.chain) <= core
    # what cbfqp's modules import when they load, but the wrappers and the backends of the
    # other solvers (loaded by name, cbfqp.solvers); lazy imports (plots) come with the extras
    paths = [
        p
        for p in _py("cbfqp")
        if p.name != "wrappers.py"
        and not (p.name.endswith("_backend.py") and p.name.removesuffix("_backend.py") not in core)
    ]
    loaded = _third_party(_imports(paths, module_level_only=True))
    assert set(loaded) <= core, {n: w for n, w in loaded.items() if n not in core}


@pytest.mark.parametrize(
    ("package", "extras"),
    [
        ("envs", {"sim", "test"}),  # pymunk: the tests' oracle (envs/oracle.py)
        ("cbfqp", {"sim", "bench", "onnx"}),  # wrappers, plot_barrier, QP backends, OnnxPolicy
        ("models", {"learn", "bench", "ray", "export", "real"}),  # real: rosbags (cbfqp replay)
    ],
)
def test_extras_hold_what_their_part_imports(package: str, extras: set[str]) -> None:
    available = CORE.union(*(_names(_extra(name)) for name in extras))
    needed = _third_party(_imports(_py(package)))
    missing = {name: where for name, where in needed.items() if name not in available}
    assert not missing, f"{package} imports, not in the core or {sorted(extras)}: {missing}"


def test_extras_build_on_each_other_and_torch_is_pinned() -> None:
    sim, learn, bench, every = (_names(_extra(n)) for n in ("sim", "learn", "bench", "all"))
    assert {"gymnasium", "pettingzoo", "pillow", "imageio", "imageio-ffmpeg"} <= sim
    assert sim < learn and {"torch", "tqdm", "pyrvo", "tyro", "tensorboard"} <= learn
    assert learn < bench
    assert {"osqp", "quadprog", "proxsuite", "highspy", "scs", "cvxpy", "matplotlib"} <= bench
    assert sim | learn | bench <= every
    # a range admitting newer releases pulls a CUDA build
    assert "torch==2.13.0" in _extra("learn")
    assert "dependency-groups" not in PYPROJECT  # the extras are the one list
