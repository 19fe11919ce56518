"""The participants of a study, their protocol steps and answers, in the live app's database
(tables of app.recording.protocol_schema).

These rows are few (a handful per trial) and the experimenter waits for each: a second answer
must be refused before it is confirmed, a withdrawal must be done before it is reported. So they
are written at once on a connection of the server's own, not queued to the writer process that
takes the 1 kHz rows (app.recording.recorder); SQLite's WAL lets both write the same file, one
transaction at a time (`BUSY_TIMEOUT`). The store creates the study's tables with its first
participant, so a database without participants keeps its layout.
"""

from __future__ import annotations

import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path as FilePath

from app.recording.protocol_schema import (
    INSERT_ANSWER,
    INSERT_PARTICIPANT,
    INSERT_PROTOCOL_TRIAL,
    INSERT_WITHDRAWAL,
    MARK_REPEATED,
    NEXT_PARTICIPANT,
    SELECT_ANSWERS_OF,
    SELECT_PARTICIPANT,
    SELECT_PARTICIPANTS,
    SELECT_PROTOCOL_TRIALS_OF,
    SELECT_WITHDRAWAL,
    SET_OUTCOME,
    SET_PARTICIPANT_STATUS,
    STUDY_SCHEMA,
    AnswerRow,
    ParticipantRow,
    ProtocolTrialRow,
    WithdrawalRow,
)
from app.recording.reader import Row, read_rows
from app.recording.schema import BUSY_TIMEOUT
from controller.errors import PbscError


class ParticipantStoreError(PbscError, RuntimeError):
    """The study's tables cannot be read or written; the message names the file."""


class AlreadyAnswered(PbscError, ValueError):
    """An item of the questionnaire has an answer already; the message names it."""


class ParticipantStore:
    """The study's rows in the database at `db_path` (the recorder's), any thread."""

    def __init__(self, db_path: str | FilePath) -> None:
        self.db_path = FilePath(db_path)
        self._lock = threading.Lock()
        try:
            self._db = sqlite3.connect(
                self.db_path, isolation_level=None, check_same_thread=False,
                timeout=BUSY_TIMEOUT,
            )  # fmt: skip
        except sqlite3.Error as error:
            raise ParticipantStoreError(f"cannot open {self.db_path}: {error}") from None
        self._created = False

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # Participants ---------------------------------------------------------------------------

    def create(
        self, seed: int, loops: int, rest: float, assignment: Callable[[int], str]
    ) -> ParticipantRow:
        """A new participant with the next id; `assignment(id)` gives their order and labels
        (Assignment.as_json())."""
        with self._write() as db:
            (pid,) = db.execute(NEXT_PARTICIPANT).fetchone()
            row = ParticipantRow(pid, time.time(), seed, loops, rest, assignment(pid), "enrolled")
            db.execute(INSERT_PARTICIPANT, row)
        return row

    def participant(self, pid: int) -> ParticipantRow | None:
        rows = self._read("participants", SELECT_PARTICIPANT, ParticipantRow, pid)
        return rows[0] if rows else None

    def participants(self) -> list[ParticipantRow]:
        return self._read("participants", SELECT_PARTICIPANTS, ParticipantRow)

    def withdrawal(self, pid: int) -> WithdrawalRow | None:
        """The log entry of participant `pid`'s withdrawal, None if they were not withdrawn."""
        rows = self._read("withdrawals", SELECT_WITHDRAWAL, WithdrawalRow, pid)
        return rows[0] if rows else None

    def set_status(self, pid: int, status: str) -> None:
        with self._write() as db:
            db.execute(SET_PARTICIPANT_STATUS, (status, pid))

    # Their trials and answers ---------------------------------------------------------------

    def add_trial(self, row: ProtocolTrialRow) -> None:
        with self._write() as db:
            db.execute(INSERT_PROTOCOL_TRIAL, row)

    def set_outcome(self, trial_id: int, outcome: str) -> None:
        with self._write() as db:
            db.execute(SET_OUTCOME, (outcome, trial_id))

    def mark_repeated(self, trial_id: int) -> None:
        with self._write() as db:
            db.execute(MARK_REPEATED, (trial_id,))

    def trials_of(self, pid: int) -> list[ProtocolTrialRow]:
        return self._read("protocol_trials", SELECT_PROTOCOL_TRIALS_OF, ProtocolTrialRow, pid)

    def answers_of(self, pid: int) -> list[AnswerRow]:
        return self._read("answers", SELECT_ANSWERS_OF, AnswerRow, pid)

    def answer(
        self,
        pid: int,
        trial_id: int | None,
        items: list[tuple[str, str | None, float | None]],
    ) -> None:
        """Store (item, label, value or None for skipped) answers, all or none; AlreadyAnswered
        if one of them has an answer already (nothing is then written)."""
        now = time.time()
        try:
            with self._write() as db:
                db.executemany(
                    INSERT_ANSWER,
                    [(pid, trial_id, item, label, value, int(value is None), now)
                     for item, label, value in items],
                )  # fmt: skip
        except ParticipantStoreError as error:
            if isinstance(error.__cause__, sqlite3.IntegrityError):
                raise AlreadyAnswered("these questions have been answered already") from None
            raise

    def withdraw(self, pid: int) -> WithdrawalRow:
        """Delete everything of participant `pid` (their trials' rows and samples, their
        protocol steps, answers and participant row) and log it, in one transaction."""
        with self._write() as db:
            trial_ids = [tid for (tid,) in db.execute(
                "SELECT trial_id FROM protocol_trials WHERE participant_id = ?", (pid,)
            )]  # fmt: skip
            marks = ",".join("?" * len(trial_ids))
            samples = db.execute(
                f"DELETE FROM samples WHERE trial_id IN ({marks})", trial_ids
            ).rowcount
            trials = db.execute(f"DELETE FROM trials WHERE id IN ({marks})", trial_ids).rowcount
            db.execute("DELETE FROM protocol_trials WHERE participant_id = ?", (pid,))
            answers = db.execute("DELETE FROM answers WHERE participant_id = ?", (pid,)).rowcount
            db.execute("DELETE FROM participants WHERE id = ?", (pid,))
            row = WithdrawalRow(0, pid, time.time(), trials, samples, answers)
            db.execute(INSERT_WITHDRAWAL, row[1:])
        return row

    # Connection -----------------------------------------------------------------------------

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction (BEGIN IMMEDIATE: the next id is taken inside it); the study's
        tables are created first, the first time."""
        with self._lock:
            try:
                if not self._created:
                    self._db.executescript(STUDY_SCHEMA)
                    self._created = True
                self._db.execute("BEGIN IMMEDIATE")
                try:
                    yield self._db
                except BaseException:
                    self._db.execute("ROLLBACK")
                    raise
                self._db.execute("COMMIT")
            except sqlite3.Error as error:
                raise ParticipantStoreError(f"cannot write {self.db_path}: {error}") from error

    def _read(self, table: str, sql: str, row: Callable[..., Row], *params: object) -> list[Row]:
        with self._lock:
            try:
                return read_rows(self._db, table, sql, row, *params)
            except sqlite3.Error as error:
                raise ParticipantStoreError(f"cannot read {self.db_path}: {error}") from error
