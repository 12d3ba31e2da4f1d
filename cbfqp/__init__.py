"""cbfqp: observation-based costmap CBF safety filter for multi-robot navigation policies.

``cbfqp.filter(obs, action)`` filters one robot's or a batch's nominal action; see
:mod:`cbfqp.safety_filter`. ``cbfqp`` never imports the simulator (``envs``) or ``models``.
"""

from cbfqp.actions import ActionBounds
from cbfqp.barrier import CostmapBarrier, plot_barrier
from cbfqp.config import FilterConfig
from cbfqp.grid import GridSpec
from cbfqp.safety_filter import FilterResult, SafetyFilter, filter
from cbfqp.world_model import BarrierPrediction, QuasiStaticModel, WorldModel

__all__ = [
    "ActionBounds",
    "BarrierPrediction",
    "CostmapBarrier",
    "FilterConfig",
    "FilterResult",
    "GridSpec",
    "QuasiStaticModel",
    "SafetyFilter",
    "WorldModel",
    "filter",
    "plot_barrier",
]
