"""Learned parts of cbfqp: the deep world transition model, baselines, training, evaluation.

Importing the package is cheap (no torch); submodules load on first use, e.g.
``from models.world_model import DeepWorldModel`` or ``models.DeepWorldModel``.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {"DeepWorldModel": "models.world_model", "WorldNet": "models.world_model"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'models' has no attribute {name!r}")
