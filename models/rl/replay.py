"""Replay memory for many robots sharing one policy, with every observation stored once.

A transition ``(s, a, r, s', done, ...)`` of a robot refers to two observation *slots*: ``s'`` of
one step is ``s`` of the next, so each step writes one observation, not two. Binary fields (the
occupancy costmaps, 0/1) are bit-packed along their last axis: a ``[4, 64, 64]`` stack takes
2,048 bytes instead of 65,536 as float32.

Both the observation slots and the transitions are rings: when full, the oldest entries are
overwritten. A transition whose slot was overwritten is never sampled (each slot remembers
when it was written, each transition what it expects there).

Use, per episode of ``N`` robots: ``slots = buffer.start(obs)`` with the first observations,
then each step ``slots[active] = buffer.add(slots[active], next_obs, action=..., reward=...,
done=...)`` with the robots that acted. :meth:`sample` returns numpy arrays, unpacked, with
``obs/<name>`` and ``next_obs/<name>`` keys next to the transition fields.

:meth:`ReplayBuffer.save` writes an ``.npz`` with a format, a version and a SHA-256 of every
array; :meth:`ReplayBuffer.load` reads it without pickle and refuses (one-line
:class:`models.checkpoint.CheckpointError`) a corrupted, truncated or malformed file.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs.files import atomic_path
from models.checkpoint import CheckpointError, check_checksum, check_header, tree_checksum

REPLAY_FORMAT = "cbfqp-replay"
#: 1: the first version with a format, a version and a checksum (older files are refused).
REPLAY_VERSION = 1
_DTYPES = ("bool", "uint8", "int8", "int16", "int32", "int64", "float16", "float32", "float64")
"""The dtypes a replay field may have."""


@dataclass(frozen=True)
class Field:
    """One stored array per entry: its shape, dtype and whether it is binary (bit-packed)."""

    shape: tuple[int, ...]
    dtype: str = "float32"
    binary: bool = False

    def storage(self, count: int) -> np.ndarray:
        """Zeroed storage for ``count`` entries (bit-packed along the last axis if binary)."""
        if self.binary:
            *lead, last = self.shape
            return np.zeros((count, *lead, (last + 7) // 8), dtype=np.uint8)
        return np.zeros((count, *self.shape), dtype=self.dtype)

    def pack(self, values: np.ndarray, name: str) -> np.ndarray:
        """Values ``[B, *shape]`` in storage form; a binary field accepts only 0 and 1."""
        values = np.asarray(values)
        if values.shape[1:] != self.shape:
            raise ValueError(
                f"replay field {name!r}: expected [B, *{self.shape}], got {values.shape}"
            )
        if not self.binary:
            return values.astype(self.dtype, copy=False)
        if values.dtype != np.bool_ and not ((values == 0) | (values == 1)).all():
            raise ValueError(f"replay field {name!r} is binary: values must be 0 or 1")
        return np.packbits(values.astype(bool), axis=-1)

    def unpack(self, stored: np.ndarray) -> np.ndarray:
        """Storage form back to ``[B, *shape]`` of ``dtype``: each byte looks up its 8 values in
        :func:`_bit_table` (one gather straight into ``dtype``, about half the time of
        ``np.unpackbits`` followed by a cast; the same values)."""
        if not self.binary:
            return stored
        bits = np.take(_bit_table(self.dtype), stored, axis=0)  # [B, *lead, bytes, 8]
        bits = bits.reshape(*stored.shape[:-1], stored.shape[-1] * 8)
        return bits if bits.shape[-1] == self.shape[-1] else bits[..., : self.shape[-1]]


@functools.cache
def _bit_table(dtype: str) -> np.ndarray:
    """``[256, 8]`` of ``dtype``: row ``k`` holds the bits of byte ``k``, most significant first
    (the order of ``np.packbits``)."""
    table = np.unpackbits(np.arange(256, dtype=np.uint8)[:, None], axis=1).astype(dtype)
    table.flags.writeable = False
    return table


class ReplayBuffer:
    """Ring replay memory of ``capacity`` transitions (see the module docstring).

    Args:
        capacity: transitions kept; the observation ring holds ``capacity + slack_slots``
            observations (episode starts take a slot without a transition).
        obs_fields: the observation's arrays, e.g. ``{"costmap": Field((4, 64, 64),
            binary=True), "goal": Field((2,))}``.
        fields: the per-transition arrays, e.g. ``{"action": Field((2,)), "reward":
            Field(()), "done": Field(())}``.
        seed: seeds the sampling generator (saved with the buffer).
    """

    def __init__(
        self,
        capacity: int,
        obs_fields: Mapping[str, Field],
        fields: Mapping[str, Field],
        seed: int = 0,
        slack_slots: int | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.slots = self.capacity + (
            max(64, capacity // 8) if slack_slots is None else slack_slots
        )
        self.obs_fields, self.fields = dict(obs_fields), dict(fields)
        self._obs = {k: f.storage(self.slots) for k, f in self.obs_fields.items()}
        self._data = {k: f.storage(self.capacity) for k, f in self.fields.items()}
        self._slot_stamp = np.full(self.slots, -1, dtype=np.int64)  # write counter of each slot
        self._ends = np.zeros((self.capacity, 2), dtype=np.int64)  # (slot of s, slot of s')
        self._stamps = np.zeros((self.capacity, 2), dtype=np.int64)  # their expected stamps
        self.obs_written = 0  # observations ever written (the next slot is this % slots)
        self.added = 0  # transitions ever added
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return min(self.added, self.capacity)

    def nbytes(self) -> int:
        """Bytes held by the storage arrays."""
        arrays = [*self._obs.values(), *self._data.values(), self._slot_stamp, self._ends]
        return sum(a.nbytes for a in arrays) + self._stamps.nbytes

    def _write_obs(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        count = {np.asarray(obs[k]).shape[0] for k in self.obs_fields}
        if len(count) != 1:
            raise ValueError(f"replay observation fields disagree on the batch size: {count}")
        b = count.pop()
        stamps = self.obs_written + np.arange(b)
        slots = stamps % self.slots
        for name, f in self.obs_fields.items():
            self._obs[name][slots] = f.pack(obs[name], name)
        self._slot_stamp[slots] = stamps
        self.obs_written += b
        return slots

    def start(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        """Store the first observations ``[B, ...]`` of an episode; returns their slots ``[B]``."""
        return self._write_obs(obs)

    def add(
        self, slots: np.ndarray, next_obs: Mapping[str, np.ndarray], **values: np.ndarray
    ) -> np.ndarray:
        """Add ``B`` transitions from the observations in ``slots [B]`` to ``next_obs``, with the
        per-transition ``values`` (every field of ``fields``); returns the slots of
        ``next_obs`` (the ``s`` of the next step)."""
        slots = np.asarray(slots, dtype=np.int64)
        missing = set(self.fields) - set(values)
        if missing or set(values) - set(self.fields):
            raise ValueError(
                f"replay add: expected fields {sorted(self.fields)}, got {sorted(values)}"
            )
        from_stamps = self._slot_stamp[slots]
        new_slots = self._write_obs(next_obs)
        if new_slots.size != slots.size:
            raise ValueError(f"replay add: {slots.size} slots but {new_slots.size} next_obs")
        rows = (self.added + np.arange(slots.size)) % self.capacity
        for name, f in self.fields.items():
            self._data[name][rows] = f.pack(values[name], name)
        self._ends[rows, 0], self._ends[rows, 1] = slots, new_slots
        self._stamps[rows, 0], self._stamps[rows, 1] = from_stamps, self._slot_stamp[new_slots]
        self.added += slots.size
        return new_slots

    def _valid(self, rows: np.ndarray) -> np.ndarray:
        ends, stamps = self._ends[rows], self._stamps[rows]
        return (self._slot_stamp[ends] == stamps).all(axis=1)

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        """``batch_size`` transitions drawn uniformly (with replacement) from the valid ones."""
        size = len(self)
        if size == 0:
            raise ValueError("replay buffer is empty")
        rows = self.rng.integers(0, size, batch_size)
        bad = ~self._valid(rows)
        if bad.any():  # rare: a slot overwritten by the observation ring
            valid = np.flatnonzero(self._valid(np.arange(size)))
            if valid.size == 0:
                raise ValueError("replay buffer holds no valid transition")
            rows[bad] = valid[self.rng.integers(0, valid.size, int(bad.sum()))]
        out = {name: f.unpack(self._data[name][rows]) for name, f in self.fields.items()}
        for key, column in (("obs", 0), ("next_obs", 1)):
            slots = self._ends[rows, column]
            for name, f in self.obs_fields.items():
                out[f"{key}/{name}"] = f.unpack(self._obs[name][slots])
        return out

    def save(self, path: str | os.PathLike) -> Path:
        """Write the filled part of the buffer, its counters and the sampling RNG state
        atomically (``.npz``, uncompressed: the maps are bit-packed already).

        The archive holds ``meta`` (JSON: :data:`REPLAY_FORMAT`, :data:`REPLAY_VERSION`, the
        capacity, counters, RNG state and field specs), the arrays, and ``checksum``, the
        SHA-256 of every other array (:func:`models.checkpoint.tree_checksum`)."""

        def spec(fields: dict[str, Field]) -> dict[str, list[Any]]:
            return {k: [list(f.shape), f.dtype, f.binary] for k, f in fields.items()}

        slots, rows = min(self.obs_written, self.slots), len(self)
        meta = {
            "format": REPLAY_FORMAT,
            "version": REPLAY_VERSION,
            "capacity": self.capacity,
            "slots": self.slots,
            "obs_written": self.obs_written,
            "added": self.added,
            "rng": self.rng.bit_generator.state,
            "obs_fields": spec(self.obs_fields),
            "fields": spec(self.fields),
        }
        arrays = {
            "meta": np.array(json.dumps(meta)), "slot_stamp": self._slot_stamp[:slots],
            "ends": self._ends[:rows], "stamps": self._stamps[:rows],
        }  # fmt: skip
        arrays |= {f"obs/{k}": v[:slots] for k, v in self._obs.items()}
        arrays |= {f"data/{k}": v[:rows] for k, v in self._data.items()}
        arrays["checksum"] = np.array(tree_checksum(arrays))
        with atomic_path(Path(path)) as tmp, open(tmp, "wb") as handle:
            np.savez(handle, **arrays)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ReplayBuffer:
        """Read a buffer written by :meth:`save` (same fields, counters and RNG state), with
        ``allow_pickle=False``.

        Raises:
            CheckpointError: (one line naming the file) no file; not a readable ``.npz``
                (truncated, garbage); another format or version (files of the code before
                version 1 had no checksum and are refused); a checksum mismatch (a corrupted
                byte anywhere); a counter, field spec or RNG state of the wrong type or out of
                range; an array missing, extra, of the wrong shape or dtype, a non-finite
                float, or a slot index out of range.
        """
        path = Path(path)
        if not path.is_file():
            raise CheckpointError(f"replay memory not found: {path}")
        try:
            with np.load(path, allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
        except Exception as exc:  # zipfile, numpy and OS errors alike for a damaged file
            raise CheckpointError(f"{path} is not a readable replay memory (.npz): {exc}") from None
        try:
            meta = json.loads(str(arrays["meta"][()]))
        except (KeyError, IndexError, ValueError) as exc:
            raise CheckpointError(f"{path}: no readable 'meta' record: {exc}") from None
        if not isinstance(meta, dict):
            raise CheckpointError(f"{path}: 'meta' is not a JSON object")
        check_header(
            path, meta, REPLAY_FORMAT, REPLAY_VERSION, f"{REPLAY_FORMAT!r} file",
            "it was written by older code: start the run again",
        )  # fmt: skip
        stored = arrays.pop("checksum", None)
        stored = str(stored[()]) if stored is not None and stored.shape == () else stored
        check_checksum(path, stored, arrays, "the arrays")
        try:
            return cls._from_arrays(meta, arrays)
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{path}: {exc}") from None

    @classmethod
    def _from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> ReplayBuffer:
        """The buffer of a checked ``meta`` record and its arrays (:meth:`load`); raises
        ``ValueError`` (or ``KeyError``, ``TypeError``) naming the first wrong entry."""
        counts = {k: meta.get(k) for k in ("capacity", "slots", "obs_written", "added")}
        for name, value in counts.items():
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"meta.{name} must be an integer >= 0, got {value!r}")
        if counts["slots"] < counts["capacity"]:
            raise ValueError(f"meta.slots {counts['slots']} < capacity {counts['capacity']}")

        def fields(key: str) -> dict[str, Field]:
            spec = meta.get(key)
            if not isinstance(spec, dict):
                raise ValueError(f"meta.{key} must be a mapping of field specs, got {spec!r}")
            out = {}
            for name, entry in spec.items():
                ok = isinstance(entry, list) and len(entry) == 3
                shape, dtype, binary = entry if ok else ((), "", False)
                ok = ok and isinstance(shape, list) and isinstance(binary, bool)
                ok = ok and all(isinstance(n, int) and not isinstance(n, bool) for n in shape)
                ok = ok and dtype in _DTYPES and all(n >= 0 for n in shape)
                if not ok or (binary and not shape):
                    raise ValueError(f"meta.{key}.{name}: not [shape, numeric dtype, binary]")
                out[name] = Field(tuple(shape), dtype, binary)
            return out

        buffer = cls(
            counts["capacity"], fields("obs_fields"), fields("fields"),
            slack_slots=counts["slots"] - counts["capacity"],
        )  # fmt: skip
        slots = min(counts["obs_written"], buffer.slots)
        rows = min(counts["added"], buffer.capacity)
        targets = {"slot_stamp": buffer._slot_stamp[:slots], "ends": buffer._ends[:rows],
                   "stamps": buffer._stamps[:rows]}  # fmt: skip
        targets |= {f"obs/{k}": v[:slots] for k, v in buffer._obs.items()}
        targets |= {f"data/{k}": v[:rows] for k, v in buffer._data.items()}
        extra = sorted(set(arrays) - set(targets) - {"meta"})
        if extra:
            raise ValueError(f"unknown array(s) {extra}")
        for name, target in targets.items():
            array = arrays[name]
            if array.shape != target.shape or array.dtype != target.dtype:
                raise ValueError(
                    f"array {name!r} is {array.dtype} {list(array.shape)}, expected "
                    f"{target.dtype} {list(target.shape)}"
                )
            if array.dtype.kind == "f" and not np.isfinite(array).all():
                raise ValueError(f"array {name!r} has non-finite values (NaN or inf)")
            target[...] = array
        if ((buffer._ends < 0) | (buffer._ends >= buffer.slots)).any():
            raise ValueError(f"array 'ends' holds a slot outside [0, {buffer.slots})")
        buffer.obs_written, buffer.added = counts["obs_written"], counts["added"]
        buffer.rng.bit_generator.state = meta.get("rng")
        return buffer
