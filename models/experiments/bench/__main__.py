"""``cbfqp bench <command> [options]`` (also ``python -m models.experiments.bench``): every
benchmark of the project, one entry point.

Commands (each module's docstring says what is measured and how):
    env            simulator throughput, robot-steps/s with full observations, against ir-sim
                   (models.experiments.bench.env).
    filter         wall time of the whole filter call, 1 robot and batches of 8, on random and
                   on recorded costmaps, against the timing anchor when present (``--anchor``;
                   models.experiments.bench.filter).
    solvers        every QP backend on QPs recorded from simulator rollouts, whole-filter time,
                   and the QP path against the paper's augmented Lagrangian
                   (models.experiments.bench.solvers).
    world          the deep world model: prediction errors on held-out data and whole-filter
                   latency with each world model (models.experiments.bench.world).
    scale          env step and filter time per step at N = 8, 64, 256 and 1024 robots, per
                   robot and against N = 8, reset and render times, where the step goes
                   (models.experiments.bench.scale).
    safety-layers  latency of the practitioner's safety layers against the CBF filter, per call
                   on one robot (models.experiments.bench.safety_layers).
    td3-update     one TD3 update of each network variant and with each lever of the update
                   (models.experiments.bench.td3_update).

Options every command takes (:class:`~models.experiments.bench.options.BenchOptions`; each
command's own options are the fields of its ``Config``, ``cbfqp bench <command> --help``):
    --quick               tiny budget: a smoke test of the whole pipeline; its figures say
                          nothing about speed or accuracy.
    --json PATH           also write the JSON object of the last printed line to PATH
                          (atomically, one line).
    --write-docs [PATH]   replace this command's section of PATH (default
                          docs/benchmarks.md, relative to the working directory) by the
                          markdown tables of this run, between the lines
                          ``<!-- bench:<command>:begin -->`` and ``<!-- bench:<command>:end -->``
                          (appended when the markers are missing). The section names the
                          command line and says when it was a --quick run.

Output: markdown tables on stdout, then, as the LAST line, one JSON object with every figure
(progress bars and library chatter go to stderr). Timings are wall clock on whatever else the
machine runs: compare figures of one run.
"""

from __future__ import annotations

import json
import shlex
import sys
import typing
from collections.abc import Sequence
from datetime import date

from models.experiments.bench.options import DOCS_PATH

__all__ = ["DOCS_PATH", "command_line", "main"]


def command_line(argv: Sequence[str]) -> str:
    """The ``cbfqp bench`` command of ``argv`` without the output options
    (``--json PATH``, ``--write-docs [PATH]``): what reproduces the figures."""
    kept: list[str] = []
    k = 0
    while k < len(argv):
        arg = argv[k]
        if arg == "--json" or (arg == "--write-docs" and k + 1 < len(argv)
                               and not argv[k + 1].startswith("-")):  # fmt: skip
            k += 2
            continue
        if arg != "--write-docs" and not arg.startswith(("--json=", "--write-docs=")):
            kept.append(arg)
        k += 1
    return "cbfqp bench " + shlex.join(kept)


def _docs_section(argv: Sequence[str], quick: bool, tables: str) -> str:
    run = "a --quick smoke run (its figures are not meaningful)" if quick else "a full run"
    return f"`{command_line(argv)}`, {run} on {date.today().isoformat()}:\n\n{tables}"


def main(argv: Sequence[str] | None = None, prog: str = "cbfqp bench") -> int:
    """Parse ``argv`` (one tyro subcommand per benchmark, its ``Config``), run one benchmark,
    print its tables and its JSON line; exit status."""
    import tyro

    from models.cli_util import one_line, parse
    from models.experiments.bench import env as env_bench
    from models.experiments.bench import filter as filter_bench
    from models.experiments.bench import safety_layers as safety_layers_bench
    from models.experiments.bench import scale as scale_bench
    from models.experiments.bench import solvers as solvers_bench
    from models.experiments.bench import td3_update as td3_bench
    from models.experiments.bench import world as world_bench
    from models.experiments.bench.report import write_json, write_section

    argv = list(sys.argv[1:] if argv is None else argv)
    modules = {
        "env": env_bench,
        "filter": filter_bench,
        "solvers": solvers_bench,
        "world": world_bench,
        "scale": scale_bench,
        "safety-layers": safety_layers_bench,
        "td3-update": td3_bench,
    }
    commands = typing.Union[  # noqa: UP007 (a Union built at run time)
        tuple(
            typing.Annotated[
                module.Config,
                tyro.conf.subcommand(name, description=one_line(module.__doc__.split("\n\n")[0])),
            ]
            for name, module in modules.items()
        )
    ]
    args = parse(commands, argv, prog, description=__doc__)
    command = next(name for name, module in modules.items() if type(args) is module.Config)
    results, tables = modules[command].run(args)
    if args.write_docs is not None:
        section = _docs_section(argv, args.quick, tables)
        write_section(args.write_docs, command, section)
    if args.json is not None:
        write_json(args.json, results)
    print(tables)
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
