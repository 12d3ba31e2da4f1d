"""One way to read a command line, for every entry point of ``models``: tyro over a typed config
dataclass (its field docstrings are the ``--help``), every error one line.

:func:`parse` is ``tyro.cli`` with two changes. A bad option or value prints one line on
stderr, ``<prog>: <the option and value>: <the problem> (see <prog> --help)``, and exits with
status 2 (tyro draws a box of several lines); ``--help`` is tyro's. And it reads the value
types of :class:`TextValue`: a class built from one string by its constructor, which raises
``ValueError`` naming the value and what is expected (:class:`PositiveInt`,
:class:`NonNegativeInt`, :class:`PositiveFloat`; ``models.experiments.cli.Seeds``), so a
config that uses them needs neither tyro nor a parser to be defined. A parsed value is of the
base type (``int``, ``float``, ``tuple``), so configs stay plain data (they pickle into
checkpoints); a default may be one too (``seed: NonNegativeInt = 0``).

:func:`fail` prints the same one line for a check made after parsing (a file that does not
load, an output that cannot be written).

This module imports only the standard library at import time (tyro when :func:`parse` runs),
so that ``cbfqp --help`` stays fast and a missing tyro is one line too
(``models.experiments.cli.main``).
"""

from __future__ import annotations

import contextlib
import io
import math
import re
import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn, TypeVar

__all__ = [
    "NonNegativeInt",
    "PositiveFloat",
    "PositiveInt",
    "TextValue",
    "fail",
    "one_line",
    "parse",
]

T = TypeVar("T")


def one_line(message: object) -> str:
    """``message`` as one line: its line breaks and runs of spaces become one space."""
    return " ".join(str(message).split())


def fail(prog: str, message: object) -> NoReturn:
    """Print ``<prog>: <message>`` on stderr as one line and exit with status 2."""
    print(f"{prog}: {one_line(message)}", file=sys.stderr)
    raise SystemExit(2)


class TextValue:
    """Mixin of a value type read from one command-line word: ``cls(text)`` builds it and
    raises ``ValueError`` (``'<text>': <what is expected>``) for anything else; ``metavar``
    names it in ``--help``. :func:`parse` teaches tyro to read such fields."""

    metavar = "VALUE"


class PositiveInt(int, TextValue):
    """An integer >= 1 (a count, a batch size, a number of threads)."""

    metavar = "INT>=1"

    def __new__(cls, text: object) -> PositiveInt:
        value = _integer(text)
        if value is None or value < 1:
            raise ValueError(f"{str(text)!r}: expected an integer >= 1")
        return super().__new__(cls, value)


class NonNegativeInt(int, TextValue):
    """An integer >= 0 (a seed)."""

    metavar = "INT>=0"

    def __new__(cls, text: object) -> NonNegativeInt:
        value = _integer(text)
        if value is None or value < 0:
            raise ValueError(f"{str(text)!r}: expected an integer >= 0")
        return super().__new__(cls, value)


class PositiveFloat(float, TextValue):
    """A finite number > 0 (a rate, a duration)."""

    metavar = "FLOAT>0"

    def __new__(cls, text: object) -> PositiveFloat:
        try:
            value = float(text)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            value = math.nan
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"{str(text)!r}: expected a finite number > 0")
        return super().__new__(cls, value)


def _integer(text: object) -> int | None:
    if isinstance(text, int):
        return int(text)
    try:
        return int(str(text).strip())
    except ValueError:
        return None


class _Refused(Exception):
    """Raised by the parse-error hook: the (sub)command refused and the one line to print."""

    def __init__(self, prog: str, line: str) -> None:
        super().__init__(line)
        self.prog, self.line = prog, line


def _registry() -> Any:
    """A tyro constructor registry that reads :class:`TextValue` fields from one word."""
    import tyro

    registry = tyro.constructors.ConstructorRegistry()

    @registry.primitive_rule
    def _text_value(type_info: Any) -> Any:
        cls = type_info.type
        if not (isinstance(cls, type) and issubclass(cls, TextValue)):
            return None
        base = next(b for b in cls.__mro__[1:] if b not in (TextValue, object))
        return tyro.constructors.PrimitiveConstructorSpec(
            nargs=1,
            metavar=cls.metavar,
            instance_from_str=lambda args: base(cls(args[0])),  # checked, then plain data
            is_instance=lambda value: isinstance(value, (cls, base)),
            str_from_instance=lambda value: [str(value)],
        )

    return registry


def _flag(argument: Any) -> str:
    """The option of a tyro argument definition, as typed (``--seeds``) or its metavar."""
    try:
        names = argument.lowered.name_or_flags
        return "/".join(names) if names else str(argument.lowered.metavar)
    except AttributeError:
        return str(argument)


def _event_line(event: Any) -> str | None:
    """One line for a tyro parse-error event, or None (then tyro's text is flattened)."""
    from tyro import _errors as errors

    if isinstance(event, errors.InvalidChoice):
        choices = ", ".join(repr(c) for c in event.choices)
        flag = _flag(event.argument)
        return f"argument {flag}: invalid choice: {event.value!r} (choose from {choices})"
    if isinstance(event, errors.InstantiationFailure):
        where = f"argument {_flag(event.argument)}: " if event.argument is not None else ""
        return where + one_line(event.message)
    if isinstance(event, errors.UnrecognizedArgs):
        return "unrecognized arguments: " + " ".join(event.tokens)
    if isinstance(event, errors.MissingSubcommand):
        names = ", ".join(event.subcommand_spec.parser_from_name)
        return f"a command is required: one of {names}"
    if isinstance(event, errors.MissingArgs):
        names = ", ".join(_flag(a.arg) for a in event.missing_arguments)
        return f"the following arguments are required: {names}"
    if isinstance(event, errors.BadValue):
        if event.offending_value is None:
            return f"argument {_flag(event.argument)}: expected a value"
        return f"argument {_flag(event.argument)}: takes no value, got {event.offending_value!r}"
    return None


_BOX = re.compile(r"[\u2500-\u257f]+")  # box drawing: tyro's frames and rules


def _flatten(text: str) -> str:
    """tyro's error box as one line: its title and the message above the first rule."""
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        return "invalid command line"
    title = one_line(_BOX.sub(" ", lines[0]))
    body: list[str] = []
    for line in lines[1:]:
        stripped = line.strip().strip("\u2502").strip()
        if not stripped or _BOX.fullmatch(stripped):
            break
        body.append(stripped)
    return one_line(" ".join(body)) or title


def parse(
    config: Callable[..., T] | type[T],
    argv: Sequence[str] | None,
    prog: str,
    description: str | None = None,
    **kwargs: Any,
) -> T:
    """``tyro.cli(config, args=argv, prog=prog)`` with one-line errors (module docstring):
    ``--help`` prints the help and exits with status 0, a bad option or value prints
    ``<prog>: <problem> (see <prog> --help)`` on stderr and exits with status 2."""
    import tyro

    line: str | None = None

    def hook(event: Any) -> None:
        try:
            text = _event_line(event)
        except Exception:  # an event of another tyro release: tyro's text, flattened
            text = None
        if text is not None:
            raise _Refused(getattr(event, "prog", None) or prog, text)

    errors = getattr(tyro, "_errors", None)
    hooked = getattr(errors, "on_parse_error", None)
    captured = io.StringIO()
    try:
        with contextlib.ExitStack() as stack:
            stack.enter_context(contextlib.redirect_stderr(captured))
            if hooked is not None:
                stack.enter_context(hooked(hook))
            result = tyro.cli(
                config,
                args=None if argv is None else list(argv),
                prog=prog,
                description=description,
                registry=_registry(),
                **kwargs,
            )
    except _Refused as exc:
        prog, line = exc.prog, exc.line
    except SystemExit as exc:
        if exc.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        line = _flatten(captured.getvalue())
    else:
        sys.stderr.write(captured.getvalue())  # warnings, if any
        return result
    fail(prog, f"{line} (see {prog} --help)")
