"""``pip install cbfqp[onnx]`` is the filter and the ONNX policy runtime alone: the ``cbfqp``
package, its declared core dependencies (numpy, scipy, numba, qpsolvers, daqp, piqp, clarabel)
and onnxruntime, installed into a fresh venv (no system site-packages) from a copy of the
package and ``pyproject.toml``. There, with neither torch, gymnasium, matplotlib nor the
simulator or the application (``envs``, ``models``) importable, the filter filters one
observation, and the shipped policy, exported here (``cbfqp export``), acts on a batch through
:class:`cbfqp.onnx_policy.OnnxPolicy` and is filtered: its actions are torch's within 1e-5.
pip takes the dependencies from its index and its cache (about 20 s on a warm cache).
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
from cbfqp.onnx_policy import OnnxPolicy
batch = dict(np.load("obs.npz"))
actions = OnnxPolicy("policy.onnx").act(batch)
safe = cbfqp.filter(batch, actions)
np.savez("out.npz", actions=actions, safe=safe.action)
print(json.dumps({
    "status": result.status,
    "action": result.action.tolist(),
    "importable": [name for name in absent if importlib.util.find_spec(name) is not None],
    "requires": importlib.metadata.requires("cbfqp"),
    "file": cbfqp.__file__,
}))
"""


def test_the_core_install_filters_an_observation_and_runs_the_exported_policy(
    tmp_path: Path,
) -> None:
    from models.experiments.export import check_observations, export_onnx
    from models.rl.policy import TD3Policy

    policy = TD3Policy.load(ROOT / "models" / "checkpoints" / "td3_rl_cbf_joint.pt")
    export_onnx(policy, tmp_path / "policy.onnx")
    batch = check_observations(policy.net, 8, seed=5)
    batch["costmap"][:, :, 23, 20:44] = 1.0  # a wall 0.85 m ahead of every robot
    np.savez(tmp_path / "obs.npz", **batch)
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
         f"{source}[onnx]"],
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
    assert plain == {"numpy", "numba", "llvmlite", "scipy", "qpsolvers", "daqp", "piqp", "clarabel"}
    costmap = np.zeros((4, 64, 64), np.float32)
    costmap[-1, 23, 20:44] = 1.0
    here = cbfqp.filter(
        {"costmap": costmap, "velocity": np.array([1.0, 0.0], np.float32)}, np.array([1.0, 0.3])
    )
    assert out["status"] == here.status != "unchanged"
    np.testing.assert_allclose(out["action"], here.action, atol=1e-6)
    there = np.load(tmp_path / "out.npz")
    np.testing.assert_allclose(there["actions"], policy.act(batch), rtol=0, atol=1e-5)
    safe = cbfqp.filter(batch, there["actions"]).action
    np.testing.assert_allclose(there["safe"], safe, atol=1e-6)
    assert not np.allclose(safe, there["actions"])  # the wall made the filter act
