"""FilterConfig validation: every bad value raises a ValueError naming its field."""

from __future__ import annotations

import dataclasses
import math
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest

from cbfqp.actions import ActionBounds
from cbfqp.config import _FIELD_SPECS, FilterConfig, _Real, _Str
from cbfqp.grid import GridSpec

FLOAT_FIELDS = sorted(name for name, spec in _FIELD_SPECS.items() if isinstance(spec, _Real))

BAD_VALUES: list[tuple[str, object]] = [
    ("t_h", math.inf),
    ("dt", math.inf),
    ("r_max", math.inf),
    ("r_max", 0.3),  # < r_min = 0.35
    ("action_weights", (1, math.nan)),
    ("action_weights", (1.0, 0.0)),
    ("action_weights", (1.0,)),
    ("action_weights", (1.0, True)),
    ("action_weights", "ab"),
    ("slack_weight", math.inf),
    ("slack_max", math.inf),
    ("relinearize_rounds", 1.5),
    ("relinearize_rounds", True),
    ("relinearize_rounds", -1),
    ("relinearize_rounds", 4),
    ("fallback_solvers", "piqp"),
    ("fallback_solvers", ("piqp", "")),
    ("fallback_solvers", ("piqp", 3)),
    ("fallback_solvers", None),
    ("r_min", "0.3"),
    ("r_min", -0.1),
    ("r_min", None),
    ("alpha", 0.0),
    ("alpha", 1.5),
    ("occupancy_threshold", 1.0),
    ("alm_gamma", 0.0),
    ("solver", ""),
    ("solver", 3),
    ("bounds", (0.0, 1.0, -1.5, 1.5)),
    ("grid", 64),
    ("prune", 1),
    ("prune", "yes"),
    *((name, math.nan) for name in FLOAT_FIELDS),
    *((name, -math.inf) for name in FLOAT_FIELDS),
    *((name, True) for name in FLOAT_FIELDS),
    *((name, "1.0") for name in FLOAT_FIELDS),
]


@pytest.mark.parametrize(("name", "value"), BAD_VALUES)
def test_bad_value_raises_naming_the_field(name: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"FilterConfig\.{name} must be"):
        FilterConfig(**{name: value})


def test_message_states_requirement_and_unit() -> None:
    with pytest.raises(
        ValueError, match=r"^FilterConfig\.t_h must be a finite number >= 0 s, got inf$"
    ):
        FilterConfig(t_h=math.inf)
    with pytest.raises(ValueError, match=r"\('piqp',\)"):
        FilterConfig(fallback_solvers="piqp")


def test_every_field_has_a_spec() -> None:
    assert set(_FIELD_SPECS) == {f.name for f in dataclasses.fields(FilterConfig)}


def test_valid_values_are_normalised() -> None:
    cfg = FilterConfig(
        r_min=1, r_max=np.float32(2), action_weights=[1, 2], fallback_solvers=["piqp"]
    )
    assert cfg.r_min == 1.0 and type(cfg.r_min) is float
    assert type(cfg.r_max) is float
    assert cfg.action_weights == (1.0, 2.0) and all(type(x) is float for x in cfg.action_weights)
    assert cfg.fallback_solvers == ("piqp",)
    assert FilterConfig(relinearize_rounds=np.int64(3)).relinearize_rounds == 3
    assert FilterConfig(fallback_solvers=()).solver_chain == ("daqp",)
    assert FilterConfig(r_max=0.35).r_max == FilterConfig().r_min  # r_max == r_min is allowed
    assert hash(cfg) == hash(dataclasses.replace(cfg))


def test_defaults_pass_their_own_validation() -> None:
    cfg = FilterConfig()
    assert isinstance(cfg.bounds, ActionBounds) and isinstance(cfg.grid, GridSpec)
    assert dataclasses.replace(cfg) == cfg


def test_str_choice_spec() -> None:
    spec = _Str(choices=("closing", "full"))
    assert spec.check("mode", "full") == "full"
    with pytest.raises(
        ValueError, match=r"FilterConfig\.mode must be one of \('closing', 'full'\)"
    ):
        spec.check("mode", "open")


def test_hash_is_cached_but_never_pickled() -> None:
    """The cached hash stays in its process: str hashes differ between processes."""
    cfg = FilterConfig(solver="piqp")
    assert hash(cfg) == hash(FilterConfig(solver="piqp")) and cfg.solver_chain[0] == "piqp"
    state = cfg.__getstate__()
    assert "_hash" not in state and "solver_chain" not in state
    assert set(state) == {f.name for f in dataclasses.fields(FilterConfig)}
    script = (
        "import pickle, sys; from cbfqp import FilterConfig; "
        "c = pickle.loads(sys.stdin.buffer.read()); d = FilterConfig(solver='piqp'); "
        "print(hash(c) == hash(d), {c: 1}.get(d))"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run(
        [sys.executable, "-c", script], input=pickle.dumps(cfg), capture_output=True, env=env,
        check=True,
    )  # fmt: skip
    assert out.stdout.decode().split() == ["True", "1"]
