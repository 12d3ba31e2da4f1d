"""The practitioner's reactive safety layers, baselines for the CBF filter.

Two layers that robot builders put between a planner and the motors, implemented from their
public descriptions behind the same protocol as the CBF filter
(:class:`cbfqp.safety_layer.SafetyLayer`), so the wrappers (:mod:`cbfqp.wrappers`) and the
evaluation (``cbfqp evaluate --methods goal+approach goal+brake``) serve them unchanged:

* :class:`CollisionMonitor`: the ROS 2 Nav2 Collision Monitor's stop, slowdown and approach
  zones (:mod:`models.safety_layers.collision_monitor`);
* :class:`BrakingLimiter`: a braking limiter in the style of neonavigation's
  ``safety_limiter`` (:mod:`models.safety_layers.braking_limiter`).

Both scale the whole command ``(v, w)`` by one factor in ``[0, 1]`` and never steer; both
read only the robot's own observation (the newest lidar scan, or the newest costmap's occupied
cells: :mod:`models.safety_layers.common`). ``cbfqp bench safety-layers``
(:mod:`models.experiments.bench.safety_layers`) times them against the CBF filter. Results:
``docs/practitioner_layers.md``.
"""

from models.safety_layers.braking_limiter import BrakingLimiter, BrakingLimiterConfig
from models.safety_layers.collision_monitor import CollisionMonitor, CollisionMonitorConfig, Zone
from models.safety_layers.common import ScalingResult

__all__ = [
    "BrakingLimiter",
    "BrakingLimiterConfig",
    "CollisionMonitor",
    "CollisionMonitorConfig",
    "ScalingResult",
    "Zone",
]
