"""A full disk, for real: the database on a small tmpfs the test mounts, filled by a ballast file
until the kernel says ENOSPC. What was committed stays readable and whole, the trial that lost
rows ends 'incomplete', the participants' store and REST refuse with 503 naming the disk, the
live state says recording stopped and why, and recording resumes once the ballast is gone,
without a restart (docs/recording.md, "When the disk is full")."""

from __future__ import annotations

import sqlite3
import subprocess
import time
from collections.abc import Iterator
from contextlib import closing, suppress
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import poll_json, running_demo, wait_until
from test_recording_recorder import CIRCLE, begin, circle_rows

from app.live.manager import SessionManager
from app.live.view.viewer import trial_line
from app.recording.maintenance import check
from app.recording.participants import ParticipantStore, ParticipantStoreError
from app.recording.recorder import Recorder

DISK_BYTES = 8 << 20
"""The tmpfs's size: room for the database and a few seconds of rows."""


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A folder on a tmpfs of DISK_BYTES, mounted for the test (root only)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={DISK_BYTES}", "tmpfs", str(disk)],
        capture_output=True, text=True,
    )  # fmt: skip
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs (needs root): {mount.stderr.strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def fill(disk: Path) -> Path:
    """Write a ballast file on `disk` until it is full; the file."""
    ballast = disk / "ballast"
    with open(ballast, "wb") as out, suppress(OSError):
        while True:
            out.write(b"\0" * 65536)
            out.flush()
    return ballast


def integrity(db_path: Path) -> tuple[str, ...]:
    with closing(sqlite3.connect(f"file:{db_path}?mode=ro", uri=True)) as db:
        return db.execute("PRAGMA integrity_check").fetchone()


def test_a_full_disk_loses_only_the_rows_that_did_not_fit_and_recording_resumes(small_disk):
    db_path = small_disk / "pbsc.sqlite3"
    recorder = Recorder(db_path)
    store = ParticipantStore(db_path)
    rows = np.array(circle_rows(6000))
    trial_id = begin(recorder)
    recorder.append(trial_id, rows[:200])
    assert recorder.flush() and recorder.ok, recorder.message

    ballast = fill(small_disk)
    recorder.append(trial_id, rows[200:4000])
    assert recorder.flush()
    assert not recorder.ok and "disk is full" in recorder.message, recorder.message
    with pytest.raises(ParticipantStoreError, match="disk is full"):
        store.create(0, 4, 10.0, lambda pid: "{}")
    # Everything committed is there, whole, while the disk is full.
    assert integrity(db_path) == ("ok",)
    assert np.array_equal(recorder.samples(trial_id), rows[:200])
    ended = []
    recorder.end_trial(trial_id, "completed", CIRCLE, lambda *end: ended.append(end))
    assert recorder.flush() and ended[0][0] == "incomplete"
    # The experimenter's Viser panel says so, under the trial line, naming the disk.
    manager = SessionManager(1, recorder)
    line = trial_line(manager.create("headless").snapshot())
    manager.close_all()
    assert "**Not recording** — not recording: cannot write" in line and "disk is full" in line

    ballast.unlink()
    wait_until(lambda: recorder.ok, 10.0, "recording to resume once the disk has room")
    assert "again" in recorder.message
    assert recorder.flush()
    trial = recorder.trial(trial_id)
    assert (trial["status"], trial["samples_taken"], trial["samples"]) == ("incomplete", 4000, 200)
    after = begin(recorder)  # a trial after the disk had room again is whole
    recorder.append(after, rows)
    recorder.end_trial(after, "completed", CIRCLE)
    assert recorder.flush()
    trial = recorder.trial(after)
    assert (trial["status"], trial["samples_taken"], trial["samples"]) == ("completed", 6000, 6000)
    assert store.create(0, 4, 10.0, lambda pid: "{}").id == 1
    store.close()
    recorder.close()
    assert integrity(db_path) == ("ok",)
    found = check(db_path)  # `pbsc db check` names the trial that lost rows, and only it
    assert found.problems == [f"trial {trial_id}: 4000 samples taken, 200 rows"]


@pytest.mark.slow
def test_the_experimenter_sees_a_full_disk_and_the_demo_recovers_without_a_restart(small_disk):
    with running_demo(small_disk) as demo, httpx.Client(base_url=demo.base, timeout=30) as http:
        pid = http.post("/api/participants", json={"loops": 2, "rest": 0.0}).json()["id"]
        sid = http.post("/api/sessions", json={"autopilot": True}).json()["id"]
        protocol = http.post(f"/api/participants/{pid}/protocol", json={"session_id": sid})
        assert protocol.status_code == 201, protocol.text
        other = http.post("/api/sessions", json={"autopilot": True}).json()["id"]
        trial_id = http.post(f"/api/sessions/{other}/trial", json={"action": "start"}).json()[
            "trial_id"
        ]

        ballast = fill(small_disk)
        state = poll_json(
            http, f"/api/sessions/{other}/state", lambda s: not s["recording"], timeout=60,
            what="the running trial's rows to stop fitting on the disk",
        )  # fmt: skip
        assert "disk is full" in state["recording_message"]
        refused = http.post("/api/participants", json={})
        assert refused.status_code == 503 and "disk is full" in refused.json()["detail"]
        start = http.post(f"/api/sessions/{sid}/protocol/start", json={"position": 1})
        assert start.status_code == 503 and "disk is full" in start.json()["detail"], start.text
        time.sleep(1.0)  # the running trial goes on for a second with nowhere to write its rows
        http.post(f"/api/sessions/{other}/trial", json={"action": "stop"})
        assert integrity(small_disk / "pbsc.sqlite3") == ("ok",)

        ballast.unlink()
        for session in (other, sid):  # each loop process's writer finds room on its own
            poll_json(
                http, f"/api/sessions/{session}/state", lambda s: s["recording"], timeout=60,
                what="recording to resume once the disk has room",
            )  # fmt: skip
        trial = poll_json(
            http, f"/api/trials/{trial_id}", lambda t: t["status"] != "running", timeout=30,
            what="the stopped trial's end to be written",
        )  # fmt: skip
        assert trial["status"] == "stopped" and trial["samples"] < trial["samples_taken"]
        start = http.post(f"/api/sessions/{sid}/protocol/start", json={"position": 1})
        assert start.status_code == 200, start.text
        assert http.post("/api/participants", json={}).status_code == 201
    assert integrity(small_disk / "pbsc.sqlite3") == ("ok",)
