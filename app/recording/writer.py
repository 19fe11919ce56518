"""The recorder's writer process: the connection through which a `Recorder` writes the database.

    python -m app.recording.writer ITEMS_FD REPLIES_FD DB_PATH|"" MAX_BYTES|""

`Recorder` starts it (DB_PATH empty: the database could not be opened, items are only answered)
and it runs until it reads `Close`, or until the pipe of items closes because the server is gone:
it then writes what it received and ends. It runs in a session of its own, so a signal to the
server's process group does not end it before that. Writing here rather than in the server keeps
the binding of rows for SQLite off the GIL the 1 kHz loops need (docs/recording.md). Several
writers may share one database (one per loop process of `pbsc demo`, and the participants'
writes): each transaction takes the write lock at its start (BEGIN IMMEDIATE), waiting for
another's commit up to sqlite3's busy timeout.
"""

from __future__ import annotations

import json
import os
import sqlite3
import sys
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from app.loop.samples import SAMPLE_COLUMNS
from app.recording import messages
from app.recording.bulk import Database
from app.recording.recorder import WRITER_NICE, metrics_of, stored_metric_params
from app.recording.schema import (
    END_TRIAL,
    INSERT_TRIAL,
    TrialRow,
)
from controller.metrics import MetricParams

COMMIT_PERIOD = 0.2
"""Longest wall time (s) between two commits while rows are waiting."""
RESUME_BYTES = 1 << 20
"""Free room (bytes) on the database's disk, and under `max_bytes`, before writing is tried
again while nothing is waiting to be written."""


@dataclass(frozen=True, slots=True)
class _Ending:
    """A trial's end, written when a transaction succeeds (its status then decided)."""

    trial_id: int
    status: str
    ended_at: float
    metrics_json: str | None
    samples: int


@dataclass(frozen=True, slots=True)
class _Samples:
    """A block of a trial's rows, (N, len(SAMPLE_COLUMNS)), the trial's from k = k0 on."""

    trial_id: int
    k0: int
    rows: np.ndarray

    @property
    def count(self) -> int:
        return len(self.rows)


class Writer:
    """The database connection of the writer process, and each running trial's rows (for its
    metrics at its end). With `db_path` None, or when it could not be opened, items are still
    taken and answered, and metrics computed, but nothing is written.

    A transaction that fails (a full disk, `max_bytes` reached, an I/O error) is rolled back:
    its rows are lost and counted against their trials, its trials' beginnings and ends are
    kept and written first by the next transaction that succeeds. A trial that lost rows and
    was to end 'completed' ends 'incomplete'. The server is told of the failure and, once
    writing succeeds again (it is tried at every commit, and every COMMIT_PERIOD while nothing
    else is waiting), of the recovery (`Status`)."""

    def __init__(
        self, db_path: FilePath | None, max_bytes: int | None, replies: Connection
    ) -> None:
        self.db_path = db_path
        self.replies = replies
        self.buffers: dict[int, list[np.ndarray]] = {}
        self.counts: dict[int, int] = {}
        self.params: dict[int, MetricParams] = {}
        self.lost: dict[int, int] = {}
        """Rows per trial that could not be written (until its end is written)."""
        self.unwritten: list[TrialRow | _Ending] = []
        """Beginnings and ends of trials whose transaction failed, oldest first."""
        self.failure: str | None = None
        """Why the last transaction failed; None while writing succeeds."""
        self.db: Database | None = None
        if db_path is None:
            return
        try:
            self.db = Database(str(db_path))
            self.db.execute("PRAGMA synchronous=NORMAL")
            if max_bytes is not None:
                page = self.db.value("PRAGMA page_size")
                self.db.execute(f"PRAGMA max_page_count = {max(1, max_bytes // page)}")
        except sqlite3.Error as error:
            self.replies.send(messages.Status.failure(f"cannot open {db_path}", error))
            self.close()

    def write(self, items: list[messages.Item]) -> None:
        """Apply queued items in one transaction; then answer flushes and trials' ends."""
        work: list[TrialRow | _Ending | _Samples] = []
        ended: dict[int, dict[str, Any] | None] = {}
        """Each ended trial's metrics, for its answer."""
        for item in items:
            match item:
                case messages.Begin(trial=trial):
                    self.buffers[trial.id], self.counts[trial.id] = [], 0
                    self.params[trial.id] = stored_metric_params(trial)
                    work.append(trial)
                case messages.Rows(trial_id=trial_id, rows=rows):
                    block = np.asarray(rows, dtype=float)
                    k0 = self.counts.get(trial_id, 0)
                    self.counts[trial_id] = k0 + len(block)
                    self.buffers.setdefault(trial_id, []).append(block)
                    work.append(_Samples(trial_id, k0, block))
                case messages.End(trial_id=trial_id, status=status, ended_at=ended_at, path=path):
                    blocks = self.buffers.pop(trial_id, [])
                    samples = self.counts.pop(trial_id, 0)
                    trial_rows = (
                        np.concatenate(blocks) if blocks else np.empty((0, len(SAMPLE_COLUMNS)))
                    )
                    choices = self.params.pop(trial_id, None) or MetricParams()
                    metrics = ended[trial_id] = metrics_of(trial_rows, path, choices)
                    metrics_json = None if metrics is None else json.dumps(metrics)
                    work.append(_Ending(trial_id, status, ended_at, metrics_json, samples))
        self.commit(work)
        for item in items:
            if isinstance(item, messages.Flush):
                self.replies.send(messages.Answer(item.token, None))
            elif isinstance(item, messages.End) and item.token is not None:
                status = self._ended_status(item.trial_id, item.status)  # as written, or to be
                self.replies.send(messages.Answer(item.token, ended[item.trial_id], status))

    def commit(self, work: list[TrialRow | _Ending | _Samples], room: bool = False) -> None:
        """Write what is unwritten, then `work`, in one transaction (see the class). After a
        failure, writing counts as recovered once rows are written, or with `room` (the disk
        has room again): a trial's end alone may fit where rows do not."""
        if self.db is None:
            return
        batch = [*self.unwritten, *work]
        try:
            self.db.execute("BEGIN IMMEDIATE")
            for part in batch:
                if isinstance(part, TrialRow):
                    self.db.execute(INSERT_TRIAL, part)
                elif isinstance(part, _Ending):
                    status = self._ended_status(part.trial_id, part.status)
                    self.db.execute(END_TRIAL, (status, part.ended_at, part.metrics_json,
                                                part.samples, part.trial_id))  # fmt: skip
                else:
                    self.db.insert_rows(part.trial_id, part.k0, part.rows)
            self.db.execute("COMMIT")
        except sqlite3.Error as error:
            self._roll_back()
            self.unwritten = [p for p in batch if isinstance(p, TrialRow | _Ending)]
            for part in batch:
                if isinstance(part, _Samples):
                    self.lost[part.trial_id] = self.lost.get(part.trial_id, 0) + part.count
            failure = messages.Status.failure(f"cannot write {self.db_path}", error).message
            if failure != self.failure:
                self.replies.send(messages.Status(False, failure))
            self.failure = failure
            return
        self.unwritten = []
        for part in batch:
            if isinstance(part, _Ending):
                self.lost.pop(part.trial_id, None)
        if self.failure is not None and (room or any(isinstance(p, _Samples) for p in batch)):
            self.failure = None
            self.replies.send(messages.Status(True, f"recording to {self.db_path} again"))

    def retry(self) -> None:
        """After a failure, write what is unwritten (if anything) once there is room again."""
        if self.db is None or self.failure is None or self.db_path is None:
            return
        try:
            disk = os.statvfs(self.db_path.parent)
            pages = self.db.value("PRAGMA page_count")
            cap = self.db.value("PRAGMA max_page_count")
            page = self.db.value("PRAGMA page_size")
        except (OSError, sqlite3.Error):
            return
        if min(disk.f_bavail * disk.f_frsize, (cap - pages) * page) >= RESUME_BYTES:
            self.commit([], room=True)

    def _ended_status(self, trial_id: int, status: str) -> str:
        """A trial that lost rows does not end 'completed'."""
        return "incomplete" if status == "completed" and self.lost.get(trial_id) else status

    def _roll_back(self) -> None:
        assert self.db is not None
        if self.db.in_transaction:
            try:
                self.db.execute("ROLLBACK")
            except sqlite3.Error:
                pass

    def close(self) -> None:
        if self.db is not None:
            try:
                self.db.close()
            except sqlite3.Error:
                pass
            self.db = None


def serve(items: Connection, writer: Writer) -> None:
    """Write what `items` brings until told to close, or until the server that sends them is
    gone (closed, or killed): what arrived is then written and the process ends. Rows wait at
    most COMMIT_PERIOD; an URGENT item is committed, with everything before it, at once."""
    pending: list[messages.Item] = []
    last_commit = time.monotonic()
    while True:
        item: messages.Item | None
        try:
            item = items.recv() if items.poll(COMMIT_PERIOD / 2) else None
        except EOFError:
            item = messages.Close()
        if item is not None:
            pending.append(item)
        if item is None or isinstance(item, messages.URGENT):
            due = True
        else:
            due = time.monotonic() - last_commit >= COMMIT_PERIOD
        if due and pending:
            writer.write(pending)
            pending = []
            last_commit = time.monotonic()
        elif writer.failure is not None and time.monotonic() - last_commit >= COMMIT_PERIOD:
            writer.retry()
            last_commit = time.monotonic()
        if isinstance(item, messages.Close):
            writer.close()
            return


def main(argv: list[str]) -> None:
    """The process: argv is ITEMS_FD REPLIES_FD DB_PATH|"" MAX_BYTES|"" (see above)."""
    os.nice(WRITER_NICE)
    items = Connection(int(argv[0]), writable=False)
    replies = Connection(int(argv[1]), readable=False)
    db_path = FilePath(argv[2]) if argv[2] else None
    writer = Writer(db_path, int(argv[3]) if argv[3] else None, replies)
    replies.send(messages.Ready())
    serve(items, writer)


if __name__ == "__main__":
    main(sys.argv[1:])
