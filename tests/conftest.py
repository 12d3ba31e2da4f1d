"""Fixtures shared by the test modules."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import settings

from cbfqp import solvers
from cbfqp.solvers import daqp_batch

# property tests draw the same examples on every run (a failure in CI reproduces here)
settings.register_profile("repeatable", derandomize=True)
settings.load_profile("repeatable")

Wrapper = Callable[[str, Callable[[], Any]], Any]


@pytest.fixture
def route_solves(monkeypatch: pytest.MonkeyPatch) -> Callable[[Wrapper], None]:
    """``route_solves(wrapper)`` sends every backend call of a filter, through
    ``solvers.solve`` or ``solvers.solve_arrays``, to ``wrapper(name, solve)``; ``solve()``
    makes the real call. Routing again replaces the earlier wrapper. Filters built after the
    first routing solve one robot at a time (the compiled DAQP round of
    :mod:`cbfqp.solvers.daqp_batch` calls DAQP directly, past any wrapper)."""
    real_solve, real_arrays = solvers.solve, solvers.solve_arrays
    monkeypatch.setattr(daqp_batch, "usable", lambda: False)

    def route(wrapper: Wrapper) -> None:
        def solve(problem: Any, name: str, **kw: Any) -> Any:
            return wrapper(name, lambda: real_solve(problem, name, **kw))

        def solve_arrays(arrays: Any, name: str, **kw: Any) -> Any:
            return wrapper(name, lambda: real_arrays(arrays, name, **kw))

        monkeypatch.setattr(solvers, "solve", solve)
        monkeypatch.setattr(solvers, "solve_arrays", solve_arrays)

    return route
