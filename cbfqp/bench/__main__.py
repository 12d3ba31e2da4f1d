"""``python -m cbfqp.bench <command>``: benchmarks that compose cbfqp with envs (and models).

Commands:
    solvers   every QP backend on QPs recorded from simulator rollouts, whole-filter time,
              and the QP path against the paper's augmented Lagrangian (cbfqp.bench.solvers).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m cbfqp.bench", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    from cbfqp.bench import solvers

    solvers.add_arguments(commands.add_parser("solvers", help=solvers.__doc__.splitlines()[0]))
    args = parser.parse_args(argv)
    return solvers.run(args)


if __name__ == "__main__":
    sys.exit(main())
