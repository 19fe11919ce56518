"""`pbsc replay` / `python -m controller.replay`: the CSV formats and every bad input."""

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from controller import Circle, LawParams, make_law
from controller.replay import INPUT_COLUMNS, OUTPUT_COLUMNS


def run_replay(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "controller.replay", *args],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip


@pytest.fixture
def trace_file(tmp_path):
    """A generated trace: the shared law closed on an ideal plant under a circling push."""
    circle = Circle((0.45, 0.0, 0.5), 0.05)
    law = make_law("shared", LawParams(), circle)
    x = circle.point(0.0)
    rows = []
    for k in range(1500):
        s_near, _ = circle.nearest(x)
        f = 8.0 * circle.tangent(s_near) + 2.0 * (circle.point(s_near) - x) / 0.01
        rows.append([k * 1e-3, *x, *f])
        x = x + law.step(x, f).v_s * 1e-3
    path = tmp_path / "trace.csv"
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(INPUT_COLUMNS)
        writer.writerows([[repr(float(v)) for v in row] for row in rows])
    return path, np.array(rows), circle


@pytest.mark.parametrize("mode", ["standalone", "shared", "impedance"])
def test_replay_round_trip_equals_the_law_step_by_step(trace_file, tmp_path, mode):
    path, rows, circle = trace_file
    params = tmp_path / "params.json"
    params.write_text(json.dumps({"v_max": 0.3, "path": circle.as_dict()}))
    out = tmp_path / "out.csv"
    result = run_replay(str(path), "--mode", mode, "--params", str(params), "--out", str(out))
    assert result.returncode == 0, result.stderr
    with out.open() as fh:
        reader = csv.reader(fh)
        assert tuple(next(reader)) == OUTPUT_COLUMNS
        got = np.array([[float(v) for v in row] for row in reader])
    dt = float(np.median(np.diff(np.asarray(rows)[:, 0])))  # the replay's dt: the t column's
    law = make_law(mode, LawParams(v_max=0.3, dt=dt), circle)
    for row, line in zip(rows, got, strict=True):
        c = law.step(row[1:4], row[4:7])
        expected = [row[0], *c.v_h, *c.v_r, *c.v_s, c.eta_h, c.eta_r, c.eta_s, *c.x_d]
        np.testing.assert_array_equal(line, expected)


def test_replay_writes_to_stdout_with_the_default_study_circle(trace_file):
    path, rows, _ = trace_file
    result = run_replay(str(path))
    assert result.returncode == 0
    lines = result.stdout.splitlines()
    assert lines[0] == ",".join(OUTPUT_COLUMNS) and len(lines) == len(rows) + 1
    first = [float(v) for v in lines[1].split(",")]
    # the default circle passes through the first sample, at its angle 0
    assert math.dist(first[13:16], rows[0, 1:4]) == pytest.approx(0.015, abs=1e-12)


HEADER = "t,x,y,z,fx,fy,fz\n"
BAD_INPUTS = {
    "missing column": ("t,x,y,z,fx,fy\n0,0,0,0,0,0\n", "missing column 'fz'"),
    "non-numeric": (HEADER + "0,0,0,0,0,0,0\n0.001,0,abc,0,0,0,0\n", "row 3: y = 'abc'"),
    "NaN": (HEADER + "0,0,0,0,nan,0,0\n", "row 2: fx = 'nan' is not a finite number"),
    "short row": (HEADER + "0,0,0,0,0,0\n", "row 2: fz = ''"),
    "t not increasing": (HEADER + "0,0,0,0,0,0,0\n0,0,0,0,0,0,0\n", "row 3: t = 0.0 does not"),
    "empty": (HEADER, "no data rows"),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_malformed_csv_exits_2_with_one_line_naming_file_and_row(tmp_path, case):
    text, message = BAD_INPUTS[case]
    path = tmp_path / "in.csv"
    path.write_text(text)
    result = run_replay(str(path))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert str(path) in result.stderr and message in result.stderr


BAD_PARAMS = {
    "bad JSON": ('{"v_max": 0.2,', "not valid JSON"),
    "unknown parameter": ('{"gain": 2}', "unknown parameter 'gain'"),
    "out of range": ('{"v_max": -1}', "v_max = -1 is out of range"),
    "wrong type": ('{"mass": "heavy"}', "mass must be a number"),
    "not an object": ("[1, 2]", "must be a JSON object"),
    "bad path type": ('{"path": {"type": "spiral"}}', "path.type must be"),
    "bad path key": ('{"path": {"type": "circle", "radius": 0.05}}', "path.center is missing"),
    "bad path value": (
        '{"path": {"type": "circle", "center": [0, 0], "radius": 0.05}}',
        "path.center must be 3",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_PARAMS))
def test_malformed_params_exit_2_with_one_line_naming_file_and_key(trace_file, tmp_path, case):
    text, message = BAD_PARAMS[case]
    params = tmp_path / "params.json"
    params.write_text(text)
    result = run_replay(str(trace_file[0]), "--params", str(params))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert str(params) in result.stderr and message in result.stderr


def test_missing_input_file_is_named(tmp_path):
    result = run_replay(str(tmp_path / "nope.csv"))
    assert result.returncode == 2 and "nope.csv: cannot open" in result.stderr
