"""A consistent backup of the database while the demo records into it, and a check of a database.

    pbsc db backup OUT.sqlite3 [--db data/pbsc.sqlite3] [--force]
    pbsc db check data/pbsc.sqlite3

`backup` copies the database with SQLite's online backup API, in steps of BACKUP_PAGES pages.
The copy is one state of the database, the one of its start: the source connection holds one
read transaction across the steps (in WAL mode, which the recorder sets, that blocks no writer:
the writer process goes on committing every 0.2 s, into the WAL, which grows until the backup
ends). Without it, SQLite restarts a stepped backup whenever another process commits, so a
backup of a database that is being recorded would never end. The copy is written to OUT.tmp,
made a single file (journal mode DELETE), synced, then renamed to OUT: a cut backup leaves
OUT.tmp, never an OUT that looks whole. An existing OUT is kept unless --force.

`check` reads the database in one read transaction (so a trial that ends meanwhile cannot look
short) and prints one line per problem: what `PRAGMA integrity_check` finds; an ended trial whose
rows are not the samples it took (`samples_taken`, set when it ends; rows lost to a full disk
show here); a trial whose sample indices k are not 0..n-1, each once; rows of a trial that has no
trials row. A trial still 'running' may be recording now: only its indices are checked.

Exit status: 0 done (backup) or clean (check, "ok: N trials, M rows"); 1 problems found, or the
copy could not be written; 2 bad input (no such --db, OUT exists, OUT's folder missing, a file
that is not a readable pbsc database), with one line naming it on stderr.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import sys
import time
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path

from app.recording.reader import ReadError, read_trials
from app.recording.schema import (
    COUNT_ROWS,
    COUNT_TRIALS,
    INTEGRITY_CHECK,
    JOURNAL_MODE,
    SAMPLE_INDICES,
    SINGLE_FILE,
    START_READ,
    TRIALS_TABLE_INFO,
)
from controller.errors import PbscError

DEFAULT_DB = Path("data") / "pbsc.sqlite3"
"""The database `pbsc demo` records into by default (its --data folder and DB_NAME)."""
BACKUP_PAGES = 1024
"""Pages copied per backup step (4 MiB at SQLite's default page size)."""
BACKUP_PAUSE = 0.005
"""Wall time (s) the backup sleeps between two steps, to leave the disk and a core to the
writer process and the loops."""
SIDECARS = ("-journal", "-wal", "-shm")
"""The files SQLite keeps beside a database, removed with the OUT a --force backup replaces (a
journal left beside the new file would be rolled back into it)."""


class MaintenanceRefused(PbscError, ValueError):
    """A backup or check asked of a database or to a file it cannot be done with (the message
    names it)."""


class BackupFailed(PbscError, RuntimeError):
    """The copy could not be written (a full disk, say); OUT is unchanged, OUT.tmp removed."""


@dataclass(frozen=True, slots=True)
class Backup:
    """A backup written."""

    path: Path
    size: int
    """Bytes of the copy."""
    trials: int
    rows: int
    """Rows of the samples table."""


@dataclass(frozen=True, slots=True)
class Check:
    """What `check` found in a database."""

    trials: int
    rows: int
    """Rows of the samples table."""
    problems: list[str]
    """One line per problem; none in a sound database."""


def read_only(db: Path) -> sqlite3.Connection:
    """A read-only connection to `db` in autocommit mode (its transactions are explicit)."""
    return sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True, isolation_level=None)


def backup(db: Path, out: Path, force: bool = False) -> Backup:
    """Copy the database `db` to `out` (see the module's docstring) and say what was written.

    Raises:
        MaintenanceRefused: no such `db`, or `out` exists (without `force`), is a folder, has
            no folder, or it or `out`.tmp is `db` or one of its -wal, -shm, -journal.
        ReadError: `db` is not a readable pbsc database.
        BackupFailed: the copy could not be written.
    """
    if not db.is_file():
        raise MaintenanceRefused(f"--db {db}: no such file")
    if out.is_dir():
        raise MaintenanceRefused(f"{out}: is a folder")
    tmp = out.with_name(out.name + ".tmp")
    protected = [path for path in _with_sidecars(db) if path.exists()]
    for path in (*_with_sidecars(out), *_with_sidecars(tmp)):
        if path.exists() and any(os.path.samefile(path, kept) for kept in protected):
            raise MaintenanceRefused(f"{out}: would overwrite the database --db {db} or its files")
    if out.exists() and not force:
        raise MaintenanceRefused(f"{out}: exists (--force replaces it)")
    if not out.parent.is_dir():
        raise MaintenanceRefused(f"{out}: no folder {out.parent}")
    _remove(tmp)  # a backup cut before
    try:
        with closing(_open_source(db)) as source:
            trials, rows = _copy(source, db, tmp)
        with open(tmp, "rb+") as file:
            os.fsync(file.fileno())
        for sidecar in _with_sidecars(out)[1:]:  # only there if OUT is (--force)
            sidecar.unlink(missing_ok=True)
        os.replace(tmp, out)
        _sync_folder(out.parent)
    except BaseException:
        _remove(tmp)
        raise
    return Backup(out, out.stat().st_size, trials, rows)


def _open_source(db: Path) -> sqlite3.Connection:
    """A read-only connection to the pbsc database `db`, in a read transaction if it is in WAL
    mode (a WAL reader blocks no writer; a reader of a rollback journal would, so there SQLite
    restarts the backup if someone commits). ReadError if it is none."""
    try:
        source = read_only(db)
    except sqlite3.Error as error:
        raise ReadError(db, error) from None
    try:
        if source.execute(JOURNAL_MODE).fetchone()[0] == "wal":
            source.execute("BEGIN")
        source.execute(START_READ).fetchone()
        if not source.execute(TRIALS_TABLE_INFO).fetchall():
            raise sqlite3.DatabaseError("no trials table: not a pbsc database")
    except sqlite3.Error as error:
        source.close()
        raise ReadError(db, error) from None
    return source


def _copy(source: sqlite3.Connection, db: Path, tmp: Path) -> tuple[int, int]:
    """The backup proper, from `source` (connected to `db`, in the state it reads) to the new
    file `tmp`: the trials and rows of the copy."""

    def pause(status: int, remaining: int, total: int) -> None:
        time.sleep(BACKUP_PAUSE)

    try:
        with closing(sqlite3.connect(tmp, isolation_level=None)) as target:
            source.backup(target, pages=BACKUP_PAGES, progress=pause)
            target.execute(SINGLE_FILE).fetchone()
            (trials,) = target.execute(COUNT_TRIALS).fetchone()
            (rows,) = target.execute(COUNT_ROWS).fetchone()
    except sqlite3.Error as error:
        raise BackupFailed(f"copying {db} to {tmp}: {error}") from None
    return trials, rows


def _with_sidecars(path: Path) -> list[Path]:
    """`path` and the files SQLite may keep beside it."""
    return [path, *(path.with_name(path.name + sidecar) for sidecar in SIDECARS)]


def _remove(path: Path) -> None:
    for name in _with_sidecars(path):
        name.unlink(missing_ok=True)


def _sync_folder(folder: Path) -> None:
    """The rename made durable (a folder's entries are synced through the folder)."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def check(db: Path) -> Check:
    """Check the database `db` (see the module's docstring), in one read transaction.

    Raises:
        MaintenanceRefused: no such file.
        ReadError: `db` is not a readable pbsc database.
    """
    if not db.is_file():
        raise MaintenanceRefused(f"{db}: no such file")
    try:
        conn = read_only(db)
    except sqlite3.Error as error:
        raise ReadError(db, error) from None
    with closing(conn):
        try:
            conn.execute("BEGIN")
            integrity = [line for (line,) in conn.execute(INTEGRITY_CHECK)]
        except sqlite3.Error as error:
            if error.sqlite_errorcode != sqlite3.SQLITE_CORRUPT:
                raise ReadError(db, error) from None
            integrity = [str(error)]  # a page too damaged to report on: a problem found
        problems = [] if integrity == ["ok"] else [f"integrity_check: {line}" for line in integrity]
        try:
            if not conn.execute(TRIALS_TABLE_INFO).fetchall():
                raise sqlite3.DatabaseError("no trials table: not a pbsc database")
            trials = read_trials(conn)
            indices = {row[0]: row[1:] for row in conn.execute(SAMPLE_INDICES)}
        except sqlite3.Error as error:
            if not problems:
                raise ReadError(db, error) from None
            return Check(0, 0, [*problems, f"{db}: {error}"])
    total = sum(rows for rows, *_ in indices.values())
    for trial in trials:
        rows, distinct, first, last = indices.pop(trial.id, (0, 0, None, None))
        if trial.status != "running" and trial.samples_taken not in (None, rows):
            problems.append(f"trial {trial.id}: {trial.samples_taken} samples taken, {rows} rows")
        problems += _index_problems(f"trial {trial.id}", rows, distinct, first, last)
    for trial_id, (rows, *_) in indices.items():
        problems.append(f"samples: {rows} rows of trial {trial_id}, which has no trials row")
    return Check(len(trials), total, problems)


def _index_problems(
    name: str, rows: int, distinct: int, first: int | None, last: int | None
) -> list[str]:
    """What is wrong with the sample indices k of `name` ("trial 5"): `rows` rows, `distinct`
    distinct k from `first` to `last` (None without rows), which should be 0..rows-1."""
    if first is None or last is None:
        return [f"{name}: {rows} rows without k"] if rows else []
    found = []
    if distinct < rows:
        found.append(f"{name}: {rows - distinct} duplicate k ({rows} rows, {distinct} distinct k)")
    if first < 0:
        found.append(f"{name}: k from {first}, below 0")
    elif last + 1 > distinct:
        found.append(f"{name}: {last + 1 - distinct} k missing from 0..{last} ({rows} rows)")
    return found


def add_arguments(parser: argparse.ArgumentParser) -> None:
    actions = parser.add_subparsers(dest="db_action", required=True, metavar="ACTION")
    copy = actions.add_parser(
        "backup", formatter_class=parser.formatter_class,
        help="copy a database, while it is being recorded too, to OUT",
        description="A consistent copy of a database, while the demo records into it too\n"
        "(SQLite's online backup, in steps); written to OUT.tmp, then renamed to OUT.",
    )  # fmt: skip
    copy.add_argument("out", type=Path, metavar="OUT", help="the copy to write (a new file)")
    copy.add_argument(
        "--db", type=Path, default=DEFAULT_DB, metavar="FILE", help="the database to copy"
    )
    copy.add_argument(
        "--force", action="store_true", help="replace OUT if it exists (default: refuse, exit 2)"
    )
    checked = actions.add_parser(
        "check", formatter_class=parser.formatter_class,
        help="check a database: integrity, each trial's rows against the samples it took",
        description="PRAGMA integrity_check, and every trial's rows against the samples it\n"
        "took and its k against 0..n-1; one line per problem (exit 1), or ok (exit 0).",
    )  # fmt: skip
    checked.add_argument("db", type=Path, metavar="DB", help="the database to check")


def run(args: argparse.Namespace) -> int:
    command = f"pbsc db {args.db_action}"
    try:
        if args.db_action == "backup":
            done = backup(args.db, args.out, args.force)
            print(f"wrote {done.path}: {done.size} bytes, {done.trials} trials, {done.rows} rows")
            return 0
        found = check(args.db)
    except (MaintenanceRefused, ReadError) as error:
        print(f"{command}: {error}", file=sys.stderr)
        return 2
    except BackupFailed as error:
        print(f"{command}: {error}", file=sys.stderr)
        return 1
    for line in found.problems:
        print(line)
    if not found.problems:
        print(f"ok: {found.trials} trials, {found.rows} rows")
    return 1 if found.problems else 0
