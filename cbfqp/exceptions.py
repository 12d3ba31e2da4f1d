"""Exception tree of :mod:`cbfqp`.

Every error raised on purpose by the package derives from :class:`CBFQPError`, so a caller can
catch one class. Backend libraries never leak their own exceptions: the solver layer wraps
anything a backend raises in :class:`SolverFailedError`, naming the backend and keeping the
original exception as ``__cause__``.

::

    CBFQPError(Exception)
    ├── InputError(CBFQPError, ValueError)            malformed input (shapes, NaN, ...)
    └── SolverError(CBFQPError)
        ├── SolverNotFoundError(SolverError, ValueError)  unknown or uninstalled backend
        └── SolverFailedError(SolverError)             a backend raised or returned garbage
"""

from __future__ import annotations

__all__ = [
    "CBFQPError",
    "InputError",
    "SolverError",
    "SolverFailedError",
    "SolverNotFoundError",
]


class CBFQPError(Exception):
    """Base class of every error raised on purpose by :mod:`cbfqp`."""


class InputError(CBFQPError, ValueError):
    """An argument has the wrong shape, type or value (e.g. NaN in the problem data)."""


class SolverError(CBFQPError):
    """Base class of errors of the solver layer."""


class SolverNotFoundError(SolverError, ValueError):
    """The requested backend is unknown or not installed; the message lists the available ones.

    Attributes:
        name: the requested backend name.
        available: the installed backends (:func:`cbfqp.solvers.available`).
    """

    def __init__(self, name: str, available: list[str]) -> None:
        self.name = name
        self.available = list(available)
        super().__init__(
            f"unknown or unavailable solver {name!r}; available: {', '.join(self.available)}"
        )


class SolverFailedError(SolverError):
    """A backend raised an exception (kept as ``__cause__``) or returned unusable output.

    Attributes:
        solver: the name of the backend that failed.
    """

    def __init__(self, solver: str, message: str) -> None:
        self.solver = solver
        super().__init__(f"solver {solver!r} failed: {message}")
