"""The ``cbfqp`` command line: ``cbfqp evaluate`` (Table I), ``cbfqp train`` (a TD3 policy),
``cbfqp table1`` (the Table I reproduction: train, evaluate and report every learned method;
:mod:`models.experiments.table1`), ``cbfqp figures`` (the README's figures,
:mod:`models.experiments.figures`), ``cbfqp demo`` (one GIF) and ``cbfqp bench
env|filter|solvers|world|scale|safety-layers|td3-update`` (the benchmarks,
:mod:`models.experiments.bench`; also ``python -m models.experiments.bench``).

``cbfqp evaluate`` with no arguments runs the evaluation protocol of ``docs/conventions.md``
(20 rounds, seeds 0..19) for the methods of :data:`models.experiments.methods.DEFAULT_METHODS`
(go-to-goal, ORCA, go-to-goal through the CBF safety filter with the quasi-static and with the
shipped deep world model, and the shipped joint TD3 policy through its filter; ``--methods
all``: every method of :data:`~models.experiments.methods.METHODS`, the practitioner layers
included) on ``sparse_4``, ``dense_4``, ``empty_8`` and circle crossing with 8 and 16 robots
(``circle_crossing``, ``circle_crossing_16``), prints a Table I-style markdown table and writes
under ``--out`` (default ``runs/evaluate/``, scratch output that git ignores; ``results/`` holds
only the committed, curated results):

* ``<method>/<scenario>/`` per setup, ``<scenario>`` being the built-in name or the file stem of
  a TOML path: ``summary.json``, ``robots.csv`` and ``episodes/`` (one file per finished round,
  with the per-step filter log when the filter ran: rerunning the command resumes instead of
  starting over);
* ``results.json`` and ``results.csv`` (one row per method and scenario) and ``table.md``;
* a GIF and a trajectory plot (paper Fig. 4 style) of go-to-goal + filter on dense_4, seed 0.

``--seeds`` takes a count ``20`` (seeds 0..19), a half-open range ``100:120`` (seeds 100..119)
or a comma list ``1,5,9``; at most :data:`models.experiments.evaluation.MAX_ROUNDS`.

Bad input fails before anything is written: ``cbfqp evaluate`` and ``cbfqp demo`` check their
options, the output location (by a probe write, removed again), every policy file and every
scenario (loaded, its env built and reset once with the first seed) first. An error prints one
line on stderr, ``cbfqp <command>: <the option and value>: <the problem>``, and exits with
status 2, leaving ``--out`` as it was; so do the parser's own errors. ``cbfqp train`` does the
same (:func:`models.rl.train.main`). An error during a run is a bug and keeps its traceback.

This module imports only the standard library at import time: the simulator (``envs``) and the
rest of ``models`` are imported inside the commands and the parser (the method registry, itself
standard-library only), so ``cbfqp --help`` loads neither gymnasium nor torch.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

__all__ = ["DEFAULT_SCENARIOS", "main", "parse_seeds"]

DEFAULT_SCENARIOS = ("sparse_4", "dense_4", "empty_8", "circle_crossing", "circle_crossing_16")
"""The paper's three evaluation scenarios and circle crossing with N = 8 and N = 16 robots: the
default of ``cbfqp evaluate`` and the columns of Table I
(:data:`models.experiments.table1.EVAL_SCENARIOS` is this tuple)."""

EVALUATE_OUT = Path("runs/evaluate")
"""Default ``cbfqp evaluate --out``: scratch output, ignored by git."""

DEMO_OUT = Path("runs/demo.gif")
"""Default ``cbfqp demo --out``."""

_GIF_SETUP = ("goal+cbf", "dense_4", 0)
"""(method, scenario, seed) of the episode recorded as a GIF and a trajectory plot."""

_INPUT_ERRORS = (OSError, ValueError, RuntimeError)
"""What the checks before a run raise on bad input: OSError (a file), ValueError (a value, a
scenario file, a policy file's ``CheckpointError``) and RuntimeError (a scenario whose reset
cannot place its obstacles or robots)."""


class _Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:
        """Print ``<prog>: <message> (see <prog> --help)`` on stderr and exit with status 2."""
        self.exit(2, f"{self.prog}: {' '.join(message.split())} (see {self.prog} --help)\n")


def _fail(command: str, message: object) -> int:
    """Print ``cbfqp <command>: <message>`` on stderr as one line (line breaks in the message
    become spaces); returns the exit status 2."""
    print(f"cbfqp {command}: {' '.join(str(message).split())}", file=sys.stderr)
    return 2


def _check_scenario(scenario: str, seed: int) -> None:
    """Load ``scenario``, build its env and reset it with ``seed``, so that a bad scenario
    fails before a run writes anything (some fail only at the reset: an arena too full).

    Raises:
        ValueError: an unknown name or a bad file (the message names the field).
        RuntimeError: the reset cannot place the obstacles or the robots.
    """
    from models.experiments.evaluation import make_env

    env = make_env(scenario)
    try:
        env.reset(seed=seed)
    finally:
        env.close()


def _results_csv(summaries: Sequence[dict[str, Any]]) -> str:
    columns = [
        "method",
        "scenario",
        "success_rate",
        "collision_rate",
        "timeout_rate",
        "done_time_s",
        "success_time_s",
        "path_length_m",
        "mean_min_clearance_m",
        "min_clearance_m",
        "interventions_per_robot_episode",
        "intervention_rate",
        "num_robot_episodes",
        "wall_time_s",
    ]
    from envs.files import csv_text

    return csv_text(summaries, columns)


def method_names(requested: Sequence[str] | None, with_policy: bool) -> list[str]:
    """The methods ``cbfqp evaluate`` runs: ``--methods`` as given (``all`` stands for every
    registered method, in registry order; a name is not repeated), or without it
    :data:`~models.experiments.methods.DEFAULT_METHODS` (none when ``--policy`` is given)."""
    from models.experiments.methods import DEFAULT_METHODS, METHODS

    if requested is None:
        return [] if with_policy else list(DEFAULT_METHODS)
    names: list[str] = []
    for name in requested:
        names.extend(METHODS if name == "all" else [name])
    return list(dict.fromkeys(names))


def parse_seeds(text: str) -> range | list[int]:
    """Seeds of ``--seeds``: ``"20"`` -> 0..19, ``"100:120"`` -> 100..119, ``"1,5,9"``; the
    count and the range are lazy ``range`` objects.

    Raises:
        argparse.ArgumentTypeError: anything else (negative, empty range, repeated seed), or
            more than :data:`models.experiments.evaluation.MAX_ROUNDS` seeds.
    """
    from models.experiments.evaluation import MAX_ROUNDS

    usage = (
        "expected a count N (seeds 0..N-1), a range A:B (seeds A..B-1) or a comma list A,B,C "
        "of integers >= 0"
    )

    def integer(part: str) -> int:
        try:
            value = int(part.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r}: {part.strip()!r} is not an integer; {usage}"
            ) from None
        if value < 0:
            raise argparse.ArgumentTypeError(f"{text!r}: {value} is negative; {usage}")
        return value

    def bounded(seeds: range | list[int]) -> range | list[int]:
        if len(seeds) > MAX_ROUNDS:
            raise argparse.ArgumentTypeError(
                f"{text!r}: {len(seeds)} seeds; at most {MAX_ROUNDS} rounds per evaluation"
            )
        return seeds

    if ":" in text:
        parts = text.split(":")
        if len(parts) != 2:
            raise argparse.ArgumentTypeError(f"{text!r}: {usage}")
        first, stop = (integer(p) for p in parts)
        if stop <= first:
            raise argparse.ArgumentTypeError(
                f"{text!r}: the range A:B is empty (B must be > A; B itself is not included)"
            )
        return bounded(range(first, stop))
    if "," in text:
        seeds = [integer(p) for p in text.split(",")]
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        if repeated:
            raise argparse.ArgumentTypeError(f"{text!r}: seed(s) {repeated} given twice")
        return bounded(seeds)
    count = integer(text)
    if count < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: the count must be >= 1")
    return bounded(range(count))


def _positive_number(text: str) -> float:
    """A finite number > 0 (``--fps``).

    Raises:
        argparse.ArgumentTypeError: anything else.
    """
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number > 0")
    return value


def _seed(text: str) -> int:
    """A reset seed: an integer >= 0 (``--seed``).

    Raises:
        argparse.ArgumentTypeError: anything else.
    """
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected an integer >= 0")
    return value


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from envs.files import check_output_dir, write_text_atomic
    from models.experiments.evaluation import (
        EvaluationResult,
        evaluate,
        format_table,
        scenario_label,
    )
    from models.experiments.methods import build_method, policy_method

    out = Path(args.out)
    seeds = args.seeds
    labels = [scenario_label(s) for s in args.scenarios]
    for k, label in enumerate(labels):
        if label in labels[:k]:
            first = args.scenarios[labels.index(label)]
            return _fail(
                "evaluate",
                f"--scenarios {first} and {args.scenarios[k]} would both write to "
                f"{out}/<method>/{label}/; give one of them another file name",
            )
    try:
        check_output_dir(out)
    except ValueError as exc:
        return _fail("evaluate", f"--out {out}: {exc}")
    results: dict[str, list[EvaluationResult]] = {}
    skipped: list[str] = []
    builds = []
    for name in method_names(args.methods, bool(args.policy)):
        try:
            builds.append(build_method(name))
        except ImportError as exc:
            print(f"cbfqp evaluate: skipping {name}: {exc}", file=sys.stderr)
            skipped.append(name)
        except _INPUT_ERRORS as exc:
            return _fail("evaluate", f"--methods {name}: {exc}")
    for path in args.policy:
        try:
            builds.append(policy_method(path, args.policy_layer))
        except _INPUT_ERRORS as exc:
            return _fail("evaluate", f"--policy {path}: {exc}")
    names = [b.name for b in builds]
    if len(set(names)) != len(names):
        return _fail("evaluate", f"two methods share a name in {names}")
    for scenario in args.scenarios:
        try:
            _check_scenario(scenario, seeds[0])
        except _INPUT_ERRORS as exc:
            return _fail("evaluate", f"--scenarios {scenario}: {exc}")
    start = time.perf_counter()
    for built in builds:
        name = built.name
        for scenario, label in zip(args.scenarios, labels, strict=True):
            gif_seed = None
            if not args.no_gif and (name, label) == _GIF_SETUP[:2] and _GIF_SETUP[2] in seeds:
                gif_seed = _GIF_SETUP[2]
            result = evaluate(
                built.policy,
                scenario,
                seeds,
                env_wrapper=built.env_wrapper,
                out_dir=out / name / label,
                record_gif_seed=gif_seed,
                progress=not args.no_progress,
                method=name,
                resume=not args.fresh,
                **built.env_kwargs,
            )
            results.setdefault(name, []).append(result)
            s = result.summary()
            print(
                f"{name:>13} {label:>18}: success {100 * s['success_rate']:6.2f}%  "
                f"collision {100 * s['collision_rate']:6.2f}%  time {s['done_time_s']:5.1f} s  "
                f"({s['wall_time_s']:.1f} s wall)",
                file=sys.stderr,
            )
    elapsed = time.perf_counter() - start
    if not results:
        print("cbfqp evaluate: no method could be run", file=sys.stderr)
        return 1
    table = format_table(results, details=True)
    summaries = [r.summary() for rs in results.values() for r in rs]
    write_text_atomic(out / "table.md", table + "\n")
    write_text_atomic(
        out / "results.json",
        json.dumps(
            {"seeds": list(seeds), "skipped_methods": skipped, "results": summaries},
            indent=2,
            default=str,
        )
        + "\n",
    )
    write_text_atomic(out / "results.csv", _results_csv(summaries))
    print(table)
    method, scenario, seed = _GIF_SETUP
    gif = out / method / scenario / f"episode_seed{seed}.gif"
    if gif.exists():
        print(
            f"\nepisode GIF: {gif}\ntrajectories: {gif.with_name(f'trajectories_seed{seed}.png')}"
        )
    print(f"results: {out}/results.json, {out}/results.csv ({elapsed:.1f} s)")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from envs.files import check_output_dir
    from envs.render import plot_core, save_episode
    from models.experiments.evaluation import make_env, run_episode
    from models.experiments.methods import build_method

    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        return _fail("demo", f"--out {out}: expected a .gif or .mp4 path")
    if out.is_dir():
        return _fail("demo", f"--out {out}: is a directory; give a .gif or .mp4 file path")
    try:
        check_output_dir(out.parent)
    except ValueError as exc:
        return _fail("demo", f"--out {out}: {exc}")
    try:
        built = build_method(args.method)
    except (ImportError, *_INPUT_ERRORS) as exc:
        return _fail("demo", f"--method {args.method}: {exc}")
    try:
        env = make_env(args.scenario, built.env_wrapper, **built.env_kwargs)
    except _INPUT_ERRORS as exc:
        return _fail("demo", f"--scenario {args.scenario}: {exc}")
    frames: list[Any] = []
    try:
        try:
            env.reset(seed=args.seed)
        except _INPUT_ERRORS as exc:
            return _fail("demo", f"--scenario {args.scenario}: {exc}")
        episode = run_episode(env, built.policy, args.seed, frames=frames)
        save_episode(frames, out, fps=args.fps)
        plot_core(
            env.unwrapped.core,
            out.with_suffix(".png"),
            title=f"{args.method} on {args.scenario}, seed {args.seed}",
        )
    finally:
        env.close()
    outcomes = ", ".join(
        "success"
        if r.success
        else (f"collision ({r.collision_kind})" if r.collision else "timeout")
        for r in episode.robots
    )
    print(f"{out} ({len(frames)} frames, {episode.duration_s:.1f} s simulated): {outcomes}")
    return 0


def _parser() -> argparse.ArgumentParser:
    from models.experiments.methods import DEFAULT_METHODS, METHODS, POLICY_LAYERS

    parser = _Parser(prog="cbfqp", description="CBF-QP safety filter for multi-robot navigation")
    sub = parser.add_subparsers(dest="command", required=True)

    ev = sub.add_parser(
        "evaluate",
        help="run the evaluation protocol (docs/conventions.md) and print a Table I-style table",
        description="Evaluate methods on scenarios (one round per seed, every robot an episode).",
    )
    ev.add_argument(
        "--scenarios",
        nargs="+",
        default=list(DEFAULT_SCENARIOS),
        metavar="NAME",
        help="built-in scenario names or TOML paths; results go to OUT/<method>/<name or file "
        "stem>/ (default: %(default)s)",
    )
    ev.add_argument(
        "--methods",
        nargs="+",
        default=None,
        choices=[*METHODS, "all"],
        help="; ".join(f"{name}: {spec.description}" for name, spec in METHODS.items())
        + f"; all: every one, in this order (default: {' '.join(DEFAULT_METHODS)}; none when "
        "--policy is given)",
    )
    ev.add_argument(
        "--policy",
        nargs="+",
        default=[],
        metavar="PATH",
        help="trained policy files (policy.pt of `cbfqp train`), evaluated as methods named "
        "after their training method, with the CBF filter when trained with it",
    )
    ev.add_argument(
        "--policy-layer",
        default=POLICY_LAYERS[0],
        choices=POLICY_LAYERS,
        help="the safety layer of --policy: the one it was trained with (default), the single "
        "filter, the cascade (paper stage and quasi-static backstop) or the least-intervening "
        "cascade (lean, the cbf-lean layer) on the run's world model, or none; other than "
        "trained, the method is named <training method>+<layer>",
    )
    ev.add_argument(
        "--seeds",
        type=parse_seeds,
        default=range(20),
        metavar="N|A:B|A,B,..",
        help="one round per seed: N = seeds 0..N-1, A:B = seeds A..B-1, A,B,C = those seeds "
        "(default: 20)",
    )
    ev.add_argument(
        "--out",
        default=str(EVALUATE_OUT),
        help="results directory (resumable; default: %(default)s)",
    )
    ev.add_argument("--no-gif", action="store_true", help="skip the episode GIF and plot")
    ev.add_argument(
        "--fresh", action="store_true", help="rerun every round instead of resuming from --out"
    )
    ev.add_argument("--no-progress", action="store_true", help="no progress bars")
    ev.set_defaults(func=_cmd_evaluate)

    sub.add_parser(
        "train",
        add_help=False,
        help="train a TD3 policy (python -m models.rl.train; `cbfqp train --help` lists its "
        "typed config)",
    )
    sub.add_parser(
        "table1",
        add_help=False,
        help="the Table I reproduction: train every learned method on every seed, evaluate "
        "them and write results/table1/ (`cbfqp table1 --help` lists its typed config)",
    )
    sub.add_parser(
        "figures",
        add_help=False,
        help="regenerate the README's figures into docs/img/ from the committed results "
        "(`cbfqp figures --help`)",
    )
    demo = sub.add_parser("demo", help="record one episode as a GIF (or .mp4) and a plot")
    demo.add_argument("--scenario", default="dense_4")
    demo.add_argument("--method", default="goal+cbf", choices=list(METHODS))
    demo.add_argument("--seed", type=_seed, default=0, help="reset seed, >= 0 (default: 0)")
    demo.add_argument(
        "--out", default=str(DEMO_OUT), help=".gif or .mp4 path (default: %(default)s)"
    )
    demo.add_argument("--fps", type=_positive_number, default=10.0, help="frames per second")
    demo.set_defaults(func=_cmd_demo)
    sub.add_parser(
        "bench",
        add_help=False,
        help="the benchmarks: cbfqp bench env|filter|solvers|world|scale|safety-layers|"
        "td3-update [--quick] [--json PATH] [--write-docs [PATH]] (`cbfqp bench --help`)",
    )
    return parser


_EXTRAS_MODULES = frozenset({
    "gymnasium", "pettingzoo", "PIL", "imageio", "imageio_ffmpeg", "matplotlib", "torch", "tqdm",
    "pyrvo", "tyro", "tensorboard", "osqp", "quadprog", "proxsuite", "highspy", "scs", "cvxpy",
    "irsim",
})  # fmt: skip
"""Top-level modules of the extras' packages (pyproject): missing, the command says which
install it needs instead of a traceback."""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cbfqp`` console script; returns the exit status (2, with one line
    on stderr, when a package of the extras is not installed: ``pip install 'cbfqp[all]'``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        return _main(argv)
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] not in _EXTRAS_MODULES:
            raise
        command = argv[0] if argv else "cbfqp"
        return _fail(command, f"needs {exc.name}, which is not installed: pip install 'cbfqp[all]'")


def _main(argv: list[str]) -> int:
    if argv[:1] == ["train"]:  # its typed config parses its own options (tyro)
        from models.rl.train import main as train_main

        train_main(argv[1:], prog="cbfqp train")
        return 0
    if argv[:1] == ["figures"]:
        from models.experiments.figures import main as figures_main

        return figures_main(argv[1:], prog="cbfqp figures")
    if argv[:1] == ["table1"]:  # typed config too (tyro)
        from models.experiments.table1 import main as table1_main

        return table1_main(argv[1:], prog="cbfqp table1")
    if argv[:1] == ["bench"]:  # a parser per benchmark (models.experiments.bench)
        from models.experiments.bench.__main__ import main as bench_main

        return bench_main(argv[1:])
    args = _parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
