"""Read-only access to a recorded database, for the live API, the study's `--db` report and the
soak's sample checks: they all read through `Reader`, so the SQL lives here and in the schema.

A `Reader` opens the file read-only (WAL lets it read while the writer process writes) and turns
every SQLite error into a `ReadError` naming the file.
"""

from __future__ import annotations

import json
import math
import sqlite3
import sys
from collections.abc import Callable, Iterator
from contextlib import closing, contextmanager
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import TypeVar

import numpy as np
import pyarrow as pa

from app.loop.samples import SAMPLE_COLUMNS
from app.loop.trial import TRIAL_LOOPS
from app.recording.bulk import read_floats
from app.recording.protocol_schema import (
    HAS_TABLE,
    SELECT_ANSWERS,
    SELECT_PARTICIPANTS,
    SELECT_PROTOCOL_LOOPS,
    SELECT_PROTOCOL_TRIALS,
    SELECT_WITHDRAWALS,
    AnswerRow,
    ParticipantRow,
    ProtocolTrialRow,
    WithdrawalRow,
)
from app.recording.schema import (
    COUNT_SAMPLES,
    SELECT_SAMPLES,
    TRIALS_TABLE_INFO,
    TrialRow,
    select_trials,
)
from controller import LawParams
from controller.errors import PbscError
from controller.metrics import MetricParams

_MAX_FLOAT = repr(sys.float_info.max)
Row = TypeVar("Row")
"""A table's row type (a NamedTuple of app.recording.protocol_schema or schema)."""


class ReadError(PbscError):
    """The database at `path` cannot be read; `reason` is SQLite's."""

    def __init__(self, path: str | FilePath, reason: Exception) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


@dataclass(frozen=True, slots=True)
class SampleBounds:
    """Aggregates over one trial's recorded samples: their speed, joint margins and finiteness."""

    trial_id: int
    session_id: str
    samples: int
    """Samples of the trial."""
    v_s_max: float
    """Largest |v_s| (m/s; 0 without samples)."""
    v_s_over: int
    """Samples with |v_s| > v_max + v_tol, v_max the trial's own (its params_json)."""
    q_margin: float
    """Smallest distance of a joint inside its limits (rad; negative beyond; inf without
    samples)."""
    q_outside: int
    """Samples with a joint beyond its limits by more than q_tol."""
    nonfinite: int
    """Samples with a NaN (SQLite stores it as NULL) or an infinity in any column."""


def read_samples(db: sqlite3.Connection, trial_id: int) -> np.ndarray:
    """A trial's rows (N, len(SAMPLE_COLUMNS)) in k order, on any connection."""
    rows = db.execute(SELECT_SAMPLES, (trial_id,)).fetchall()
    return np.array(rows, dtype=float).reshape(-1, len(SAMPLE_COLUMNS))


def read_trials(db: sqlite3.Connection, where: str = "", *params: object) -> list[TrialRow]:
    """The trials' rows (those matching `where`, with `params`), in id order, on any connection.
    A trial recorded before pbsc stored its loops gets its participant's loops per trial if it
    was a protocol trial, else TRIAL_LOOPS, the only loops a trial could have outside the
    protocol then."""
    present = {row[1] for row in db.execute(TRIALS_TABLE_INFO)}
    rows = [TrialRow(*row) for row in db.execute(select_trials(present, where), params)]
    if all(row.loops is not None for row in rows):
        return rows
    protocol = dict(
        db.execute(SELECT_PROTOCOL_LOOPS).fetchall()
        if db.execute(HAS_TABLE, ("protocol_trials",)).fetchone()
        else []
    )
    return [
        row if row.loops is not None else row._replace(loops=protocol.get(row.id, TRIAL_LOOPS))
        for row in rows
    ]


def metric_params(trial: TrialRow) -> MetricParams:
    """The metrics' choices for `trial`: its loops (the first discarded) and its law's input
    threshold (IL and Command Variation count |f| above it); every reader judges a trial with
    these. Raises ValueError (ParameterError) if its params_json is not a law's."""
    law = LawParams.from_dict(json.loads(trial.params_json or "{}"))
    return MetricParams(loops=trial.loops or TRIAL_LOOPS, input_threshold=law.input_threshold)


def read_rows(
    db: sqlite3.Connection, table: str, sql: str, row: Callable[..., Row], *params: object
) -> list[Row]:
    """`sql`'s rows as `row` records; none if `table` does not exist (a database without
    participants has no study tables, app.recording.protocol_schema)."""
    if db.execute(HAS_TABLE, (table,)).fetchone() is None:
        return []
    return [row(*values) for values in db.execute(sql, params)]


class Reader:
    """A read-only connection to the database at `db_path`; close it (or use it in `with`)."""

    def __init__(self, db_path: str | FilePath) -> None:
        self.db_path = db_path
        with self._errors():
            self._db = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)

    def __enter__(self) -> Reader:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def close(self) -> None:
        self._db.close()

    def trials(self) -> list[TrialRow]:
        """Every trial's row, in id order."""
        with self._errors():
            return read_trials(self._db)

    def trial(self, trial_id: int) -> TrialRow | None:
        """One trial's row, or None if there is no such trial."""
        with self._errors():
            rows = read_trials(self._db, "id = ?", trial_id)
        return rows[0] if rows else None

    def sample_count(self, trial_id: int) -> int:
        with self._errors():
            (count,) = self._db.execute(COUNT_SAMPLES, (trial_id,)).fetchone()
        return count

    def samples(self, trial_id: int) -> np.ndarray:
        """A trial's rows (N, len(SAMPLE_COLUMNS)) in k order (NaN where SQLite holds NULL), read
        in one pass by compiled code (app.recording.bulk), several times faster than rows of
        Python floats (docs/recording.md)."""
        with self._errors():
            return read_floats(str(self.db_path), SELECT_SAMPLES, trial_id)

    def samples_table(self, trial_id: int) -> pa.Table:
        """A trial's samples as a pyarrow Table, one float64 column per name of SAMPLE_COLUMNS."""
        columns = np.ascontiguousarray(self.samples(trial_id).T)
        arrays = [  # from the numbers' buffers: `pa.array` would import pandas at first use
            pa.Array.from_buffers(pa.float64(), len(column), [None, pa.py_buffer(column)])
            for column in columns
        ]
        return pa.Table.from_arrays(arrays, names=list(SAMPLE_COLUMNS))

    def samples_csv(self, trial_id: int, block: int) -> Iterator[str]:
        """A trial's samples as CSV text (header SAMPLE_COLUMNS; floats exact, repr), in blocks
        of `block` rows: the rows it has now, read before the first block is given, so that a
        download is never cut by a read failing halfway and every copy of a trial is the same,
        even while it records; this reader is closed now."""
        with closing(self):
            rows = self.samples(trial_id)
        return _csv_blocks(rows, block)

    def participants(self) -> list[ParticipantRow]:
        """Every participant, in id order (none in a database without the study's tables)."""
        with self._errors():
            return read_rows(self._db, "participants", SELECT_PARTICIPANTS, ParticipantRow)

    def protocol_trials(self) -> list[ProtocolTrialRow]:
        """Every trial run as a protocol step, in trial id order."""
        with self._errors():
            return read_rows(self._db, "protocol_trials", SELECT_PROTOCOL_TRIALS, ProtocolTrialRow)

    def answers(self) -> list[AnswerRow]:
        """Every questionnaire answer (or explicit skip), in the order given."""
        with self._errors():
            return read_rows(self._db, "answers", SELECT_ANSWERS, AnswerRow)

    def withdrawals(self) -> list[WithdrawalRow]:
        """The log of withdrawals, oldest first."""
        with self._errors():
            return read_rows(self._db, "withdrawals", SELECT_WITHDRAWALS, WithdrawalRow)

    def sample_bounds(
        self, lower: np.ndarray, upper: np.ndarray, v_tol: float, q_tol: float
    ) -> list[SampleBounds]:
        """Each trial's `SampleBounds`, in id order, against |v_s| <= v_max + v_tol (m/s, v_max
        each trial's own) and lower - q_tol <= q <= upper + q_tol (rad, (7,) each)."""
        sql = _bounds_sql(lower, upper, q_tol)
        out = []
        for trial in self.trials():
            v_max = json.loads(trial.params_json or "{}")["v_max"]
            with self._errors():
                count, v2_max, v_over, margin, outside, nonfinite = self._db.execute(
                    sql, ((v_max + v_tol) ** 2, trial.id)
                ).fetchone()
            out.append(SampleBounds(
                trial.id, trial.session_id, samples=count,
                v_s_max=math.sqrt(v2_max) if v2_max is not None else 0.0,
                v_s_over=int(v_over),
                q_margin=margin if margin is not None else math.inf,
                q_outside=int(outside), nonfinite=int(nonfinite),
            ))  # fmt: skip
        return out

    @contextmanager
    def _errors(self) -> Iterator[None]:
        try:
            yield
        except sqlite3.Error as error:
            raise ReadError(self.db_path, error) from None


def _csv_blocks(rows: np.ndarray, block: int) -> Iterator[str]:
    """Reader.samples_csv's text of `rows`, the header first."""
    yield ",".join(SAMPLE_COLUMNS) + "\n"
    for start in range(0, len(rows), block):
        yield "".join(
            ",".join(map(repr, row)) + "\n" for row in rows[start : start + block].tolist()
        )


def _bounds_sql(lower: np.ndarray, upper: np.ndarray, q_tol: float) -> str:
    """One aggregate over a trial's samples (parameters: (v_max + v_tol)^2 in m^2/s^2, trial
    id); the limits are inlined as exact float literals."""
    v2 = " + ".join(f'"v_s{axis}" * "v_s{axis}"' for axis in "xyz")
    joints = [
        (f'"q{i}"', float(lo), float(hi))
        for i, (lo, hi) in enumerate(zip(lower, upper, strict=True), 1)
    ]
    margin = ", ".join(f"{q} - {lo!r}, {hi!r} - {q}" for q, lo, hi in joints)
    outside = " OR ".join(f"{q} < {lo - q_tol!r} OR {q} > {hi + q_tol!r}" for q, lo, hi in joints)
    nonfinite = " OR ".join(f'"{c}" IS NULL OR abs("{c}") > {_MAX_FLOAT}' for c in SAMPLE_COLUMNS)
    return (
        f"SELECT COUNT(*), MAX({v2}), TOTAL({v2} > ?), MIN(min({margin})), TOTAL({outside}), "
        f"TOTAL({nonfinite}) FROM samples WHERE trial_id = ?"
    )
