"""Replay: a mode of the law run open-loop over a recorded trace.

Reads a CSV with header `t,x,y,z,fx,fy,fz` (s, m, N), feeds each row's position and force to
the law (positions as given: the law does not move them) and writes one row per input row:
`t,vhx,vhy,vhz,vrx,vry,vrz,vsx,vsy,vsz,eta_h,eta_r,eta_s,xdx,xdy,xdz`.

dt is the median spacing of the t column. `--params FILE.json` takes any `LawParams` field and
`"path"` (a circle or a polyline, see docs/controller.md); without a path, the study's 5 cm
clockwise circle through the first sample, which lies at its angle 0 (+x of the centre).

Malformed input exits with status 2 and one line naming the file and the row or key.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path as FilePath
from typing import TextIO

import numpy as np

from controller.errors import PbscError
from controller.law import make_law
from controller.params import MODES, LawParams, ParameterError
from controller.paths import Path, path_from_dict, study_circle

INPUT_COLUMNS = ("t", "x", "y", "z", "fx", "fy", "fz")
OUTPUT_COLUMNS = (
    "t", "vhx", "vhy", "vhz", "vrx", "vry", "vrz", "vsx", "vsy", "vsz",
    "eta_h", "eta_r", "eta_s", "xdx", "xdy", "xdz",
)  # fmt: skip


class ReplayError(PbscError):
    """Bad input: the message names the file and the row or key."""


def read_trace(path: FilePath) -> np.ndarray:
    """The input rows as an (N, 7) array in INPUT_COLUMNS order, validated."""
    try:
        handle = path.open(newline="")
    except OSError as error:
        raise ReplayError(f"{path}: cannot open: {error.strerror}") from None
    with handle:
        reader = csv.reader(handle)
        header = [name.strip() for name in next(reader, [])]
        missing = [name for name in INPUT_COLUMNS if name not in header]
        if missing:
            raise ReplayError(f"{path}: missing column {missing[0]!r} in header {header}")
        index = [header.index(name) for name in INPUT_COLUMNS]
        rows: list[list[float]] = []
        for line, row in enumerate(reader, start=2):
            if not row:
                continue
            values = []
            for name, i in zip(INPUT_COLUMNS, index, strict=True):
                text = row[i] if i < len(row) else ""
                try:
                    value = float(text)
                except ValueError:
                    value = math.nan
                if not math.isfinite(value):
                    raise ReplayError(
                        f"{path}: row {line}: {name} = {text!r} is not a finite number"
                    )
                values.append(value)
            if rows and values[0] <= rows[-1][0]:
                raise ReplayError(
                    f"{path}: row {line}: t = {values[0]!r} does not increase "
                    f"(previous t = {rows[-1][0]!r})"
                )
            rows.append(values)
    if not rows:
        raise ReplayError(f"{path}: no data rows")
    return np.array(rows)


def read_params(path: FilePath | None) -> tuple[dict, dict | None]:
    """(law parameters, path spec or None) from a JSON file."""
    if path is None:
        return {}, None
    try:
        values = json.loads(path.read_text())
    except OSError as error:
        raise ReplayError(f"{path}: cannot open: {error.strerror}") from None
    except json.JSONDecodeError as error:
        raise ReplayError(f"{path}: not valid JSON: {error}") from None
    if not isinstance(values, dict):
        raise ReplayError(f"{path}: must be a JSON object of parameters")
    spec = values.pop("path", None)
    return values, spec


def replay(trace: np.ndarray, mode: str, params: LawParams, path: Path) -> np.ndarray:
    """Run `mode` over the (N, 7) trace; returns (N, 16) rows in OUTPUT_COLUMNS order."""
    law = make_law(mode, params, path)
    out = np.empty((len(trace), len(OUTPUT_COLUMNS)))
    for k, row in enumerate(trace):
        c = law.step(row[1:4], row[4:7])
        out[k, 0] = row[0]
        out[k, 1:4], out[k, 4:7], out[k, 7:10] = c.v_h, c.v_r, c.v_s
        out[k, 10:13] = c.eta_h, c.eta_r, c.eta_s
        out[k, 13:16] = c.x_d
    return out


def write_rows(rows: np.ndarray, stream: TextIO) -> None:
    writer = csv.writer(stream, lineterminator="\n")
    writer.writerow(OUTPUT_COLUMNS)
    writer.writerows([repr(float(v)) for v in row] for row in rows)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "input", type=FilePath, metavar="IN.csv", help="the trace: a CSV of t,x,y,z,fx,fy,fz"
    )
    parser.add_argument(
        "--mode", choices=MODES, default="shared", help="the law's mode (default: shared)"
    )
    parser.add_argument(
        "--params", type=FilePath, metavar="FILE.json",
        help="LawParams fields and a \"path\" (default: the paper's parameters, dt from the "
        "trace, the study's circle through the first sample)",
    )  # fmt: skip
    parser.add_argument(
        "--out", type=FilePath, metavar="OUT.csv", help="where the rows go (default: stdout)"
    )


def run(args: argparse.Namespace) -> int:
    try:
        trace = read_trace(args.input)
        values, spec = read_params(args.params)
        if len(trace) > 1:
            values.setdefault("dt", float(np.median(np.diff(trace[:, 0]))))
        try:
            params = LawParams.from_dict(values)
            path = path_from_dict(spec) if spec is not None else study_circle(trace[0, 1:4])
        except ParameterError as error:
            raise ReplayError(f"{args.params or args.input}: {error}") from None
        rows = replay(trace, args.mode, params, path)
    except ReplayError as error:
        print(f"pbsc replay: {error}", file=sys.stderr)
        return 2
    if args.out is None:
        write_rows(rows, sys.stdout)
        return 0
    try:
        with args.out.open("w", newline="") as stream:
            write_rows(rows, stream)
    except OSError as error:
        print(f"pbsc replay: --out {args.out}: cannot write: {error.strerror}", file=sys.stderr)
        return 2
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m controller.replay", description=__doc__)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
