"""The ``cbfqp`` command line: ``cbfqp evaluate`` (Table I), ``cbfqp train`` (a TD3 policy),
``cbfqp table1`` (the Table I reproduction: train, evaluate and report every learned method;
:mod:`models.experiments.table1`), ``cbfqp figures`` (the README's figures,
:mod:`models.experiments.figures`), ``cbfqp demo`` (one GIF), ``cbfqp export`` (a policy as
an ONNX graph that runs without torch, :mod:`models.experiments.export`) and ``cbfqp bench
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

The (method, scenario, seed) rounds run in ``--workers`` processes (default: every core; the
runner of ``cbfqp table1``, :mod:`models.experiments.parallel`), or as tasks on a Ray cluster
with ``--ray ADDRESS``; the files are the same as one after the other (``--workers 1``, in this
process), wall times aside, since a round depends only on its seed. One progress bar counts
the rounds and estimates the time left (``--no-progress``: none).

Every command reads its options with tyro from a typed config whose field docstrings are its
``--help`` (:class:`EvaluateConfig`, :class:`DemoConfig`, ``models.rl.train.TrainConfig``,
``models.experiments.figures.FiguresConfig``, each benchmark's ``Config``;
:func:`models.cli_util.parse`). ``cbfqp table1`` still hands its command line to
:func:`models.experiments.table1.main`, which parses its own typed config with tyro.

Bad input fails before anything is written: ``cbfqp evaluate`` and ``cbfqp demo`` check their
options, the output location (by a probe write, removed again), every policy file and every
scenario (loaded, its env built and reset once with the first seed) first. An error prints one
line on stderr, ``cbfqp <command>: <the option and value>: <the problem>``, and exits with
status 2, leaving ``--out`` as it was; so do the parser's own errors (an unknown option, a bad
value: ``... (see cbfqp <command> --help)``). ``cbfqp train`` does the same
(:func:`models.rl.train.main`). An error during a run is a bug and keeps its traceback.

This module imports only the standard library at import time (and the method registry and
:mod:`models.cli_util`, standard-library only themselves): each command is imported when it
runs (:data:`COMMANDS`), so ``cbfqp --help`` loads neither gymnasium nor torch, and a missing
package of the extras (tyro included) is one line naming the install.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from models.cli_util import NonNegativeInt, PositiveFloat, PositiveInt, TextValue
from models.experiments.methods import DEFAULT_METHODS, METHODS, POLICY_LAYERS
from models.experiments.protocol import DEFAULT_SCENARIOS, EVALUATE_OUT

__all__ = [
    "COMMANDS",
    "DEFAULT_SCENARIOS",
    "DemoConfig",
    "EvaluateConfig",
    "Seeds",
    "main",
    "parse_seeds",
]


DEMO_OUT = Path("runs/demo.gif")
"""Default ``cbfqp demo --out``."""

_GIF_SETUP = ("goal+cbf", "dense_4", 0)
"""(method, scenario, seed) of the episode recorded as a GIF and a trajectory plot."""

_INPUT_ERRORS = (OSError, ValueError, RuntimeError)
"""What the checks before a run raise on bad input: OSError (a file), ValueError (a value, a
scenario file, a policy file's ``CheckpointError``) and RuntimeError (a scenario whose reset
cannot place its obstacles or robots)."""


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
        ValueError: anything else (negative, empty range, repeated seed), or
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
            raise ValueError(f"{text!r}: {part.strip()!r} is not an integer; {usage}") from None
        if value < 0:
            raise ValueError(f"{text!r}: {value} is negative; {usage}")
        return value

    def bounded(seeds: range | list[int]) -> range | list[int]:
        if len(seeds) > MAX_ROUNDS:
            raise ValueError(
                f"{text!r}: {len(seeds)} seeds; at most {MAX_ROUNDS} rounds per evaluation"
            )
        return seeds

    if ":" in text:
        parts = text.split(":")
        if len(parts) != 2:
            raise ValueError(f"{text!r}: {usage}")
        first, stop = (integer(p) for p in parts)
        if stop <= first:
            raise ValueError(
                f"{text!r}: the range A:B is empty (B must be > A; B itself is not included)"
            )
        return bounded(range(first, stop))
    if "," in text:
        seeds = [integer(p) for p in text.split(",")]
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        if repeated:
            raise ValueError(f"{text!r}: seed(s) {repeated} given twice")
        return bounded(seeds)
    count = integer(text)
    if count < 1:
        raise ValueError(f"{text!r}: the count must be >= 1")
    return bounded(range(count))


class Seeds(tuple, TextValue):  # type: ignore[type-arg]
    """The seeds of ``--seeds``, read by :func:`parse_seeds` from ``N``, ``A:B`` or ``A,B,C``
    (a tuple of ints that prints as it was typed)."""

    metavar = "N|A:B|A,B,.."

    def __new__(cls, text: object) -> Seeds:
        self = super().__new__(cls, parse_seeds(str(text)))
        self.text = str(text)
        return self

    def __str__(self) -> str:
        return self.text

    @classmethod
    def count(cls, count: int) -> Seeds:
        """Seeds ``0..count-1`` (a default: built without importing the evaluation's bound)."""
        self = super().__new__(cls, range(count))
        self.text = str(count)
        return self


class _Refused(Exception):
    """A check before an evaluation run refused its input (the message is the one line)."""


def _cmd_evaluate(args: EvaluateConfig) -> int:
    from models.experiments.evaluation import scenario_label

    out = Path(args.out)
    labels = [scenario_label(s) for s in args.scenarios]
    try:
        builds, skipped = _checked_methods(args, out, labels)
    except _Refused as exc:
        return _fail("evaluate", exc)
    start = time.perf_counter()
    results = _evaluate_all(args, builds, labels, out)
    elapsed = time.perf_counter() - start
    if not results:
        print("cbfqp evaluate: no method could be run", file=sys.stderr)
        return 1
    _write_results(out, results, args.seeds, skipped)
    method, scenario, seed = _GIF_SETUP
    gif = out / method / scenario / f"episode_seed{seed}.gif"
    if gif.exists():
        print(
            f"\nepisode GIF: {gif}\ntrajectories: {gif.with_name(f'trajectories_seed{seed}.png')}"
        )
    print(f"results: {out}/results.json, {out}/results.csv ({elapsed:.1f} s)")
    return 0


def _checked_methods(
    args: EvaluateConfig, out: Path, labels: list[str]
) -> tuple[list[Any], list[str]]:
    """Every check before ``cbfqp evaluate`` writes anything: distinct scenario labels, the
    output folder, the methods (an ImportError skips one, with a line on stderr), the policies
    and their names, each scenario's reset. Returns the built methods, each with the
    :class:`~models.experiments.rounds.MethodRef` a worker rebuilds it from, and the skipped
    names; raises :class:`_Refused` with the line to print."""
    from envs.files import check_output_dir
    from models.experiments.methods import build_method, policy_method
    from models.experiments.rounds import MethodRef

    for k, label in enumerate(labels):
        if label in labels[:k]:
            first = args.scenarios[labels.index(label)]
            raise _Refused(
                f"--scenarios {first} and {args.scenarios[k]} would both write to "
                f"{out}/<method>/{label}/; give one of them another file name"
            )
    try:
        check_output_dir(out)
    except ValueError as exc:
        raise _Refused(f"--out {out}: {exc}") from None
    skipped: list[str] = []
    builds = []
    for name in method_names(args.methods or None, bool(args.policy)):
        try:
            builds.append((build_method(name), MethodRef(name)))
        except ImportError as exc:
            print(f"cbfqp evaluate: skipping {name}: {exc}", file=sys.stderr)
            skipped.append(name)
        except _INPUT_ERRORS as exc:
            raise _Refused(f"--methods {name}: {exc}") from None
    for path in args.policy:
        try:
            built = policy_method(path, args.policy_layer)
            builds.append((built, MethodRef(built.name, str(path), args.policy_layer)))
        except _INPUT_ERRORS as exc:
            raise _Refused(f"--policy {path}: {exc}") from None
    names = [built.name for built, _ in builds]
    if len(set(names)) != len(names):
        raise _Refused(f"two methods share a name in {names}")
    for scenario in args.scenarios:
        try:
            _check_scenario(scenario, args.seeds[0])
        except _INPUT_ERRORS as exc:
            raise _Refused(f"--scenarios {scenario}: {exc}") from None
    return builds, skipped


def _evaluate_all(
    args: EvaluateConfig, builds: list[tuple[Any, Any]], labels: list[str], out: Path
) -> dict[str, list[Any]]:
    """Evaluate every built method on every scenario (``out/<method>/<label>/``, the GIF
    episode recorded when ``--gif`` asks), printing one summary line each on stderr; the
    :class:`EvaluationResult` lists by method name.

    With ``--workers`` above 1 (and more than one round to run) or ``--ray``, the rounds not
    stored yet run first as parallel tasks (:func:`models.experiments.rounds.run_round`), each
    round's files written here as it ends; :func:`~models.experiments.evaluation.evaluate`
    then reads them back. Else the rounds run one after the other in this process. One bar
    shows the rounds done and the time left."""
    from tqdm import tqdm

    from models.experiments.evaluation import EvaluationResult, evaluate

    seeds = list(args.seeds)
    setups = []
    for built, ref in builds:
        for scenario, label in zip(args.scenarios, labels, strict=True):
            gif_seed = None
            if args.gif and (built.name, label) == _GIF_SETUP[:2] and _GIF_SETUP[2] in seeds:
                gif_seed = _GIF_SETUP[2]
            setups.append((built, ref, scenario, label, gif_seed))
    tasks = [task for setup in setups for task in _pending_rounds(args, out, setup, seeds)]
    total = len(setups) * len(seeds)
    bar = tqdm(
        total=total, initial=total - len(tasks), desc="rounds", unit="round",
        disable=not args.progress, file=sys.stderr,
    )  # fmt: skip
    parallel = args.ray is not None or (args.workers > 1 and len(tasks) > 1)
    try:
        if parallel:
            _run_rounds(args, out, tasks, bar)
        results: dict[str, list[EvaluationResult]] = {}
        for built, _, scenario, label, gif_seed in setups:
            name = built.name
            result = evaluate(
                built.policy,
                scenario,
                seeds,
                env_wrapper=built.env_wrapper,
                out_dir=out / name / label,
                record_gif_seed=gif_seed,
                progress=False,
                method=name,
                resume=parallel or not args.fresh,
                on_round=lambda _: bar.update(1),
                **built.env_kwargs,
            )
            results.setdefault(name, []).append(result)
            s = result.summary()
            bar.write(
                f"{name:>13} {label:>18}: success {100 * s['success_rate']:6.2f}%  "
                f"collision {100 * s['collision_rate']:6.2f}%  time {s['done_time_s']:5.1f} s  "
                f"({s['wall_time_s']:.1f} s wall)",
                file=sys.stderr,
            )
    finally:
        bar.close()
    return results


def _pending_rounds(
    args: EvaluateConfig, out: Path, setup: tuple[Any, Any, str, str, int | None], seeds: list[int]
) -> list[Any]:
    """The :class:`~models.experiments.rounds.Round` tasks of one setup still to run: every
    seed with ``--fresh``, else those without a stored round of the same setup (the GIF round
    also when its GIF is missing), as :func:`~models.experiments.evaluation.evaluate` decides."""
    from models.experiments.evaluation import setup_fingerprint, stored_episodes
    from models.experiments.rounds import Round

    built, ref, scenario, label, gif_seed = setup
    done: set[int] = set()
    if not args.fresh:
        fingerprint = setup_fingerprint(
            built.name, label, built.policy, built.env_wrapper, built.env_kwargs
        )
        done = set(stored_episodes(out / built.name / label, seeds, fingerprint, gif_seed))
    return [Round(ref, scenario, seed, seed == gif_seed) for seed in seeds if seed not in done]


def _run_rounds(args: EvaluateConfig, out: Path, tasks: list[Any], bar: Any) -> None:
    """Run the rounds in ``--workers`` processes (or on ``--ray``), one torch thread each,
    writing each round's files atomically under ``out/<method>/<label>/`` as it ends."""
    from envs.files import atomic_path
    from models.experiments.evaluation import scenario_label
    from models.experiments.parallel import run_tasks
    from models.experiments.rounds import run_round

    def finish(index: int, files: dict[str, bytes]) -> None:
        task = tasks[index]
        folder = out / task.method.name / scenario_label(task.scenario)
        for name, data in files.items():
            with atomic_path(folder / name) as tmp:
                tmp.write_bytes(data)
        bar.update(1)

    run_tasks(run_round, tasks, finish, workers=args.workers, ray=args.ray)


def _write_results(
    out: Path, results: dict[str, list[Any]], seeds: Sequence[int], skipped: list[str]
) -> None:
    """Write ``table.md``, ``results.json`` and ``results.csv`` under ``out`` and print the
    table."""
    from envs.files import write_text_atomic
    from models.experiments.evaluation import format_table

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


def _cmd_demo(args: DemoConfig) -> int:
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


MethodName = Literal[tuple([*METHODS, "all"])]  # type: ignore[valid-type]
"""``--methods`` choices: the registered methods and ``all``."""

PolicyLayer = Literal[POLICY_LAYERS]  # type: ignore[valid-type]
"""``--policy-layer`` choices."""


@dataclass
class EvaluateConfig:
    """Evaluate methods on scenarios (one round per seed, every robot an episode) and print a
    Table I-style table (the protocol of docs/conventions.md)."""

    scenarios: list[str] = field(default_factory=lambda: list(DEFAULT_SCENARIOS))
    """built-in scenario names or TOML paths; results go to OUT/<method>/<name or file stem>/"""
    methods: list[MethodName] = field(default_factory=list)
    """methods (listed above; all: every one); default: the Table I set, none with --policy"""
    policy: list[Path] = field(default_factory=list)
    """trained policy files (policy.pt of cbfqp train), each a method named after its training"""
    policy_layer: PolicyLayer = POLICY_LAYERS[0]
    """safety layer of --policy (trained: its own; else the method is <method>+<layer>)"""
    seeds: Seeds = field(default_factory=lambda: Seeds.count(20))
    """one round per seed: N = seeds 0..N-1, A:B = seeds A..B-1, A,B,C = those seeds"""
    out: Path = EVALUATE_OUT
    """results directory (resumable)"""
    gif: bool = True
    """record the GIF and trajectory plot of goal+cbf on dense_4, seed 0"""
    fresh: bool = False
    """rerun every round instead of resuming from --out"""
    progress: bool = True
    """a progress bar over the rounds, with the time left (stderr)"""
    workers: PositiveInt = field(default_factory=lambda: PositiveInt(os.cpu_count() or 1))
    """worker processes running the rounds (default: every core; 1: one after the other in
    this process); the results are the same for any count"""
    ray: str | None = None
    """run the rounds as tasks on a Ray cluster instead (an address, auto, or local for a local
    instance of --workers CPUs; the ray extra; every worker needs this project installed)"""


@dataclass
class DemoConfig:
    """Record one episode as a GIF (or .mp4) and a trajectory plot."""

    scenario: str = "dense_4"
    """built-in scenario name or TOML path"""
    method: Literal[tuple(METHODS)] = "goal+cbf"  # type: ignore[valid-type]
    """the method (cbfqp evaluate --help lists them)"""
    seed: NonNegativeInt = 0
    """reset seed"""
    out: Path = DEMO_OUT
    """.gif or .mp4 path (the plot: the same path with .png)"""
    fps: PositiveFloat = 10.0
    """frames per second"""


def _evaluate_description() -> str:
    methods = "; ".join(f"{name}: {spec.description}" for name, spec in METHODS.items())
    return (
        f"{' '.join(str(EvaluateConfig.__doc__).split())}\n\nMethods: {methods}; all: every "
        f"one. Without --methods: {' '.join(DEFAULT_METHODS)}. --policy-layer: the layer a "
        "policy was trained with (trained), the single filter, the cascade (paper stage and "
        "quasi-static backstop), the least-intervening cascade (lean, the cbf-lean layer) on "
        "the run's world model, or none."
    )


def evaluate_main(argv: Sequence[str], prog: str = "cbfqp evaluate") -> int:
    """``cbfqp evaluate`` (module docstring)."""
    from models.cli_util import parse

    return _cmd_evaluate(parse(EvaluateConfig, argv, prog, _evaluate_description()))


def demo_main(argv: Sequence[str], prog: str = "cbfqp demo") -> int:
    """``cbfqp demo``: one episode as a GIF and a plot."""
    from models.cli_util import parse

    return _cmd_demo(parse(DemoConfig, argv, prog))


@dataclass(frozen=True)
class Command:
    """A command of ``cbfqp``: ``entry`` (``module:function``, imported when the command
    runs) is called with the rest of the command line and the program name, and parses it
    itself (tyro, :func:`models.cli_util.parse`)."""

    entry: str
    help: str

    def load(self) -> Callable[..., int | None]:
        module, name = self.entry.split(":")
        return getattr(importlib.import_module(module), name)


COMMANDS: dict[str, Command] = {
    "evaluate": Command(
        "models.experiments.cli:evaluate_main",
        "run the evaluation protocol (docs/conventions.md) and print a Table I-style table",
    ),
    "train": Command("models.rl.train:main", "train a TD3 policy (python -m models.rl.train)"),
    "table1": Command(
        "models.experiments.table1:main",
        "the Table I reproduction: train every learned method on every seed, evaluate them "
        "and write results/table1/",
    ),
    "figures": Command(
        "models.experiments.figures:main",
        "regenerate the README's figures into docs/img/ from the committed results",
    ),
    "demo": Command(
        "models.experiments.cli:demo_main", "record one episode as a GIF (or .mp4) and a plot"
    ),
    "export": Command(
        "models.experiments.export:main",
        "export a TD3 policy as an ONNX graph (observations in, physical (v, w) out) that runs "
        "with onnxruntime alone",
    ),
    "replay": Command(
        "models.experiments.replay:main",
        "replay a ROS 2 bag (LaserScan, odometry, command) through the safety filter",
    ),
    "bench": Command(
        "models.experiments.bench.__main__:main",
        "the benchmarks: cbfqp bench env|filter|solvers|world|scale|safety-layers|td3-update",
    ),
}
"""The commands of ``cbfqp``. Each is imported only when it runs, so that ``cbfqp --help``
loads neither the simulator nor torch (a single tyro parser over every command's config would
import them all)."""


def _command_list(argv: list[str]) -> int:
    """``cbfqp``, ``cbfqp --help`` and a command line without a command: tyro over one empty
    subcommand per command, for the help and the one-line error."""
    import typing

    import tyro

    from models.cli_util import parse

    choices = [
        typing.Annotated[
            dataclasses.make_dataclass(name, [], namespace={"__doc__": command.help}),
            tyro.conf.subcommand(name, description=command.help),
        ]
        for name, command in COMMANDS.items()
    ]
    parse(
        typing.Union[tuple(choices)],  # noqa: UP007 (a Union built at run time)
        argv,
        "cbfqp",
        "CBF-QP safety filter for multi-robot navigation. `cbfqp <command> --help` lists the "
        "options of a command.",
    )
    return 2  # unreachable: a known command is dispatched before, anything else is refused


_EXTRAS_MODULES = frozenset({
    "gymnasium", "pettingzoo", "PIL", "imageio", "imageio_ffmpeg", "matplotlib", "torch", "tqdm",
    "pyrvo", "tyro", "tensorboard", "osqp", "quadprog", "proxsuite", "highspy", "scs", "cvxpy",
    "irsim", "rosbags",
})  # fmt: skip
"""Top-level modules of the extras' packages (pyproject): missing, the command says which
install it needs instead of a traceback."""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``cbfqp`` console script: run ``cbfqp <command> ...``
    (:data:`COMMANDS`); returns the exit status (2, with one line on stderr, when a package of
    the extras is not installed: ``pip install 'cbfqp[all]'``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    command = COMMANDS.get(argv[0]) if argv else None
    prog = f"cbfqp {argv[0]}" if command is not None else "cbfqp"
    try:
        if command is None:
            if argv and not argv[0].startswith("-"):
                choices = ", ".join(repr(name) for name in COMMANDS)
                print(
                    f"cbfqp: argument command: invalid choice: {argv[0]!r} (choose from "
                    f"{choices}) (see cbfqp --help)",
                    file=sys.stderr,
                )
                return 2
            return _command_list(argv)
        return int(command.load()(argv[1:], prog=prog) or 0)
    except ModuleNotFoundError as exc:
        if (exc.name or "").split(".")[0] not in _EXTRAS_MODULES:
            raise
        message = f"needs {exc.name}, which is not installed: pip install 'cbfqp[all]'"
        print(f"{prog}: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
