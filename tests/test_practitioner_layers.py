"""The practitioner's safety layers: Nav2 Collision Monitor zones and the braking limiter.

Geometry on hand-built observations (an obstacle at a known distance), the batch rule, bad
input, the wrappers and the method registry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cbfqp.grid import GridSpec
from cbfqp.safety_layer import SafetyLayer, SafetyLayerResult
from cbfqp.world_model import unicycle_arc
from models.safety_layers import (
    BrakingLimiter,
    BrakingLimiterConfig,
    CollisionMonitor,
    CollisionMonitorConfig,
    Zone,
)
from models.safety_layers.common import arc_poses, inside_polygon, obstacle_points

GRID = GridSpec()
DT = 0.1


def costmap_obs(cells: list[list[tuple[float, float]]], history: int = 4) -> dict:
    """Batch observation whose robot ``n`` sees occupied cells at the points ``cells[n]``
    (robot frame, m), in every frame; no scan (the layers then read the costmap)."""
    n = len(cells)
    costmap = np.zeros((n, history, GRID.height, GRID.width), dtype=np.float32)
    for robot, points in enumerate(cells):
        for x, y in points:
            i, j, inside = GRID.point_to_cell(np.array(x), np.array(y))
            assert inside
            costmap[robot, :, i, j] = 1.0
    return {"costmap": costmap, "velocity": np.zeros((n, 2), dtype=np.float32)}


def wall_scan_obs(distances: list[float | None], beams: int = 360) -> dict:
    """Batch observation with a 360-beam scan per robot: a straight wall across the robot's
    path at ``x = distances[n]`` m (None: nothing in range), and an empty costmap."""
    n = len(distances)
    scan = np.full((n, 1, beams), 4.0, dtype=np.float32)
    angles = 2 * np.pi * np.arange(beams) / beams
    for robot, d in enumerate(distances):
        if d is None:
            continue
        with np.errstate(divide="ignore"):
            ranges = d / np.cos(angles)
        hit = (np.cos(angles) > 0) & (ranges < 4.0)
        scan[robot, 0, hit] = ranges[hit]
    obs = costmap_obs([[] for _ in distances], history=1)
    obs["scan"] = scan
    return obs


def one_point_monitor(zone_kwargs: dict | None = None) -> CollisionMonitor:
    """An approach zone that triggers on one point (exact geometry), 1.2 s horizon."""
    zone = Zone(
        "approach",
        "approach",
        radius=0.21,
        min_points=1,
        time_before_collision=1.2,
        simulation_time_step=DT,
        **(zone_kwargs or {}),
    )
    return CollisionMonitor(CollisionMonitorConfig(zones=(zone,)))


# --- the collision monitor ---------------------------------------------------------------------


@pytest.mark.parametrize("d", [0.45, 0.75, 1.05, 1.25])
def test_approach_scales_by_the_time_to_collision_over_the_horizon(d):
    """A point dead ahead (cell centre (d, 0.05)), command (1, 0): the disc of 0.21 m first
    holds it after travelling s* = d - sqrt(0.21^2 - 0.05^2); the factor is t_c / 1.2 with t_c
    within one 0.1 s step below s* / v (Nav2 reports the step before the colliding pose)."""
    y = 0.05
    result = one_point_monitor().filter(costmap_obs([[(d, y)]]), np.array([[1.0, 0.0]]))
    t_true = d - math.sqrt(0.21**2 - y**2)
    t_c = result.ratio[0] * 1.2
    assert t_true - DT - 1e-9 <= t_c <= t_true + 1e-9
    expected_k = math.ceil(t_true / DT - 1e-9) - 1  # first pose (k + 1) dt >= t_true
    assert result.time_to_collision_s[0] == pytest.approx(expected_k * DT)
    np.testing.assert_allclose(result.action, [[result.ratio[0], 0.0]])
    assert result.status == ["scaled"] and result.trigger == ["approach"]
    assert result.source == "costmap"


def test_approach_with_the_bringup_defaults_on_a_scanned_wall():
    """nav2_bringup's zone (disc 0.21 m, 6 points, 1.2 s) on a 360-beam scan of a wall 0.8 m
    ahead at v = 0.5 m/s: contact after 0.59 m, i.e. t* = 1.18 s; the factor is within one
    step of t* / 1.2, and the command's w is scaled alike."""
    monitor = CollisionMonitor()
    nominal = np.array([[0.5, 0.2]])
    result = monitor.filter(wall_scan_obs([0.8]), nominal)
    assert result.source == "scan"
    t_c = result.time_to_collision_s[0]
    assert 0.59 / 0.5 - 0.2 <= t_c <= 0.59 / 0.5  # the arc curves away a little: one more step
    np.testing.assert_allclose(result.action, nominal * t_c / 1.2)


def test_approach_first_projected_pose_in_collision_stops():
    result = one_point_monitor().filter(costmap_obs([[(0.25, 0.05)]]), np.array([[1.0, 0.5]]))
    assert result.status == ["stop"] and result.ratio[0] == 0.0
    np.testing.assert_array_equal(result.action, [[0.0, 0.0]])


def test_approach_needs_min_points():
    monitor = CollisionMonitor()  # 6 points
    few = costmap_obs([[(0.55, -0.05), (0.55, 0.05)]])  # two cells: below the threshold
    assert monitor.filter(few, np.array([[1.0, 0.0]])).status == ["unchanged"]
    many = costmap_obs([[(0.55, y) for y in (-0.05, 0.05)] + [(0.65, y) for y in (-0.15, -0.05,
                        0.05, 0.15)]])  # fmt: skip
    assert monitor.filter(many, np.array([[1.0, 0.0]])).status != ["unchanged"]


def test_stop_polygon_gives_zero_velocity():
    monitor = CollisionMonitor(CollisionMonitorConfig.with_stop_and_slowdown())
    ahead = [(0.25, y) for y in (-0.15, -0.05, 0.05, 0.15)]  # 4 cells inside PolygonStop
    result = monitor.filter(costmap_obs([ahead]), np.array([[0.0, 1.0]]))  # even turning
    np.testing.assert_array_equal(result.action, [[0.0, 0.0]])
    assert result.status == ["stop"] and result.trigger == ["PolygonStop"]


def test_slowdown_polygon_scales_by_its_ratio():
    monitor = CollisionMonitor(CollisionMonitorConfig.with_stop_and_slowdown())
    behind = [(-0.35, y) for y in (-0.15, -0.05, 0.05, 0.15)]  # in PolygonSlow only
    result = monitor.filter(costmap_obs([behind]), np.array([[0.8, -0.4]]))
    np.testing.assert_allclose(result.action, [[0.24, -0.12]])
    assert result.status == ["scaled"] and result.trigger == ["PolygonSlow"]


def test_most_restrictive_zone_wins():
    monitor = CollisionMonitor(CollisionMonitorConfig.with_stop_and_slowdown())
    cells = [(0.25, y) for y in (-0.15, -0.05, 0.05, 0.15)]
    cells += [(-0.35, y) for y in (-0.15, -0.05, 0.05, 0.15)]
    result = monitor.filter(costmap_obs([cells]), np.array([[1.0, 0.0]]))
    assert result.trigger == ["PolygonStop"] and result.ratio[0] == 0.0


# --- the braking limiter -----------------------------------------------------------------------


def _stopping_travel(v0: float, delay: float, decel: float) -> float:
    """Distance (m) the robot covers from speed v0: v0 held for ``delay`` s, then braking at
    ``decel`` m/s^2 to rest, integrated in 1 ms steps."""
    step, v, s, t = 1e-3, v0, 0.0, 0.0
    while v > 0:
        s += v * step
        t += step
        if t >= delay:
            v = max(v - decel * step, 0.0)
    return s


@pytest.mark.parametrize("d", [0.55, 0.75, 0.85, 0.95])
def test_brake_command_stops_within_the_free_distance(d):
    """A wall-like cell 0.05 m off the path at x = d: the scaled straight command, held for
    the reaction delay and then braked at lin_acc, stops before the footprint touches it."""
    y = 0.05
    limiter = BrakingLimiter()
    cfg = limiter.config
    result = limiter.filter(costmap_obs([[(d, y)]]), np.array([[1.0, 0.0]]))
    free = d - math.sqrt(cfg.footprint_radius**2 - y**2)  # travel to first contact, m
    v = result.action[0, 0]
    assert 0.0 < v < 1.0 and result.status == ["scaled"] and result.trigger == ["distance"]
    assert _stopping_travel(v, cfg.delay_s, cfg.lin_acc) <= free - cfg.d_margin + DT + 1e-3
    assert _stopping_travel(v, cfg.delay_s, cfg.lin_acc) <= free
    assert result.action[0, 1] == 0.0


def test_brake_scales_v_and_w_by_the_same_factor():
    """An obstacle on the arc of (0.8, 1.0): v and w scaled alike (same path, slower)."""
    nominal = np.array([[0.8, 1.0]])
    x, y, _ = arc_poses(nominal, np.array([0.9]))
    result = BrakingLimiter().filter(costmap_obs([[(float(x[0, 0]), float(y[0, 0]))]]), nominal)
    assert result.status == ["scaled"]
    ratio = result.action / nominal
    assert 0 < ratio[0, 0] < 1 and ratio[0, 0] == pytest.approx(ratio[0, 1])


def test_brake_yaw_term_stops_a_nearly_straight_robot():
    """The node's yaw term: a collision predicted before the robot turns yaw_margin stops any
    command with w != 0; without the term the distance alone limits it."""
    obs = costmap_obs([[(0.95, 0.05)]])
    nominal = np.array([[1.0, 1e-3]])
    result = BrakingLimiter().filter(obs, nominal)
    assert result.status == ["stop"] and result.trigger == ["yaw"]
    distance_only = BrakingLimiter(BrakingLimiterConfig(yaw_term=False)).filter(obs, nominal)
    assert distance_only.status == ["scaled"] and distance_only.trigger == ["distance"]


def test_brake_robot_in_collision_stops_unless_it_can_escape():
    touching = costmap_obs([[(0.15, 0.05)]])  # inside the 0.2 m disc now
    limiter = BrakingLimiter()
    assert limiter.filter(touching, np.array([[0.5, 0.0]])).trigger == ["escape"]
    assert limiter.filter(touching, np.array([[0.5, 0.0]])).status == ["stop"]
    # turning in place moves nothing for a disc: after the escape yaw the point is still
    # inside, so it counts as a collision too
    assert limiter.filter(touching, np.array([[0.0, 0.0]])).status == ["unchanged"]


# --- both layers -------------------------------------------------------------------------------

LAYERS = [CollisionMonitor, BrakingLimiter]


@pytest.mark.parametrize("make", LAYERS)
def test_nothing_in_reach_leaves_the_command_unchanged(make):
    layer = make()
    nominal = np.array([[1.0, 0.3], [0.6, -1.5]])
    for obs in (costmap_obs([[], [(3.05, 3.05)]]), wall_scan_obs([None, 3.5])):
        result = layer.filter(obs, nominal)
        np.testing.assert_array_equal(result.action, nominal)
        assert result.status == ["unchanged", "unchanged"]
        assert not result.intervened.any()
        np.testing.assert_array_equal(result.r_c, 0.0)


@pytest.mark.parametrize("make", LAYERS)
def test_an_obstacle_behind_does_not_slow_a_forward_command(make):
    behind = [(-0.25, y) for y in (-0.15, -0.05, 0.05, 0.15)]
    behind += [(-0.35, y) for y in (-0.25, -0.15, -0.05, 0.05, 0.15, 0.25)]
    result = make().filter(costmap_obs([behind]), np.array([[1.0, 0.0]]))
    assert result.status == ["unchanged"]
    np.testing.assert_array_equal(result.action, [[1.0, 0.0]])


@pytest.mark.parametrize("make", LAYERS)
def test_out_of_box_nominal_is_projected_not_counted(make):
    result = make().filter(costmap_obs([[]]), np.array([[2.0, -3.0]]))
    np.testing.assert_array_equal(result.action, [[1.0, -1.5]])
    assert result.projected.tolist() == [True] and result.status == ["unchanged"]


@pytest.mark.parametrize(
    "make",
    [
        CollisionMonitor,
        lambda: CollisionMonitor(CollisionMonitorConfig.with_stop_and_slowdown()),
        BrakingLimiter,
    ],
)
def test_batch_equals_per_robot_calls(make):
    rng = np.random.default_rng(7)
    n = 8
    density = np.linspace(0.0, 0.6, n)[:, None, None, None]  # from empty to cluttered
    costmap = (rng.random((n, 2, GRID.height, GRID.width)) < density).astype(np.float32)
    scan = rng.uniform(0.25, 4.0 * np.linspace(0.3, 1.5, n)[:, None, None], (n, 2, 360))
    scan = np.minimum(scan, 4.0).astype(np.float32)
    nominal = np.column_stack([rng.uniform(-0.2, 1.1, n), rng.uniform(-1.7, 1.7, n)])
    layer = make()
    for keys in (("costmap",), ("costmap", "scan")):
        obs = {"costmap": costmap, "scan": scan, "velocity": np.zeros((n, 2))}
        obs = {k: v for k, v in obs.items() if k in (*keys, "velocity")}
        batch = layer.filter(obs, nominal)
        assert batch.intervened.any()  # the case exercises the layer
        for k in range(n):
            single = layer.filter({key: value[k : k + 1] for key, value in obs.items()},
                                  nominal[k : k + 1])  # fmt: skip
            np.testing.assert_allclose(single.action, batch.action[k : k + 1], atol=1e-12)
            assert single.status == batch.status[k : k + 1]
            assert single.trigger == batch.trigger[k : k + 1]


@pytest.mark.parametrize("make", LAYERS)
def test_bad_input_raises_value_error(make):
    layer = make()
    good = costmap_obs([[], []])
    act = np.zeros((2, 2))
    with pytest.raises(ValueError, match="NaN"):
        layer.filter(good, np.array([[np.nan, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        layer.filter(good, np.zeros((2, 3)))
    with pytest.raises(ValueError, match="costmap"):
        layer.filter({**good, "costmap": good["costmap"][:, :, :10]}, act)
    with pytest.raises(ValueError, match="costmap"):
        layer.filter(good, np.zeros((3, 2)))  # robot counts disagree
    bad_scan = np.full((2, 1, 360), 4.0)
    bad_scan[0, 0, 5] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        layer.filter({**good, "scan": bad_scan}, act)
    with pytest.raises(ValueError, match=r"scan"):
        layer.filter({**good, "scan": np.full((2, 360), 4.0)}, act)
    with pytest.raises(ValueError, match="dict"):
        layer.filter([1, 2], act)


def test_bad_configs_raise_value_error():
    with pytest.raises(ValueError, match="action_type"):
        Zone("z", "brake")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="polygon"):
        Zone("z", "stop", shape="polygon", vertices=((0, 0), (1, 0)))
    with pytest.raises(ValueError, match="slowdown_ratio"):
        Zone("z", "slowdown", slowdown_ratio=1.5)
    with pytest.raises(ValueError, match="lin_acc"):
        BrakingLimiterConfig(lin_acc=0.0)
    with pytest.raises(ValueError, match="source"):
        CollisionMonitorConfig(source="lidar")  # type: ignore[arg-type]


def test_helpers():
    square = ((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0))
    qx, qy = np.array([0.0, 0.9, 1.1, 0.0]), np.array([0.0, -0.9, 0.0, 1.5])
    assert inside_polygon(qx, qy, square).tolist() == [True, True, False, False]
    x, y, theta = arc_poses(np.array([[1.0, np.pi / 2], [0.5, 0.0]]), np.array([1.0]))
    np.testing.assert_allclose([x[0, 0], y[0, 0], theta[0, 0]], [2 / np.pi, 2 / np.pi, np.pi / 2])
    np.testing.assert_allclose([x[1, 0], y[1, 0]], [0.5, 0.0])
    points, valid, source = obstacle_points(wall_scan_obs([1.0]), 1)
    assert source == "scan" and valid.sum() == 151  # |angle| < 75.5 deg reaches 4 m
    np.testing.assert_allclose(points[valid][:, 0], 1.0, atol=1e-6)


# --- wrappers and registry ---------------------------------------------------------------------


@pytest.mark.parametrize("make", LAYERS)
def test_layers_plug_into_the_gym_wrapper(make):
    from cbfqp.wrappers import SafetyFilterWrapper
    from models.experiments.evaluation import make_env
    from models.policies import make_policy

    layer = make()
    assert isinstance(layer, SafetyLayer)
    env = make_env("dense_4", lambda e: SafetyFilterWrapper(e, layer=layer))
    policy = make_policy("goal")
    try:
        obs, _ = env.reset(seed=3)
        policy.reset(env)
        changed = 0
        for _ in range(60):
            obs, _, terminated, truncated, info = env.step(policy.act(obs))
            assert isinstance(env.last_result, SafetyLayerResult)
            assert env.last_result.source == "scan"
            np.testing.assert_allclose(info["cbf_action"], env.last_result.action, atol=1e-6)
            changed += int(info["cbf_interventions"].sum())
            if terminated or truncated:
                break
        assert info["cbf_interventions_total"].sum() == changed
    finally:
        env.close()


def test_layers_plug_into_the_parallel_wrapper_on_the_costmap():
    import envs
    from cbfqp.wrappers import SafetyFilterParallelWrapper

    env = SafetyFilterParallelWrapper(envs.MultiRobotNavEnv("sparse_4"), layer=BrakingLimiter())
    obs, _ = env.reset(seed=1)
    for _ in range(5):
        obs, _, _, _, infos = env.step({agent: np.array([1.0, 0.0]) for agent in obs})
    assert env.last_result.source == "costmap"  # the wrapper passes costmap and velocity only
    assert all("cbf_action" in info for info in infos.values())
    env.close()


@pytest.mark.parametrize(
    ("name", "layer", "kind"),
    [("goal+approach", "approach", CollisionMonitor), ("goal+brake", "brake", BrakingLimiter),
     ("orca+approach", "approach", CollisionMonitor), ("orca+brake", "brake", BrakingLimiter)],
)  # fmt: skip
def test_registry_builds_the_practitioner_methods(name, layer, kind):
    from models.experiments.methods import build_method

    built = build_method(name)
    assert built.name == name and repr(built.env_wrapper) == f"SafetyLayerWrapper({layer!r})"
    assert isinstance(built.env_wrapper.layer, kind)


# --- benchmark and report helpers ---------------------------------------------------------------


def test_bench_times_every_layer_on_the_same_inputs():
    from models.experiments.bench.safety_layers import time_layers

    inputs = [
        {"obs": wall_scan_obs([d]), "action": np.array([[1.0, 0.0]])} for d in (0.5, 0.9, None)
    ] * 3
    stats = time_layers({"approach": CollisionMonitor(), "brake": BrakingLimiter()}, inputs, 1)
    assert set(stats) == {"approach", "brake"}
    for s in stats.values():
        assert s["calls"] == 9 and 0 < s["min_ms"] <= s["median_ms"] <= s["p90_ms"]
        assert s["changed_fraction"] == pytest.approx(2 / 3)
        assert s["batch8_median_ms_per_robot"] > 0


def test_report_mean_intervention_counts_driving_steps_only(tmp_path):
    import json

    from models.experiments.safety_layer_report import mean_intervention

    robots = [{"robot": 0, "done_time_s": 0.2}, {"robot": 1, "done_time_s": None}]
    log = {"intervention": [[1.0, 0.5], [1.0, 0.5], [9.0, 0.5]]}  # robot 0 done after 2 steps
    path = tmp_path / "seed_0000.json"
    path.write_text(json.dumps({"episode": {"robots": robots, "steps_log": log}}))
    assert mean_intervention([path]) == pytest.approx((1 + 1 + 0.5 * 3) / 5)


def test_report_times_each_method_with_the_layer_it_runs():
    from models.experiments.bench.safety_layers import layers
    from models.experiments.methods import METHODS
    from models.experiments.safety_layer_report import latency_layer

    assert latency_layer("goal+cbf") == "cbf" and latency_layer("orca+brake") == "brake"
    assert latency_layer("td3-joint+cbf") == "cbf-single"  # the filter it was trained with
    assert latency_layer("td3-joint+approach") == "approach"
    assert latency_layer("td3-joint+cbf-cascade") == "cbf"  # the goal+cbf cascade
    assert latency_layer("goal") is None and latency_layer("td3-joint") is None
    timed = set(layers()) | {"cbf-deep"}
    assert all(latency_layer(name) in timed for name in METHODS if "+" in name)


def test_variants_name_their_policy_and_layer():
    from models.experiments.safety_layer_variants import VARIANTS, make_variant

    kinds = {"goal+approach+zones": CollisionMonitor, "goal+brake-noyaw": BrakingLimiter}
    for name in VARIANTS:
        policy, layer_name, layer = make_variant(name)
        assert policy in ("goal", "orca") and layer_name
        if name in kinds:
            assert isinstance(layer, kinds[name])
    assert not make_variant("goal+brake-noyaw")[2].config.yaw_term
    with pytest.raises(ValueError, match="unknown variant"):
        make_variant("x")


def test_report_reads_the_bench_line_or_names_the_bad_file(tmp_path):
    from models.experiments.safety_layer_report import read_bench

    saved = tmp_path / "bench.txt"  # a saved stdout: table, JSON line, then `time` output
    saved.write_text('| table |\n{"layers": {"cbf": {"median_ms": 0.4}}}\n\nreal 0m11s\n')
    assert read_bench(saved) == {"cbf": {"median_ms": 0.4}}
    for text, message in [
        ("no json here\n", "no JSON line"),
        ("{not json\n", "not the benchmark's JSON line"),
        ('{"rows": []}\n', "not the benchmark's JSON line"),
    ]:
        saved.write_text(text)
        with pytest.raises(SystemExit, match=message):
            read_bench(saved)
    with pytest.raises(SystemExit, match="cannot read it"):
        read_bench(tmp_path / "missing.json")


def test_arc_poses_are_the_filters_unicycle_arc() -> None:
    # one formula of the arc in the project: the practitioner layers roll out the filter's own
    rng = np.random.default_rng(3)
    action = np.column_stack([rng.uniform(0, 1, 50), rng.uniform(-1.5, 1.5, 50)])
    action[:5, 1] = 0.0  # straight lines: the small-angle branch
    times = np.array([0.05, 0.1, 0.5, 1.0])
    x, y, theta = arc_poses(action, times)
    for j, t in enumerate(times):
        px, py, phi, *_ = unicycle_arc(action[:, 0], action[:, 1], float(t))
        np.testing.assert_array_equal(x[:, j], px)
        np.testing.assert_array_equal(y[:, j], py)
        np.testing.assert_array_equal(theta[:, j], phi)
    # and the closed form: sin(wt) / w, (1 - cos wt) / w
    v, w = action[5:, :1], action[5:, 1:]
    np.testing.assert_allclose(x[5:], v * np.sin(w * times) / w, rtol=0, atol=1e-12)
    np.testing.assert_allclose(y[5:], v * (1 - np.cos(w * times)) / w, rtol=0, atol=1e-12)
