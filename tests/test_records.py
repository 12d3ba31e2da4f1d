"""``cbfqp.records.frozen_record`` builds the same records as the dataclasses' ``__init__``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cbfqp.qp import LinearisedRows
from cbfqp.records import DeferredCall, frozen_record, lazy_fields
from cbfqp.safety_filter import FilterResult
from cbfqp.solvers import Solution
from cbfqp.world_model import CellPrediction, ConditionRows, FloorCells, QuasiStaticPrepared

#: every class the filter builds with frozen_record
CLASSES = [
    FilterResult,
    QuasiStaticPrepared,
    ConditionRows,
    FloorCells,
    CellPrediction,
    LinearisedRows,
    Solution,
]


@pytest.mark.parametrize("cls", CLASSES, ids=lambda c: c.__name__)
def test_frozen_record_equals_init(cls: type) -> None:
    assert dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen
    assert not hasattr(cls, "__post_init__") and "__slots__" not in cls.__dict__
    fields = {f.name: np.arange(i + 1) for i, f in enumerate(dataclasses.fields(cls))}
    built, reference = frozen_record(cls, fields), cls(**fields)
    assert type(built) is cls
    for name in fields:  # read through the class's descriptors, as users read them
        np.testing.assert_array_equal(getattr(built, name), getattr(reference, name))
    with pytest.raises(dataclasses.FrozenInstanceError):
        built.__setattr__(dataclasses.fields(cls)[0].name, 0)


def test_lazy_field_computes_a_deferred_value_once_on_first_read() -> None:
    @dataclasses.dataclass(frozen=True)
    class Record:
        grid: np.ndarray
        size: int

    lazy_fields(Record, ("grid",))
    calls: list[int] = []

    def build(n: int) -> np.ndarray:
        calls.append(n)
        return np.arange(n)

    record = Record(DeferredCall(build, 3), 3)
    assert calls == []  # nothing computed at construction
    np.testing.assert_array_equal(record.grid, [0, 1, 2])
    assert record.grid is record.grid and calls == [3]  # computed once, then kept
    given = Record(np.ones(2), 2)  # an array is held as it is
    np.testing.assert_array_equal(given.grid, [1.0, 1.0])
    with pytest.raises(dataclasses.FrozenInstanceError):
        given.__setattr__("grid", np.zeros(2))
