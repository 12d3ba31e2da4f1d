"""FilterConfig and its parts: every bad value raises a ValueError naming its part and field;
the flat (stored) form reads and writes every committed config unchanged."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pickle
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cbfqp import presets
from cbfqp.actions import ActionBounds
from cbfqp.config import (
    _BARRIER_SPECS,
    _CONDITION_SPECS,
    _CONFIG_SPECS,
    _OBJECTIVE_SPECS,
    _REWARD_SPECS,
    _SOLVE_SPECS,
    FLAT_FIELDS,
    Barrier,
    Condition,
    FilterConfig,
    Objective,
    Reward,
    Solve,
)
from cbfqp.grid import GridSpec
from cbfqp.specs import Choice, Real

ROOT = Path(__file__).resolve().parents[1]
PARTS = {
    Barrier: _BARRIER_SPECS,
    Condition: _CONDITION_SPECS,
    Objective: _OBJECTIVE_SPECS,
    Solve: _SOLVE_SPECS,
    Reward: _REWARD_SPECS,
    FilterConfig: _CONFIG_SPECS,
}
PART_OF = {"barrier": Barrier, "condition": Condition, "objective": Objective, "solve": Solve,
           "reward": Reward}  # fmt: skip
FLOAT_FIELDS = sorted(
    name
    for name, (part, key) in FLAT_FIELDS.items()
    if part is not None and isinstance(PARTS[PART_OF[part]][key], Real)
)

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
    ("alm_sigma0", 0.0),
    ("alm_lambda0", -1.0),
    ("solver", ""),
    ("solver", 3),
    ("velocity_term", "full"),
    ("unsafe_cells", "worse"),
    ("distance_floor", "some"),
    ("bounds", (0.0, 1.0, -1.5, 1.5)),
    ("grid", 64),
    ("prune", 1),
    ("prune", "yes"),
    ("stop_check", 0),
    *((name, math.nan) for name in FLOAT_FIELDS),
    *((name, -math.inf) for name in FLOAT_FIELDS),
    *((name, True) for name in FLOAT_FIELDS),
    *((name, "1.0") for name in FLOAT_FIELDS),
]


def _qualified(flat_name: str) -> str:
    """``Part.field`` of a flat name, as the error messages write it."""
    part, key = FLAT_FIELDS[flat_name]
    return f"FilterConfig.{key}" if part is None else f"{PART_OF[part].__name__}.{key}"


@pytest.mark.parametrize(("name", "value"), BAD_VALUES)
def test_bad_value_raises_naming_the_part_and_field(name: str, value: object) -> None:
    match = "^" + re.escape(_qualified(name)) + " must be"
    part, key = FLAT_FIELDS[name]
    with pytest.raises(ValueError, match=match):
        if part is None:
            FilterConfig(**{key: value})
        else:
            PART_OF[part](**{key: value})
    with pytest.raises(ValueError, match=match):  # the same through the flat routes
        FilterConfig().override(**{name: value})
    with pytest.raises(ValueError, match=match):
        FilterConfig.from_flat({name: value})


def test_message_states_part_requirement_and_unit() -> None:
    with pytest.raises(ValueError, match=r"^Barrier\.t_h must be a finite number >= 0 s, got -1$"):
        Barrier(t_h=-1)
    with pytest.raises(ValueError, match=r"^Condition\.dt must be a finite number > 0 s, got 0$"):
        Condition(dt=0)
    with pytest.raises(ValueError, match=r"^Reward\.sigma0 must be a finite number > 0, got 0$"):
        Reward(sigma0=0)
    with pytest.raises(ValueError, match=r"\('piqp',\)"):
        Solve(fallback_solvers="piqp")
    with pytest.raises(ValueError, match=r"^FilterConfig\.barrier must be a Barrier, got "):
        FilterConfig(barrier=Condition())  # type: ignore[arg-type]


def test_every_field_has_a_spec_and_one_flat_name() -> None:
    for cls, specs in PARTS.items():
        assert set(specs) == {f.name for f in dataclasses.fields(cls)}, cls
    routes = {(part, key) for part, key in FLAT_FIELDS.values()}
    every = {(name, f.name) for name, cls in PART_OF.items() for f in dataclasses.fields(cls)}
    assert routes == every | {(None, "bounds")} and len(routes) == len(FLAT_FIELDS) == 25


def test_valid_values_are_normalised() -> None:
    bar = Barrier(r_min=1, r_max=np.float32(2), robot_radius=1)
    assert bar.r_min == 1.0 and type(bar.r_min) is float and type(bar.r_max) is float
    obj = Objective(action_weights=[1, 2])
    assert obj.action_weights == (1.0, 2.0) and all(type(x) is float for x in obj.action_weights)
    assert Solve(fallback_solvers=["piqp"]).fallback_solvers == ("piqp",)
    assert Solve(relinearize_rounds=np.int64(3)).relinearize_rounds == 3
    assert Solve(fallback_solvers=()).chain == ("daqp",)
    assert Solve(solver="piqp", fallback_solvers=("piqp", "daqp")).chain == ("piqp", "daqp")
    assert Barrier(r_max=0.35).r_max == Barrier().r_min  # r_max == r_min is allowed
    cfg = FilterConfig(barrier=bar, objective=obj)
    assert hash(cfg) == hash(dataclasses.replace(cfg))


def test_defaults_pass_their_own_validation() -> None:
    cfg = FilterConfig()
    assert isinstance(cfg.bounds, ActionBounds) and isinstance(cfg.barrier.grid, GridSpec)
    assert dataclasses.replace(cfg) == cfg
    assert presets.crowd_safe() == cfg


def test_override_routes_each_flat_name_to_its_part() -> None:
    cfg = FilterConfig().override(r_min=0.3, alpha=0.5, relinearize_rounds=0, alm_gamma=2.0)
    assert cfg.barrier == Barrier(r_min=0.3) and cfg.condition == Condition(alpha=0.5)
    assert cfg.solve == Solve(relinearize_rounds=0) and cfg.reward == Reward(gamma=2.0)
    assert cfg.objective == Objective() and cfg.bounds == ActionBounds()
    bounds = ActionBounds(v_max=0.5)
    assert FilterConfig().override(bounds=bounds).bounds is bounds
    assert FilterConfig().override() == FilterConfig()
    with pytest.raises(TypeError, match=r"no field\(s\) \['lambda0'\]"):
        FilterConfig().override(lambda0=1.0)  # the flat name is alm_lambda0


def test_a_flat_read_names_the_part() -> None:
    with pytest.raises(AttributeError, match=r"it is config\.barrier\.r_min"):
        FilterConfig().r_min  # noqa: B018
    with pytest.raises(AttributeError, match=r"it is config\.reward\.lambda0"):
        FilterConfig().alm_lambda0  # noqa: B018
    assert not hasattr(FilterConfig(), "no_such_field")


def test_from_flat_reads_plain_data_and_partial_mappings() -> None:
    flat = FilterConfig().to_flat()
    assert isinstance(flat["grid"], dict) and isinstance(flat["bounds"], dict)
    assert list(flat) == list(FLAT_FIELDS)
    assert FilterConfig.from_flat(flat) == FilterConfig()
    assert FilterConfig.from_flat({}) == FilterConfig()  # an older file lacks newer fields
    assert FilterConfig.from_flat({"grid": {"height": 32, "width": 32, "resolution": 0.1}}) == (
        FilterConfig(barrier=Barrier(grid=GridSpec(32, 32, 0.1)))
    )
    paper = presets.paper(r_min=0.28, relinearize_rounds=0)
    assert FilterConfig.from_flat(json.loads(json.dumps(paper.to_flat()))) == paper
    for bad, match in (
        ({"r_minn": 0.3}, r"unknown FilterConfig field\(s\) \['r_minn'\]"),
        ({"grid": {"rows": 3}}, r"FilterConfig grid"),
        ([("r_min", 0.3)], r"must be a mapping"),
    ):
        with pytest.raises(ValueError, match=match):
            FilterConfig.from_flat(bad)  # type: ignore[arg-type]


def test_every_committed_run_config_round_trips() -> None:
    """The ``filter`` of every ``results/**/config.json`` reads and writes back unchanged."""
    paths = sorted(ROOT.glob("results/**/config.json"))
    assert paths
    for path in paths:
        stored = json.loads(path.read_text(encoding="utf-8"))["filter"]
        config = FilterConfig.from_flat(stored)
        assert json.loads(json.dumps(config.to_flat())) == stored, path
        assert list(config.to_flat()) == list(stored), path


def test_str_choice_spec() -> None:
    spec = Choice(("closing", "full"))
    assert spec.check("Part.mode", "full") == "full"
    with pytest.raises(ValueError, match=r"Part\.mode must be one of \('closing', 'full'\)"):
        spec.check("Part.mode", "open")


def test_hash_is_cached_but_never_pickled() -> None:
    """The cached hash stays in its process: str hashes differ between processes."""
    cfg = FilterConfig(solve=Solve(solver="piqp"))
    assert hash(cfg) == hash(FilterConfig(solve=Solve(solver="piqp")))
    assert cfg.solve.chain[0] == "piqp"
    state = cfg.__getstate__()
    assert "_hash" not in state and set(state) == {f.name for f in dataclasses.fields(cfg)}
    script = (
        "import pickle, sys; from cbfqp import FilterConfig; "
        "c = pickle.loads(sys.stdin.buffer.read()); d = FilterConfig().override(solver='piqp'); "
        "print(hash(c) == hash(d), {c: 1}.get(d))"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run(
        [sys.executable, "-c", script], input=pickle.dumps(cfg), capture_output=True, env=env,
        check=True,
    )  # fmt: skip
    assert out.stdout.decode().split() == ["True", "1"]
