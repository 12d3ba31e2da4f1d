"""Integrity of the files the project writes and reads back: one error, one checksum, one reader.

Every binary file the project loads (TD3 policies, training checkpoints, replay memory, world
models) follows the same rules:

- it is read without unpickling code: :func:`read_torch` calls ``torch.load(weights_only=True)``
  (tensors, dicts, lists, tuples, strings and numbers only), ``.npz`` files are read with
  ``allow_pickle=False``. A file holding a pickled object is refused before the object exists;
- it names its format and version, and a file of another one is refused (:func:`check_header`);
- it carries the SHA-256 of its content (:func:`tree_checksum`, checked by
  :func:`check_checksum`): a flipped byte anywhere in the weights or the metadata is reported as
  corruption. The checksum detects accidental damage (a bad disk, a truncated copy, a byte
  flipped in transit), not tampering: whoever can write the file can recompute it;
- every field is validated by its loader, and any problem raises :class:`CheckpointError`, one
  line naming the file and the problem.

Scenario files (:mod:`envs.scenario`) are TOML written by people: they are validated field by
field, but carry no checksum.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pickle
import re
import types
import typing
from collections.abc import Iterator, Mapping
from pathlib import Path, PurePath
from typing import Any, Literal, Union

import numpy as np
import torch

__all__ = [
    "CheckpointError",
    "check_checksum",
    "check_dataclass_fields",
    "check_finite",
    "check_header",
    "read_torch",
    "tree_checksum",
]


class CheckpointError(ValueError):
    """A file is missing, unreadable, of another format or version, corrupted (checksum
    mismatch), holds a pickled object or a non-finite weight, or has a field that is missing,
    of the wrong type or out of range. The message is one line and names the file."""


def _leaves(tree: Any, path: str) -> Iterator[tuple[str, Any]]:
    """``(path, leaf)`` of a nested structure of dicts (str or int keys), lists and tuples; a
    leaf is a tensor, an array, a plain scalar or an empty container. Top-level string keys are
    paths as they are; nested keys are appended as ``/key`` (``/#k`` for an int key), list
    items as ``[i]``."""
    if isinstance(tree, Mapping) and tree:
        for key, value in tree.items():
            if isinstance(key, str):
                name = key if not path else f"{path}/{key}"
            elif isinstance(key, int) and not isinstance(key, bool):
                name = f"{path}/#{key}"
            else:
                raise TypeError(f"{path or 'the file'} has a key of type {type(key).__name__}")
            yield from _leaves(value, name)
    elif isinstance(tree, list | tuple) and tree:
        for index, value in enumerate(tree):
            yield from _leaves(value, f"{path}[{index}]")
    else:
        yield path, tree


def tree_checksum(tree: Mapping[str, Any]) -> str:
    """SHA-256 hex digest of a nested structure of tensors, numpy arrays and plain data.

    The leaves (see :func:`_leaves`) are taken in the order of their paths. A tensor adds
    ``path, dtype, shape, byte count`` and its raw bytes, a numpy array the same (dtype as
    ``numpy.<dtype>``), any other leaf (``None``, bool, int, float, str, an empty dict or list)
    ``path`` and its JSON (floats exactly, by their shortest round-trip repr; NaN as ``NaN``).
    For a flat dict of tensors this is the world model's version-3 checksum. Lists and tuples
    hash alike.

    Raises:
        TypeError: a leaf of another type (e.g. a numpy object array), or a key that is neither
            a str nor an int.
    """
    digest = hashlib.sha256()
    for path, leaf in sorted(_leaves(tree, ""), key=lambda item: item[0]):
        if isinstance(leaf, torch.Tensor):
            tensor = leaf.detach().cpu().contiguous()
            raw = tensor.reshape(-1).view(torch.uint8).numpy().tobytes()
            header = f"{path}\0{tensor.dtype}\0{tuple(tensor.shape)}\0{len(raw)}\0"
        elif isinstance(leaf, np.ndarray):
            if leaf.dtype.hasobject:
                raise TypeError(f"{path}: an object array has no checksum")
            raw = np.ascontiguousarray(leaf).tobytes()
            header = f"{path}\0numpy.{leaf.dtype.str}\0{leaf.shape}\0{len(raw)}\0"
        elif leaf is None or isinstance(leaf, bool | int | float | str | dict | list | tuple):
            raw = b""
            header = f"{path}\0json\0{json.dumps(leaf)}\0"
        else:
            raise TypeError(f"{path}: a {type(leaf).__name__} has no checksum")
        digest.update(header.encode())
        digest.update(raw)
    return digest.hexdigest()


def _first_line(exc: BaseException) -> str:
    """The first non-empty line of an exception's message (at most 200 characters)."""
    text = next((line.strip() for line in str(exc).splitlines() if line.strip()), "")
    text = text or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def read_torch(path: str | Path, what: str) -> dict[str, Any]:
    """The dict a ``torch.save`` file holds, read with ``weights_only=True`` (no code runs).

    Args:
        path: the file.
        what: what the file should be, for the messages (``"TD3 policy"``).

    Raises:
        CheckpointError: no file at ``path``; the file holds a pickled object (the message names
            its global); it is not a readable torch file (truncated, garbage); or it holds
            something other than a dict.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{what} not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(exc))
        if found:
            raise CheckpointError(
                f"{path}: holds a pickled Python object ({found.group(1)}), refused unread: a "
                f"{what} holds only tensors and plain data"
            ) from None
        raise CheckpointError(
            f"{path} is not a readable torch checkpoint: {_first_line(exc)}"
        ) from None
    except Exception as exc:  # torch raises zip, EOF, runtime errors alike for garbage
        raise CheckpointError(
            f"{path} is not a readable torch checkpoint: {_first_line(exc)}"
        ) from None
    if not isinstance(blob, dict):
        raise CheckpointError(f"{path} is not a {what}: it holds a {type(blob).__name__}")
    return blob


def _is(value: object, kind: type, expected: object) -> bool:
    """``value == expected`` for a ``value`` of exactly type ``kind`` (a tensor never compares,
    ``True`` is not the int 1)."""
    return type(value) is kind and value == expected


def check_header(
    path: Path, blob: Mapping[str, Any], fmt: str, version: int, kind: str, advice: str
) -> None:
    """Raise :class:`CheckpointError` unless ``blob["format"] == fmt`` and ``blob["version"]
    == version``.

    Args:
        kind: what a file of ``fmt`` is, for the message (``"'cbfqp-world-model' checkpoint"``).
        advice: what to do with another version (``"retrain with ..."``).
    """
    if not _is(blob.get("format"), str, fmt):
        raise CheckpointError(f"{path} is not a {kind}")
    if not _is(blob.get("version"), int, version):
        raise CheckpointError(
            f"{path} has checkpoint version {blob.get('version')!r}, this code reads "
            f"{version}; {advice}"
        )


def check_checksum(path: Path, stored: object, tree: Mapping[str, Any], what: str) -> None:
    """Raise :class:`CheckpointError` unless ``stored`` is :func:`tree_checksum` of ``tree``.

    Args:
        what: what the checksum covers, for the message (``"the weights"``).
    """
    try:
        actual = tree_checksum(tree)
    except TypeError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    if not _is(stored, str, actual):
        shown = stored if isinstance(stored, str | None) else type(stored).__name__
        raise CheckpointError(
            f"{path}: checksum mismatch: {what} are corrupted (stored SHA-256 {shown!r}); "
            "restore the file or retrain"
        )


def check_finite(path: Path, tree: Mapping[str, Any]) -> None:
    """Raise :class:`CheckpointError` naming the first floating tensor or array of ``tree``
    (nested, see :func:`tree_checksum`) that holds a NaN or an infinity, or the first float
    leaf that is one."""
    for name, leaf in _leaves(tree, ""):
        if isinstance(leaf, torch.Tensor) and leaf.is_floating_point():
            bad, kind = not bool(torch.isfinite(leaf).all()), "tensor"
        elif isinstance(leaf, np.ndarray) and leaf.dtype.kind == "f":
            bad, kind = not bool(np.isfinite(leaf).all()), "array"
        else:
            bad, kind = isinstance(leaf, float) and not math.isfinite(leaf), "value"
        if bad:
            raise CheckpointError(f"{path}: {kind} {name!r} has non-finite values (NaN or inf)")


def _describe(hint: Any) -> str:
    """A type hint as a reader would write it (``int``, ``'a' or 'b'``, ``tuple[float, ...]``)."""
    if typing.get_origin(hint) is Literal:
        return " or ".join(repr(a) for a in typing.get_args(hint))
    if typing.get_origin(hint) in (Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(hint))
    if hint is type(None):
        return "None"
    if isinstance(hint, type) and typing.get_origin(hint) is None:
        return "a path (str)" if issubclass(hint, PurePath) else hint.__name__
    return str(hint).replace("typing.", "")


def _matches(value: Any, hint: Any) -> bool:
    """Whether plain data (what JSON or ``weights_only`` gives) fits ``hint``: a number for
    ``float``, an int (not a bool) for ``int``, a str for a ``Path``, a list or tuple for a
    ``tuple``, a mapping for a dataclass (see :func:`check_dataclass_fields`); other hints
    (``Any``, ``dict``) take any value."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Literal:
        return any(type(value) is type(a) and value == a for a in args)
    if origin in (Union, types.UnionType):
        return any(_matches(value, a) for a in args)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_matches(v, args[0]) for v in value)
        return len(value) == len(args) and all(map(_matches, value, args))
    if dataclasses.is_dataclass(hint):
        return isinstance(value, Mapping)
    simple: dict[Any, tuple[type, ...]] = {
        type(None): (type(None),),
        bool: (bool,),
        int: (int,),
        float: (int, float),
        str: (str,),
    }
    if hint in simple:
        return isinstance(value, simple[hint]) and (hint is bool or not isinstance(value, bool))
    if isinstance(hint, type) and issubclass(hint, PurePath):
        return isinstance(value, str)
    return True


def check_dataclass_fields(value: Any, cls: type, where: str) -> None:
    """Check plain data that ``dataclasses.asdict`` of a ``cls`` gave (a run's config as JSON):
    a mapping whose keys are fields of ``cls`` (a file of an older ``cls`` may lack the newer
    ones) and whose values fit the fields' type hints (:func:`_matches`), nested dataclasses
    checked the same way; a nested dataclass stored in a flat form of its own (one with a
    ``from_flat`` class method, :meth:`cbfqp.FilterConfig.from_flat`) is checked by reading it.

    Raises:
        ValueError: ``where`` and the first field that is unknown or of the wrong type.
    """
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise ValueError(f"{where} must be a mapping of {cls.__name__} fields, got {value!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    unknown = sorted(set(value) - set(names))
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {unknown}; {cls.__name__} has {names}")
    for name, item in value.items():
        hint = hints[name]
        if not _matches(item, hint):
            raise ValueError(f"{where}.{name}: expected {_describe(hint)}, got {item!r}")
        if dataclasses.is_dataclass(hint) and hasattr(hint, "from_flat"):
            try:
                hint.from_flat(item)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{where}.{name}: {exc}") from None
        elif dataclasses.is_dataclass(hint):
            check_dataclass_fields(item, hint, f"{where}.{name}")  # type: ignore[arg-type]
