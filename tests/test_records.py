"""``cbfqp.records.frozen_record`` builds the same records as the dataclasses' ``__init__``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cbfqp.qp import LinearisedRows
from cbfqp.records import frozen_record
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
