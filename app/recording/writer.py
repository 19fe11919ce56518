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
from multiprocessing.connection import Connection
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from app.loop.samples import SAMPLE_COLUMNS
from app.recording import messages
from app.recording.recorder import WRITER_NICE, metrics_of
from app.recording.schema import END_TRIAL, INSERT_SAMPLE, INSERT_TRIAL

COMMIT_PERIOD = 0.2
"""Longest wall time (s) between two commits while rows are waiting."""


class Writer:
    """The database connection of the writer process, and each running trial's rows (for its
    metrics at its end). With `db_path` None, or once writing failed, items are still taken and
    answered, and metrics computed, but nothing is written."""

    def __init__(
        self, db_path: FilePath | None, max_bytes: int | None, replies: Connection
    ) -> None:
        self.db_path = db_path
        self.replies = replies
        self.buffers: dict[int, list[np.ndarray]] = {}
        self.counts: dict[int, int] = {}
        self.db: sqlite3.Connection | None = None
        if db_path is None:
            return
        try:
            self.db = sqlite3.connect(db_path, isolation_level=None)
            self.db.execute("PRAGMA synchronous=NORMAL")
            if max_bytes is not None:
                (page,) = self.db.execute("PRAGMA page_size").fetchone()
                self.db.execute(f"PRAGMA max_page_count = {max(1, max_bytes // page)}")
        except sqlite3.Error as error:
            self.fail(f"cannot open {db_path}", error)

    def write(self, items: list[messages.Item]) -> None:
        """Apply queued items in one transaction; then answer flushes and metrics callbacks."""
        answers: list[messages.Answer] = []
        statements: list[tuple[str, list[Any]]] = []
        for item in items:
            match item:
                case messages.Begin(trial=trial):
                    self.buffers[trial.id], self.counts[trial.id] = [], 0
                    statements.append((INSERT_TRIAL, [trial]))
                case messages.Rows(trial_id=trial_id, rows=rows):
                    k0 = self.counts.get(trial_id, 0)
                    self.counts[trial_id] = k0 + len(rows)
                    self.buffers.setdefault(trial_id, []).append(np.asarray(rows, dtype=float))
                    params = [
                        (trial_id, k0 + i, *row) for i, row in enumerate(np.asarray(rows).tolist())
                    ]
                    statements.append((INSERT_SAMPLE, params))
                case messages.End(trial_id=trial_id, status=status, ended_at=ended_at, path=path):
                    blocks = self.buffers.pop(trial_id, [])
                    self.counts.pop(trial_id, None)
                    trial_rows = (
                        np.concatenate(blocks) if blocks else np.empty((0, len(SAMPLE_COLUMNS)))
                    )
                    metrics = metrics_of(trial_rows, path)
                    metrics_json = None if metrics is None else json.dumps(metrics)
                    statements.append((END_TRIAL, [(status, ended_at, metrics_json, trial_id)]))
                    if item.token is not None:
                        answers.append(messages.Answer(item.token, metrics))
                case messages.Flush(token=token):
                    answers.append(messages.Answer(token, None))
        if self.db is not None:
            try:
                self.db.execute("BEGIN IMMEDIATE")
                for sql, params in statements:
                    self.db.executemany(sql, params)
                self.db.execute("COMMIT")
            except sqlite3.Error as error:
                self.fail(f"cannot write {self.db_path}", error)
        for answer in answers:
            self.replies.send(answer)

    def fail(self, what: str, error: Exception) -> None:
        """Stop writing (rows are still kept for the metrics) and tell the server why."""
        self.replies.send(messages.Status.failure(what, error))
        self.close()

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
