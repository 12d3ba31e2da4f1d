"""Atomic file writes, and the one CSV and JSON form of the project's result files.

Every result, video, data shard and checkpoint of the project is written through
:func:`atomic_path`: the writer fills a temporary file in the target directory, which is moved
into place with ``os.replace`` only when the writer returns. A run killed mid-write leaves the
previous file (or none) behind, never a truncated one. Tables go to CSV through
:func:`csv_text` and records to JSON through :func:`json_ready` (non-finite floats as null).
"""

from __future__ import annotations

import csv
import io
import math
import os
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path next to ``path``, with the same suffix (writers that pick their
    format from the suffix still work); on a normal exit it replaces ``path``, on an exception
    it is removed. Parent directories are created. The file gets the permissions a plain
    ``open`` would give (``0o666`` minus the umask; ``mkstemp`` alone makes ``0o600``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as handle:
        handle.write(text)
    return Path(path)


def check_output_dir(path: str | os.PathLike) -> None:
    """Check that ``path`` can be an output directory, creating nothing: it is a directory, or
    it does not exist and its nearest existing ancestor is one; either way that directory must
    take a new file, which is probed by creating and removing a temporary file in it
    (permission bits do not tell: root writes to a read-only folder, ACLs and read-only mounts
    are not in them).

    Raises:
        ValueError: ``path`` or an ancestor is not a directory, or the directory cannot be
            written to (the message names the path and the problem).
    """
    path = Path(path)
    existing = path
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    if not existing.is_dir():
        where = "" if existing == path else f" (in {path})"
        raise ValueError(f"{existing}{where} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise ValueError(f"{existing} cannot be written to: {exc.strerror or exc}") from None


def csv_text(rows: Iterable[Mapping[str, Any] | Sequence[Any]], columns: Sequence[str]) -> str:
    """CSV text: a header of ``columns``, then one line per row. A row is a mapping (its keys
    outside ``columns`` are left out, missing ones are empty) or a sequence in column order."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(columns)
    for row in rows:
        if isinstance(row, Mapping):
            row = [row.get(name, "") for name in columns]
        writer.writerow(row)
    return buffer.getvalue()


def json_ready(value: Any) -> Any:
    """``value`` with every non-finite float, at any depth of its dicts, lists and tuples, as
    None (JSON null: ``json.dumps`` would write NaN, which is not JSON); tuples become lists."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    return value
