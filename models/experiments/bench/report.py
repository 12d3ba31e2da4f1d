"""Output shared by every benchmark: markdown tables, the JSON file and the docs section.

A benchmark's ``run(args)`` returns its results (a JSON-serialisable dict) and its markdown
tables; :mod:`models.experiments.bench.__main__` prints both, writes the JSON object to
``--json PATH`` and replaces the benchmark's section of ``docs/benchmarks.md`` on ``--write-docs``
(:func:`write_section`).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

__all__ = [
    "begin_marker",
    "end_marker",
    "markdown_table",
    "replace_section",
    "write_json",
    "write_section",
]


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A GitHub markdown table of string cells."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def begin_marker(name: str) -> str:
    """The HTML comment that opens benchmark ``name``'s section of the docs page."""
    return f"<!-- bench:{name}:begin -->"


def end_marker(name: str) -> str:
    """The HTML comment that closes benchmark ``name``'s section of the docs page."""
    return f"<!-- bench:{name}:end -->"


def replace_section(text: str, name: str, body: str) -> str:
    """``text`` with the lines between the markers of ``name`` replaced by ``body``.

    The markers stay; text outside them is kept byte for byte. Without the markers the section
    (markers and body) is appended. A marker that appears without its partner, or twice, raises
    ``ValueError`` naming it.
    """
    begin, end = begin_marker(name), end_marker(name)
    counts = (text.count(begin), text.count(end))
    if counts == (0, 0):
        return f"{text.rstrip()}\n\n{begin}\n{body.strip()}\n{end}\n".lstrip()
    if counts != (1, 1) or text.index(begin) > text.index(end):
        raise ValueError(f"docs section {name!r}: expected one {begin} before one {end}")
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), flags=re.DOTALL)
    return pattern.sub(lambda _: f"{begin}\n{body.strip()}\n{end}", text)


def write_section(path: str | os.PathLike, name: str, body: str) -> Path:
    """Replace (or append) benchmark ``name``'s section of the markdown file ``path``,
    atomically; a missing file is created."""
    from envs.files import write_text_atomic

    path = Path(path)
    text = path.read_text(encoding="utf-8") if path.exists() else ""
    return write_text_atomic(path, replace_section(text, name, body))


def write_json(path: str | os.PathLike, results: dict[str, Any]) -> Path:
    """Write ``results`` as the same one-line JSON object the benchmark prints, atomically."""
    from envs.files import write_text_atomic

    return write_text_atomic(path, json.dumps(results) + "\n")
