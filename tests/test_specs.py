"""The field specs of :mod:`cbfqp.specs`: each kind accepts, stores and refuses as documented,
with the one-line message ``<Class>.<field> must be <requirement>, got <value>``."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from cbfqp.specs import (
    Choice,
    Fields,
    Instance,
    Int,
    Interval,
    IntTuple,
    Names,
    Optional,
    Real,
    RealTuple,
    Tuple,
    validate_fields,
)

NAME = "Part.x"


def _refused(spec, value, requirement: str) -> None:
    message = f"{NAME} must be {requirement}, got {value!r}"
    with pytest.raises(ValueError, match="^" + re.escape(message) + "$"):
        spec.check(NAME, value)


@pytest.mark.parametrize(
    ("interval", "text"),
    [
        (Interval(0.0, unit="m"), ">= 0 m"),
        (Interval(0.0, low_open=True), "> 0"),
        (Interval(high=1.0), "<= 1"),
        (Interval(high=1.0, high_open=True, unit="s"), "< 1 s"),
        (Interval(0.0, 1.0, low_open=True), "in (0, 1]"),
        (Interval(0.0, 1.0, high_open=True), "in [0, 1)"),
        (Interval(0, 2**32 - 1), "in [0, 4294967295]"),  # integral bounds in full
        (Interval(unit="m/s"), "(m/s)"),
        (Interval(), ""),
    ],
)
def test_interval_is_written_as_documented(interval: Interval, text: str) -> None:
    assert str(interval) == text


def test_interval_ends() -> None:
    closed, open_ = Interval(0.0, 1.0), Interval(0.0, 1.0, low_open=True, high_open=True)
    assert 0.0 in closed and 1.0 in closed and 0.0 not in open_ and 1.0 not in open_
    assert 0.5 in open_ and -1e-12 not in closed and 2.0 not in closed
    assert -math.inf in Interval() and math.inf in Interval()  # Real refuses them itself


def test_real_stores_float_and_refuses_bool_str_and_non_finite() -> None:
    spec = Real(Interval(0.0, unit="s"))
    for given in (2, np.int64(2), np.float32(2.0), 2.0):
        stored = spec.check(NAME, given)
        assert stored == 2.0 and type(stored) is float
    for bad in (-1, math.nan, math.inf, True, "1.0", None, (1.0,)):
        _refused(spec, bad, "a finite number >= 0 s")
    _refused(Real(Interval(unit="m/s")), math.nan, "a finite number (m/s)")
    _refused(Real(), math.inf, "a finite number")


def test_int_stores_int_and_refuses_bool_and_non_integers() -> None:
    spec = Int(Interval(1, unit="cells"))
    for given in (3, np.int64(3), np.uint8(3)):
        stored = spec.check(NAME, given)
        assert stored == 3 and type(stored) is int
    for bad in (0, 1.5, 2.0, np.float64(3), True, "3", None):
        _refused(spec, bad, "an integer >= 1 cells")


def test_real_tuple_stores_a_tuple_of_floats() -> None:
    spec = RealTuple(Interval(0.0, low_open=True), length=2)
    stored = spec.check(NAME, [1, np.float32(0.5)])
    assert stored == (1.0, 0.5) and type(stored) is tuple
    assert all(type(x) is float for x in stored)
    for bad in ((1.0,), (1.0, 0.0), (1.0, math.nan), (1.0, True), "ab", 1.0, None):
        _refused(spec, bad, "a tuple of 2 finite numbers > 0")
    free = RealTuple(min_length=1)
    assert free.check(NAME, (-1.0, 2)) == (-1.0, 2.0)
    _refused(free, (), "a non-empty tuple of finite numbers")


def test_int_tuple_stores_a_tuple_of_ints() -> None:
    spec = IntTuple(Interval(1), min_length=1)
    stored = spec.check(NAME, [8, np.int64(16)])
    assert stored == (8, 16) and all(type(x) is int for x in stored)
    for bad in ((), (8, 0), (8, 1.5), (8, True), 8, "8"):
        _refused(spec, bad, "a non-empty tuple of integers >= 1")
    assert IntTuple(Interval(1)).check(NAME, []) == ()  # no least length: empty allowed
    _refused(IntTuple(length=3), (1, 2), "a tuple of 3 integers")
    _refused(IntTuple(min_length=2), (1,), "a tuple of at least 2 integers")


def test_tuple_checks_each_entry_with_its_spec() -> None:
    spec = Tuple(RealTuple(length=2), min_length=1)
    stored = spec.check(NAME, [[0, 1], (2.0, 3)])
    assert stored == ((0.0, 1.0), (2.0, 3.0)) and all(type(p) is tuple for p in stored)
    requirement = "a non-empty tuple of (a tuple of 2 finite numbers)"
    for bad in ((), ((0.0, 1.0), (2.0,)), ((0.0, math.nan),), "ab"):
        _refused(spec, bad, requirement)


def test_choice() -> None:
    spec = Choice(("closing", "signed"))
    assert spec.check(NAME, "signed") == "signed"
    _refused(spec, "full", "one of ('closing', 'signed')")
    _refused(spec, "", "a non-empty str")
    _refused(spec, 3, "a non-empty str")
    assert Choice().check(NAME, "anything") == "anything"
    _refused(Choice(), "", "a non-empty str")


def test_names() -> None:
    spec = Names()
    assert spec.check(NAME, ["piqp", "clarabel"]) == ("piqp", "clarabel")
    assert spec.check(NAME, ()) == ()
    _refused(spec, "piqp", "a tuple of names such as ('piqp',), not a bare str")
    for bad in (("piqp", ""), ("piqp", 3), None):
        _refused(spec, bad, "a tuple of non-empty str")


def test_instance() -> None:
    flag = Instance(bool)
    assert flag.check(NAME, False) is False
    for bad in (0, 1, "yes", None):
        _refused(flag, bad, "a bool")
    path = Path("x")
    assert Instance(Path).check(NAME, path) is path  # stored as given
    _refused(Instance((str, Path)), 3, "a str or Path")


def test_optional() -> None:
    spec = Optional(Real(Interval(0.0, low_open=True, unit="s")))
    assert spec.check(NAME, None) is None
    assert spec.check(NAME, 3) == 3.0 and type(spec.check(NAME, 3)) is float
    _refused(spec, 0.0, "None or a finite number > 0 s")


@dataclass(frozen=True)
class _Plain:
    lr: float = 1e-3
    size: int = 4


def test_fields_checks_a_nested_dataclass_under_its_owners_name() -> None:
    spec = Fields(_Plain, {"lr": Real(Interval(0.0, low_open=True)), "size": Int(Interval(1))})
    plain = _Plain()
    assert spec.check("Outer.inner", plain) is plain  # nothing to store differently
    stored = spec.check("Outer.inner", _Plain(lr=1, size=np.int64(2)))
    assert stored == _Plain(1.0, 2) and type(stored.lr) is float and type(stored.size) is int
    with pytest.raises(ValueError, match=r"^Outer\.inner\.size must be an integer >= 1, got 0$"):
        spec.check("Outer.inner", _Plain(size=0))
    _refused(spec, {"lr": 1.0}, "a _Plain")


@dataclass(frozen=True)
class _Frozen:
    x: float = 1.0
    names: tuple[str, ...] = ("a",)
    hidden: int = field(default=0, init=False)  # not a constructor field: not checked

    def __post_init__(self) -> None:
        validate_fields(self, _FROZEN_SPECS)


_FROZEN_SPECS = {"x": Real(Interval(0.0)), "names": Names()}


@dataclass
class _Mutable:
    n: int = 1
    weight: float | None = None

    def __post_init__(self) -> None:
        validate_fields(self, {"n": Int(Interval(1)), "weight": Optional(Real())})


def test_validate_fields_stores_normalised_values_in_frozen_and_plain_dataclasses() -> None:
    frozen = _Frozen(x=2, names=["a", "b"])  # type: ignore[arg-type]
    assert frozen == _Frozen(2.0, ("a", "b")) and type(frozen.x) is float
    assert type(frozen.names) is tuple and hash(frozen) == hash(_Frozen(2.0, ("a", "b")))
    mutable = _Mutable(n=np.int64(3), weight=1)  # type: ignore[arg-type]
    assert type(mutable.n) is int and type(mutable.weight) is float


def test_validate_fields_names_the_class_and_field() -> None:
    with pytest.raises(ValueError, match=r"^_Frozen\.x must be a finite number >= 0, got -1$"):
        _Frozen(x=-1)
    with pytest.raises(ValueError, match=r"^_Mutable\.n must be an integer >= 1, got 0$"):
        _Mutable(n=0)


def test_validate_fields_needs_a_spec_for_every_constructor_field() -> None:
    @dataclass
    class Forgotten:
        a: int = 1
        b: int = 2

        def __post_init__(self) -> None:
            validate_fields(self, {"a": Int()})

    with pytest.raises(KeyError, match="'b'"):
        Forgotten()
