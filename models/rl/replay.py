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
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from envs.files import atomic_path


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
        if not np.isin(values, (0, 1)).all():
            raise ValueError(f"replay field {name!r} is binary: values must be 0 or 1")
        return np.packbits(values.astype(bool), axis=-1)

    def unpack(self, stored: np.ndarray) -> np.ndarray:
        """Storage form back to ``[B, *shape]`` of ``dtype``."""
        if not self.binary:
            return stored
        bits = np.unpackbits(stored, axis=-1, count=self.shape[-1])
        return bits.astype(self.dtype, copy=False)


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
        atomically (``.npz``, uncompressed: the maps are bit-packed already)."""

        def spec(fields: dict[str, Field]) -> dict[str, list[Any]]:
            return {k: [list(f.shape), f.dtype, f.binary] for k, f in fields.items()}

        slots, rows = min(self.obs_written, self.slots), len(self)
        arrays = {f"obs/{k}": v[:slots] for k, v in self._obs.items()}
        arrays |= {f"data/{k}": v[:rows] for k, v in self._data.items()}
        meta = {
            "capacity": self.capacity,
            "slots": self.slots,
            "obs_written": self.obs_written,
            "added": self.added,
            "rng": self.rng.bit_generator.state,
            "obs_fields": spec(self.obs_fields),
            "fields": spec(self.fields),
        }
        with atomic_path(Path(path)) as tmp, open(tmp, "wb") as handle:
            np.savez(
                handle, meta=np.array(json.dumps(meta)), slot_stamp=self._slot_stamp[:slots],
                ends=self._ends[:rows], stamps=self._stamps[:rows], **arrays,
            )  # fmt: skip
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ReplayBuffer:
        """Read a buffer written by :meth:`save` (same fields, counters and RNG state)."""
        with np.load(path, allow_pickle=False) as blob:
            meta: dict[str, Any] = json.loads(str(blob["meta"]))

            def fields(spec: dict[str, Any]) -> dict[str, Field]:
                return {k: Field(tuple(s), d, b) for k, (s, d, b) in spec.items()}

            buffer = cls(
                meta["capacity"], fields(meta["obs_fields"]), fields(meta["fields"]),
                slack_slots=meta["slots"] - meta["capacity"],
            )  # fmt: skip
            slots = min(int(meta["obs_written"]), buffer.slots)
            rows = min(int(meta["added"]), buffer.capacity)
            for k in buffer._obs:
                buffer._obs[k][:slots] = blob[f"obs/{k}"]
            for k in buffer._data:
                buffer._data[k][:rows] = blob[f"data/{k}"]
            buffer._slot_stamp[:slots] = blob["slot_stamp"]
            buffer._ends[:rows] = blob["ends"]
            buffer._stamps[:rows] = blob["stamps"]
        buffer.obs_written, buffer.added = int(meta["obs_written"]), int(meta["added"])
        buffer.rng.bit_generator.state = meta["rng"]
        return buffer
