"""cbfqp: observation-based costmap CBF safety filter for multi-robot navigation policies.

``cbfqp.filter(obs, action)`` filters one robot's or a batch's nominal action; see
:mod:`cbfqp.safety_filter`. :class:`SafetyLayer` is the protocol every safety layer follows
(:mod:`cbfqp.safety_layer`); :class:`SafetyFilter` is one, :class:`CascadeFilter` (filters in
series) another. :mod:`cbfqp.presets` names the configurations (the paper's formulation, the
cascade the evaluation runs as ``goal+cbf``, the lean one) and builds safety layers by name.
:class:`ObservationBuilder` builds the filter's observation from a real robot's LaserScan and
odometry (:mod:`cbfqp.observation`). Conventions (frames, units, array layouts) are in
``docs/conventions.md``.

``import cbfqp`` needs numpy and scipy; the filter's default solver chain needs qpsolvers,
daqp, piqp and clarabel (``pip install cbfqp`` installs these alone). It never imports the
simulator (``envs``) or the application on top (``models``: the ``cbfqp`` command line, the
learned models, the benchmarks); gymnasium and pettingzoo are for :mod:`cbfqp.wrappers`, and
matplotlib for :func:`plot_barrier`, each imported on use.
"""

from cbfqp.actions import ActionBounds
from cbfqp.barrier import CostmapBarrier, plot_barrier
from cbfqp.cascade import CascadeFilter
from cbfqp.config import FilterConfig
from cbfqp.grid import GridSpec
from cbfqp.observation import LidarMount, ObservationBuilder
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
    "LidarMount",
    "ObservationBuilder",
    "QuasiStaticModel",
    "SafetyFilter",
    "SafetyLayer",
    "SafetyLayerResult",
    "WorldModel",
    "filter",
    "plot_barrier",
]
