"""The options every benchmark takes (``cbfqp bench <command> --quick --json PATH
--write-docs [PATH]``): :class:`BenchOptions`, the base of each benchmark's typed config
(``models.experiments.bench.<command>.Config``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

__all__ = ["DOCS_PATH", "BenchOptions"]

DOCS_PATH = Path("docs/benchmarks.md")
"""Default ``--write-docs`` target, relative to the working directory (the repository root)."""


def _docs_target(args: list[str]) -> Path:
    """``--write-docs`` alone: :data:`DOCS_PATH`; ``--write-docs PATH``: PATH."""
    if len(args) > 1:
        raise ValueError(f"{' '.join(args)!r}: expected at most one PATH")
    return Path(args[0]) if args else DOCS_PATH


DocsTarget = Annotated[
    Path | None,
    tyro.constructors.PrimitiveConstructorSpec(
        nargs="*",
        metavar="[PATH]",
        instance_from_str=_docs_target,
        is_instance=lambda value: value is None or isinstance(value, Path),
        str_from_instance=lambda value: [] if value is None else [str(value)],
    ),
]
"""A path given by an option that may stand alone (``--write-docs [PATH]``)."""


@dataclass
class BenchOptions:
    """Options of every benchmark."""

    quick: bool = False
    """tiny budget: a smoke test of the whole pipeline (its figures say nothing)"""
    json: Path | None = None
    """also write the JSON object of the last printed line to this path (atomically)"""
    write_docs: DocsTarget = None
    """replace this benchmark's section of PATH (alone: docs/benchmarks.md) by this run's tables"""
