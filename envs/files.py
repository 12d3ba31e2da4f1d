"""Atomic file writes: a file appears complete under its name, or not at all.

Every result, video, data shard and checkpoint of the project is written through
:func:`atomic_path`: the writer fills a temporary file in the target directory, which is moved
into place with ``os.replace`` only when the writer returns. A run killed mid-write leaves the
previous file (or none) behind, never a truncated one.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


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
