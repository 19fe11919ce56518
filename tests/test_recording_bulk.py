"""The samples in bulk (app/recording/bulk.py): the read gives the values SQLite holds, exactly,
and the writer's connection stores a block of rows exactly as `sqlite3`'s `executemany` does,
both through the SQLite library `sqlite3` uses, so that one process can write and read a
database at once without corrupting it."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from app.loop.samples import SAMPLE_COLUMNS
from app.recording.bulk import ROWS_AT_ONCE, Database, read_floats
from app.recording.reader import Reader, ReadError
from app.recording.recorder import open_database
from app.recording.schema import SAMPLES_PER_INSERT, insert_samples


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


SPECIAL = [0.0, -0.0, 5e-324, np.inf, -np.inf, np.nan, 1e308, 0.1, 1.0, 2.0**53, -7.25]
"""Values whose storage could differ: signed zeros, a subnormal, the infinities, NaN (NULL), an
integral REAL, the largest integer a float holds exactly."""


def _stored(path) -> list[tuple[str, ...]]:
    """Every sample row as `typeof` and `repr` of each column (exact for floats)."""
    columns = ", ".join(["trial_id", "k", *(f'"{name}"' for name in SAMPLE_COLUMNS)])
    with sqlite3.connect(path) as db:
        rows = db.execute(f"SELECT {columns} FROM samples ORDER BY trial_id, k").fetchall()
        types = db.execute(
            f"SELECT {', '.join(f'typeof({c})' for c in columns.split(', '))} "
            "FROM samples ORDER BY trial_id, k"
        ).fetchall()
    return [tuple(map(repr, row)) + kinds for row, kinds in zip(rows, types, strict=True)]


def test_the_writers_connection_stores_each_block_as_executemany_does(tmp_path):
    """Blocks of no row, of fewer than SAMPLES_PER_INSERT, of exactly so many and of more, each
    following the one before in k, for two trials; against `executemany` of one row a statement
    with the trial id and k as integers."""
    rng = np.random.default_rng(7)
    sizes = [0, 1, SAMPLES_PER_INSERT - 1, SAMPLES_PER_INSERT, SAMPLES_PER_INSERT + 1, 45, 200]
    blocks = []
    for trial_id in (3, 12):
        k0 = 0
        for n in sizes:
            rows = rng.normal(size=(n, len(SAMPLE_COLUMNS)))
            rows.flat[: min(rows.size, len(SPECIAL))] = SPECIAL[: rows.size]
            blocks.append((trial_id, k0, rows))
            k0 += n
    compiled, reference = tmp_path / "compiled.db", tmp_path / "reference.db"
    for path in (compiled, reference):
        open_database(path)
    db = Database(str(compiled))
    db.execute("BEGIN IMMEDIATE")
    assert db.in_transaction
    for trial_id, k0, rows in blocks:
        db.insert_rows(trial_id, k0, rows)
    db.execute("COMMIT")
    assert not db.in_transaction
    db.close()
    db.close()  # idempotent
    with sqlite3.connect(reference) as py:
        for trial_id, k0, rows in blocks:
            params = [(trial_id, k0 + i, *row) for i, row in enumerate(rows.tolist())]
            py.executemany(insert_samples(1), params)

    got, expected = _stored(compiled), _stored(reference)
    assert len(got) == 2 * sum(sizes) and got == expected
    values, kinds = got[0][: 2 + len(SAMPLE_COLUMNS)], got[0][2 + len(SAMPLE_COLUMNS) :]
    assert kinds[:2] == ("integer", "integer") and {"real", "null"} <= set(kinds)
    assert {"5e-324", "inf", "-inf", "None"} <= set(values)  # -0.0 reads back 0.0 either way


def test_the_writers_connection_binds_the_trials_and_gives_sqlites_message(tmp_path):
    open_database(tmp_path / "db")
    db = Database(str(tmp_path / "db"))
    db.execute("INSERT INTO trials(id, session_id, started_at, loops) VALUES (?, ?, ?, ?)",
               (4, "s é", 1.5, None))  # fmt: skip
    assert db.value("SELECT COUNT(*) FROM trials WHERE session_id = 's é' AND loops IS NULL") == 1
    with sqlite3.connect(tmp_path / "db") as py:
        assert db.value("PRAGMA page_size") == py.execute("PRAGMA page_size").fetchone()[0]
    with pytest.raises(sqlite3.OperationalError, match="no such table: absent"):
        db.execute("SELECT * FROM absent")
    with pytest.raises(sqlite3.OperationalError, match="gave no row"):
        db.value("SELECT 1 WHERE 0")
    with pytest.raises(TypeError, match="parameter 1 is a bytes"):
        db.execute("SELECT ?", (b"x",))
    db.execute(f"PRAGMA max_page_count = {db.value('PRAGMA page_count')}")
    db.execute("BEGIN IMMEDIATE")
    with pytest.raises(sqlite3.OperationalError, match="database or disk is full"):
        db.insert_rows(4, 0, np.ones((400, len(SAMPLE_COLUMNS))))
    db.close()
    with pytest.raises(sqlite3.OperationalError, match="unable to open database file"):
        Database(str(tmp_path / "no" / "such" / "folder" / "db"))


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
