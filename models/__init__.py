"""The application on top of the :mod:`cbfqp` filter library, in rooms (each may import only the
rooms below it; pyproject's import-linter ``layers`` contract checks it):

* :mod:`models.experiments`: the ``cbfqp`` command line (:mod:`models.experiments.cli`), the
  method registry, evaluation, Table I, figures, the benchmarks
  (:mod:`models.experiments.bench`, ``cbfqp bench ...``) and the safety-layer variants and
  report;
* :mod:`models.rl`: TD3 (networks, learner, replay memory, training) and the trained policy
  (:class:`models.rl.policy.TD3Policy`);
* :mod:`models.world`: the learned world transition model, its data collection, training and
  validation;
* :mod:`models.policies` (classical navigation policies: go-to-goal, ORCA) and
  :mod:`models.safety_layers` (the practitioner's reactive layers), side by side;
* :mod:`models.checkpoint`: the checked file format every saved model uses.

Importing the package is cheap (no torch); submodules load on first use, e.g.
``from models.world.world_model import DeepWorldModel`` or ``models.DeepWorldModel``.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {"DeepWorldModel": "models.world.world_model", "WorldNet": "models.world.world_model"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'models' has no attribute {name!r}")
