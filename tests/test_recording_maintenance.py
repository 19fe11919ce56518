"""`pbsc db backup` and `pbsc db check` (app/recording/maintenance.py): backups of a real demo's
database taken while a trial records are whole, sound and a prefix of the recording; the check
names each problem of a damaged copy; bad input is refused by name, with exit status 2."""

from __future__ import annotations

import shutil
import sqlite3
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import running_demo, wait_until

from app.cli import main
from app.loop.samples import SAMPLE_COLUMNS
from app.recording.reader import Reader
from app.recording.recorder import Recorder
from controller import Circle

CIRCLE = Circle((0.5, 0.0, 0.5), 0.05)
BACKUPS = 3
"""Backups taken while the demo's trial records."""
ROWS_BETWEEN = 700
"""Rows (0.7 s of the trial) the live database gains before each backup: the three backups and
the check are done well within the 15 s an autopilot trial records."""


def pbsc(*args: str | Path) -> subprocess.CompletedProcess[str]:
    """`pbsc ARGS` in a process of its own, as an operator runs it beside the demo."""
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *map(str, args)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def integrity(db: Path) -> list[str]:
    with closing(sqlite3.connect(db)) as conn:
        return [line for (line,) in conn.execute("PRAGMA integrity_check")]


def rows_of(db: Path, trial_id: int) -> int:
    with Reader(db) as reader:
        return reader.sample_count(trial_id)


@pytest.mark.slow
def test_backups_while_a_trial_records_are_sound_prefixes_of_it(tmp_path, capsys):
    backups: list[Path] = []
    with (
        running_demo(tmp_path / "data") as demo,
        httpx.Client(base_url=demo.base, timeout=30) as http,
    ):
        session = http.post("/api/sessions", json={"autopilot": True}).json()["id"]
        trial = http.post(f"/api/sessions/{session}/trial", json={"action": "start"}).json()
        trial_id = int(trial["trial_id"])
        for i in range(BACKUPS):
            before = rows_of(backups[-1], trial_id) if backups else 0
            wait_until(
                lambda b=before: rows_of(demo.db, trial_id) >= b + ROWS_BETWEEN,
                120, f"the live database {ROWS_BETWEEN} rows past backup {i}",
            )  # fmt: skip
            backups.append(tmp_path / f"backup-{i}.sqlite3")
            done = pbsc("db", "backup", backups[-1], "--db", demo.db)
            assert done.returncode == 0, done.stderr
            assert done.stdout.startswith(f"wrote {backups[-1]}: ") and "1 trials" in done.stdout
        capsys.readouterr()
        assert main(["db", "check", str(demo.db)]) == 0
        assert capsys.readouterr().out.startswith("ok: 1 trials, ")
        # still running after the live check: the trial recorded all along
        assert http.get(f"/api/sessions/{session}/state").json()["trial_status"] == "running"

    with Reader(demo.db) as reader:
        recorded = reader.samples(trial_id)
        (ended,) = reader.trials()
    assert ended.status == "stopped" and ended.samples_taken == len(recorded)
    assert main(["db", "check", str(demo.db)]) == 0
    counts = []
    for path in backups:
        assert integrity(path) == ["ok"]
        checked = pbsc("db", "check", path)
        assert checked.returncode == 0, checked.stdout
        assert not list(tmp_path.glob(f"{path.name}?*")), "a .tmp, -wal or -journal left"
        with Reader(path) as reader:
            (copied,) = reader.trials()
            rows = reader.samples(trial_id)
        assert copied.status == "running" and copied.samples_taken is None
        assert checked.stdout == f"ok: 1 trials, {len(rows)} rows\n"
        np.testing.assert_array_equal(rows, recorded[: len(rows)])
        counts.append(len(rows))
    assert counts == sorted(counts) and counts[0] >= ROWS_BETWEEN, counts
    assert counts[-1] - counts[0] >= (BACKUPS - 1) * ROWS_BETWEEN, counts


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A database of two ended trials (1000 and 1100 rows) and one still running (1200)."""
    db = tmp_path_factory.mktemp("db") / "pbsc.sqlite3"
    recorder = Recorder(db)
    rng = np.random.default_rng(0)
    for n, ends in ((1000, True), (1100, True), (1200, False)):
        trial_id = recorder.begin_trial(
            "s0", "V01", "dominant", "shared", {"v_max": 0.2}, CIRCLE.as_dict()
        )
        rows = rng.standard_normal((n, len(SAMPLE_COLUMNS)))
        rows[:, 0] = 0.001 * np.arange(1, n + 1)
        for i in range(0, n, 100):
            recorder.append(trial_id, rows[i : i + 100])
        if ends:
            recorder.end_trial(trial_id, "completed", CIRCLE)
    assert recorder.flush()
    recorder.close()
    return db


def damaged(recorded: Path, tmp_path: Path, *statements: str) -> Path:
    """A copy of `recorded` with `statements` run on it."""
    copy = tmp_path / "copy.sqlite3"
    shutil.copy(recorded, copy)
    with closing(sqlite3.connect(copy)) as conn:
        for statement in statements:
            conn.execute(statement)
        conn.commit()
    return copy


def test_a_sound_database_checks_ok(recorded, capsys):
    assert main(["db", "check", str(recorded)]) == 0
    assert capsys.readouterr().out == "ok: 3 trials, 3300 rows\n"


def test_check_names_lost_rows_and_gaps_of_an_ended_trial(recorded, tmp_path, capsys):
    copy = damaged(recorded, tmp_path, "DELETE FROM samples WHERE trial_id = 2 AND k >= 1050 - 1")
    capsys.readouterr()
    assert main(["db", "check", str(copy)]) == 1
    assert capsys.readouterr().out == "trial 2: 1100 samples taken, 1049 rows\n"
    copy.unlink()
    copy = damaged(recorded, tmp_path, "DELETE FROM samples WHERE trial_id = 1 AND k IN (3, 500)")
    assert main(["db", "check", str(copy)]) == 1
    assert capsys.readouterr().out.splitlines() == [
        "trial 1: 1000 samples taken, 998 rows",
        "trial 1: 2 k missing from 0..999 (998 rows)",
    ]


def test_check_names_orphan_rows_and_duplicates_in_a_running_trial(recorded, tmp_path, capsys):
    copy = damaged(
        recorded, tmp_path,
        "INSERT INTO samples (trial_id, k) VALUES (7, 0), (7, 1), (7, 2)",
        "INSERT INTO samples SELECT * FROM samples WHERE trial_id = 3 AND k < 5",
    )  # fmt: skip
    capsys.readouterr()
    assert main(["db", "check", str(copy)]) == 1
    assert capsys.readouterr().out.splitlines() == [
        "trial 3: 5 duplicate k (1205 rows, 1200 distinct k)",
        "samples: 3 rows of trial 7, which has no trials row",
    ]


def test_check_reports_what_integrity_check_finds(recorded, tmp_path, capsys):
    index = "UPDATE sqlite_master SET sql = '{}' WHERE name = 'samples_by_trial'".format(
        "CREATE INDEX samples_by_trial ON samples(k, trial_id)"
    )  # the index no longer the one its entries were made for
    copy = damaged(recorded, tmp_path, "PRAGMA writable_schema = ON", index)
    capsys.readouterr()
    assert main(["db", "check", str(copy)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "integrity_check: row 1 missing from index samples_by_trial", lines[:3]
    copy.unlink()
    copy = damaged(recorded, tmp_path)
    with closing(sqlite3.connect(copy)) as conn:
        (root,) = conn.execute(
            "SELECT rootpage FROM sqlite_master WHERE name = 'samples_by_trial'"
        ).fetchone()
        (page_size,) = conn.execute("PRAGMA page_size").fetchone()
    with open(copy, "r+b") as file:  # the index's root page overwritten: integrity_check fails
        file.seek((root - 1) * page_size)
        file.write(b"\xff" * page_size)
    assert main(["db", "check", str(copy)]) == 1
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "integrity_check: database disk image is malformed", lines


def test_check_refuses_a_file_that_is_no_database_by_name(tmp_path, capsys):
    garbage = tmp_path / "garbage.sqlite3"
    garbage.write_bytes(b"not a database, " * 1000)
    assert main(["db", "check", str(garbage)]) == 2
    printed = capsys.readouterr()
    assert (
        printed.out == "" and printed.err == f"pbsc db check: {garbage}: file is not a database\n"
    )
    assert main(["db", "check", str(tmp_path / "none.sqlite3")]) == 2
    assert f"{tmp_path / 'none.sqlite3'}: no such file" in capsys.readouterr().err
    empty = tmp_path / "empty.sqlite3"
    sqlite3.connect(empty).close()
    assert main(["db", "check", str(empty)]) == 2
    assert "not a pbsc database" in capsys.readouterr().err


def test_backup_copies_and_refuses_an_existing_out_or_a_missing_db(recorded, tmp_path, capsys):
    out = tmp_path / "backup.sqlite3"
    assert main(["db", "backup", str(out), "--db", str(recorded)]) == 0
    size = out.stat().st_size
    assert capsys.readouterr().out == f"wrote {out}: {size} bytes, 3 trials, 3300 rows\n"
    assert integrity(out) == ["ok"] and main(["db", "check", str(out)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["backup.sqlite3"]

    out.write_bytes(b"keep me")
    capsys.readouterr()
    assert main(["db", "backup", str(out), "--db", str(recorded)]) == 2
    assert capsys.readouterr().err == (
        f"pbsc db backup: {out}: exists (--force replaces it)\n"
    )  # fmt: skip
    assert out.read_bytes() == b"keep me"
    assert main(["db", "backup", str(out), "--db", str(recorded), "--force"]) == 0
    assert out.stat().st_size == size and integrity(out) == ["ok"]

    missing = tmp_path / "none.sqlite3"
    assert main(["db", "backup", str(tmp_path / "b.sqlite3"), "--db", str(missing)]) == 2
    assert capsys.readouterr().err == f"pbsc db backup: --db {missing}: no such file\n"
    nowhere = tmp_path / "no-folder" / "b.sqlite3"
    assert main(["db", "backup", str(nowhere), "--db", str(recorded)]) == 2
    assert f"no folder {nowhere.parent}" in capsys.readouterr().err
    assert main(["db", "backup", str(recorded), "--db", str(recorded), "--force"]) == 2
    assert "would overwrite the database --db" in capsys.readouterr().err
    garbage = tmp_path / "garbage.sqlite3"
    garbage.write_bytes(b"not a database, " * 1000)
    assert main(["db", "backup", str(tmp_path / "g.sqlite3"), "--db", str(garbage)]) == 2
    assert f"{garbage}: file is not a database" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["backup.sqlite3", "garbage.sqlite3"]


def test_backup_never_removes_the_database_it_copies(recorded, tmp_path, capsys):
    """OUT.tmp, the file the copy is written to first, named as the database: refused, and the
    database kept."""
    db = tmp_path / "pbsc.sqlite3.tmp"
    shutil.copy(recorded, db)
    assert main(["db", "backup", str(tmp_path / "pbsc.sqlite3"), "--db", str(db)]) == 2
    assert "would overwrite the database --db" in capsys.readouterr().err
    assert db.read_bytes() == recorded.read_bytes()
