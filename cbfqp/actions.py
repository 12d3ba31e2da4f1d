"""Action bounds and the one map between policy space ``[-1, 1]^2`` and physical units.

An action is ``a = (v, w)``: linear velocity ``v`` in m/s (robot frame, forward positive) and
angular velocity ``w`` in rad/s (counter-clockwise positive). Policies may act in the normalised
square ``u in [-1, 1]^2``; :meth:`ActionBounds.to_physical` is the single affine map used
everywhere::

    a = low + (u + 1) / 2 * (high - low)        (u = -1 -> low, u = +1 -> high)

and :meth:`ActionBounds.to_normalized` is its inverse.

The defaults of :class:`ActionBounds` (``v`` in [0, 1] m/s, ``w`` in [-1.5, 1.5] rad/s) and
:data:`DT` (an action is held for 0.1 s) are the project's conventions (``docs/conventions.md``),
the one place in :mod:`cbfqp` they are written; the simulator (``envs.core``) has its own copy,
which the tests check against these.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from cbfqp.specs import Interval, Real, Spec, validate_fields

#: Control period (s): how long one action is applied, the step of the world models.
DT = 0.1


@dataclass(frozen=True)
class ActionBounds:
    """Box ``[v_min, v_max] x [w_min, w_max]`` of admissible physical actions (m/s, rad/s).

    ``v_min``, ``v_max`` (m/s) bound the linear velocity (forward positive); ``w_min``, ``w_max``
    (rad/s) the angular velocity (counter-clockwise, i.e. turning left, positive). Each a finite
    real number (ints and numpy numbers accepted and stored as ``float``; a bool or a str is
    not), each ``min <= max``; a ``ValueError`` names the field otherwise (:mod:`cbfqp.specs`),
    e.g. ``ActionBounds.v_max must be a finite number (m/s), got '1'``.
    """

    v_min: float = 0.0
    v_max: float = 1.0
    w_min: float = -1.5
    w_max: float = 1.5

    def __post_init__(self) -> None:
        validate_fields(self, _BOUNDS_SPECS)
        for axis, unit in (("v", "m/s"), ("w", "rad/s")):
            low, high = getattr(self, f"{axis}_min"), getattr(self, f"{axis}_max")
            if low > high:
                raise ValueError(
                    f"ActionBounds.{axis}_max must be >= {axis}_min = {low} {unit}, got {high}"
                )

    def __getstate__(self) -> dict[str, float]:
        # the fields only: ``low`` / ``high`` are rebuilt read-only where they are read
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @functools.cached_property
    def low(self) -> np.ndarray:
        """``[v_min, w_min]`` as float64 [2] (read-only, built once)."""
        return _read_only([self.v_min, self.w_min])

    @functools.cached_property
    def high(self) -> np.ndarray:
        """``[v_max, w_max]`` as float64 [2] (read-only, built once)."""
        return _read_only([self.v_max, self.w_max])

    @property
    def v_abs_max(self) -> float:
        """Largest speed ``|v|`` in the box (m/s)."""
        return max(abs(self.v_min), abs(self.v_max))

    def clip(self, action: np.ndarray) -> np.ndarray:
        """Project physical actions ``[..., 2]`` (m/s, rad/s) onto the box; float64 ``[..., 2]``."""
        return np.clip(np.asarray(action, dtype=np.float64), self.low, self.high)

    def contains(self, action: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Bool ``[...]``: whether each action ``[..., 2]`` (m/s, rad/s) lies in the box, widened
        by ``tol`` (>= 0, in the same units, applied to both components)."""
        a = np.asarray(action, dtype=np.float64)
        return np.all((a >= self.low - tol) & (a <= self.high + tol), axis=-1)

    def to_physical(self, u: np.ndarray, *, clip: bool = True) -> np.ndarray:
        """Map normalised actions ``u [..., 2]`` in ``[-1, 1]^2`` (dimensionless) to physical
        ``(v, w)``, float64 ``[..., 2]`` in m/s and rad/s.

        ``a = low + (u + 1) / 2 * (high - low)``; with ``clip`` (default) ``u`` is first clipped
        to ``[-1, 1]`` so the result always lies in the box.
        """
        u = np.asarray(u, dtype=np.float64)
        if clip:
            u = np.clip(u, -1.0, 1.0)
        return self.low + 0.5 * (u + 1.0) * (self.high - self.low)

    def to_normalized(self, a: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_physical` (no clipping): physical ``a [..., 2]`` (m/s, rad/s) to
        dimensionless float64 ``u [..., 2]``; an axis with min == max gives 0."""
        a = np.asarray(a, dtype=np.float64)
        span = self.high - self.low
        safe = np.where(span > 0, span, 1.0)
        return np.where(span > 0, 2.0 * (a - self.low) / safe - 1.0, 0.0)


def _read_only(values: list[float]) -> np.ndarray:
    array = np.array(values, dtype=np.float64)
    array.setflags(write=False)
    return array


_BOUNDS_SPECS: Mapping[str, Spec] = {
    "v_min": Real(Interval(unit="m/s")),
    "v_max": Real(Interval(unit="m/s")),
    "w_min": Real(Interval(unit="rad/s")),
    "w_max": Real(Interval(unit="rad/s")),
}
