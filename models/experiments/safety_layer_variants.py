"""Extra rows of the practitioner-layer comparison, outside the method registry.

``python -m models.experiments.safety_layer_variants --out DIR [--seeds 20] [--scenarios ...]``

Runs these setups with the evaluation runner of ``cbfqp evaluate``
(:func:`models.experiments.evaluation.evaluate`, same seeds, same per-round files, resumable),
writing ``DIR/<variant>/<scenario>/``:

* ``goal+approach+zones``: go-to-goal through the Collision Monitor with the bring-up approach
  zone plus the package's example stop and slowdown polygons
  (:meth:`~models.safety_layers.CollisionMonitorConfig.with_stop_and_slowdown`);
* ``goal+brake-noyaw``: go-to-goal through the braking limiter without its yaw term
  (``yaw_term=False``), a deviation from the node that shows what the yaw term costs.

(ORCA through the filter is the registered ``orca+cbf`` / ``orca+cbf-deep``.) Neither is a
registered method (``cbfqp evaluate`` runs the registry, whose practitioner layers use
the published defaults); ``python -m models.experiments.safety_layer_report DIR`` reads the
folders alike.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from models.experiments.cli import Seeds
from models.experiments.protocol import DEFAULT_SCENARIOS

__all__ = ["VARIANTS", "VariantsConfig", "main", "make_variant"]

VARIANTS = ("goal+approach+zones", "goal+brake-noyaw")


@dataclass
class VariantsConfig:
    """Extra rows of the practitioner-layer comparison, outside the method registry."""

    out: Path
    """results directory: DIR/<variant>/<scenario>/ (resumable)"""
    seeds: Seeds = field(default_factory=lambda: Seeds.count(20))
    """one round per seed: N = seeds 0..N-1, A:B = seeds A..B-1, A,B,C = those seeds"""
    scenarios: list[str] = field(default_factory=lambda: list(DEFAULT_SCENARIOS))
    """built-in scenario names or TOML paths"""
    variants: list[Literal[VARIANTS]] = field(default_factory=lambda: list(VARIANTS))  # type: ignore[valid-type]
    """the variants to run"""


def make_variant(name: str) -> tuple[str, str, Any]:
    """``(policy name, layer name, safety layer)`` of variant ``name``."""
    from models.safety_layers import (
        BrakingLimiter,
        BrakingLimiterConfig,
        CollisionMonitor,
        CollisionMonitorConfig,
    )

    if name == "goal+approach+zones":
        layer = CollisionMonitor(CollisionMonitorConfig.with_stop_and_slowdown())
        return "goal", name, layer
    if name == "goal+brake-noyaw":
        return "goal", name, BrakingLimiter(BrakingLimiterConfig(yaw_term=False))
    raise ValueError(f"unknown variant {name!r}; known: {', '.join(VARIANTS)}")


def main(argv: Sequence[str] | None = None) -> int:
    """Command line (module docstring)."""
    from models.cli_util import parse
    from models.experiments.evaluation import evaluate
    from models.experiments.methods import SafetyLayerWrapper
    from models.policies import make_policy

    args = parse(VariantsConfig, argv, "python -m models.experiments.safety_layer_variants")
    for name in args.variants:
        policy, layer_name, layer = make_variant(name)
        wrapper = SafetyLayerWrapper(layer_name, layer)
        for scenario in args.scenarios:
            result = evaluate(
                make_policy(policy),
                scenario,
                args.seeds,
                env_wrapper=wrapper,
                out_dir=args.out / name / scenario,
                progress=False,
                method=name,
            )
            s = result.summary()
            print(
                f"{name} {scenario}: success {100 * s['success_rate']:.2f}% collision "
                f"{100 * s['collision_rate']:.2f}% time {s['done_time_s']:.1f} s",
                file=sys.stderr,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
