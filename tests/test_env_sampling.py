"""Start and goal sampling against the sampler it replaced: the same draws, the same errors.

``envs.sampling._rejection`` draws the candidate batches ahead, checks the obstacle clearance
of many at once and finds the points within the separation in a grid.
:func:`rejection_one_by_one` below is the sampler as it was, verbatim: one batch at a time,
every candidate against every point placed so far. Both run from the same seed; the starts,
goals and headings must be equal (no tolerance), and so must the errors and what the generator
draws next.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs import sampling
from envs.geometry import ObstacleGeometry
from envs.sampling import _FIRST_CANDIDATES, sample_episode
from envs.scenario import Scenario, available_scenarios, load_scenario


def rejection_one_by_one(
    scenario: Scenario,
    geometry: ObstacleGeometry,
    rng: np.random.Generator,
    anchors: np.ndarray | None,
    separation: float,
    what: str,
) -> np.ndarray:
    """Draw one ``what`` point per robot; robot ``i``'s stays ``min_start_goal_distance`` from
    ``anchors[i]`` (its goal when drawing starts, its start when drawing goals) if given.

    Each robot takes the first candidate of a uniform batch of 256 that keeps clear of the
    obstacles, of the points already drawn (``separation``, centre to centre, m) and of its
    anchor. The batch is checked in order, its first 16 candidates before the rest, so that a
    robot placed at the first tries (the usual case even at 256 robots) costs 16 candidate
    checks rather than 256; the draws and the choice are those of checking the whole batch.
    """
    s = scenario.sampling
    n = scenario.num_robots
    r = scenario.robot_radius
    w, h = scenario.arena_size
    margin = r + s.wall_clearance
    if 2 * margin >= min(w, h):
        raise RuntimeError(f"scenario {scenario.name}: the arena is too small for a robot")
    batch = 256
    chosen = np.zeros((n, 2))
    for i in range(n):
        found = None
        for _ in range(math.ceil(s.max_tries / batch)):
            cand = rng.uniform([margin, margin], [w - margin, h - margin], size=(batch, 2))
            for part in (cand[:_FIRST_CANDIDATES], cand[_FIRST_CANDIDATES:]):
                ok = geometry.signed_distance(part) >= r + s.obstacle_clearance
                if i:
                    gap = np.linalg.norm(part[:, None] - chosen[None, :i], axis=-1)
                    ok &= np.all(gap >= separation, axis=1)
                if anchors is not None:
                    ok &= np.linalg.norm(part - anchors[i], axis=1) >= s.min_start_goal_distance
                hits = np.flatnonzero(ok)
                if len(hits):
                    found = part[hits[0]]
                    break
            if found is not None:
                break
        if found is None:
            raise RuntimeError(
                f"scenario {scenario.name}: could not place the {what} of robot {i} after "
                f"{s.max_tries} tries; relax sampling.min_{what}_separation, "
                "sampling.obstacle_clearance or sampling.min_start_goal_distance, "
                "or use fewer robots"
            )
        chosen[i] = found
    return chosen


def _both(scenario: Scenario, seed: int, monkeypatch: pytest.MonkeyPatch, **given: np.ndarray):
    """(layout or error message, the next draws of the generator) of the sampler and of the
    one-by-one reference, from ``seed``."""
    out = []
    for rejection in (sampling._rejection, rejection_one_by_one):
        with monkeypatch.context() as patch:
            patch.setattr(sampling, "_rejection", rejection)
            rng = np.random.default_rng(seed)
            try:
                layout = sample_episode(scenario, rng, **given)
                result = (layout.starts, layout.goals, layout.headings, layout.obstacles)
            except RuntimeError as error:
                result = str(error)
            out.append((result, rng.random(4)))
    return out


def _assert_same(ours, reference) -> None:
    (result, after), (expected, expected_after) = ours, reference
    if isinstance(expected, str):
        assert result == expected
    else:
        for a, b in zip(result[:3], expected[:3], strict=True):
            assert np.array_equal(a, b)
        assert result[3] == expected[3]
    assert np.array_equal(after, expected_after)  # the generator is left where it was


@pytest.mark.parametrize("name", available_scenarios())
def test_every_scenario_draws_what_it_drew(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    scenario = load_scenario(name)
    seeds = 1 if scenario.num_robots > 256 else 2 if scenario.num_robots > 64 else 4
    for seed in range(seeds):
        _assert_same(*_both(scenario, seed, monkeypatch))


NO_SEPARATION = {"min_start_separation": 0.0, "min_goal_separation": 0.0}


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("empty_8", {"num_robots": 60}),  # crowded: many batches per robot, some seeds fail
        ("empty_8", {"num_robots": 70, "sampling": {"min_start_separation": 1.1}}),  # fails
        ("empty_8", {"num_robots": 20, "sampling": NO_SEPARATION}),
        ("dense_4", {"num_robots": 30}),
        ("swarm_64", {"num_robots": 200}),
    ],
)
def test_crowded_and_given_points_draw_what_they_drew(
    name: str, overrides: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Arenas where robots need several batches or cannot be placed at all (the same error),
    no separation, and given starts or goals (the anchors of the other points)."""
    scenario = load_scenario(name, **overrides)
    high = np.array(scenario.arena_size) - 0.6
    points = np.random.default_rng(7).uniform(0.6, high, (scenario.num_robots, 2))
    outcomes = []
    for seed in range(3):
        for given in ({}, {"starts": points}, {"goals": points}):
            ours, reference = _both(scenario, seed, monkeypatch, **given)
            _assert_same(ours, reference)
            outcomes.append(isinstance(reference[0], str))
    if overrides.get("sampling", {}).get("min_start_separation") == 1.1:
        assert all(outcomes)  # the error path was compared
    elif name != "empty_8" or overrides["num_robots"] != 60:
        assert not any(outcomes)
