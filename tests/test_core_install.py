"""``pip install cbfqp`` is the filter alone: the ``cbfqp`` package and its declared core
dependencies (numpy, scipy, numba, qpsolvers, daqp, piqp, clarabel), installed into a fresh
venv (no system site-packages) from a copy of the package and ``pyproject.toml``, filter one
observation there, with neither torch, gymnasium, matplotlib nor the simulator or the
application (``envs``, ``models``) importable. pip takes the dependencies from its index and
its cache (about 15 s on a warm cache).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

import cbfqp

ROOT = Path(__file__).resolve().parents[1]

FILTER_ONE = """
import importlib.metadata, importlib.util, json
import numpy as np
import cbfqp
costmap = np.zeros((4, 64, 64), np.float32)
costmap[-1, 23, 20:44] = 1.0
obs = {"costmap": costmap, "velocity": np.array([1.0, 0.0], np.float32)}
result = cbfqp.filter(obs, np.array([1.0, 0.3]))
absent = ("torch", "gymnasium", "pettingzoo", "matplotlib", "envs", "models")
print(json.dumps({
    "status": result.status,
    "action": result.action.tolist(),
    "importable": [name for name in absent if importlib.util.find_spec(name) is not None],
    "requires": importlib.metadata.requires("cbfqp"),
    "file": cbfqp.__file__,
}))
"""


def test_the_core_install_filters_an_observation(tmp_path: Path) -> None:
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    shutil.copytree(ROOT / "cbfqp", source / "cbfqp", ignore=shutil.ignore_patterns("__pycache__"))
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    install = subprocess.run(
        [str(python), "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
         str(source)],
        capture_output=True, text=True, env=env, timeout=600,
    )  # fmt: skip
    assert install.returncode == 0, install.stdout + install.stderr
    run = subprocess.run(
        [str(python), "-I", "-c", FILTER_ONE],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600, check=True,
    )  # fmt: skip
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert Path(out["file"]).is_relative_to(venv)  # the installed copy, not this checkout
    assert out["importable"] == []
    plain = {re.split(r"[\s<>=!~\[;]", r, maxsplit=1)[0] for r in out["requires"]
             if "extra ==" not in r}  # fmt: skip
    assert plain == {"numpy", "numba", "scipy", "qpsolvers", "daqp", "piqp", "clarabel"}
    costmap = np.zeros((4, 64, 64), np.float32)
    costmap[-1, 23, 20:44] = 1.0
    here = cbfqp.filter(
        {"costmap": costmap, "velocity": np.array([1.0, 0.0], np.float32)}, np.array([1.0, 0.3])
    )
    assert out["status"] == here.status != "unchanged"
    np.testing.assert_allclose(out["action"], here.action, atol=1e-6)
