"""Construction of the frozen dataclasses a filter call builds by the dozen.

A frozen dataclass's generated ``__init__`` sets every field through ``object.__setattr__``,
and a filter call on one robot builds a dozen such records (the prediction, the rows, the
solution, the result): together they cost as much as its arithmetic (docs/design.md, compiled
inner loops). :func:`frozen_record` builds the same instance from its ``__dict__``.
:class:`LazyField` is a field computed on its first read (the filter's dense grids, which a
training loop never reads).
"""

from __future__ import annotations

import functools
from typing import Any, TypeVar

T = TypeVar("T")


def frozen_record(cls: type[T], fields: dict[str, Any]) -> T:
    """The instance ``cls(**fields)`` of a frozen dataclass, built without running its
    ``__init__``: ``fields`` must name every field (defaults are not applied), and ``cls``
    must have no ``__post_init__`` and no ``__slots__`` (``tests/test_records.py`` checks the
    classes the filter builds this way)."""
    record = object.__new__(cls)
    record.__dict__.update(fields)
    return record


class Deferred:
    """A field value not computed yet (see :class:`LazyField`): ``value(name)`` computes the
    value of field ``name``."""

    __slots__ = ()

    def value(self, name: str) -> Any:
        raise NotImplementedError


class DeferredCall(functools.partial, Deferred):
    """A :class:`Deferred` that calls a function (``functools.partial`` arguments), whatever
    the field."""

    __slots__ = ()

    def value(self, name: str) -> Any:
        return self()


class LazyField:
    """Data descriptor of a dataclass field that holds its value, or a :class:`Deferred` that
    computes it on the first read and is then replaced by the value. Set on the class after
    ``@dataclass`` (:func:`lazy_fields`), so that the field keeps no default."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        if obj is None:  # no class-level value: the dataclass field has no default
            raise AttributeError(self._name)
        value = obj.__dict__[self._name]
        if isinstance(value, Deferred):
            value = obj.__dict__[self._name] = value.value(self._name)
        return value

    def __set__(self, obj: Any, value: Any) -> None:
        obj.__dict__[self._name] = value  # only __init__ sets it when the dataclass is frozen


def lazy_fields(cls: type, names: tuple[str, ...]) -> None:
    """Make the fields ``names`` of the dataclass ``cls`` :class:`LazyField` s."""
    for name in names:
        setattr(cls, name, LazyField(name))
