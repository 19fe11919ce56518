"""SQLite recording: the exact schema, batches within 0.5 s, metrics of the stored samples,
'interrupted' after a kill (a real SIGKILL of a demo server), and running on without a disk."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import sqlite3
import subprocess
import threading
import time
from contextlib import closing
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import wait_until

from app.live.manager import SessionManager
from app.loop.samples import SAMPLE_COLUMNS
from app.recording.protocol_schema import STUDY_SCHEMA
from app.recording.recorder import Recorder, RecordingUnavailable, metrics_of, open_database
from app.study.database import load_db
from app.tools.harness import DemoOptions, start_demo
from controller import Circle, LawParams
from controller.metrics import MetricParams

CIRCLE = Circle((0.5, 0.0, 0.5), 0.05)
TRIALS_SCHEMA = [
    ("id", "INTEGER"), ("session_id", "TEXT"), ("volunteer_id", "TEXT"), ("hand", "TEXT"),
    ("mode", "TEXT"), ("started_at", "REAL"), ("ended_at", "REAL"), ("status", "TEXT"),
    ("params_json", "TEXT"), ("path_json", "TEXT"), ("metrics_json", "TEXT"),
    ("loops", "INTEGER"), ("samples_taken", "INTEGER"),
]  # fmt: skip


OLD_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS trials(\n"
    "    id INTEGER PRIMARY KEY, session_id TEXT, volunteer_id TEXT, hand TEXT, mode TEXT,\n"
    "    started_at REAL, ended_at REAL, status TEXT, params_json TEXT, path_json TEXT,\n"
    "    metrics_json TEXT);\n"
    'CREATE TABLE IF NOT EXISTS samples(trial_id INTEGER, k INTEGER, "t" REAL, "xx" REAL, '
    '"xy" REAL, "xz" REAL, "handlex" REAL, "handley" REAL, "handlez" REAL, "fx" REAL, '
    '"fy" REAL, "fz" REAL, "f_personx" REAL, "f_persony" REAL, "f_personz" REAL, '
    '"v_hx" REAL, "v_hy" REAL, "v_hz" REAL, "v_rx" REAL, "v_ry" REAL, "v_rz" REAL, '
    '"v_sx" REAL, "v_sy" REAL, "v_sz" REAL, "x_dx" REAL, "x_dy" REAL, "x_dz" REAL, '
    '"f_fieldx" REAL, "f_fieldy" REAL, "f_fieldz" REAL, "s_near" REAL, "eta_h" REAL, '
    '"eta_r" REAL, "eta_s" REAL, "eta_exec" REAL, "h_smoothness" REAL, '
    '"h_directness" REAL, "r_smoothness" REAL, "r_directness" REAL, "s_smoothness" REAL, '
    '"s_directness" REAL, "exec_smoothness" REAL, "exec_directness" REAL, "q1" REAL, '
    '"q2" REAL, "q3" REAL, "q4" REAL, "q5" REAL, "q6" REAL, "q7" REAL, "safety_ok" REAL);'
    "\nCREATE INDEX IF NOT EXISTS samples_by_trial ON samples(trial_id, k);\n"
)
"""The layout as pbsc wrote it before the trials stored their loops and samples (copied, not
imported): databases recorded then must open, gain those two columns, and read back."""


def circle_rows(n: int, loops: float = 4.5) -> list[list[float]]:
    """n samples going `loops` times clockwise around CIRCLE, 1 ms apart."""
    rows = np.zeros((n, len(SAMPLE_COLUMNS)))
    col = {name: i for i, name in enumerate(SAMPLE_COLUMNS)}
    k = np.arange(n)
    theta = -2 * math.pi * loops * k / n
    rows[:, col["t"]] = 0.001 * (k + 1)
    rows[:, col["xx"]] = 0.5 + 0.05 * np.cos(theta)
    rows[:, col["xy"]] = 0.05 * np.sin(theta)
    rows[:, col["xz"]] = 0.5
    rows[:, col["fx"]] = 3.0 + np.sin(k / 50.0)
    rows[:, col["v_hy"]] = rows[:, col["v_sy"]] = -0.05
    rows[:, col["eta_h"]] = rows[:, col["eta_exec"]] = 0.8
    rows[:, col["safety_ok"]] = 1.0
    return rows.tolist()


def begin(recorder: Recorder) -> int:
    return recorder.begin_trial("s1", "v1", "dominant", "shared", {"v_max": 0.2},
                                CIRCLE.as_dict())  # fmt: skip


def test_schema_is_exactly_the_studys(tmp_path):
    recorder = Recorder(tmp_path / "db.sqlite3")
    recorder.close()
    db = sqlite3.connect(tmp_path / "db.sqlite3")
    trials = [(row[1], row[2]) for row in db.execute("PRAGMA table_info(trials)")]
    samples = [(row[1], row[2]) for row in db.execute("PRAGMA table_info(samples)")]
    assert trials == TRIALS_SCHEMA
    assert samples == [("trial_id", "INTEGER"), ("k", "INTEGER")] + [
        (name, "REAL") for name in SAMPLE_COLUMNS
    ]
    assert db.execute("PRAGMA journal_mode").fetchone() == ("wal",)


def test_processes_opening_one_new_database_together_all_record(tmp_path):
    """The demo's loop processes open one new database as they start, together. Switching it to
    WAL fails at once for all but one ('database is locked', no busy wait: 19 of 200 rounds of 4
    bare connections here); each must still open it, in WAL mode, next id 1."""
    for round_ in range(100):
        db_path = tmp_path / f"new{round_}.sqlite3"
        start = threading.Barrier(4)
        opened: list[int | Exception] = []

        def open_together(path=db_path, start=start, opened=opened) -> None:
            start.wait()
            try:
                opened.append(open_database(path))
            except sqlite3.Error as error:
                opened.append(error)

        threads = [threading.Thread(target=open_together) for _ in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert opened == [1, 1, 1, 1], f"round {round_}: {opened}"
        with closing(sqlite3.connect(db_path)) as db:
            assert db.execute("PRAGMA journal_mode").fetchone() == ("wal",)


def _layout(db_path) -> list[tuple]:
    with closing(sqlite3.connect(db_path)) as db:
        return db.execute(
            "SELECT type, name, tbl_name, sql FROM sqlite_master ORDER BY name"
        ).fetchall()


def test_a_database_of_the_old_layout_gains_loops_and_samples_and_reads_back(tmp_path):
    old = tmp_path / "old.sqlite3"
    rows = circle_rows(6000)
    with closing(sqlite3.connect(old)) as db:
        db.execute("PRAGMA journal_mode=WAL")
        db.executescript(OLD_SCHEMA)
        path, params = json.dumps(CIRCLE.as_dict()), json.dumps(LawParams().as_dict())
        db.execute(
            "INSERT INTO trials VALUES (?,?,?,?,?,?,?,?,?,?,?)",
            (1, "s1", "V01", "dominant", "shared", 1000.0, 1006.0, "completed", params, path,
             json.dumps(metrics_of(np.array(rows), CIRCLE, MetricParams()))),
        )  # fmt: skip
        db.execute(
            "INSERT INTO trials VALUES (?,?,?,?,?,?,?,?,?,?,?)",
            (2, "s1", "V01", "dominant", "standalone", 2000.0, None, "running", params, path,
             None),
        )  # fmt: skip
        # A protocol trial of a participant run with 2 loops per trial, its metrics stored as
        # the writer of then did: against 4 loops.
        db.executescript(STUDY_SCHEMA)
        db.execute("INSERT INTO participants VALUES (1, 0.0, 0, 2, 0.0, '{}', 'done')")
        db.execute("INSERT INTO protocol_trials VALUES (3, 1, 1, 'dominant', 'shared', 'A',"
                   " 'complete', 0)")  # fmt: skip
        two = circle_rows(3000, loops=2.5)
        db.execute(
            "INSERT INTO trials VALUES (?,?,?,?,?,?,?,?,?,?,?)",
            (3, "s1", "P1", "dominant", "shared", 3000.0, 3003.0, "completed", params, path,
             json.dumps(metrics_of(np.array(two), CIRCLE, MetricParams()))),
        )  # fmt: skip
        for trial_id, trial_rows in ((1, rows), (2, rows[:1500]), (3, two)):
            db.executemany(
                f"INSERT INTO samples VALUES ({', '.join('?' * (2 + len(SAMPLE_COLUMNS)))})",
                [(trial_id, k, *row) for k, row in enumerate(trial_rows)],
            )
        db.commit()
    before = _layout(old)

    recorder = Recorder(old)
    assert recorder.ok, recorder.message
    assert [t["id"] for t in recorder.trials()] == [3, 2, 1]
    done, killed = recorder.trial(1), recorder.trial(2)
    assert (done["loops"], done["samples_taken"], killed["loops"], killed["samples_taken"]) == (
        4, 6000, 4, 1500
    )  # fmt: skip
    protocol = recorder.trial(3)
    assert protocol["loops"] == 2 and protocol["samples_taken"] == protocol["samples"] == 3000
    assert protocol["metrics"] == metrics_of(np.array(two), CIRCLE, MetricParams(loops=2))
    assert protocol["metrics"]["complete"]
    assert done["status"] == "completed" and done["samples"] == 6000
    assert done["params"] == LawParams().as_dict() and done["path"] == CIRCLE.as_dict()
    assert done["metrics"]["complete"] and done["metrics"]["loops_completed"] == 4
    assert killed["status"] == "interrupted" and killed["samples"] == 1500
    assert killed["ended_at"] == pytest.approx(2000.0 + 1.5)
    assert np.array_equal(recorder.samples(1), np.array(rows))
    csv = "".join(recorder.samples_csv(1)).splitlines()
    assert csv[0] == ",".join(SAMPLE_COLUMNS) and [float(v) for v in csv[-1].split(",")] == rows[-1]
    assert recorder.begin_trial("s2", "V02", "dominant", "shared", {}, CIRCLE.as_dict()) == 4
    recorder.close()

    study = load_db(old, "all")
    records, problems = study.records, study.problems
    assert [(r.volunteer, r.hand, r.mode) for r in records] == [
        ("V01", "dominant", "shared"), ("P1", "dominant", "shared")
    ]  # fmt: skip
    assert records[0].metrics.loops_completed == 4 and records[1].metrics.loops_completed == 2
    assert "V01 dominant standalone: no completed trial (#2 interrupted, 1 of 4 loops)" in problems
    after = _layout(old)
    assert after != before and len(after) == len(before)
    Recorder(tmp_path / "new.sqlite3").close()
    new = _layout(tmp_path / "new.sqlite3")
    assert [row for row in after if row[1] in ("samples", "samples_by_trial", "trials")] == new


def test_a_database_of_another_sample_layout_is_refused_and_left_untouched(tmp_path):
    db_path = tmp_path / "old.sqlite3"
    db = sqlite3.connect(db_path)
    db.execute("CREATE TABLE samples(trial_id INTEGER, k INTEGER, t REAL)")
    db.execute("INSERT INTO samples VALUES (1, 0, 0.5)")
    db.commit()
    db.close()
    recorder = Recorder(db_path)
    assert not recorder.ok and "other columns" in recorder.message
    recorder.close()
    assert sqlite3.connect(db_path).execute("SELECT * FROM samples").fetchall() == [(1, 0, 0.5)]


def test_trial_rows_metrics_and_csv(tmp_path):
    recorder = Recorder(tmp_path / "db.sqlite3")
    trial_id = begin(recorder)
    rows = circle_rows(6000)
    # blocks of whole INSERTs of SAMPLES_PER_INSERT rows, of fewer, and of both, in turn
    starts = np.cumsum([0, *[100, 37, 1, 20, 42] * 30])
    for start, end in itertools.pairwise(starts):
        recorder.append(trial_id, np.array(rows[start:end]))
    received = []
    recorder.end_trial(trial_id, "completed", CIRCLE, lambda *end: received.append(end))
    assert recorder.flush()
    trial = recorder.trial(trial_id)
    assert trial["status"] == "completed" and trial["samples"] == 6000
    assert trial["params"] == {"v_max": 0.2} and trial["path"] == CIRCLE.as_dict()
    stored = recorder.samples(trial_id)
    assert np.array_equal(stored, np.array(rows))
    with sqlite3.connect(tmp_path / "db.sqlite3") as db:
        keys = db.execute(
            "SELECT typeof(trial_id), typeof(k), trial_id, MIN(k), MAX(k), COUNT(DISTINCT k) "
            "FROM samples GROUP BY typeof(trial_id), typeof(k)"
        ).fetchall()
    assert keys == [("integer", "integer", trial_id, 0, 5999, 6000)]
    assert received[0] == ("completed", trial["metrics"])
    assert trial["metrics"] == metrics_of(stored, CIRCLE, MetricParams())
    assert trial["metrics"]["complete"] and trial["metrics"]["loops_completed"] == 4
    csv = "".join(recorder.samples_csv(trial_id)).splitlines()
    assert csv[0] == ",".join(SAMPLE_COLUMNS) and len(csv) == 6001
    assert [float(v) for v in csv[1].split(",")] == rows[0]
    assert [t["id"] for t in recorder.trials()] == [trial_id]
    recorder.close()


def test_rows_reach_the_disk_unasked(tmp_path):
    """Without a flush, rows are committed by the writer's own clock (every COMMIT_PERIOD,
    0.2 s; the loss after a kill is measured by test_sigkill_loses_at_most_half_a_second)."""
    recorder = Recorder(tmp_path / "db.sqlite3")
    trial_id = begin(recorder)
    recorder.append(trial_id, circle_rows(100))
    with closing(sqlite3.connect(tmp_path / "db.sqlite3")) as db:
        wait_until(
            lambda: db.execute("SELECT COUNT(*) FROM samples").fetchone() == (100,), 30.0,
            "the writer to commit queued rows without being asked",
        )  # fmt: skip
    recorder.close()


def test_running_trials_become_interrupted_on_start(tmp_path):
    recorder = Recorder(tmp_path / "db.sqlite3")
    trial_id = begin(recorder)
    recorder.append(trial_id, circle_rows(3000, loops=2.2))
    recorder.close()  # the trial never ends, as when the server is killed
    again = Recorder(tmp_path / "db.sqlite3")
    trial = again.trial(trial_id)
    assert trial["status"] == "interrupted" and trial["samples"] == 3000
    assert trial["metrics"]["complete"] is False and trial["metrics"]["loops_completed"] == 2
    assert trial["ended_at"] == pytest.approx(trial["started_at"] + 3.0)
    assert begin(again) == trial_id + 1
    again.close()


def test_without_a_writable_folder_the_session_runs_and_says_so(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    recorder = Recorder(blocker / "db.sqlite3")
    assert not recorder.ok and "not recording" in recorder.message
    with pytest.raises(RecordingUnavailable):
        recorder.trials()
    manager = SessionManager(1, recorder)
    session = manager.create("headless")
    session.set_handle(session.snapshot().x + [0.0, -0.02, 0.0])
    session.start_trial("v1", "dominant")
    time.sleep(0.3)
    session.stop_trial()
    snap = session.snapshot()
    assert not snap.recording and "not recording" in snap.recording_message
    assert snap.steps > 200 and snap.trial_status == "stopped"
    assert recorder.flush()
    metrics = wait_until(lambda: session.snapshot().metrics, 30.0, "the trial's metrics")
    assert metrics["loops_completed"] == 0
    manager.close_all()
    recorder.close()


def test_past_max_bytes_rows_are_lost_and_the_trial_ends_incomplete(tmp_path):
    recorder = Recorder(tmp_path / "db.sqlite3", max_bytes=64 * 1024)  # a quota
    trial_id = begin(recorder)
    rows = circle_rows(2100)
    recorder.append(trial_id, rows[:100])
    assert recorder.flush() and recorder.ok
    recorder.append(trial_id, rows[100:])  # does not fit
    received = []
    recorder.end_trial(trial_id, "completed", CIRCLE, lambda *end: received.append(end))
    assert recorder.flush()
    assert not recorder.ok and "full" in recorder.message
    status, metrics = received[0]
    assert status == "incomplete" and metrics["loops_completed"] == 4  # of all it had
    recorder.close()  # the trial's end still fits in the file's pages
    again = Recorder(tmp_path / "db.sqlite3")  # what was written before is all there
    trial = again.trial(trial_id)
    assert (trial["status"], trial["samples_taken"], trial["samples"]) == ("incomplete", 2100, 100)
    again.close()


def start_plain_demo(data: Path) -> tuple[subprocess.Popen, str]:
    """`pbsc demo --no-viewer` recording under `data`: (process, base URL) once it answers."""
    demo = start_demo(DemoOptions(data=data, no_viewer=True))
    return demo.process, demo.base


@pytest.mark.slow
def test_sigkill_loses_at_most_half_a_second(tmp_path):
    """The servers and the loop process (which holds the recorder) killed at once; the writer
    process writes what it received. (The servers alone killed: the loop process ends the
    trial 'stopped' itself, tests/test_live_transport_loop_process.py.)"""
    process, base = start_plain_demo(tmp_path)
    try:
        with httpx.Client(base_url=base, timeout=10) as http:
            sid = http.post("/api/sessions", json={"autopilot": True}).json()["id"]
            trial_id = http.post(f"/api/sessions/{sid}/trial", json={"action": "start"}).json()[
                "trial_id"
            ]
            time.sleep(3.0)
            trial_time = http.get(f"/api/sessions/{sid}/state").json()["trial_time"]
            children = Path(f"/proc/{process.pid}/task/{process.pid}/children").read_text()
            for pid in (process.pid, *map(int, children.split())):
                os.kill(pid, signal.SIGKILL)
            process.wait(timeout=10)
    finally:
        process.kill()
        process.communicate()
    db = sqlite3.connect(tmp_path / "pbsc.sqlite3")
    assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    last_t, count = db.execute(
        "SELECT MAX(t), COUNT(*) FROM samples WHERE trial_id = ?", (trial_id,)
    ).fetchone()
    db.close()
    assert trial_time - last_t <= 0.5, f"lost {trial_time - last_t:.3f} s"
    process, base = start_plain_demo(tmp_path)
    try:
        trial = httpx.get(f"{base}/api/trials/{trial_id}").json()
        assert trial["status"] == "interrupted" and trial["samples"] == count
    finally:
        process.send_signal(signal.SIGTERM)
        assert "recordings written" in process.communicate(timeout=20)[0]


@pytest.mark.parametrize("max_bytes", [0, -5, 1.5, "64k"])
def test_a_bad_size_cap_is_refused_by_name(tmp_path, max_bytes):
    with pytest.raises(ValueError, match="max_bytes"):
        Recorder(tmp_path / "db.sqlite3", max_bytes=max_bytes)


def test_a_dead_writer_stops_recording_and_nothing_else(tmp_path):
    recorder = Recorder(tmp_path / "db.sqlite3")
    trial_id = begin(recorder)
    recorder.append(trial_id, circle_rows(100))
    assert recorder.flush() and recorder.ok
    recorder._writer.send_signal(signal.SIGKILL)
    wait_until(lambda: not recorder.ok, 30.0, "the recorder to notice its writer's end")
    assert not recorder.ok and "writer process ended" in recorder.message
    recorder.append(trial_id, circle_rows(10))  # dropped, no error
    assert not recorder.flush(timeout=0.1)
    recorder.close()
    again = Recorder(tmp_path / "db.sqlite3")
    assert again.trial(trial_id)["status"] == "interrupted"
    assert again.trial(trial_id)["samples"] == 100
    again.close()
