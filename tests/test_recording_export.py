"""Parquet: `pbsc export` and `GET /api/trials/{id}/samples.parquet` give every column of a
trial's CSV exactly (bit for bit, -0.0 and subnormals included), and the trials table as
recorded."""

from __future__ import annotations

import io

import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient

from app.cli import main
from app.live.manager import SessionManager
from app.live.rest.app import create_app
from app.loop.samples import SAMPLE_COLUMNS
from app.recording.export import TRIALS_FILE, trial_file
from app.recording.reader import Reader
from app.recording.recorder import Recorder
from controller import Circle

CIRCLE = Circle((0.5, 0.0, 0.5), 0.05)


def awkward_rows(n: int, seed: int) -> np.ndarray:
    """n rows of floats over float64's whole range, with -0.0, a subnormal and exact zeros."""
    rng = np.random.default_rng(seed)
    rows = rng.standard_normal((n, len(SAMPLE_COLUMNS))) * 10.0 ** rng.integers(
        -300, 300, (n, len(SAMPLE_COLUMNS))
    )
    rows[0, :3] = (-0.0, 5e-324, 0.0)
    rows[:, 0] = 0.001 * np.arange(1, n + 1)
    return rows


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A database with two ended trials and one still running: (path, rows per trial id)."""
    db = tmp_path_factory.mktemp("db") / "pbsc.sqlite3"
    recorder = Recorder(db)
    rows = {}
    for seed, status in enumerate(("completed", "stopped", None)):
        trial_id = recorder.begin_trial(
            f"s{seed}", f"V0{seed}", "dominant", "shared", {"v_max": 0.2}, CIRCLE.as_dict()
        )
        rows[trial_id] = awkward_rows(1500 + 100 * seed, seed)
        for i in range(0, len(rows[trial_id]), 100):
            recorder.append(trial_id, rows[trial_id][i : i + 100])
        if status is not None:
            recorder.end_trial(trial_id, status, CIRCLE)
    assert recorder.flush()
    yield db, rows, recorder
    recorder.close()


def csv_columns(db, trial_id: int) -> dict[str, list[float]]:
    with Reader(db) as reader:
        lines = "".join(reader.samples_csv(trial_id, 500)).splitlines()
    header = lines[0].split(",")
    values = [[float(v) for v in line.split(",")] for line in lines[1:]]
    return {name: [row[i] for row in values] for i, name in enumerate(header)}


def assert_same_bits(table, columns: dict[str, list[float]]) -> None:
    assert table.column_names == list(SAMPLE_COLUMNS) == list(columns)
    for name in SAMPLE_COLUMNS:
        got = table.column(name).to_numpy()
        assert got.dtype == np.float64, name
        assert np.array_equal(got.view(np.int64), np.array(columns[name]).view(np.int64)), name


def test_export_writes_every_trial_and_each_column_exactly_as_its_csv(recorded, tmp_path):
    db, rows, _ = recorded
    assert main(["export", "--db", str(db), "--out", str(tmp_path)]) == 0
    with Reader(db) as reader:
        recorded_trials = reader.trials()
    trials = pq.read_table(tmp_path / TRIALS_FILE)
    assert trials.to_pylist() == [row._asdict() for row in recorded_trials]
    assert trials.schema.field("id").type == "int64"
    assert trials.column("ended_at").null_count == 1  # the running trial
    for trial_id in rows:
        table = pq.read_table(tmp_path / trial_file(trial_id))
        assert_same_bits(table, csv_columns(db, trial_id))
        assert np.array_equal(table.to_pandas().to_numpy(), rows[trial_id])
    assert pq.read_metadata(tmp_path / trial_file(1)).row_group(0).column(0).compression == "ZSTD"


def test_export_of_chosen_trials_and_a_missing_one(recorded, tmp_path, capsys):
    db, rows, _ = recorded
    assert main(["export", "--db", str(db), "--out", str(tmp_path), "--trial", "2"]) == 0
    assert {p.name for p in tmp_path.iterdir()} == {TRIALS_FILE, trial_file(2)}
    assert pq.read_table(tmp_path / TRIALS_FILE).column("id").to_pylist() == [2]
    capsys.readouterr()
    assert main(["export", "--db", str(db), "--out", str(tmp_path), "--trial", "2", "99"]) == 2
    printed = capsys.readouterr()
    assert printed.out == "" and "--trial: no trial 99" in printed.err
    assert main(["export", "--db", str(tmp_path / "none.sqlite3"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_the_parquet_route_gives_the_same_columns_as_the_csv(recorded):
    db, rows, recorder = recorded
    with TestClient(create_app(SessionManager(1, recorder), recorder)) as client:
        response = client.get("/api/trials/1/samples.parquet")
        assert response.status_code == 200
        assert response.headers["content-type"] == "application/vnd.apache.parquet"
        assert 'filename="trial-1.parquet"' in response.headers["content-disposition"]
        assert_same_bits(pq.read_table(io.BytesIO(response.content)), csv_columns(db, 1))
        missing = client.get("/api/trials/99/samples.parquet")
        assert missing.status_code == 404 and "no trial 99" in missing.json()["detail"]
