"""The server's side of recording: `Recorder` takes trials and their rows from the live loops
and hands them to its writer process (app.recording.writer), and reads the database back.

The loop threads only hand blocks of rows to `append` (a queue put). A feeder thread pipes the
queued items (app.recording.messages) to the writer process, which commits whatever it has at
least every COMMIT_PERIOD and computes each ended trial's metrics; a listener thread brings back
the metrics, flushes and status. The writing is out of the server's process so that it never
holds the GIL the 1 kHz loops need (docs/recording.md). A killed server loses at most what was
queued but not yet piped (the writer, in a session of its own, writes what it received and
ends); trials it left 'running' are marked 'interrupted' on the next start, with everything
recorded kept and their metrics computed. If the database cannot be opened or written
(read-only folder, full disk, past `max_bytes`), `ok` turns False with a `message`, rows are
dropped instead of written, and nothing else changes: the live app keeps running. The layout is
app.recording.schema's.
"""

from __future__ import annotations

import itertools
import json
import math
import multiprocessing
import os
import queue
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import closing
from multiprocessing.connection import Connection
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from app.loop.samples import SAMPLE_COLUMNS, trace_from_samples
from app.loop.trial import TRIAL_LOOPS
from app.recording.messages import (
    Answer,
    Begin,
    Close,
    End,
    Flush,
    Item,
    Ready,
    Reply,
    Rows,
    Status,
)
from app.recording.reader import Reader, ReadError, metric_params, read_samples, read_trials
from app.recording.schema import (
    ADDED_COLUMNS,
    BUSY_TIMEOUT,
    END_TRIAL,
    LAST_TRIAL_ID,
    SAMPLES_TABLE_INFO,
    SCHEMA,
    SET_LOOPS,
    SET_METRICS,
    SET_SAMPLES_TAKEN,
    TRIALS_TABLE_INFO,
    WAL_MODE,
    TrialRow,
)
from controller import Path, path_from_dict
from controller.errors import PbscError
from controller.metrics import MetricParams, trial_metrics

WRITER_NICE = 10
"""The writer process's nice increment: it yields the cores to the live loops."""
WRITER_START_TIMEOUT = 30.0
"""Wall time (s) a new recorder waits for its writer process to be up."""


class RecordingUnavailable(PbscError, RuntimeError):
    """The database cannot be read (recording is off); the message says why."""


def finite_or_none(value: Any) -> Any:
    """`value` with every non-finite float (at any depth) replaced by None, for strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_or_none(v) for v in value]
    return value


def metrics_of(rows: np.ndarray, path: Path, params: MetricParams) -> dict[str, Any] | None:
    """trial_metrics of recorded rows on `path` with `params` (reader.metric_params of the
    trial), JSON-ready (non-finite as None); None for no rows, or rows the metrics refuse (the
    writer process must not die of one trial)."""
    if len(rows) == 0:
        return None
    try:
        return finite_or_none(trial_metrics(trace_from_samples(rows), path, params).as_dict())
    except ValueError:
        return None


def stored_metric_params(trial: TrialRow) -> MetricParams:
    """reader.metric_params of `trial`, or only its loops where its params_json is not a law's
    (a trial is recorded whatever its parameters say)."""
    try:
        return metric_params(trial)
    except ValueError:
        return MetricParams(loops=trial.loops or TRIAL_LOOPS)


class RecordedTrials:
    """The read side of the database at `db_path`: what the servers read back, whether the
    writing happens in this process's `Recorder` or in the loop processes'
    (app.live.transport.proxies.RemoteRecorder). `ok` and `message` say whether trials are
    recorded and where to, or why not; reads raise RecordingUnavailable while not `ok`."""

    db_path: FilePath | None
    ok: bool
    message: str

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until everything queued so far is written; False on timeout."""
        raise NotImplementedError

    def trials(self) -> list[dict[str, Any]]:
        """Every trial's row (metadata; params, path and metrics decoded), newest first."""
        with self._reader() as db:
            return [_trial_dict(row) for row in reversed(db.trials())]

    def trial(self, trial_id: int) -> dict[str, Any] | None:
        """One trial's row with its sample count, or None if there is no such trial."""
        with self._reader() as db:
            row = db.trial(trial_id)
            if row is None:
                return None
            out = _trial_dict(row)
            out["samples"] = db.sample_count(trial_id)
            return out

    def samples(self, trial_id: int) -> np.ndarray:
        """A trial's rows (N, len(SAMPLE_COLUMNS)) in k order."""
        with self._reader() as db:
            return db.samples(trial_id)

    def samples_table(self, trial_id: int) -> Any:
        """A trial's samples as a pyarrow Table (Reader.samples_table)."""
        with self._reader() as db:
            return db.samples_table(trial_id)

    def samples_csv(self, trial_id: int, block: int = 2000) -> Iterator[str]:
        """A trial's samples as CSV text (Reader.samples_csv), `block` rows at a time; they are
        read now, so errors raise here."""
        return self._reader().samples_csv(trial_id, block)

    def _reader(self) -> Reader:
        """A fresh read-only reader (WAL lets it read while the writer writes, and while
        writing fails: what was committed stays readable)."""
        if self.db_path is None:
            raise RecordingUnavailable(self.message)
        try:
            return Reader(self.db_path)
        except ReadError as error:
            why = self.message if not self.ok else f"cannot read {self.db_path}: {error.reason}"
            raise RecordingUnavailable(why) from error


class TrialIds:
    """The trial ids to hand out: one sequence for every recorder of a database, in whatever
    process. `pbsc demo` runs its sessions in several loop processes (app.live.transport.proxies),
    each with its recorder and writer process; their trials take ids from this one counter (shared
    memory, passed to each process at its start), so ids stay unique and in order of start."""

    def __init__(self) -> None:
        self._next = multiprocessing.get_context("spawn").Value("q", 1)

    def start_at_least(self, first: int) -> None:
        """No id below `first` is handed out from now on (a database's next free id)."""
        with self._next.get_lock():
            self._next.value = max(self._next.value, first)

    def take(self) -> int:
        """The next id."""
        with self._next.get_lock():
            trial_id: int = self._next.value
            self._next.value = trial_id + 1
        return trial_id


class Recorder(RecordedTrials):
    """A writer of the database at `db_path` (None: recording off from the start): the one,
    or one of the loop processes' recorders, which share `trial_ids` (default: ids of its own).

    `max_bytes` caps the database's size: past it, writes fail as on a full disk (a quota)."""

    def __init__(
        self,
        db_path: str | FilePath | None,
        max_bytes: int | None = None,
        trial_ids: TrialIds | None = None,
    ) -> None:
        if max_bytes is not None and not (isinstance(max_bytes, int) and max_bytes > 0):
            raise ValueError(f"max_bytes = {max_bytes!r} must be a positive integer (bytes)")
        self.db_path = None if db_path is None else FilePath(db_path)
        self.ok = False
        self.message = "recording is off (no database)"
        self.on_status: Callable[[], None] = lambda: None
        """Called (recorder thread) when `ok` or `message` may have changed."""
        self.trial_ids = trial_ids or TrialIds()
        if self.db_path is not None:
            try:
                self._open(self.db_path)
            except (sqlite3.Error, OSError) as error:
                self._apply(Status.failure(f"cannot open {self.db_path}", error))
        self._items: queue.Queue[Item] = queue.Queue()
        self._answers: dict[int, Callable[[Answer], None]] = {}
        self._tokens = itertools.count()
        items_r, items_w = os.pipe()
        replies_r, replies_w = os.pipe()
        self._writer = subprocess.Popen(
            [sys.executable, "-m", "app.recording.writer", str(items_r), str(replies_w),
             "" if not self.ok else str(self.db_path), "" if max_bytes is None else str(max_bytes)],
            pass_fds=(items_r, replies_w), start_new_session=True,
        )  # fmt: skip
        os.close(items_r)
        os.close(replies_w)
        self._feeder = threading.Thread(
            target=self._feed, args=(Connection(items_w, readable=False),),
            name="recorder-feed", daemon=True,
        )  # fmt: skip
        self._listener = threading.Thread(
            target=self._listen, args=(Connection(replies_r, writable=False),),
            name="recorder", daemon=True,
        )  # fmt: skip
        self._ready = threading.Event()
        self._writing = True
        """False once the writer process has ended (closed, or died): items are dropped."""
        self._feeder.start()
        self._listener.start()
        if not self._ready.wait(WRITER_START_TIMEOUT):
            self.ok = False
            self.message = (
                f"not recording: the writer process did not start in {WRITER_START_TIMEOUT} s"
            )

    # Any thread ------------------------------------------------------------------------------

    def begin_trial(
        self,
        session_id: str,
        volunteer_id: str,
        hand: str,
        mode: str,
        params: dict[str, Any],
        path: dict[str, Any],
        loops: int = TRIAL_LOOPS,
    ) -> int:
        """Allocate a trial id and queue its 'running' row (no waiting on the disk); `loops`:
        the loops it is run with, which its metrics judge it complete against."""
        trial_id = self.trial_ids.take()
        row = TrialRow(
            trial_id, session_id, volunteer_id, hand, mode, time.time(), None, "running",
            json.dumps(params), json.dumps(path), None, loops, None,
        )  # fmt: skip
        self._put(Begin(row))
        return trial_id

    def append(self, trial_id: int, rows: np.ndarray) -> None:
        """Queue rows of trial `trial_id`, in SAMPLE_COLUMNS order, in recording order."""
        self._put(Rows(trial_id, rows))

    def end_trial(
        self,
        trial_id: int,
        status: str,
        path: Path,
        on_end: Callable[[str, dict[str, Any] | None], None] | None = None,
    ) -> None:
        """Queue the end of a trial: its metrics are computed from its rows (in the writer
        process) and stored with `status` ('incomplete' instead of 'completed' if rows of it
        could not be written); `on_end` then receives the stored status and the metrics
        (recorder thread)."""
        answer = (
            None if on_end is None else self._token(lambda a: on_end(a.status or status, a.payload))
        )
        self._put(End(trial_id, status, time.time(), path, answer))

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until everything queued so far is written; False on timeout."""
        done = threading.Event()
        return self._put(Flush(self._token(lambda _: done.set()))) and done.wait(timeout)

    def close(self) -> None:
        """Write everything queued, then close the database; idempotent."""
        self._put(Close())
        try:
            self._writer.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self._writer.kill()
        self._listener.join(timeout=10.0)

    def _put(self, item: Item) -> bool:
        """Queue `item` for the writer; False (and dropped) once the writer is gone."""
        if not self._writing:
            return False
        self._items.put(item)
        return True

    def _token(self, callback: Callable[[Answer], None]) -> int:
        """A token the writer's `Answer` will carry, to call `callback` with it."""
        token = next(self._tokens)
        self._answers[token] = callback
        return token

    def _apply(self, status: Status) -> None:
        self.ok, self.message = status.ok, status.message
        self.on_status()

    def _open(self, db_path: FilePath) -> None:
        """`open_database`, then take its next trial id; the writer process opens it again."""
        self.trial_ids.start_at_least(open_database(db_path))
        self._apply(Status(True, f"recording to {db_path}"))

    # Recorder threads: to and from the writer process -----------------------------------------

    def _feed(self, items: Connection) -> None:
        """Send the queued items to the writer (pickled; a full pipe blocks this thread only)."""
        with items:
            while True:
                item = self._items.get()
                try:
                    items.send(item)
                except OSError:  # the writer is gone; the listener says so
                    self._writing = False
                    return
                if isinstance(item, Close):
                    return

    def _listen(self, replies: Connection) -> None:
        """Apply the writer's replies: status changes, flushes done, metrics."""
        with replies:
            while True:
                try:
                    reply: Reply = replies.recv()
                except (EOFError, OSError):
                    self._writing = False
                    self._ready.set()
                    code = self._writer.wait()
                    if code != 0:
                        self.ok = False
                        self.message = f"not recording: the writer process ended (exit {code})"
                        self.on_status()
                    return
                match reply:
                    case Ready():
                        self._ready.set()
                    case Status():
                        self._apply(reply)
                    case Answer(token=token):
                        self._answers.pop(token)(reply)


def open_database(db_path: FilePath) -> int:
    """Create or check the database at `db_path` (in WAL mode), bring an earlier layout up to
    date and mark trials a killed server left 'running' as 'interrupted'; its next free trial
    id. Safe to call from several processes at once on one new database (the demo's loop
    processes each open it as they start)."""
    db_path.parent.mkdir(parents=True, exist_ok=True)
    with closing(sqlite3.connect(db_path, isolation_level=None, timeout=BUSY_TIMEOUT)) as db:
        _use_wal(db)
        db.executescript(SCHEMA)
        columns = [row[1] for row in db.execute(SAMPLES_TABLE_INFO)][2:]
        if columns != list(SAMPLE_COLUMNS):
            # Another version's samples: refuse to write rather than mix or alter them.
            raise sqlite3.DatabaseError(
                "its samples table has other columns than this pbsc records; "
                "give another data folder"
            )
        db.execute("BEGIN IMMEDIATE")
        _add_columns(db)
        _mark_interrupted(db)
        db.execute("COMMIT")
        (last,) = db.execute(LAST_TRIAL_ID).fetchone()
    return int(last) + 1


def _use_wal(db: sqlite3.Connection) -> None:
    """Put the database in WAL mode. Switching a new database to it takes a lock that SQLite's
    busy handler does not wait for: while another connection switches it, the statement fails
    at once with 'database is locked' (found when the demo's loop processes opened one new
    database together: one in about ten such starts recorded nothing). So it is tried again,
    for up to BUSY_TIMEOUT."""
    deadline = time.monotonic() + BUSY_TIMEOUT
    while True:
        try:
            db.execute(WAL_MODE)
            return
        except sqlite3.OperationalError as error:
            busy = getattr(error, "sqlite_errorcode", None) == sqlite3.SQLITE_BUSY
            if not busy or time.monotonic() > deadline:
                raise
        time.sleep(0.01)


def _add_columns(db: sqlite3.Connection) -> None:
    """A database recorded before the trials stored `loops` and `samples_taken` gets both: each old
    trial's loops as app.recording.reader.read_trials infers them, and its rows as its samples
    (all an ended trial had, then). Where its metrics were stored with other choices than the
    ones its loops and law give (4 loops, input threshold 1 N: an earlier writer's), they are
    computed again."""
    present = {row[1] for row in db.execute(TRIALS_TABLE_INFO)}
    missing = [name for name in ADDED_COLUMNS if name not in present]
    if not missing:
        return
    for name in missing:
        db.execute(f"ALTER TABLE trials ADD COLUMN {name} {ADDED_COLUMNS[name]}")
    for trial in read_trials(db, "loops IS NULL"):
        db.execute(SET_LOOPS, (trial.loops, trial.id))
        if trial.status == "running":
            continue
        rows = read_samples(db, trial.id)
        db.execute(SET_SAMPLES_TAKEN, (len(rows), trial.id))
        params = stored_metric_params(trial)
        if params != MetricParams() and trial.path_json is not None:
            metrics = metrics_of(rows, path_from_dict(json.loads(trial.path_json)), params)
            db.execute(SET_METRICS, (None if metrics is None else json.dumps(metrics), trial.id))


def _mark_interrupted(db: sqlite3.Connection) -> None:
    """Trials a killed server left 'running' become 'interrupted', with their metrics."""
    for trial in read_trials(db, "status = 'running'"):
        rows = read_samples(db, trial.id)
        metrics = (
            None if trial.path_json is None
            else metrics_of(rows, path_from_dict(json.loads(trial.path_json)),
                            stored_metric_params(trial))
        )  # fmt: skip
        ended_at = trial.started_at + (float(rows[-1, 0]) if len(rows) else 0.0)
        metrics_json = None if metrics is None else json.dumps(metrics)
        db.execute(END_TRIAL, ("interrupted", ended_at, metrics_json, len(rows), trial.id))


def _trial_dict(row: TrialRow) -> dict[str, Any]:
    out = row._asdict()
    for name in ("params", "path", "metrics"):
        text = out.pop(f"{name}_json")
        out[name] = None if text is None else json.loads(text)
    return out
