"""The samples in bulk through SQLite's C API: a query's float columns read into one float64
array in one pass (`read_floats`), and a block of rows inserted in one pass (`Database`, the
writer process's connection). Compiled code steps the statements and copies or binds each value,
instead of building a Python float for every one.

It drives the SQLite library that Python's `sqlite3` module itself uses (its symbols looked up
through `_sqlite3`), so that a process never holds two copies of SQLite. Two copies in one
process corrupt a database: each keeps its own table of the POSIX locks the process holds, and
closing a file in one drops the locks of the other (sqlite.org/howtocorrupt.html, 2.2.1). pbsc
read samples through ADBC's driver, which links its own SQLite, beside `sqlite3` in the same
servers, until a download of a trial's CSV arrived cut while others read its Parquet, and a
process writing through `sqlite3` while reading through both got "database disk image is
malformed" and then a bus error (docs/recording.md).

NULL reads as NaN (pbsc stores a NaN as NULL, as SQLite does with a NaN bound). A read is one
statement: the rows are those of one snapshot of the database, whatever a writer commits
meanwhile.

The writer's connection binds the rows from compiled code rather than through `sqlite3`'s
`executemany`, which turns each block into Python floats (`tolist`), binds them one by one and
frees them (docs/recording.md has what that cost).
`sqlite3` does not give its connection's handle, so the writer's other statements (the trials'
rows, the transactions, the pragmas) go through this connection too: rare, they are bound here
in Python.
"""

from __future__ import annotations

import _sqlite3
import ctypes
import sqlite3
from typing import Any

import numpy as np
from llvmlite import binding
from numba import njit, types

from app.recording.schema import BUSY_TIMEOUT, SAMPLES_PER_INSERT, insert_samples

_ROW, _DONE, _NULL = 100, 101, 5
"""SQLITE_ROW, SQLITE_DONE (sqlite3_step) and SQLITE_NULL (sqlite3_column_type)."""
_OPEN_READONLY, _OPEN_READWRITE, _OPEN_CREATE = 0x1, 0x2, 0x4
_TRANSIENT = ctypes.c_void_p(-1)
"""SQLITE_TRANSIENT: SQLite copies a bound text before the call returns."""
ROWS_AT_ONCE = 16384
"""Rows the compiled loop fills before Python gives it room for more."""

_p = ctypes.c_void_p
_PROTOTYPES = {
    "sqlite3_open_v2": (ctypes.c_int, [ctypes.c_char_p, ctypes.POINTER(_p), ctypes.c_int, _p]),
    "sqlite3_busy_timeout": (ctypes.c_int, [_p, ctypes.c_int]),
    "sqlite3_prepare_v2": (
        ctypes.c_int,
        [_p, ctypes.c_char_p, ctypes.c_int, ctypes.POINTER(_p), _p],
    ),
    "sqlite3_bind_int64": (ctypes.c_int, [_p, ctypes.c_int, ctypes.c_int64]),
    "sqlite3_bind_double": (ctypes.c_int, [_p, ctypes.c_int, ctypes.c_double]),
    "sqlite3_bind_text": (ctypes.c_int, [_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_int, _p]),
    "sqlite3_bind_null": (ctypes.c_int, [_p, ctypes.c_int]),
    "sqlite3_step": (ctypes.c_int, [_p]),
    "sqlite3_column_int64": (ctypes.c_int64, [_p, ctypes.c_int]),
    "sqlite3_get_autocommit": (ctypes.c_int, [_p]),
    "sqlite3_column_count": (ctypes.c_int, [_p]),
    "sqlite3_errmsg": (ctypes.c_char_p, [_p]),
    "sqlite3_finalize": (ctypes.c_int, [_p]),
    "sqlite3_close_v2": (ctypes.c_int, [_p]),
}
"""The functions called from Python: (result, arguments)."""
_COMPILED_CALLS = ("sqlite3_step", "sqlite3_column_type", "sqlite3_column_double",
                   "sqlite3_bind_double", "sqlite3_bind_int64", "sqlite3_reset")  # fmt: skip
"""The functions `_fill` and `_insert` call."""


def _sqlite_of_sqlite3() -> ctypes.CDLL:
    """`sqlite3`'s own SQLite, its functions typed, those `_fill` calls given to the compiler: a
    lookup through the `_sqlite3` extension finds the library it was linked with (or the copy
    built into it). ImportError if it finds none."""
    library = ctypes.CDLL(_sqlite3.__file__)
    try:
        for name, (result, arguments) in _PROTOTYPES.items():
            function = getattr(library, name)
            function.restype, function.argtypes = result, arguments
        for name in _COMPILED_CALLS:
            binding.add_symbol(name, ctypes.cast(getattr(library, name), _p).value)
    except AttributeError as error:
        raise ImportError(
            f"the SQLite of Python's sqlite3 ({_sqlite3.__file__}) does not export the functions "
            f"through which pbsc reads the recorded samples (app/recording/bulk.py): {error}"
        ) from None
    return library


_sqlite = _sqlite_of_sqlite3()

# A pointer is passed as an integer of its width (types.intp), as the C calling conventions do.
_step: Any = types.ExternalFunction("sqlite3_step", types.int32(types.intp))
_column_type: Any = types.ExternalFunction(
    "sqlite3_column_type", types.int32(types.intp, types.int32)
)
_column_double: Any = types.ExternalFunction(
    "sqlite3_column_double", types.float64(types.intp, types.int32)
)
_bind_double: Any = types.ExternalFunction(
    "sqlite3_bind_double", types.int32(types.intp, types.int32, types.float64)
)
_bind_int64: Any = types.ExternalFunction(
    "sqlite3_bind_int64", types.int32(types.intp, types.int32, types.int64)
)
_reset: Any = types.ExternalFunction("sqlite3_reset", types.int32(types.intp))


@njit(cache=True, nogil=True)
def _fill(statement: int, out: np.ndarray) -> tuple[int, int]:  # pragma: no cover (compiled)
    """Step `statement` into the rows of `out` until it is full or the statement ends; the rows
    filled and sqlite3_step's last code (SQLITE_ROW if `out` filled first)."""
    n = 0
    while n < out.shape[0]:
        code = _step(statement)
        if code != _ROW:
            return n, code
        for j in range(out.shape[1]):
            if _column_type(statement, j) == _NULL:
                out[n, j] = np.nan
            else:
                out[n, j] = _column_double(statement, j)
        n += 1
    return n, _ROW


@njit(cache=True, nogil=True)
def _insert(many, per, one, trial_id, k0, rows):  # pragma: no cover (compiled)
    """Insert `rows` (N, columns) as trial `trial_id`'s from k = k0 on: the whole groups of
    `per` rows by the statement `many` (parameters, row after row: trial id, k, the columns),
    the rest row by row by `one`; each statement reset after its step. SQLITE_DONE, or the
    first code that is not (its statement reset, the rows after it not inserted)."""
    n, width = rows.shape
    whole = n - n % per
    i = 0
    while i < n:
        statement, count = (many, per) if i < whole else (one, 1)
        at, code = 1, 0
        for r in range(i, i + count):
            code = code or _bind_int64(statement, at, trial_id)
            code = code or _bind_int64(statement, at + 1, k0 + r)
            for j in range(width):
                code = code or _bind_double(statement, at + 2 + j, rows[r, j])
            at += 2 + width
        if code != 0:
            _reset(statement)
            return code
        code = _step(statement)
        _reset(statement)
        if code != _DONE:
            return code
        i += count
    return _DONE


def compile_now() -> None:
    """Compile `_fill` (or load it from the cache) now, before a first read waits for it."""
    _fill.compile("UniTuple(int64, 2)(intp, float64[:, ::1])")


def _compile_insert() -> None:
    """Compile `_insert` (or load it from the cache) before the writer's first block."""
    _insert.compile("int64(intp, int64, intp, int64, int64, float64[:, ::1])")


def read_floats(db_path: str, sql: str, parameter: int) -> np.ndarray:
    """The rows of the query `sql` with its one integer `parameter` (N, its columns), float64,
    on a read-only connection of its own to the database at `db_path`, opened and closed here.

    Raises:
        sqlite3.OperationalError: SQLite's message, if the database cannot be opened or read.
    """
    db, statement = _p(), _p()
    try:
        _check(
            db,
            _sqlite.sqlite3_open_v2(str(db_path).encode(), ctypes.byref(db), _OPEN_READONLY, None),
        )
        _sqlite.sqlite3_busy_timeout(db, round(1000 * BUSY_TIMEOUT))
        _check(db, _sqlite.sqlite3_prepare_v2(db, sql.encode(), -1, ctypes.byref(statement), None))
        _check(db, _sqlite.sqlite3_bind_int64(statement, 1, parameter))
        columns = _sqlite.sqlite3_column_count(statement)
        blocks = []
        while True:
            block = np.empty((ROWS_AT_ONCE, columns))
            filled, code = _fill(statement.value or 0, block)
            blocks.append(block[:filled])
            if code == _DONE:
                break
            if code != _ROW:
                _check(db, code)
        return np.concatenate(blocks)
    finally:
        _sqlite.sqlite3_finalize(statement)
        _sqlite.sqlite3_close_v2(db)


def _check(db: ctypes.c_void_p, code: int) -> None:
    """Raise SQLite's message for `db` if `code` is not SQLITE_OK."""
    if code != 0:
        message = _sqlite.sqlite3_errmsg(db) if db.value else None
        raise sqlite3.OperationalError((message or b"out of memory").decode(errors="replace"))


class Database:
    """A read-write connection of its own to the database at `db_path` (created if missing), in
    autocommit mode (a transaction is begun and ended by its statements), waiting up to
    BUSY_TIMEOUT for another connection's lock: the writer process's.

    Raises (here and in every method): sqlite3.OperationalError with SQLite's message."""

    def __init__(self, db_path: str) -> None:
        _compile_insert()
        self._db = _p()
        self._statements: list[_p] = []
        code = _sqlite.sqlite3_open_v2(
            str(db_path).encode(), ctypes.byref(self._db), _OPEN_READWRITE | _OPEN_CREATE, None
        )
        try:
            _check(self._db, code)
            _sqlite.sqlite3_busy_timeout(self._db, round(1000 * BUSY_TIMEOUT))
            self._one = self._prepare(insert_samples(1))
            self._many = self._prepare(insert_samples(SAMPLES_PER_INSERT))
        except sqlite3.Error:
            self.close()
            raise

    def execute(self, sql: str, parameters: tuple[Any, ...] = ()) -> None:
        """Run one statement with `parameters` (None, int, float or str each) to its end."""
        self._run(sql, parameters)

    def value(self, sql: str) -> int:
        """The first column of the first row of `sql` as an integer (a pragma's value)."""
        value = self._run(sql, ())
        if value is None:
            raise sqlite3.OperationalError(f"{sql!r} gave no row")
        return value

    def _run(self, sql: str, parameters: tuple[Any, ...]) -> int | None:
        """Run `sql` to its end; the first column of its first row as an integer, if any."""
        statement = self._prepare(sql)
        try:
            for at, value in enumerate(parameters, start=1):
                _check(self._db, _bind(statement, at, value))
            first = None
            while (code := _sqlite.sqlite3_step(statement)) == _ROW:
                if first is None:
                    first = int(_sqlite.sqlite3_column_int64(statement, 0))
            if code != _DONE:
                _check(self._db, code)
            return first
        finally:
            _sqlite.sqlite3_finalize(statement)
            self._statements.remove(statement)

    def insert_rows(self, trial_id: int, k0: int, rows: np.ndarray) -> None:
        """Insert `rows` (N, len(SAMPLE_COLUMNS)) as trial `trial_id`'s samples from k = k0 on,
        SAMPLES_PER_INSERT a statement (`insert_samples`)."""
        block = np.ascontiguousarray(rows, dtype=np.float64)
        many, one = self._many.value or 0, self._one.value or 0
        code = _insert(many, SAMPLES_PER_INSERT, one, trial_id, k0, block)
        if code != _DONE:
            _check(self._db, code)

    @property
    def in_transaction(self) -> bool:
        """Whether a transaction is open: begun, and neither committed nor rolled back."""
        return self._db.value is not None and not _sqlite.sqlite3_get_autocommit(self._db)

    def close(self) -> None:
        """Close the connection (an open transaction is rolled back); idempotent."""
        for statement in self._statements:
            _sqlite.sqlite3_finalize(statement)
        self._statements = []
        if self._db.value is not None:
            _sqlite.sqlite3_close_v2(self._db)
            self._db = _p()

    def _prepare(self, sql: str) -> _p:
        statement = _p()
        _check(self._db, _sqlite.sqlite3_prepare_v2(self._db, sql.encode(), -1,
                                                    ctypes.byref(statement), None))  # fmt: skip
        self._statements.append(statement)
        return statement


def _bind(statement: _p, at: int, value: Any) -> int:
    """Bind `value` (None, int, float or str) to parameter `at` of `statement`."""
    if value is None:
        return int(_sqlite.sqlite3_bind_null(statement, at))
    if isinstance(value, int):
        return int(_sqlite.sqlite3_bind_int64(statement, at, value))
    if isinstance(value, float):
        return int(_sqlite.sqlite3_bind_double(statement, at, value))
    if isinstance(value, str):
        text = value.encode()
        return int(_sqlite.sqlite3_bind_text(statement, at, text, len(text), _TRANSIENT))
    raise TypeError(f"parameter {at} is a {type(value).__name__}, not None, int, float or str")
