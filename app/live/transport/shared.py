"""The snapshots through shared memory: each session's numbers in one preallocated slot of its
loop process's segment (its layout: app.live.slot), read by the servers without pickling. The
loop process writes all of them at each publish in Python (`SnapshotWriter`), and, between
those, the compiled periods write the ones that move (app.live.periods's `write_numbers`,
PUBLISH_PERIOD apart). Its strings and parameters (`TEXT_FIELDS`) go over the published pipe,
and only when they change (app.live.transport.messages.Texts).

A segment holds `cap` slots, one per session place of the loop process.

Tears: a slot has one writer at a time (its session's lock is held at every publish and through
every batch of compiled periods) and a seqlock: the writer makes the counter odd, writes, and
makes it even again; a reader copies the slot and keeps the copy only if the counter was the
same even number before and after. Python's stores and loads are plain ones, in program order,
and the compiled writer's are held in that order by fences: on x86-64 (total store order) the
reader sees them in that order; another architecture would need the reader's fences too.

The servers create the segment (`SnapshotSlots.create`) before they start the loop process,
which attaches to it by name; they unlink it when the loop process has ended. Should they die
first, multiprocessing's resource tracker, which outlives them and both, unlinks it; should the
tracker be killed with them (the whole tree at once), the next `create` removes it (`sweep`).
"""

from __future__ import annotations

import itertools
import math
import operator
import os
import threading
import time
import typing
import zlib
from collections.abc import Callable
from multiprocessing import shared_memory
from pathlib import Path
from typing import Any

import numpy as np

from app.live.slot import AT, HEAD_WORDS, HEADER, NUMBER_FIELDS, SLOT_BYTES, SLOT_FLOATS
from app.live.snapshot import SNAPSHOT_FIELDS, Snapshot, jsonable
from app.loop.samples import FACTOR_COLUMNS
from app.recording.recorder import finite_or_none

TEXT_FIELDS = tuple(name for name in SNAPSHOT_FIELDS if name not in NUMBER_FIELDS)
"""The snapshot's other fields (ids, labels, messages, the parameters, the path, the metrics):
sent over the pipe when they change."""
READ_TRIES = 1000
"""Reads of a slot a reader tries before it gives up (a writer stuck mid-write)."""

_SCALAR_FIELDS = [name for name, size in NUMBER_FIELDS.items() if size == 1]
_ARRAY_FIELDS = [
    name for name, size in NUMBER_FIELDS.items() if size > 1 and name not in ("factors", "trail")
]
"""The vectors kept as arrays in a snapshot: in NUMBER_FIELDS after the scalars, then
`factors`, then `trail` (checked here: `_encode` and `_decode` take them in those four runs)."""
assert [*_SCALAR_FIELDS, *_ARRAY_FIELDS, "factors", "trail"] == list(NUMBER_FIELDS)
_scalars_of = operator.attrgetter(*_SCALAR_FIELDS)
_arrays_of = operator.attrgetter(*_ARRAY_FIELDS)
_HINTS = typing.get_type_hints(Snapshot)
_OPTIONAL = frozenset(n for n in _SCALAR_FIELDS if type(None) in typing.get_args(_HINTS[n]))
_INTS = frozenset(n for n in _SCALAR_FIELDS if int in (_HINTS[n], *typing.get_args(_HINTS[n])))
_BOOLS = frozenset(n for n in _SCALAR_FIELDS if _HINTS[n] is bool)
SEGMENT_PREFIX = "pbsc-"
"""The segments are named SEGMENT_PREFIX + the creator's PID + "-" + a count."""
SHM_FOLDER = Path("/dev/shm")
"""Where Linux keeps the POSIX shared-memory segments, by name."""
_names = itertools.count()


def sweep(folder: Path = SHM_FOLDER) -> list[str]:
    """Unlink the segments in `folder` whose creator (the PID in their name) has ended: those
    a tree killed all at once, its resource tracker included, leaves behind. The names
    removed."""
    removed = []
    for segment in folder.glob(f"{SEGMENT_PREFIX}*-*"):
        pid = segment.name[len(SEGMENT_PREFIX) :].split("-", 1)[0]
        if not pid.isdigit() or Path(f"/proc/{pid}").exists():
            continue
        segment.unlink(missing_ok=True)
        removed.append(segment.name)
    return removed


def session_tag(session_id: str) -> int:
    """The number a slot carries for `session_id` (a CRC-32 of it), so that a reader tells its
    session's slot from one a later session has taken over."""
    return zlib.crc32(session_id.encode())


class SnapshotSlots:
    """A loop process's snapshots in one shared-memory segment of `cap` slots."""

    def __init__(self, memory: shared_memory.SharedMemory, cap: int) -> None:
        self.memory = memory
        self.name = memory.name
        """The segment's name (/dev/shm/NAME on Linux)."""
        self.cap = cap
        words = np.ndarray((cap, HEADER + SLOT_FLOATS), dtype=np.int64, buffer=memory.buf)
        self.headers = words[:, :HEADER]
        """(cap, HEADER) int64: each slot's counter, texts' version and tag."""
        self.data = words.view(np.float64)[:, HEADER:]
        """(cap, SLOT_FLOATS) float64: each slot's numbers."""
        self.addresses = [words.ctypes.data + slot * SLOT_BYTES for slot in range(cap)]
        """Each slot's address in this process."""

    @classmethod
    def create(cls, cap: int) -> SnapshotSlots:
        """A new segment, named after this process (the servers', before the loop starts); its
        slots start zeroed (no session: tag 0). The segments of creators that are gone are
        removed first (`sweep`)."""
        sweep()
        name = f"{SEGMENT_PREFIX}{os.getpid()}-{next(_names)}"
        return cls(shared_memory.SharedMemory(name, create=True, size=cap * SLOT_BYTES), cap)

    @classmethod
    def attach(cls, name: str, cap: int) -> SnapshotSlots:
        """The segment `name` made by `create` (the loop process's side)."""
        return cls(shared_memory.SharedMemory(name), cap)

    def close(self) -> None:
        """Unmap it here (the views first: a mapping with live views cannot close), once every
        session publishing to it has closed: the compiled periods write through a slot's
        address, which keeps no view (the loop process closes its sessions first)."""
        del self.headers, self.data
        self.memory.close()

    def unlink(self) -> None:
        """Remove the segment from the system (the creator, once the loop process has ended)."""
        self.memory.unlink()


class SnapshotWriter:
    """The loop process's side: each session's snapshots into a slot of `slots`, its texts to
    `send_texts(session_id, version, texts)` when they change. `publish` is Session's
    `on_publish` hook (called under the session's lock: one writer per slot)."""

    def __init__(
        self, slots: SnapshotSlots, send_texts: Callable[[str, int, dict[str, Any]], None]
    ) -> None:
        self._slots = slots
        self._send_texts = send_texts
        self._lock = threading.Lock()
        self._free = list(range(slots.cap - 1, -1, -1))
        self._taken: dict[str, int] = {}
        self._texts: dict[str, tuple[int, tuple[Any, ...]]] = {}

    def slot_of(self, session_id: str) -> int:
        """The slot of a session that has published."""
        return self._taken[session_id]

    def publish(self, snapshot: Snapshot) -> int:
        """Write `snapshot` to its session's slot (taken at its first publish, given back at
        its last, the closed one; after that, nothing is written); its texts sent first if they
        changed (but for the closed one's). Returns the address of the slot's words, where the
        session's compiled periods write its next numbers (0 once given back). Allocates only
        the texts' tuple and the scalars' list."""
        session_id = snapshot.id
        slot = self._taken.get(session_id)
        if slot is None:
            if snapshot.closed:  # a stop or a command after its end: nothing left to show
                return 0
            with self._lock:
                slot = self._taken[session_id] = self._free.pop()
        texts = tuple(getattr(snapshot, name) for name in TEXT_FIELDS)
        version, sent = self._texts.get(session_id, (0, None))
        # The closed one's texts are not sent: its reader is gone with the reply to `close`,
        # which brings the whole snapshot.
        if texts != sent and not snapshot.closed:
            version += 1
            self._texts[session_id] = (version, texts)
            self._send_texts(session_id, version, dict(zip(TEXT_FIELDS, texts, strict=True)))
        header, data = self._slots.headers[slot], self._slots.data[slot]
        seq = int(header[0])
        header[0] = seq + 1  # odd: a write is under way
        _encode(snapshot, data)
        header[1] = version
        header[2] = session_tag(session_id)
        header[0] = seq + 2
        if snapshot.closed:
            with self._lock:
                del self._taken[session_id], self._texts[session_id]
                self._free.append(slot)
            return 0
        return self._slots.addresses[slot]


class SnapshotReader:
    """The servers' side of one session's slot: `read` decodes the newest numbers written there
    with the texts of their version (`offer_texts`, from the pipe's listener)."""

    def __init__(self, slots: SnapshotSlots, slot: int, session_id: str) -> None:
        self._header = slots.headers[slot]
        self._words = np.ndarray(
            HEADER + SLOT_FLOATS, dtype=np.int64, buffer=slots.memory.buf,
            offset=slot * SLOT_BYTES,
        )  # fmt: skip
        self._copy = np.empty_like(self._words)
        self._tag = session_tag(session_id)
        self._texts: dict[int, dict[str, Any]] = {}
        self._seq = -1
        self._decoded: Snapshot | None = None

    def offer_texts(self, version: int, texts: dict[str, Any]) -> None:
        """The session's texts of `version` (listener thread)."""
        self._texts[version] = texts

    def read(self) -> Snapshot | None:
        """The newest whole snapshot of the slot (never a torn one): the one in it now, or the
        last one read while its texts have not come yet, once another session has the slot,
        or while a writer is stuck mid-write; None before the first."""
        numbers = self.numbers()
        if numbers is None:
            return self._decoded
        seq, version, tag = numbers[:HEADER].tolist()
        if seq == self._seq:
            return self._decoded
        texts = self._texts_of(version, tag)
        if texts is None:
            return self._decoded
        self._seq = seq
        self._decoded = _decode(numbers.view(np.float64)[HEADER:], texts)
        return self._decoded

    def fields(self, names: tuple[str, ...]) -> tuple[float, dict[str, Any]] | None:
        """The wall time and the fields `names` (not `trail`) of the snapshot in the slot now,
        as strict JSON values: `to_json(read(), names)` without copying the trail or building
        the snapshot (the feedback socket's 50 Hz state). None when `read` would not give the
        one in the slot now (before the first, its texts not come yet, another session's, a
        writer stuck)."""
        if "trail" in names:
            raise ValueError("fields: the trail is read with read(), not fields()")
        head = self.numbers(HEAD_WORDS)
        if head is None:
            return None
        _, version, tag = head[:HEADER].tolist()
        texts = self._texts_of(version, tag)
        if texts is None:
            return None
        data = head[HEADER:].view(np.float64).tolist()
        values: dict[str, Any] = {}
        for name in names:
            at = AT.get(name)
            if at is None:
                values[name] = jsonable(texts[name])
                continue
            size = NUMBER_FIELDS[name]
            if size == 1:
                value = _scalar(name, data[at])
            elif name == "factors":
                value = dict(zip(FACTOR_COLUMNS, data[at : at + size], strict=True))
            else:
                value = data[at : at + size]
            values[name] = finite_or_none(value)
        return data[AT["wall_time"]], values

    def _texts_of(self, version: int, tag: int) -> dict[str, Any] | None:
        """The texts of `version` for numbers tagged `tag`, older versions dropped; None if
        the numbers are another session's or their texts have not come yet."""
        texts = self._texts.get(version)
        if tag != self._tag or texts is None:
            return None
        for old in [v for v in self._texts if v < version]:
            del self._texts[old]
        return texts

    def numbers(self, count: int = HEADER + SLOT_FLOATS) -> np.ndarray | None:
        """A whole copy of the slot's first `count` words (header as int64, then the numbers'
        bits; all of them by default), or None if no read in READ_TRIES came out whole (the
        seqlock)."""
        header, words, copy = self._header, self._words[:count], self._copy[:count]
        for attempt in range(READ_TRIES):
            before = int(header[0])
            if not before & 1:
                np.copyto(copy, words)
                if int(header[0]) == before:
                    return copy
            if attempt % 10 == 9:
                time.sleep(0)  # let the writer's thread finish
        return None


def _encode(snapshot: Snapshot, data: np.ndarray) -> None:
    """The snapshot's numbers into a slot's `data`, in NUMBER_FIELDS order."""
    data[: AT[_ARRAY_FIELDS[0]]] = [
        math.nan if value is None else value for value in _scalars_of(snapshot)
    ]
    data[AT[_ARRAY_FIELDS[0]] : AT["factors"]] = np.concatenate(_arrays_of(snapshot))
    factors = snapshot.factors
    data[AT["factors"] : AT["trail"]] = [factors[column] for column in FACTOR_COLUMNS]
    trail = snapshot.trail
    data[AT["trail"]] = len(trail)
    data[AT["trail"] + 1 : AT["trail"] + 1 + trail.size] = trail.ravel()


def _decode(data: np.ndarray, texts: dict[str, Any]) -> Snapshot:
    """The snapshot of a slot's `data` and its `texts`."""
    values: dict[str, Any] = dict(texts)
    for name, value in zip(_SCALAR_FIELDS, data[: len(_SCALAR_FIELDS)].tolist(), strict=True):
        values[name] = _scalar(name, value)
    for name in _ARRAY_FIELDS:
        values[name] = data[AT[name] : AT[name] + NUMBER_FIELDS[name]].copy()
    factors = data[AT["factors"] : AT["trail"]].tolist()
    values["factors"] = dict(zip(FACTOR_COLUMNS, factors, strict=True))
    at, count = AT["trail"], int(data[AT["trail"]])
    values["trail"] = data[at + 1 : at + 1 + 3 * count].reshape(count, 3).copy()
    return Snapshot(**values)


def _scalar(name: str, value: float) -> Any:
    """The snapshot's value of the scalar field `name` from its float in a slot."""
    if name in _OPTIONAL and math.isnan(value):
        return None
    if name in _BOOLS:
        return bool(value)
    if name in _INTS:
        return int(value)
    return value
