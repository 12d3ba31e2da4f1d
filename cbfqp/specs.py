"""Field specs: the one validation approach of every in-memory config.

A config is a dataclass whose ``__post_init__`` calls :func:`validate_fields` with a table
``{field name: spec}`` that names every field of its constructor (a field checked elsewhere
cannot be forgotten: a missing entry is a ``KeyError``). Each spec checks one value and returns
the value to store:

==================  ================================================  ======================
spec                accepts                                           stored as
==================  ================================================  ======================
:class:`Real`       a finite real number in an :class:`Interval`      ``float``
                    (ints and numpy numbers too; not a bool or str)
:class:`Int`        an integer in an :class:`Interval` (numpy ints    ``int``
                    too; not a bool or 1.5)
:class:`RealTuple`  a tuple or list of finite numbers, each in an     ``tuple`` of ``float``
                    :class:`Interval` (a fixed or a least length)
:class:`IntTuple`   the same of integers                              ``tuple`` of ``int``
:class:`Tuple`      a tuple or list whose entries each pass a spec    ``tuple``
:class:`Choice`     a non-empty str (one of ``choices`` if given)     ``str``
:class:`Names`      a tuple or list of non-empty str, not a bare str  ``tuple`` of ``str``
:class:`Instance`   an instance of a class (``bool`` for flags: 0     as given
                    and 1 are refused)
:class:`Optional`   ``None`` or what another spec accepts             ``None`` or as it
:class:`Fields`     a dataclass instance whose fields each pass a     a copy with the stored
                    spec (a nested config without checks of its own)  values
==================  ================================================  ======================

A value that fails raises a one-line ``ValueError``::

    <Class>.<field> must be <requirement>, got <value!r>

e.g. ``Barrier.t_h must be a finite number >= 0 s, got -1``, ``GridSpec.height must be an
integer >= 1 cells, got 64.5``, ``Condition.distance_floor must be one of ('moving', 'all',
'off'), got 'some'``. Checks across fields (``r_max >= r_min``) stay in the class's
``__post_init__``, after :func:`validate_fields`, with messages in the same form.

Only the standard library is imported. :mod:`envs` imports of ``cbfqp`` only the numpy-only
grid and observation modules (and this one through them); its configs keep their own checks.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NoReturn, Protocol

__all__ = [
    "Choice",
    "Fields",
    "Instance",
    "Int",
    "IntTuple",
    "Interval",
    "Names",
    "Optional",
    "Real",
    "RealTuple",
    "Spec",
    "Tuple",
    "fail",
    "validate_fields",
]


def fail(name: str, requirement: str, value: object) -> NoReturn:
    """Raise ``ValueError("<name> must be <requirement>, got <value!r>")``; ``name`` is
    ``"<Class>.<field>"``."""
    raise ValueError(f"{name} must be {requirement}, got {value!r}")


class Spec(Protocol):
    """What a field spec does: ``check(name, value)`` returns the value to store or raises
    :func:`fail`'s ``ValueError``; ``requirement`` is the ``<requirement>`` of its message."""

    @property
    def requirement(self) -> str: ...

    def check(self, name: str, value: object) -> Any: ...


def _number(x: float) -> str:
    """``x`` as a bound is written: ``%g``, or the digits of an integral bound too large for it
    (``4294967295``, not ``4.29497e+09``)."""
    text = f"{x:g}"
    if "e" in text and float(x).is_integer():
        return str(int(x))
    return text


@dataclass(frozen=True)
class Interval:
    """Admissible values ``low .. high`` of a number, in ``unit`` (each end open or closed;
    ``-inf`` / ``inf``: no bound on that side).

    Written in messages as ``>= 0 m``, ``> 0``, ``<= 1``, ``in (0, 1]`` or, with no bound,
    ``(m/s)`` (the unit alone) or nothing."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    unit: str = ""

    def __contains__(self, x: float) -> bool:
        above = x > self.low if self.low_open else x >= self.low
        below = x < self.high if self.high_open else x <= self.high
        return above and below

    def __str__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        lower, upper = not math.isinf(self.low), not math.isinf(self.high)
        if lower and upper:
            left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
            return f"in {left}{_number(self.low)}, {_number(self.high)}{right}{unit}"
        if lower:
            return f"{'>' if self.low_open else '>='} {_number(self.low)}{unit}"
        if upper:
            return f"{'<' if self.high_open else '<='} {_number(self.high)}{unit}"
        return f"({self.unit})" if self.unit else ""


def _phrase(*words: str) -> str:
    return " ".join(w for w in words if w)


def _is_real(value: object) -> bool:
    return not isinstance(value, bool) and isinstance(value, numbers.Real)


def _is_integer(value: object) -> bool:
    return not isinstance(value, bool) and isinstance(value, numbers.Integral)


@dataclass(frozen=True)
class Real:
    """A finite real number in ``interval`` (ints and numpy numbers accepted, a bool or a str
    refused); stored as ``float``: ``a finite number >= 0 s``."""

    interval: Interval = Interval()

    @property
    def requirement(self) -> str:
        return _phrase("a finite number", str(self.interval))

    def check(self, name: str, value: object) -> float:
        if not _is_real(value):
            fail(name, self.requirement, value)
        x = float(value)  # type: ignore[arg-type]
        if not (math.isfinite(x) and x in self.interval):
            fail(name, self.requirement, value)
        return x


@dataclass(frozen=True)
class Int:
    """An integer in ``interval`` (numpy ints accepted; a bool, 1.5 or 2.0 refused); stored as
    ``int``: ``an integer >= 1 cells``."""

    interval: Interval = Interval()

    @property
    def requirement(self) -> str:
        return _phrase("an integer", str(self.interval))

    def check(self, name: str, value: object) -> int:
        if not _is_integer(value) or int(value) not in self.interval:  # type: ignore[call-overload]
            fail(name, self.requirement, value)
        return int(value)  # type: ignore[call-overload]


def _count(length: int | None, min_length: int, what: str) -> str:
    if length is not None:
        return f"a tuple of {length} {what}"
    if min_length == 1:
        return f"a non-empty tuple of {what}"
    if min_length > 1:
        return f"a tuple of at least {min_length} {what}"
    return f"a tuple of {what}"


@dataclass(frozen=True)
class Tuple:
    """A tuple or list (not a str) of entries that each pass ``element``, of ``length``
    entries exactly or at least ``min_length``; stored as a ``tuple`` of the stored entries:
    ``a non-empty tuple of (a Zone)``."""

    element: Spec
    length: int | None = None
    min_length: int = 0

    @property
    def requirement(self) -> str:
        return _count(self.length, self.min_length, f"({self.element.requirement})")

    def check(self, name: str, value: object) -> tuple[Any, ...]:
        if not isinstance(value, tuple | list) or not (
            len(value) == self.length if self.length is not None else len(value) >= self.min_length
        ):
            fail(name, self.requirement, value)
        try:
            return tuple(self.element.check(name, x) for x in value)
        except ValueError:
            fail(name, self.requirement, value)


@dataclass(frozen=True)
class RealTuple:
    """A tuple or list of finite real numbers each in ``interval`` (as :class:`Real`), of
    ``length`` entries exactly or at least ``min_length``; stored as a tuple of floats:
    ``a tuple of 2 finite numbers > 0``."""

    interval: Interval = Interval()
    length: int | None = None
    min_length: int = 0

    @property
    def requirement(self) -> str:
        return _count(self.length, self.min_length, _phrase("finite numbers", str(self.interval)))

    def check(self, name: str, value: object) -> tuple[float, ...]:
        spec = Tuple(Real(self.interval), self.length, self.min_length)
        try:
            return spec.check(name, value)
        except ValueError:
            fail(name, self.requirement, value)


@dataclass(frozen=True)
class IntTuple:
    """A tuple or list of integers each in ``interval`` (as :class:`Int`), of ``length``
    entries exactly or at least ``min_length``; stored as a tuple of ints:
    ``a non-empty tuple of integers >= 1``."""

    interval: Interval = Interval()
    length: int | None = None
    min_length: int = 0

    @property
    def requirement(self) -> str:
        return _count(self.length, self.min_length, _phrase("integers", str(self.interval)))

    def check(self, name: str, value: object) -> tuple[int, ...]:
        spec = Tuple(Int(self.interval), self.length, self.min_length)
        try:
            return spec.check(name, value)
        except ValueError:
            fail(name, self.requirement, value)


@dataclass(frozen=True)
class Choice:
    """A non-empty ``str``; with ``choices``, one of them: ``one of ('closing', 'signed')``
    (``a non-empty str`` without). Stored as given."""

    choices: tuple[str, ...] = ()

    @property
    def requirement(self) -> str:
        return f"one of {self.choices}" if self.choices else "a non-empty str"

    def check(self, name: str, value: object) -> str:
        if not isinstance(value, str) or value == "":
            fail(name, "a non-empty str", value)
        if self.choices and value not in self.choices:
            fail(name, self.requirement, value)
        return value


@dataclass(frozen=True)
class Names:
    """A tuple or list (may be empty) of non-empty ``str``; a bare ``str`` is refused with a
    hint (``a tuple of names such as ('piqp',), not a bare str``). Stored as a tuple."""

    @property
    def requirement(self) -> str:
        return "a tuple of non-empty str"

    def check(self, name: str, value: object) -> tuple[str, ...]:
        if isinstance(value, str):
            fail(name, f"a tuple of names such as ({value!r},), not a bare str", value)
        if not isinstance(value, tuple | list) or not all(
            isinstance(x, str) and x != "" for x in value
        ):
            fail(name, self.requirement, value)
        return tuple(value)


@dataclass(frozen=True)
class Instance:
    """An instance of ``cls`` (or of one of a tuple of classes); stored as given. For flags,
    ``Instance(bool)``: 0 and 1 are refused. ``a FilterConfig``, ``a str or PathLike``."""

    cls: type | tuple[type, ...]

    @property
    def requirement(self) -> str:
        classes = self.cls if isinstance(self.cls, tuple) else (self.cls,)
        return "a " + " or ".join(c.__name__ for c in classes)

    def check(self, name: str, value: object) -> Any:
        if not isinstance(value, self.cls):
            fail(name, self.requirement, value)
        return value


@dataclass(frozen=True)
class Optional:
    """``None`` (stored as ``None``) or what ``spec`` accepts (stored as it stores it):
    ``None or a finite number > 0 s``."""

    spec: Spec

    @property
    def requirement(self) -> str:
        return f"None or {self.spec.requirement}"

    def check(self, name: str, value: object) -> Any:
        if value is None:
            return None
        try:
            return self.spec.check(name, value)
        except ValueError:
            fail(name, self.requirement, value)


@dataclass(frozen=True)
class Fields:
    """An instance of the dataclass ``cls`` whose fields are each checked by ``specs`` (one
    entry per field), named ``<name>.<field>`` (``TrainConfig.world.lr must be ...``): a nested
    config that has no checks of its own. Stored as the value itself when nothing changed,
    else as a copy with the stored values (``dataclasses.replace``)."""

    cls: type
    specs: Mapping[str, Spec]

    @property
    def requirement(self) -> str:
        return f"a {self.cls.__name__}"

    def check(self, name: str, value: object) -> Any:
        if not isinstance(value, self.cls):
            fail(name, self.requirement, value)
        stored = _checked(value, self.specs, name)
        changed = {k: v for k, v in stored.items() if v is not getattr(value, k)}
        return dataclasses.replace(value, **changed) if changed else value  # type: ignore[type-var]


def _checked(obj: Any, specs: Mapping[str, Spec], owner: str) -> dict[str, Any]:
    """The stored value of each constructor field of ``obj`` (``init=True``), checked by its
    entry of ``specs`` under the name ``<owner>.<field>``."""
    return {
        f.name: specs[f.name].check(f"{owner}.{f.name}", getattr(obj, f.name))
        for f in dataclasses.fields(obj)
        if f.init
    }


def validate_fields(obj: Any, specs: Mapping[str, Spec]) -> None:
    """Check every constructor field of the dataclass ``obj`` (frozen or not) by its entry in
    ``specs`` (one per field; a missing entry is a ``KeyError``) and store what the spec
    returns (floats for ints, tuples for lists), in field order; the first failing field
    raises its one-line ``ValueError``, ``<Class>.<field> must be ..., got ...``.

    Call it first in ``__post_init__``; checks across fields follow it.
    """
    for name, value in _checked(obj, specs, type(obj).__name__).items():
        object.__setattr__(obj, name, value)
