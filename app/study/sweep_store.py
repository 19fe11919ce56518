"""A sweep's folder: every finished trial on disk the moment it finishes, and what is done.

    DIR/grid.json                the sweep (grid, loops, time cap, volunteers); a rerun must match
    DIR/parts/C/T.parquet        one finished trial of an unfinished cell C (T: its spec's index)
    DIR/cells/C.parquet          every trial of finished cell C (its parts merged, then removed)
    DIR/cells/C.json             cell C's summary row (the tests on its trials)
    DIR/trials.parquet           every trial, one row group per cell, written at the end
    DIR/cells.parquet            one row per cell, written at the end

Each file is written to a temporary name and renamed, so a process killed at any moment leaves
only whole files: a rerun skips the finished cells and, of the others, the finished trials.
A killed sweep loses at most the trials that were running. A cell counts as finished once its
summary exists, which is written last.

Every column name is an identifier (`column_name`: `law_rho_min`, `mean_rmspe_shared`,
`H3p_p`), so that pandas' `query` and SQL (DuckDB) take it without quotes. A folder written by
an earlier pbsc, whose names were dotted (`law.rho_min`, `mean.rmspe.shared`, `H3'.p`), reads
with the names of now (parts, cell files and summaries alike), so such a sweep resumes, and its
trials.parquet and cells.parquet are written anew with them.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import shutil
from typing import Any

import pandas as pd

from controller.errors import PbscError

PART_SUFFIX = ".parquet"


class SweepStoreError(PbscError, ValueError):
    """The folder holds a different sweep."""


_NOT_IN_A_NAME = re.compile(r"[^0-9A-Za-z_]+")


def column_name(*parts: str) -> str:
    """The column of `parts` joined by "_", as an identifier: H3' is H3p, |delta| abs_delta, %
    pct, any other run of characters outside [0-9A-Za-z_] one "_" (`column_name("law", "rho_min")`
    is law_rho_min, `column_name("SA-SC eta_exec", "p")` SA_SC_eta_exec_p). Of one name an
    earlier pbsc wrote (`law.rho_min`, `H3' |delta|.p`), the name it has now; of a name of now,
    itself."""
    text = "_".join(parts).replace("'", "p").replace("|delta|", "abs_delta").replace("%", "pct")
    return _NOT_IN_A_NAME.sub("_", text).strip("_")


def _current(frame: pd.DataFrame) -> pd.DataFrame:
    """`frame` with the column names of now (an earlier pbsc's dotted ones renamed)."""
    return frame.rename(columns={name: column_name(name) for name in frame.columns})


def _atomic(path: pathlib.Path, write: Any) -> None:
    """Call `write(temporary path)`, then rename the temporary file to `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    write(temporary)
    os.replace(temporary, path)


def write_frame(frame: pd.DataFrame, path: pathlib.Path) -> None:
    """`frame` as one Parquet file (pyarrow), atomically."""
    _atomic(path, lambda tmp: frame.to_parquet(tmp, engine="pyarrow", index=False))


class SweepStore:
    """The folder of one sweep."""

    def __init__(self, out: pathlib.Path, description: dict[str, Any]) -> None:
        """Open `out` for the sweep `description` (JSON-able); a folder that holds another
        sweep's grid.json raises `SweepStoreError`."""
        self.out = out
        file = out / "grid.json"
        text = json.dumps(description, indent=2) + "\n"
        if file.exists() and json.loads(file.read_text()) != json.loads(text):
            raise SweepStoreError(
                f"out = {str(out)!r} holds a different sweep (its grid.json differs); "
                "give a new --out, or rerun with the same grid and options to resume"
            )
        out.mkdir(parents=True, exist_ok=True)
        _atomic(file, lambda tmp: tmp.write_text(text))

    def _part(self, cell: int, trial: int) -> pathlib.Path:
        return self.out / "parts" / f"{cell:05d}" / f"{trial:05d}{PART_SUFFIX}"

    def _cell(self, cell: int, suffix: str) -> pathlib.Path:
        return self.out / "cells" / f"{cell:05d}{suffix}"

    def cell_done(self, cell: int) -> bool:
        return self._cell(cell, ".json").exists()

    def trials_done(self, cell: int) -> set[int]:
        """Indices of the finished trials of an unfinished cell."""
        folder = self.out / "parts" / f"{cell:05d}"
        if not folder.is_dir():
            return set()
        return {int(p.stem) for p in folder.glob(f"*{PART_SUFFIX}") if p.stem.isdigit()}

    def add_trial(self, cell: int, trial: int, row: pd.DataFrame) -> None:
        write_frame(row, self._part(cell, trial))

    def finish_cell(self, cell: int, summary: dict[str, Any]) -> None:
        """Merge the cell's parts into its file, write its summary, drop the parts."""
        write_frame(self.cell_trials(cell), self._cell(cell, ".parquet"))
        _atomic(self._cell(cell, ".json"), lambda tmp: tmp.write_text(json.dumps(summary) + "\n"))
        shutil.rmtree(self.out / "parts" / f"{cell:05d}", ignore_errors=True)

    def cell_trials(self, cell: int) -> pd.DataFrame:
        """The trials of one cell (from its file, or from its parts before it is finished),
        in the order of its specs."""
        file = self._cell(cell, ".parquet")
        if file.exists():
            return _current(pd.read_parquet(file, engine="pyarrow"))
        parts = sorted((self.out / "parts" / f"{cell:05d}").glob(f"*{PART_SUFFIX}"))
        frames = [_current(pd.read_parquet(p, engine="pyarrow")) for p in parts]
        return pd.concat(frames, ignore_index=True)

    def summary(self, cell: int) -> dict[str, Any]:
        """The summary row of a finished cell, with the column names of now."""
        row = json.loads(self._cell(cell, ".json").read_text())
        return {column_name(name): value for name, value in row.items()}

    def write_trials(self, cells: list[int]) -> pathlib.Path:
        """DIR/trials.parquet from the finished cells' files, one row group per cell, one cell
        in memory at a time."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = self.out / "trials.parquet"

        def write(tmp: pathlib.Path) -> None:
            writer = None
            for cell in cells:
                table = pq.read_table(self._cell(cell, ".parquet"))
                names = [column_name(n) for n in table.column_names]
                if names != table.column_names:  # an earlier pbsc's cell file
                    table = table.rename_columns(names)
                if writer is None:
                    writer = pq.ParquetWriter(tmp, table.schema)
                writer.write_table(table.cast(writer.schema))
            if writer is None:
                pq.write_table(pa.table({}), tmp)
            else:
                writer.close()

        _atomic(path, write)
        shutil.rmtree(self.out / "parts", ignore_errors=True)
        return path
