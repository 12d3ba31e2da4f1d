"""Validation at the filter's boundary: configs, grids and action boxes
that are refused at construction, arguments of the wrong type, and hostile observations and
actions, each of which either works as its float64 equivalent or raises one
:class:`~cbfqp.exceptions.InputError` (never a numpy, numba or torch traceback)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import cbfqp
from cbfqp import FilterConfig, QuasiStaticModel, SafetyFilter, presets
from cbfqp.actions import ActionBounds
from cbfqp.cascade import CascadeFilter
from cbfqp.config import Barrier
from cbfqp.exceptions import InputError, SolverNotFoundError
from cbfqp.grid import GridSpec

WALL_ROW = 23  # cell centres 0.85 m ahead (cbfqp.grid): the filter brakes at 1 m/s
LONG_DOUBLE_IS_WIDER = np.finfo(np.longdouble).eps < np.finfo(np.float64).eps


def wall() -> np.ndarray:
    """float64 ``[4, 64, 64]`` costmap of 0 and 1: a wall 0.85 m ahead in the last frame."""
    costmap = np.zeros((4, 64, 64))
    costmap[-1, WALL_ROW, 20:44] = 1.0
    return costmap


VELOCITY = np.array([1.0, 0.0])
ACTION = np.array([1.0, 0.25])  # exact in float16, so every dtype gives the same result


def obs_with(costmap: Any = None, velocity: Any = None, **extra: Any) -> dict[str, Any]:
    return {
        "costmap": wall() if costmap is None else costmap,
        "velocity": VELOCITY if velocity is None else velocity,
        **extra,
    }


# --- FilterConfig: robot_radius <= r_min ------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: Barrier(robot_radius=1.0),  # a wall 0.65 m ahead would be "contact"
        lambda: Barrier(robot_radius=0.36),
        lambda: Barrier(r_min=0.1),  # below the default robot radius 0.2 m
        lambda: Barrier(r_min=0, r_max=1.0),
        lambda: presets.paper(r_min=0.15),
        lambda: presets.lean(r_min=0.1),
        lambda: presets.paper_with_backstop(backstop_r_min=0.1),
    ],
)
def test_robot_radius_above_r_min_is_refused(make: Callable[[], Any]) -> None:
    with pytest.raises(ValueError, match=r"^Barrier\.robot_radius must be <= r_min = "):
        make()


def test_robot_radius_up_to_r_min_is_accepted() -> None:
    assert Barrier(robot_radius=0.35).robot_radius == FilterConfig().barrier.r_min
    assert Barrier(r_min=0.2, robot_radius=0.2).r_min == 0.2
    assert Barrier(r_min=1.0, r_max=2.0, robot_radius=1.0).robot_radius == 1.0


# --- GridSpec and ActionBounds ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("resolution", math.inf),
        ("resolution", -math.inf),
        ("resolution", math.nan),
        ("resolution", 0.0),
        ("resolution", -0.1),
        ("resolution", "0.1"),
        ("resolution", None),
        ("resolution", True),
        ("height", 64.5),
        ("height", 64.0),
        ("height", True),
        ("height", "64"),
        ("height", 0),
        ("height", None),
        ("width", 1.5),
        ("width", False),
        ("width", -3),
        ("width", np.float64(64)),
    ],
)
def test_grid_spec_refuses_bad_fields(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"^GridSpec\.{name} must be "):
        GridSpec(**{name: value})


def test_grid_spec_normalises_numpy_numbers() -> None:
    grid = GridSpec(height=np.int64(32), width=np.uint8(16), resolution=np.float32(0.5))
    assert (grid.height, grid.width, grid.resolution) == (32, 16, 0.5)
    assert type(grid.height) is int and type(grid.width) is int
    assert type(grid.resolution) is float and type(GridSpec(resolution=1).resolution) is float
    assert grid == GridSpec(32, 16, 0.5) and hash(grid) == hash(GridSpec(32, 16, 0.5))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"v_max": "1"}, "v_max"),
        ({"v_max": None}, "v_max"),
        ({"v_min": True}, "v_min"),
        ({"w_min": math.nan}, "w_min"),
        ({"w_max": math.inf}, "w_max"),
        ({"v_min": 2.0}, "v_max"),  # v_min > v_max
        ({"w_min": 2.0}, "w_max"),  # w_min > w_max
    ],
)
def test_action_bounds_refuse_bad_fields(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(ValueError, match=rf"^ActionBounds\.{field} must be "):
        ActionBounds(**kwargs)


def test_action_bounds_store_floats() -> None:
    bounds = ActionBounds(v_min=np.int64(0), v_max=np.float32(1.0), w_min=-2, w_max=2)
    assert all(type(getattr(bounds, f)) is float for f in ("v_min", "v_max", "w_min", "w_max"))
    assert bounds == ActionBounds(0.0, 1.0, -2.0, 2.0)


# --- argument types of cbfqp.filter, SafetyFilter and CascadeFilter --------------------------


class PrepareOnly:
    def prepare(self, *args: Any) -> None: ...


BAD_ARGUMENTS: list[tuple[dict[str, Any], str]] = [
    ({"config": "x"}, r"^config must be a cbfqp\.FilterConfig or None, got str 'x'$"),
    ({"config": {}}, r"^config must be a cbfqp\.FilterConfig or None, got dict"),
    ({"config": FilterConfig}, r"^config must be a cbfqp\.FilterConfig or None, got type"),
    ({"world_model": "x"}, r"^world_model must be .*got str without prepare and predict$"),
    ({"world_model": object()}, r"^world_model must be .*without prepare and predict$"),
    ({"world_model": PrepareOnly()}, r"^world_model must be .*PrepareOnly without predict$"),
    ({"solver": 1}, r"^solver must be a non-empty str naming a backend or None, got int 1$"),
    ({"solver": ["daqp"]}, r"^solver must be a non-empty str .* got list \['daqp'\]$"),
    ({"solver": ""}, r"^solver must be a non-empty str"),
]


@pytest.mark.parametrize(("kwargs", "message"), BAD_ARGUMENTS)
def test_filter_refuses_arguments_of_the_wrong_type(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(InputError, match=message):
        cbfqp.filter(obs_with(), ACTION, **kwargs)


@pytest.mark.parametrize(("kwargs", "message"), BAD_ARGUMENTS)
def test_safety_filter_refuses_arguments_of_the_wrong_type(
    kwargs: dict[str, Any], message: str
) -> None:
    with pytest.raises(InputError, match=message):
        SafetyFilter(**kwargs)


def test_good_arguments_are_accepted() -> None:
    model = QuasiStaticModel(FilterConfig().condition.dt)
    result = cbfqp.filter(obs_with(), ACTION, config=FilterConfig(), world_model=model)
    assert result.status == "optimal"
    assert SafetyFilter(FilterConfig(), model, "piqp").config.solve.solver == "piqp"
    with pytest.raises(SolverNotFoundError, match="nope"):
        cbfqp.filter(obs_with(), ACTION, solver="nope")


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: CascadeFilter([]), r"^CascadeFilter needs at least one stage$"),
        (lambda: CascadeFilter(SafetyFilter()), r"stages must be a list or tuple .* SafetyFilter"),
        (lambda: CascadeFilter("ab"), r"stages must be a list or tuple of filters, got str"),
        (lambda: CascadeFilter([SafetyFilter(), "x"]), r"must be filters .*got 1: str$"),
        (lambda: presets.lean((QuasiStaticModel(0.1),)), r"^world_models must be None or"),
        (lambda: presets.lean(QuasiStaticModel(0.1)), r"^world_models must be None or"),
        (lambda: presets.lean((object(), None)), r"^world_model must be "),
    ],
)
def test_cascade_refuses_bad_stages(make: Callable[[], Any], message: str) -> None:
    with pytest.raises(InputError, match=message):
        make()


def test_cascade_of_cascades_still_works() -> None:
    inner = presets.lean()
    model = QuasiStaticModel(0.1)
    outer = CascadeFilter([inner, SafetyFilter(world_model=model)])
    assert outer.filter(obs_with(), ACTION).action.shape == (2,)
    assert presets.lean((model, model)).filter(obs_with(), ACTION).action.shape == (2,)


# --- observations and actions: the float64 result, or one InputError -------------------------


class ArrayLike:
    """A pandas-like object: no ndarray, but ``__array__``."""

    def __init__(self, values: np.ndarray) -> None:
        self.values = values

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        return self.values if dtype is None else self.values.astype(dtype)


class BrokenArray:
    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        raise RuntimeError("sensor offline")


def _read_only(values: np.ndarray) -> np.ndarray:
    values = values.copy()
    values.setflags(write=False)
    return values


def _strided(values: np.ndarray) -> np.ndarray:
    wide = np.zeros((*values.shape[:-1], 2 * values.shape[-1]), values.dtype)
    wide[..., ::2] = values
    return wide[..., ::2]  # a non-contiguous view of the same values


def _torch(values: np.ndarray) -> Any:
    torch = pytest.importorskip("torch")
    return torch.from_numpy(np.ascontiguousarray(values))


COSTMAPS: dict[str, Callable[[np.ndarray], Any]] = {
    "float32": lambda c: c.astype(np.float32),
    "float16": lambda c: c.astype(np.float16),
    "longdouble": lambda c: c.astype(np.longdouble),
    "big-endian float64": lambda c: c.astype(">f8"),
    "big-endian float32": lambda c: c.astype(">f4"),
    "big-endian int32": lambda c: c.astype(">i4"),
    "bool": lambda c: c > 0.5,
    "int64": lambda c: c.astype(np.int64),
    "int8": lambda c: c.astype(np.int8),
    "uint8": lambda c: c.astype(np.uint8),
    "uint64": lambda c: c.astype(np.uint64),
    "list of lists": lambda c: c.tolist(),
    "memoryview": lambda c: memoryview(np.ascontiguousarray(c, np.float32)),
    "read-only": _read_only,
    "non-contiguous view": _strided,
    "Fortran order": np.asfortranarray,
    "torch tensor": _torch,
    "array-like object": ArrayLike,
    "masked array, nothing masked": lambda c: np.ma.masked_array(c, mask=False),
}


@pytest.fixture(scope="module")
def reference() -> cbfqp.FilterResult:
    result = cbfqp.filter(obs_with(), ACTION)
    assert result.status == "optimal"
    return result


def assert_same(result: cbfqp.FilterResult, reference: cbfqp.FilterResult) -> None:
    assert result.status == reference.status
    np.testing.assert_array_equal(result.action, reference.action)
    assert result.r_c == reference.r_c


@pytest.mark.parametrize("name", COSTMAPS)
def test_costmap_containers_and_dtypes_give_the_float64_result(
    name: str, reference: cbfqp.FilterResult
) -> None:
    assert_same(cbfqp.filter(obs_with(COSTMAPS[name](wall())), ACTION), reference)


def test_batched_longdouble_costmap_gives_the_float64_result() -> None:
    costmap = np.stack([wall(), np.zeros((4, 64, 64))])
    velocity, action = np.tile(VELOCITY, (2, 1)), np.tile(ACTION, (2, 1))
    want = cbfqp.filter(obs_with(costmap, velocity), action)
    got = cbfqp.filter(obs_with(costmap.astype(np.longdouble), velocity), action)
    assert got.status == want.status
    np.testing.assert_array_equal(got.action, want.action)


VECTORS: dict[str, Callable[[np.ndarray], Any]] = {
    "longdouble": lambda x: x.astype(np.longdouble),
    "float16": lambda x: x.astype(np.float16),
    "big-endian": lambda x: x.astype(">f8"),
    "list": lambda x: x.tolist(),
    "tuple": lambda x: tuple(x.tolist()),
    "read-only": _read_only,
    "torch tensor": _torch,
    "array-like object": ArrayLike,
}


@pytest.mark.parametrize("name", VECTORS)
@pytest.mark.parametrize("where", ["velocity", "action", "goal"])
def test_vector_containers_and_dtypes_give_the_float64_result(
    name: str, where: str, reference: cbfqp.FilterResult
) -> None:
    convert = VECTORS[name]
    if where == "action":
        result = cbfqp.filter(obs_with(), convert(ACTION))
    elif where == "velocity":
        result = cbfqp.filter(obs_with(velocity=convert(VELOCITY)), ACTION)
    else:
        result = cbfqp.filter(obs_with(goal=convert(np.array([3.0, 0.5]))), ACTION)
    assert_same(result, reference)


def _masked() -> np.ma.MaskedArray:
    costmap = np.ma.masked_array(wall(), mask=False)
    costmap[-1, 30, 30] = np.ma.masked
    return costmap


def _inexact_longdouble() -> np.ndarray:
    costmap = wall().astype(np.longdouble)
    costmap[-1, 30, 30] = np.longdouble(0.5) + np.finfo(np.longdouble).eps  # > 0.5, not float64
    return costmap


def _beyond_float64() -> np.ndarray:
    costmap = wall().astype(np.longdouble)
    costmap[-1, WALL_ROW, 30] = np.longdouble(10.0) ** 400  # inf in float64
    return costmap


def _requires_grad(values: np.ndarray) -> Any:
    return _torch(values).requires_grad_(True)


needs_wide_long_double = pytest.mark.skipif(
    not LONG_DOUBLE_IS_WIDER, reason="np.longdouble is float64 on this platform"
)

BAD_OBSERVATIONS: list[Any] = [
    pytest.param(lambda: obs_with(wall().astype(np.complex128)), r"got dtype complex128", id="cx"),
    pytest.param(lambda: obs_with(wall().astype(object)), r"got dtype object", id="object"),
    pytest.param(lambda: obs_with("wall"), r"costmap'\] must be numeric .* dtype <U4", id="str"),
    pytest.param(
        lambda: {"costmap": None, "velocity": VELOCITY}, r"must be numeric .* object", id="None"
    ),
    pytest.param(
        lambda: obs_with(np.zeros((4, 64, 64), dtype=[("p", "f8")])), r"dtype \[", id="record"
    ),
    pytest.param(lambda: obs_with(_masked()), r"costmap'\] is a masked array with masked", id="ma"),
    pytest.param(
        lambda: obs_with(_inexact_longdouble()),
        r"^obs\['costmap'\] has dtype float\d+, and some of its values are not float64",
        marks=needs_wide_long_double,
        id="longdouble-inexact",
    ),
    pytest.param(
        lambda: obs_with(_beyond_float64()),
        r"^obs\['costmap'\] has dtype float\d+",
        marks=needs_wide_long_double,
        id="longdouble-beyond-float64",
    ),
    pytest.param(
        lambda: obs_with([[[0.0] * 64] * 64, [[0.0] * 63] * 64]),
        r"^obs\['costmap'\] is not an array of numbers: ValueError",
        id="ragged",
    ),
    pytest.param(
        lambda: obs_with(BrokenArray()),
        r"^obs\['costmap'\] is not an array of numbers: RuntimeError: sensor offline$",
        id="broken-array-like",
    ),
    pytest.param(
        lambda: obs_with(_requires_grad(wall())),
        r"^obs\['costmap'\] is not an array of numbers: RuntimeError",
        id="torch-requires-grad",
    ),
    pytest.param(lambda: obs_with(np.array(1.0)), r"wrong shape: .* got \(\)$", id="0-d"),
    pytest.param(lambda: obs_with(np.zeros((64, 64))), r"wrong shape: .*got \(64, 64\)", id="2-d"),
    pytest.param(
        lambda: obs_with(np.zeros((0, 64, 64))),
        r"^obs\['costmap'\] has no frames: K = 0 in shape \(0, 64, 64\); it needs K >= 1",
        id="K=0",
    ),
    pytest.param(
        lambda: obs_with(np.zeros((1, 0, 64, 64)), np.zeros((1, 2))),
        r"^obs\['costmap'\] has no frames: K = 0 in shape \(1, 0, 64, 64\)",
        id="batched-K=0",
    ),
    pytest.param(
        lambda: obs_with(velocity=VELOCITY[None]),
        r"^obs\['velocity'\] has the wrong shape: expected \(2,\) for one robot "
        r"\(obs\['costmap'\] has shape \(4, 64, 64\), \(K, H, W\): unbatched\), got \(1, 2\)$",
        id="velocity-(1,2)-unbatched",
    ),
    pytest.param(
        lambda: obs_with(wall()[None], VELOCITY),
        r"^obs\['velocity'\] has the wrong shape: expected \(1, 2\) for a batch of N = 1",
        id="velocity-(2,)-batched",
    ),
    pytest.param(
        lambda: obs_with(goal=np.zeros(3)), r"^obs\['goal'\] has the wrong shape", id="goal"
    ),
    pytest.param(
        lambda: obs_with(velocity=np.array([1.0, 0.0], np.complex64)), r"complex64", id="vel-cx"
    ),
    pytest.param(
        lambda: {1: 2, "a": 3}, r"^obs is missing key 'costmap' \(has 'a', 1\)$", id="mixed-keys"
    ),
    pytest.param(lambda: {}, r"^obs is missing key 'costmap' \(has none\)$", id="no-keys"),
    pytest.param(
        lambda: {(1, 2): 0, None: 1, "costmap": wall()},
        r"^obs is missing key 'velocity' \(has 'costmap', \(1, 2\), None\)$",
        id="odd-keys",
    ),
]


@pytest.mark.parametrize(("make_obs", "message"), BAD_OBSERVATIONS)
def test_bad_observation_gives_one_input_error(make_obs: Callable[[], Any], message: str) -> None:
    with pytest.raises(InputError, match=message):
        cbfqp.filter(make_obs(), ACTION)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (ACTION[None], r"^action has the wrong shape: expected \(2,\) for one"),
        (np.array([1, 2], dtype="M8[s]"), r"^action must be numeric .* datetime64"),
        ("12", r"^action must be numeric .* <U2"),
        ({"v": 1.0}, r"^action must be numeric .* object"),
        ([10**400, 0], r"^action must be numeric .* object"),
        (BrokenArray(), r"^action is not an array of numbers: RuntimeError: sensor offline$"),
    ],
    ids=["(1,2)-unbatched", "datetime", "str", "dict", "huge-int", "broken"],
)
def test_bad_action_gives_one_input_error(action: Any, message: str) -> None:
    with pytest.raises(InputError, match=message):
        cbfqp.filter(obs_with(), action)


def test_torch_action_that_requires_grad_gives_one_input_error() -> None:
    with pytest.raises(InputError, match=r"^action is not an array of numbers: RuntimeError"):
        cbfqp.filter(obs_with(), _requires_grad(ACTION))
