"""Construction of the frozen dataclasses a filter call builds by the dozen.

A frozen dataclass's generated ``__init__`` sets every field through ``object.__setattr__``,
and a filter call on one robot builds a dozen such records (the prediction, the rows, the
solution, the result): together they cost as much as its arithmetic (docs/design.md, compiled
inner loops). :func:`frozen_record` builds the same instance from its ``__dict__``.
"""

from __future__ import annotations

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
