"""Recorded trials as Parquet: one file of samples per trial and one table of the trials.

    pbsc export --db data/pbsc.sqlite3 --out DIR               # every trial
    pbsc export --db data/pbsc.sqlite3 --out DIR --trial 3 7   # trials 3 and 7

DIR/trials.parquet holds one row per trial with the columns of the trials table (in order, the
params, path and metrics as their JSON text); DIR/trial-ID.parquet holds a trial's samples in k
order, one float64 column per name of SAMPLE_COLUMNS: the columns and values of its CSV
(`GET /api/trials/ID/samples.csv`), exactly. Files are zstd-compressed. The rows are read through
`Reader` (into Arrow in one pass), so the SQL stays in the schema.
"""

from __future__ import annotations

import argparse
import io
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from app.recording.reader import Reader, ReadError
from app.recording.schema import TRIAL_FIELDS, TrialRow

TRIALS_FILE = "trials.parquet"
COMPRESSION = "zstd"


def trial_file(trial_id: int) -> str:
    """The name of a trial's samples file in an export folder."""
    return f"trial-{trial_id}.parquet"


def trials_table(rows: Sequence[TrialRow]) -> Any:
    """The trials' rows as a pyarrow Table with the trials table's columns and SQLite's types
    (INTEGER as int64, REAL as float64, TEXT as string; NULL as null)."""
    types = {
        "id": pa.int64(), "started_at": pa.float64(), "ended_at": pa.float64(),
        "loops": pa.int64(), "samples_taken": pa.int64(),
    }  # fmt: skip
    schema = pa.schema([(name, types.get(name, pa.string())) for name in TRIAL_FIELDS])
    return pa.Table.from_pylist([row._asdict() for row in rows], schema=schema)


def parquet_bytes(table: Any) -> bytes:
    """`table` as the bytes of a zstd-compressed Parquet file."""
    buffer = io.BytesIO()
    pq.write_table(table, buffer, compression=COMPRESSION)
    return buffer.getvalue()


def export(db: Path, out: Path, trial_ids: Sequence[int] | None = None) -> list[Path]:
    """Write the trials `trial_ids` (None: every trial) of the database `db` to the folder
    `out` (made if missing); the files written, the trials table first.

    Raises:
        ReadError: the database cannot be read.
        KeyError: a trial id that is not in the database (the message names it).
    """
    with Reader(db) as reader:
        rows = reader.trials()
        known = {row.id: row for row in rows}
        if trial_ids is not None:
            missing = [i for i in trial_ids if i not in known]
            if missing:
                raise KeyError(f"--trial: no trial {', '.join(map(str, missing))} in {db}")
            rows = [known[i] for i in dict.fromkeys(trial_ids)]
        out.mkdir(parents=True, exist_ok=True)
        written = [out / TRIALS_FILE]
        pq.write_table(trials_table(rows), written[0], compression=COMPRESSION)
        for row in rows:
            written.append(out / trial_file(row.id))
            pq.write_table(reader.samples_table(row.id), written[-1], compression=COMPRESSION)
    return written


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--db", type=Path, required=True, metavar="FILE", help="a database the live app recorded"
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument(
        "--trial", type=int, nargs="+", metavar="ID", help="only these trials (default: every one)"
    )


def run(args: argparse.Namespace) -> int:
    if not args.db.is_file():
        print(f"pbsc export: --db {args.db}: no such file", file=sys.stderr)
        return 2
    try:
        written = export(args.db, args.out, args.trial)
    except (ReadError, KeyError) as error:
        print(f"pbsc export: {error.args[0] if isinstance(error, KeyError) else error}",
              file=sys.stderr)  # fmt: skip
        return 2
    print(f"wrote {len(written) - 1} trial(s) and {written[0]}")
    return 0
