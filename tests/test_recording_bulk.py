"""The bulk read of a trial's samples (app/recording/bulk.py): the values SQLite holds, exactly,
through the SQLite library `sqlite3` uses, so that one process can write and read a database
at once without corrupting it."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from app.recording.bulk import ROWS_AT_ONCE, read_floats
from app.recording.reader import Reader, ReadError


def _database(path, rows: list[tuple]) -> None:
    with sqlite3.connect(path) as db:
        db.execute("PRAGMA journal_mode=WAL")
        db.execute("CREATE TABLE t(id INTEGER, k INTEGER, a REAL, b REAL)")
        db.executemany("INSERT INTO t VALUES (?, ?, ?, ?)", rows)


def test_values_come_back_bit_for_bit_nulls_as_nan_over_several_blocks(tmp_path):
    special = [0.0, 5e-324, np.inf, -np.inf, 1e308, 0.1, None]
    rows = [(1, k, special[k % len(special)], k * 1.5) for k in range(2 * ROWS_AT_ONCE + 3)]
    rows += [(2, 0, 9.0, 9.0)]
    _database(tmp_path / "db", rows)

    got = read_floats(str(tmp_path / "db"), "SELECT a, b FROM t WHERE id = ? ORDER BY k", 1)

    with sqlite3.connect(tmp_path / "db") as db:
        expected = np.array(
            db.execute("SELECT a, b FROM t WHERE id = 1 ORDER BY k").fetchall(), float
        )
    assert got.shape == (2 * ROWS_AT_ONCE + 3, 2) and got.dtype == np.float64
    assert got.tobytes() == expected.tobytes()  # the subnormal and the infinities included
    assert np.isnan(got[6::7, 0]).all() and not np.isnan(np.delete(got[:, 0], np.s_[6::7])).any()
    assert read_floats(str(tmp_path / "db"), "SELECT a FROM t WHERE id = ?", 3).shape == (0, 1)


def test_sqlites_own_message_when_the_query_or_the_file_is_wrong(tmp_path):
    _database(tmp_path / "db", [])
    with pytest.raises(sqlite3.OperationalError, match="no such column: c"):
        read_floats(str(tmp_path / "db"), "SELECT c FROM t WHERE id = ?", 1)
    with pytest.raises(sqlite3.OperationalError, match="unable to open database file"):
        read_floats(str(tmp_path / "missing"), "SELECT 1 WHERE ? = 1", 1)
    with pytest.raises(ReadError, match="no such table: samples"), Reader(tmp_path / "db") as db:
        db.samples(1)


STRESS = textwrap.dedent(
    """
    import sqlite3, sys, threading, time
    import numpy as np
    from app.loop.samples import SAMPLE_COLUMNS
    from app.recording.reader import Reader
    from app.recording.schema import SCHEMA

    path, seconds = sys.argv[1], float(sys.argv[2])
    with sqlite3.connect(path) as db:
        db.execute("PRAGMA journal_mode=WAL")
        db.executescript(SCHEMA)
        row = [1.0] * len(SAMPLE_COLUMNS)
        db.executemany(f"INSERT INTO samples VALUES (1, ?{', ?' * len(row)})",
                       [(k, *row) for k in range(4000)])
    end = time.monotonic() + seconds
    failures = []

    def write():  # as the servers' participant store writes beside the downloads
        db = sqlite3.connect(path, isolation_level=None, timeout=5)
        k = 0
        while time.monotonic() < end:
            db.execute("BEGIN")
            db.executemany(f"INSERT INTO samples VALUES (2, ?{', ?' * len(row)})",
                           [(k + i, *row) for i in range(200)])
            db.execute("COMMIT")
            k += 200

    def read(count, expected):
        while time.monotonic() < end:
            try:
                with Reader(path) as reader:
                    got = count(reader)
                assert got == expected, got
            except Exception as error:
                failures.append(repr(error))

    counts = [
        (lambda r: len(r.samples(1)), 4000),
        (lambda r: r.samples_table(1).num_rows, 4000),
        (lambda r: sum(block.count("\\n") for block in r.samples_csv(1, 1000)), 4001),
        (lambda r: len(r.trials()), 0),
    ]
    threads = [threading.Thread(target=write)] + [
        threading.Thread(target=read, args=pair) for pair in counts * 2
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    print(len(failures), failures[:3])
    sys.exit(1 if failures else 0)
    """
)


@pytest.mark.slow
def test_one_process_writing_and_reading_at_once_reads_every_row_and_corrupts_nothing(tmp_path):
    """Reading the samples through a second copy of SQLite (ADBC's driver, before) in the
    process that writes made the writer's commits fail ('database disk image is malformed')
    and then killed the process with a bus error within seconds."""
    done = subprocess.run(
        [sys.executable, "-c", STRESS, str(tmp_path / "db"), "8"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    with sqlite3.connect(tmp_path / "db") as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
