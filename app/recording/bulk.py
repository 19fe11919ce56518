"""A query's float columns read into one float64 array in one pass (`read_floats`): compiled code
steps the statement and copies each value, instead of building a Python float for every one.

It drives the SQLite library that Python's `sqlite3` module itself uses (its symbols looked up
through `_sqlite3`), so that a process never holds two copies of SQLite. Two copies in one
process corrupt a database: each keeps its own table of the POSIX locks the process holds, and
closing a file in one drops the locks of the other (sqlite.org/howtocorrupt.html, 2.2.1). pbsc
read samples through ADBC's driver, which links its own SQLite, beside `sqlite3` in the same
servers, until a download of a trial's CSV arrived cut while others read its Parquet, and a
process writing through `sqlite3` while reading through both got "database disk image is
malformed" and then a bus error (docs/recording.md).

NULL reads as NaN (pbsc stores a NaN as NULL). The statement is one read: the rows are those of
one snapshot of the database, whatever a writer commits meanwhile.
"""

from __future__ import annotations

import _sqlite3
import ctypes
import sqlite3
from typing import Any

import numpy as np
from llvmlite import binding
from numba import njit, types

from app.recording.schema import BUSY_TIMEOUT

_ROW, _DONE, _NULL = 100, 101, 5
"""SQLITE_ROW, SQLITE_DONE (sqlite3_step) and SQLITE_NULL (sqlite3_column_type)."""
_OPEN_READONLY = 0x1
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
    "sqlite3_column_count": (ctypes.c_int, [_p]),
    "sqlite3_errmsg": (ctypes.c_char_p, [_p]),
    "sqlite3_finalize": (ctypes.c_int, [_p]),
    "sqlite3_close_v2": (ctypes.c_int, [_p]),
}
"""The functions called from Python: (result, arguments)."""
_COMPILED_CALLS = ("sqlite3_step", "sqlite3_column_type", "sqlite3_column_double")
"""The functions `_fill` calls."""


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


def compile_now() -> None:
    """Compile `_fill` (or load it from the cache) now, before a first read waits for it."""
    _fill.compile("UniTuple(int64, 2)(intp, float64[:, ::1])")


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
