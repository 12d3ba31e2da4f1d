"""``python -m cbfqp.bench <command>``: benchmarks that compose cbfqp with envs (and models).

Commands:
    solvers   every QP backend on QPs recorded from simulator rollouts, whole-filter time,
              and the QP path against the paper's augmented Lagrangian (cbfqp.bench.solvers).
    filter    wall time of the whole filter call, 1 robot and batches of 8, on random and on
              recorded costmaps (cbfqp.bench.filter).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cbfqp.bench", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    from cbfqp.bench import filter as filter_bench
    from cbfqp.bench import solvers

    modules = {"solvers": solvers, "filter": filter_bench}
    for name, module in modules.items():
        module.add_arguments(commands.add_parser(name, help=module.__doc__.splitlines()[0]))
    args = parser.parse_args(argv)
    return modules[args.command].run(args)


if __name__ == "__main__":
    sys.exit(main())
