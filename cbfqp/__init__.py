"""cbfqp: observation-based costmap CBF safety filter for multi-robot navigation policies.

``cbfqp.filter(obs, action)`` filters one robot's or a batch's nominal action; see
:mod:`cbfqp.safety_filter`. :class:`SafetyLayer` is the protocol every safety layer follows
(:mod:`cbfqp.safety_layer`); :class:`SafetyFilter` is one, :class:`CascadeFilter` (filters in
series; its ``paper_with_backstop`` is what the evaluation runs as ``goal+cbf``) another.
Conventions (frames, units, array layouts) are in ``docs/conventions.md``.

``import cbfqp`` needs numpy and scipy; the filter's default solver chain needs qpsolvers,
daqp, piqp and clarabel. It never imports the simulator (``envs``), the learned models
(``models``), gymnasium or pettingzoo: those are for :mod:`cbfqp.wrappers`, :mod:`cbfqp.cli`
and :mod:`cbfqp.bench`, which are imported on their own.
"""

from cbfqp.actions import ActionBounds
from cbfqp.barrier import CostmapBarrier, plot_barrier
from cbfqp.cascade import CascadeFilter
from cbfqp.config import FilterConfig
from cbfqp.grid import GridSpec
from cbfqp.safety_filter import FilterResult, SafetyFilter, filter
from cbfqp.safety_layer import SafetyLayer, SafetyLayerResult
from cbfqp.world_model import BarrierPrediction, QuasiStaticModel, WorldModel

__all__ = [
    "ActionBounds",
    "BarrierPrediction",
    "CascadeFilter",
    "CostmapBarrier",
    "FilterConfig",
    "FilterResult",
    "GridSpec",
    "QuasiStaticModel",
    "SafetyFilter",
    "SafetyLayer",
    "SafetyLayerResult",
    "WorldModel",
    "filter",
    "plot_barrier",
]
