"""`pbsc soak`: the invariant checker on planted violations, the loop's lateness statistics, and
a short real soak whose report is read back (docs/soak.md)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until

from app.cli import main
from app.live.manager import SessionManager
from app.loop.samples import COLUMN, SAMPLE_COLUMNS
from app.recording.recorder import Recorder
from app.tools.harness import READY_LINE, DemoOptions
from app.tools.soak import (
    EXPORTS,
    SampleCheck,
    SoakError,
    _start_server,
    check_samples,
    format_table,
)
from controller.paths import study_circle
from robot.kinematics import Kinematics
from robot.model import HOME_Q, resolve_model
from robot.robot import Robot

V_MAX = 0.2


@pytest.fixture(scope="module")
def limits() -> tuple[np.ndarray, np.ndarray]:
    kinematics = Kinematics(resolve_model("bundled"))
    return kinematics.lower, kinematics.upper


def _rows(n: int) -> np.ndarray:
    """n clean rows: at rest at HOME_Q."""
    rows = np.zeros((n, len(SAMPLE_COLUMNS)))
    rows[:, COLUMN["q1"] : COLUMN["q7"] + 1] = HOME_Q
    rows[:, COLUMN["safety_ok"]] = 1.0
    return rows


def _record(tmp_path, trials: dict[str, np.ndarray]):
    """Each session's rows as one trial in a real database; its path."""
    recorder = Recorder(tmp_path / "pbsc.sqlite3")
    path = study_circle(Robot().ee_home)
    for session_id, rows in trials.items():
        trial_id = recorder.begin_trial(
            session_id, "p01", "dominant", "shared", {"v_max": V_MAX}, path.as_dict()
        )
        recorder.append(trial_id, rows)
        recorder.end_trial(trial_id, "completed", path)
    recorder.close()
    return tmp_path / "pbsc.sqlite3"


def test_checker_catches_each_planted_violation_and_passes_the_bounds(tmp_path, limits):
    lower, upper = limits
    bad = _rows(6)
    bad[0, COLUMN["v_sx"] : COLUMN["v_sz"] + 1] = (0.15, 0.15, 0.0)  # |v_s| = 0.212 > 0.2
    bad[1, COLUMN["q4"]] = upper[3] + 1e-3  # joint 4 beyond its upper limit
    bad[2, COLUMN["eta_h"]] = math.nan  # a NaN, stored as NULL
    bad[3, COLUMN["f_fieldy"]] = math.inf
    clean = _rows(4)
    clean[0, COLUMN["v_sy"]] = V_MAX  # exactly at the saturation: allowed
    clean[1, COLUMN["q1"] : COLUMN["q7"] + 1] = lower  # exactly at the limits: allowed
    clean[2, COLUMN["q1"] : COLUMN["q7"] + 1] = upper
    checks = check_samples(_record(tmp_path, {"bad": bad, "clean": clean}), lower, upper)

    assert checks["bad"].samples == 6 and not checks["bad"].ok
    assert checks["bad"].v_s_over == 1
    assert checks["bad"].v_s_max == pytest.approx(math.hypot(0.15, 0.15))
    assert checks["bad"].q_outside == 1 and checks["bad"].q_margin == pytest.approx(-1e-3)
    assert checks["bad"].nonfinite == 2
    assert checks["clean"] == SampleCheck(
        samples=4, v_s_max=V_MAX, v_s_over=0, q_margin=0.0, q_outside=0, nonfinite=0
    )


def test_lateness_statistics_are_ordered_and_restart_on_reset(tmp_path):
    recorder = Recorder(None)
    manager = SessionManager(1, recorder)
    try:
        session = manager.create("headless")
        time.sleep(1.2)
        snap = session.snapshot()
        assert snap.steps > 500 and snap.wall_time > 1.0
        assert 0.0 < snap.late_p50_ms <= snap.late_p99_ms
        assert snap.late_peak_ms >= snap.late_p99_ms - 0.1  # p99 is a bin's upper edge
        session.reset()
        time.sleep(0.1)
        after = session.snapshot()
        # Counted again from the reset: the peak from zero, and the overruns only among the
        # steps since (how many there are depends on the machine's load, not on the reset).
        assert after.late_peak_ms == 0.0 and after.overruns <= after.steps - snap.steps
        assert after.steps > snap.steps and after.wall_time > snap.wall_time
    finally:
        manager.close_all()
        recorder.close()


def test_bad_arguments_exit_2(capsys):
    assert main(["soak", "--sessions", "0"]) == 2
    assert main(["soak", "--minutes", "-1"]) == 2
    assert "out of range" in capsys.readouterr().err
    assert main(["soak", "--sessions", "2", "--viser-tabs", "3"]) == 2
    assert "--viser-tabs = 3 is out of range [0, 2]" in capsys.readouterr().err
    assert main(["soak", "--unwatched", "--viser-tabs", "1"]) == 2
    assert "--viser-tabs needs Viser, which --unwatched leaves out" in capsys.readouterr().err
    assert main(["soak", "--loop-cpus", "0-"]) == 2
    assert "pbsc soak: --loop-cpus '0-' is not a CPU list" in capsys.readouterr().err
    # refused here, not as the server's exit status once it started (or a traceback)
    assert main(["soak", "--sessions", "2", "--sessions-per-loop", "3"]) == 2
    assert capsys.readouterr().err == (
        "pbsc soak: --sessions-per-loop = 3 is out of range [1, 2] (the sessions)\n"
    )
    assert main(["soak", "--model", "/no/such/model.xml"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("pbsc soak: --model /no/such/model.xml: ") and len(err.splitlines()) == 1


def test_a_server_that_cannot_start_is_reported_with_the_end_of_its_log(tmp_path):
    # The soak's folder may be temporary: the message carries what the server said.
    with pytest.raises(SoakError, match=r"(?s)did not start \(status 2\).*--max-sessions = 0"):
        _start_server(DemoOptions(data=tmp_path, max_sessions=0))


@pytest.mark.slow
def test_short_soak_reports_every_session_and_checks_its_samples(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "soak", "--sessions", "2", "--minutes", "0.4",
         "--json", "--data", str(tmp_path)],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    report = json.loads(result.stdout)
    assert result.returncode == (0 if report["ok"] else 1), result.stderr
    assert report["seconds"] >= 24 and len(report["sessions"]) == 2
    assert report["loop_processes"] == 1  # pbsc demo's default: both sessions in one
    # The tree's CPU per session and period, in bench steps of this run.
    assert report["loop_step_us"] > 0 and report["session_period_cpu_us"] > 0
    assert report["session_period_cpu_steps"] == pytest.approx(
        report["session_period_cpu_us"] / report["loop_step_us"]
    )
    # ... and by part: the loop processes stepped, the writers wrote, the servers streamed.
    parts = report["session_period_cpu_parts_us"]
    assert set(parts) == {"servers", "loops", "writers"} and all(v > 0 for v in parts.values())
    assert sum(parts.values()) == pytest.approx(report["session_period_cpu_us"])
    assert report["viser_tabs"] == 0 and report["loop_cpus"] is None
    exports = report["exports"]  # a completed trial's samples.parquet, timed under the load
    assert exports["trial_rows"] > 10_000 and len(exports["parquet_s"]) == EXPORTS
    assert all(0.0 < t < 60.0 for t in exports["parquet_s"])
    assert (tmp_path / "pbsc.sqlite3").exists()
    # The server's CPU is its processes' own (exact); the machine's busy share is read from the
    # kernel's idle time, which on this VM may count a CPU idle through the loops' short bursts
    # (app.tools.soak._machine_idle), so it is only checked to be a share.
    assert report["server_cpu"] > 0.0 and 0.0 <= report["machine_busy"] <= 1.0
    for s in report["sessions"]:
        # The invariants hold whatever the machine's load; the timing targets may not here.
        assert s["v_s_over"] == 0 and s["q_outside"] == 0 and s["nonfinite"] == 0
        assert s["samples"] > 10_000 and 0.0 < s["v_s_max"] <= V_MAX
        assert 0.0 < s["q_margin"] < math.pi
        assert sum(s["trials"].values()) >= 1 and s["steps"] > 10_000
        assert s["feedback_hz"] > 0 and s["feedback_gap_max_ms"] > 0
        assert 0.0 < s["rtf"] < 1.1 and 0.0 < s["late_p50_ms"] <= s["late_p99_ms"]
        assert all("rtf" in failure or "lateness" in failure for failure in s["failures"]), s[
            "failures"
        ]


@pytest.mark.slow
def test_an_unwatched_soak_runs_without_viser_or_feedback_streams(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "soak", "--sessions", "1", "--minutes", "0.25",
         "--unwatched", "--json", "--data", str(tmp_path)],
        capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    report = json.loads(result.stdout)
    assert result.returncode == (0 if report["ok"] else 1), result.stderr
    assert report["unwatched"] and report["viser_tabs"] == 0
    # No Viser: the demo printed no 3-D view; and no stream was read, which is no failure.
    log = (tmp_path / "server.log").read_text()
    assert "feedback page and REST:" in log and "3-D view and GUI:" not in log, log
    (s,) = report["sessions"]
    assert s["feedback_hz"] is None and s["feedback_gap_max_ms"] is None
    assert not any("feedback" in failure for failure in s["failures"])
    # The sessions ran, recorded and were checked as in any soak.
    assert s["samples"] > 5_000 and s["v_s_over"] == 0 and s["nonfinite"] == 0
    assert set(report["session_period_cpu_parts_us"]) == {"servers", "loops", "writers"}
    # the table's two feedback columns say "-"
    assert format_table(report).splitlines()[3].split().count("-") == 2


@pytest.mark.slow
def test_a_server_killed_during_the_run_ends_the_soak_with_its_status(tmp_path):
    with _soak_serving(tmp_path) as (soak, server):
        time.sleep(5)  # the sessions exist and are driven
        os.kill(server, signal.SIGKILL)
        out, err = soak.communicate(timeout=60)
    assert soak.returncode == 1 and "Traceback" not in err, err
    assert "soak failed:" in err and "the server had exited (status -9)" in err, err


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_soak_stopped_by_a_signal_stops_its_server(tmp_path, sig):
    with _soak_serving(tmp_path) as (soak, server):
        time.sleep(5)  # the sessions exist and are driven
        soak.send_signal(sig)
        out, err = soak.communicate(timeout=60)
    assert soak.returncode == 130 and "Traceback" not in err, err
    assert "stopped before the end; its server was stopped" in err, err
    assert not Path(f"/proc/{server}").exists(), "the soak's server outlived it"


@contextlib.contextmanager
def _soak_serving(data: Path) -> Iterator[tuple[subprocess.Popen, int]]:
    """A 1-session, 2-minute `pbsc soak` into `data` (output piped), once its server has come
    up: the soak and its server's pid; the soak is killed on leaving if it still runs."""
    soak = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "soak", "--sessions", "1", "--minutes", "2",
         "--data", str(data)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        server = wait_until(lambda: _server_of(soak.pid), 60.0, "the soak's server")
        log = data / "server.log"
        wait_until(
            lambda: READY_LINE in (log.read_text() if log.exists() else ""), 60.0,
            "the soak's server to come up",
        )  # fmt: skip
        yield soak, server
    finally:
        soak.kill()


def _server_of(soak: int) -> int | None:
    """The pid of the `pbsc demo` the soak `soak` (a pid) started, if it runs."""
    found = subprocess.run(
        ["pgrep", "-P", str(soak), "-f", "app.cli demo"], capture_output=True, text=True
    ).stdout.split()
    return int(found[0]) if found else None
