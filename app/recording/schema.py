"""The database's layout: its two tables, the row of a trial, and the statements on them.

    trials(id INTEGER PRIMARY KEY, session_id TEXT, volunteer_id TEXT, hand TEXT, mode TEXT,
           started_at REAL, ended_at REAL, status TEXT, params_json TEXT, path_json TEXT,
           metrics_json TEXT, loops INTEGER, samples_taken INTEGER)
    samples(trial_id INTEGER, k INTEGER, <one REAL column per name in SAMPLE_COLUMNS>)

plus an index on samples(trial_id, k). The study's engineers read this layout directly, so it
changes only by added columns: the CREATE text below is what SQLite stores in sqlite_master
(tests/test_recording_recorder.py holds a copy of the layout before `loops` and `samples_taken`). A
database written before them gets both when a recorder next opens it (`ADD_COLUMNS`, filled by
app.recording.recorder); until then, the reader reads them as NULL (`select_trials`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

from app.loop.samples import SAMPLE_COLUMNS

BUSY_TIMEOUT = 5.0
"""How long (s) a connection to the database waits for a lock another connection holds: sqlite3's
own default, which the writer process's and the readers' connections keep; the recorder's
start, the participants' store and the bulk read (app.recording.bulk) set it."""


class TrialRow(NamedTuple):
    """One row of the trials table, in column order (so it is its own INSERT parameters)."""

    id: int
    """The trial's id, from 1, in the order trials were begun."""
    session_id: str
    """The live session that ran it."""
    volunteer_id: str
    """The volunteer id the session was given at the trial's start."""
    hand: str
    """'dominant' or 'non-dominant' (app.loop.conditions.HANDS) as the session was told."""
    mode: str
    """'standalone', 'shared' or 'impedance' (controller.params.MODES)."""
    started_at: float
    """Unix time (s) of its start."""
    ended_at: float | None
    """Unix time (s) of its end; None while running."""
    status: str
    """'running' until it ends, then 'completed' or 'stopped'; 'incomplete' when it ran its
    loops but rows of it could not be written (a full disk: `samples_taken` says how many it
    had);
    'interrupted' when its server was killed first (marked at the next start)."""
    params_json: str | None
    """LawParams.as_dict() as JSON."""
    path_json: str | None
    """The path's JSON form (controller.path_from_dict reads it back)."""
    metrics_json: str | None
    """controller.metrics.TrialMetrics.as_dict() as JSON, non-finite values as null; None
    until it ends, or when its rows give no metrics."""
    loops: int | None
    """The loops the trial was run with (the first one training): what its metrics, and every
    reader, judge it complete against. None only in a database recorded before pbsc stored it
    and not opened by a recorder since (app.recording.reader.Reader.trials fills it in)."""
    samples_taken: int | None
    """The samples the trial had when it ended (the rows the writer received); fewer rows in
    the samples table mean rows were lost. None while running (and for the trials of a
    database recorded before pbsc stored it, until a recorder opens it)."""


TRIAL_FIELDS = TrialRow._fields
"""Columns of the trials table, in order."""

_COLUMNS_SQL = ", ".join(f'"{name}" REAL' for name in SAMPLE_COLUMNS)
SCHEMA = f"""
CREATE TABLE IF NOT EXISTS trials(
    id INTEGER PRIMARY KEY, session_id TEXT, volunteer_id TEXT, hand TEXT, mode TEXT,
    started_at REAL, ended_at REAL, status TEXT, params_json TEXT, path_json TEXT,
    metrics_json TEXT, loops INTEGER, samples_taken INTEGER);
CREATE TABLE IF NOT EXISTS samples(trial_id INTEGER, k INTEGER, {_COLUMNS_SQL});
CREATE INDEX IF NOT EXISTS samples_by_trial ON samples(trial_id, k);
"""
"""Creates the tables and the index where they do not exist yet (a script)."""
WAL_MODE = "PRAGMA journal_mode=WAL"
"""What a recorded database runs in: readers read while the writers write."""
ADDED_COLUMNS = {"loops": "INTEGER", "samples_taken": "INTEGER"}
"""The trials' columns added since the first layout, with their types."""
TRIALS_TABLE_INFO = "PRAGMA table_info(trials)"
"""One row per column of the trials table; the name is its second field."""

SAMPLES_TABLE_INFO = "PRAGMA table_info(samples)"
"""One row per column of the samples table; the name is its second field."""
INSERT_TRIAL = f"INSERT INTO trials VALUES ({','.join('?' * len(TRIAL_FIELDS))})"
"""Parameters: a TrialRow."""
END_TRIAL = (
    "UPDATE trials SET status = ?, ended_at = ?, metrics_json = ?, samples_taken = ? WHERE id = ?"
)
"""Parameters: status, ended_at (Unix time, s), metrics_json, samples_taken, trial id."""
SAMPLES_PER_INSERT = 20
"""Samples inserted by one statement: SQLite's work per row is the same, the binding's and the
statements' less (measured in docs/recording.md)."""


@functools.cache
def insert_samples(rows: int) -> str:
    """The INSERT of `rows` samples in one statement. Parameters, row after row: trial id, k,
    then one value per name in SAMPLE_COLUMNS."""
    row = f"({', '.join('?' * (2 + len(SAMPLE_COLUMNS)))})"
    return f"INSERT INTO samples VALUES {', '.join([row] * rows)}"


LAST_TRIAL_ID = "SELECT COALESCE(MAX(id), 0) FROM trials"


def select_trials(present: set[str], where: str = "") -> str:
    """The trials' rows in TRIAL_FIELDS order (NULL for a column the table does not have yet,
    `present` being those it has), in id order, with the condition `where` if given."""
    fields = ", ".join(name if name in present else f"NULL AS {name}" for name in TRIAL_FIELDS)
    return f"SELECT {fields} FROM trials {f'WHERE {where} ' if where else ''}ORDER BY id"


SET_LOOPS = "UPDATE trials SET loops = ? WHERE id = ?"
SET_SAMPLES_TAKEN = "UPDATE trials SET samples_taken = ? WHERE id = ?"
SET_METRICS = "UPDATE trials SET metrics_json = ? WHERE id = ?"
COUNT_SAMPLES = "SELECT COUNT(*) FROM samples WHERE trial_id = ?"
SELECT_SAMPLES = (
    "SELECT "
    + ", ".join(f'"{name}"' for name in SAMPLE_COLUMNS)
    + " FROM samples WHERE trial_id = ? ORDER BY k"
)
"""A trial's samples in SAMPLE_COLUMNS order, in k order. Parameter: trial id."""

# The backup and the check (app.recording.maintenance) -------------------------------------
START_READ = "SELECT COUNT(*) FROM sqlite_master"
"""A first read: inside BEGIN, it fixes the state of the database the transaction reads."""
JOURNAL_MODE = "PRAGMA journal_mode"
SINGLE_FILE = "PRAGMA journal_mode=DELETE"
"""A copy as one file, without a WAL beside it (the backup copies the source's WAL mode)."""
INTEGRITY_CHECK = "PRAGMA integrity_check"
"""One row 'ok', or one row per problem found."""
COUNT_TRIALS = "SELECT COUNT(*) FROM trials"
COUNT_ROWS = "SELECT COUNT(*) FROM samples"
SAMPLE_INDICES = (
    "SELECT trial_id, COUNT(*), COUNT(DISTINCT k), MIN(k), MAX(k) FROM samples GROUP BY trial_id"
)
"""Per trial id of the samples table: its rows, its distinct k, its first and last k."""
