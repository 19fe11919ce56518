"""REST over the recorded trials (app/live/rest/trials.py) under load: one trial downloaded as
CSV and as Parquet by many clients at once, while another session records, against a real
`pbsc demo` server. Every copy must be whole, the same as every other, and the trial's rows
value for value. And a database that cannot be read: the download refused, with SQLite's
reason."""

from __future__ import annotations

import io
import sqlite3
from concurrent.futures import ThreadPoolExecutor

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import poll_json, running_demo, served_app

from app.loop.samples import SAMPLE_COLUMNS
from app.recording.reader import Reader
from controller import Circle

pytestmark = pytest.mark.slow

COPIES = 8
"""Downloads of each format at once."""
RECORD_SECONDS = 8.0
"""Simulated time the downloaded trial records (about 8000 rows, 4 of the CSV's blocks)."""


def _recorded_trial(http: httpx.Client) -> int:
    """A trial of an autopilot session, stopped after RECORD_SECONDS of simulated time."""
    session = http.post("/api/sessions", json={"autopilot": True}).json()["id"]
    trial = http.post(f"/api/sessions/{session}/trial", json={"action": "start"}).json()
    poll_json(
        http, f"/api/sessions/{session}/state", lambda s: s["trial_time"] >= RECORD_SECONDS,
        timeout=120, what="the trial recording for RECORD_SECONDS",
    )  # fmt: skip
    http.post(f"/api/sessions/{session}/trial", json={"action": "stop"})
    http.delete(f"/api/sessions/{session}")
    return int(trial["trial_id"])


def test_downloads_at_once_while_a_session_records_are_whole_and_identical(tmp_path):
    with (
        running_demo(tmp_path / "data") as demo,
        httpx.Client(base_url=demo.base, timeout=120) as http,
    ):
        trial_id = _recorded_trial(http)
        poll_json(
            http, f"/api/trials/{trial_id}", lambda t: t["status"] != "running",
            timeout=60, what="the stopped trial written",
        )  # fmt: skip
        busy = http.post("/api/sessions", json={"autopilot": True}).json()["id"]
        http.post(f"/api/sessions/{busy}/trial", json={"action": "start"})

        def get(url: str) -> bytes:
            response = http.get(url)
            assert response.status_code == 200, response.text
            return response.content

        urls = [f"/api/trials/{trial_id}/samples.{kind}" for kind in ("csv", "parquet")]
        with ThreadPoolExecutor(2 * COPIES) as pool:
            copies = list(pool.map(get, [url for url in urls for _ in range(COPIES)]))
        assert http.get(f"/api/sessions/{busy}/state").json()["trial_status"] == "running"
        expected_rows = http.get(f"/api/trials/{trial_id}").json()["samples"]

    with Reader(demo.db) as db:
        stored = db.samples(trial_id)
    with sqlite3.connect(demo.db) as raw:
        (db_rows,) = raw.execute(
            "SELECT COUNT(*) FROM samples WHERE trial_id = ?", (trial_id,)
        ).fetchone()
    assert len(stored) == expected_rows == db_rows > RECORD_SECONDS * 900

    csvs, parquets = copies[:COPIES], copies[COPIES:]
    assert all(copy == csvs[0] for copy in csvs), "the CSV copies differ"
    assert all(copy == parquets[0] for copy in parquets), "the Parquet copies differ"
    lines = csvs[0].decode().splitlines()
    assert lines[0] == ",".join(SAMPLE_COLUMNS)
    from_csv = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    np.testing.assert_array_equal(from_csv, stored)
    table = pq.read_table(io.BytesIO(parquets[0]))
    assert table.column_names == list(SAMPLE_COLUMNS)
    np.testing.assert_array_equal(table.to_pandas().to_numpy(), stored)


def test_a_database_that_cannot_be_read_is_a_503_naming_the_file_and_sqlites_reason(tmp_path):
    with served_app(tmp_path / "pbsc.sqlite3") as app, httpx.Client(base_url=app.base) as http:
        trial_id = app.manager.recorder.begin_trial(
            "s",
            "V01",
            "dominant",
            "shared",
            {"v_max": 0.2},
            Circle((0.5, 0.0, 0.5), 0.05).as_dict(),
        )
        assert app.manager.recorder.flush()
        with sqlite3.connect(tmp_path / "pbsc.sqlite3") as db:
            db.execute("DROP TABLE samples")
        for url in [
            f"/api/trials/{trial_id}/samples.csv",
            f"/api/trials/{trial_id}/samples.parquet",
        ]:
            refused = http.get(url)
            assert refused.status_code == 503, (url, refused.text)
            assert "pbsc.sqlite3" in refused.json()["detail"], url
            assert "no such table: samples" in refused.json()["detail"], url
