"""The evaluation protocol's defaults, shared by ``cbfqp evaluate`` and Table I (standard library
only, so that the command line can import them without the simulator)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["DEFAULT_SCENARIOS", "EVALUATE_OUT"]

DEFAULT_SCENARIOS = ("sparse_4", "dense_4", "empty_8", "circle_crossing", "circle_crossing_16")
"""The paper's three evaluation scenarios and circle crossing with N = 8 and N = 16 robots: the
default of ``cbfqp evaluate`` and the columns of Table I."""

EVALUATE_OUT = Path("runs/evaluate")
"""Default ``cbfqp evaluate --out``: scratch output, ignored by git."""
