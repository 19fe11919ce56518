"""The loop in processes of its own: the command protocol, the snapshots, sessions shared out over
two processes with one trial-id sequence, and the watchdog's three triggers (a stalled loop, a
step that raises, the servers gone)."""

from __future__ import annotations

import math
import multiprocessing
import os
import resource
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import fill_to_cap, wait_until

from app.live.manager import SessionManager
from app.live.scheduler import HELPER_PRIORITY, LOOP_PRIORITY, parse_cpus
from app.live.session import Session
from app.live.session_api import InvalidInput, SessionError, SessionNotFound
from app.live.transport.loop_process import LoopConfig, serve
from app.live.transport.messages import Loop
from app.live.transport.proxies import LoopProcesses, LoopRefused, RemoteManager
from app.live.transport.shared import SnapshotSlots, SnapshotWriter
from app.live.watchdog import WATCHDOG_STALL
from app.recording.recorder import WRITER_NICE, Recorder
from app.tools.harness import DemoOptions, start_demo
from controller import ParameterError
from controller.params import DT

pytestmark = pytest.mark.slow

# The protocol -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def loops(tmp_path_factory):
    """Two loop processes of one session each."""
    data = tmp_path_factory.mktemp("data")
    loops = LoopProcesses(LoopConfig(2, "bundled", data / "db.sqlite3"), per_process=1)
    yield loops
    loops.shutdown()


@pytest.fixture
def remote(loops):
    """A RemoteManager over `loops`; its sessions closed after the test, even a failed one."""
    manager = RemoteManager(loops, 2, "bundled")
    try:
        yield manager
    finally:
        manager.close_all()


def test_commands_raise_the_loop_process_refusals_as_in_process(remote):
    _, session = fill_to_cap(remote)
    with pytest.raises(ParameterError, match="mode must be one of"):
        session.set_mode("bogus")
    with pytest.raises(InvalidInput, match="handle position is"):
        session.set_handle(session.center + [1.0, 0.0, 0.0])
    with pytest.raises(SessionError, match="no trial is running"):
        session.stop_trial()
    with pytest.raises(SessionNotFound):
        remote.get("nothere")
    trial_id = session.start_trial("v1", "dominant")
    with pytest.raises(SessionError, match=f"while trial {trial_id} is running"):
        session.set_mode("impedance")
    session.stop_trial()


def test_a_state_read_after_a_command_shows_it_and_snapshots_come_unasked(remote, loops):
    session = remote.create("headless", mode="standalone")
    session.set_mode("impedance")
    assert session.mode == "impedance" and session.snapshot().mode == "impedance"
    session.set_params(v_max=0.1)
    assert session.params.v_max == 0.1
    steps = session.snapshot().steps
    wait_until(lambda: session.snapshot().steps > steps + 200, 30.0, "200 more steps")
    trial_id = session.start_trial("v1", "dominant")
    assert session.snapshot().trial_status == "running"
    session.stop_trial()
    assert loops.recorder.flush() and loops.recorder.trial(trial_id)["status"] == "stopped"
    session.close()
    assert session.closed and session.id not in [s.id for s in remote.list()]


def test_sessions_go_to_the_process_with_room_and_their_trials_share_one_id_sequence(remote, loops):
    first, second = remote.create("headless"), remote.create("headless")
    assert {first.loop, second.loop} == set(loops.loops)  # one in each process
    ids = [first.start_trial("v1", "dominant"), second.start_trial("v2", "non-dominant")]
    assert ids[1] == ids[0] + 1
    first.stop_trial()
    ids.append(first.start_trial("v1", "dominant"))
    assert ids[2] == ids[1] + 1
    time.sleep(0.3)
    first.stop_trial()
    second.stop_trial()
    assert loops.recorder.flush()
    trials = {trial["id"]: trial for trial in loops.recorder.trials()}
    for trial_id, session in zip(ids, (first, second, first), strict=True):
        assert trial_id in trials and trials[trial_id]["session_id"] == session.id
        assert trials[trial_id]["status"] == "stopped"
        assert loops.recorder.trial(trial_id)["samples"] > 0  # each process's writer wrote
    first.close()  # its place is free again: the next session goes there
    assert remote.create("headless").loop is first.loop


def test_a_loop_process_runs_its_threads_real_time_the_loop_first_and_its_writer_not(remote, loops):
    remote.create("headless")  # its loop thread starts with its first session
    loop = loops.loops[0]
    tasks = Path(f"/proc/{loop.pid}/task")
    threads = [int(t.name) for t in tasks.iterdir()]
    (writer,) = map(int, (tasks / str(loop.pid) / "children").read_text().split())
    if os.geteuid() != 0 and resource.getrlimit(resource.RLIMIT_RTPRIO)[0] < LOOP_PRIORITY:
        pytest.skip("real-time priorities are not permitted to this user")
    real_time = [
        os.sched_getparam(tid).sched_priority
        for tid in threads
        if os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO
    ]
    # The loop thread alone on top; the main thread, the sender and the recorder's feeder and
    # listener below it. (The other threads are native pools, OpenBLAS's, which never hold the
    # GIL.)
    assert sorted(real_time, reverse=True)[:5] == [LOOP_PRIORITY] + 4 * [HELPER_PRIORITY]
    assert os.sched_getscheduler(writer) == os.SCHED_OTHER
    assert os.getpriority(os.PRIO_PROCESS, writer) == WRITER_NICE


@pytest.mark.parametrize(
    ("text", "cpus"), [("1", {1}), ("0,2", {0, 2}), ("2-4", {2, 3, 4}), (" 0 , 3-4 ", {0, 3, 4})]
)
def test_a_cpu_list_reads_as_the_kernel_writes_one(text, cpus):
    assert parse_cpus(text) == cpus


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("a", "'a' is not a CPU list such as 1, 2,3 or 0-3"),
        ("1,", "'1,' is not a CPU list"),
        ("3-1", "'3-1': '3-1' is not a CPU or a range of CPUs"),
        ("-1", "'-1' is not a CPU list"),
        ("0-", "'0-' is not a CPU list"),
    ],
)
def test_a_bad_cpu_list_is_named(text, said):
    with pytest.raises(ValueError) as error:
        parse_cpus(text)
    assert said in str(error.value)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_loop_cpus_keep_the_loops_there_and_everything_else_off_them(tmp_path):
    """`pbsc demo --loop-cpus C`: every thread of the loop processes on C, the servers' and
    the writers' on the other CPUs, a trial recorded all the same."""
    allowed = sorted(os.sched_getaffinity(0))
    loop_cpu = allowed[-1]
    demo = start_demo(
        DemoOptions(
            data=tmp_path,
            no_viewer=True,
            max_sessions=2,
            sessions_per_loop=1,
            loop_cpus=str(loop_cpu),
        )
    )
    process, base = demo.process, demo.base
    try:
        session = httpx.post(f"{base}/api/sessions", json={}).json()["id"]  # its loop thread
        trial = f"{base}/api/sessions/{session}/trial"
        trial_id = httpx.post(trial, json={"action": "start"}).json()["trial_id"]
        time.sleep(0.2)
        assert httpx.post(trial, json={"action": "stop"}).status_code == 200

        def cpus(pid: int) -> list[set[int]]:
            tasks = Path(f"/proc/{pid}/task")
            return [os.sched_getaffinity(int(t.name)) for t in tasks.iterdir()]

        def children(pid: int) -> list[int]:
            return [int(c) for c in (Path(f"/proc/{pid}/task/{pid}/children").read_text().split())]

        loops = [c for c in children(process.pid) if children(c)]  # each with its writer
        writers = [w for loop in loops for w in children(loop)]
        assert len(loops) == 2 and len(writers) == 2
        others = set(allowed) - {loop_cpu}
        assert all(c == {loop_cpu} for loop in loops for c in cpus(loop))
        assert all(c == others for pid in (process.pid, *writers) for c in cpus(pid))
        assert httpx.get(f"{base}/api/trials/{trial_id}").json()["status"] == "stopped"
    finally:
        process.send_signal(signal.SIGINT)
        try:
            output = process.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:  # not left running beside the other tests
            process.kill()
            process.communicate()
            raise
    assert process.returncode == 0, output


def test_the_loop_processes_step_in_turn_over_the_period(loops):
    assert [loop.phase for loop in loops.loops] == [0.0, 0.5 * DT]


def test_the_sessions_per_loop_process_are_checked():
    config = LoopConfig(2, "bundled", None)
    for per_process in (0, 3):
        with pytest.raises(
            ValueError, match=rf"sessions per loop process = {per_process} is out of range"
        ):
            LoopProcesses(config, per_process)


def test_an_unreachable_arm_refuses_the_start_in_one_line(tmp_path):
    with pytest.raises(LoopRefused) as refused:
        LoopProcesses(LoopConfig(1, "bundled", None, robot_ip="127.0.0.1", franka_params=tmp_path))
    assert "\n" not in str(refused.value)


# The watchdog -------------------------------------------------------------------------------


@pytest.fixture
def watched(request):
    """An in-process manager with the stall bound `request.param` (the loop process's, or
    none: a shared machine's stalls would trip it first), two sessions on autopilot."""
    recorder = Recorder(None)
    manager = SessionManager(2, recorder, stall_bound=request.param)
    sessions = [manager.create("headless"), manager.create("headless")]
    for session in sessions:
        session.set_autopilot(True)
    yield manager, sessions
    manager.close_all()
    recorder.close()


def fault_once(session: Session, fault) -> None:
    """The session runs `fault` in its next control period, once (before the period's step,
    which is one compiled call on the simulated FR3)."""
    step = session._step

    def faulty() -> None:
        session._step = step  # type: ignore[method-assign]
        fault()
        step()

    session._step = faulty  # type: ignore[method-assign]


def assert_stopped_until_recover(sessions: list[Session], reason: str) -> None:
    wait_until(
        lambda: not any(s.snapshot().safety_ok for s in sessions),
        30.0,
        f"every robot stopped ({reason})",
    )
    for session in sessions:
        assert session.snapshot().safety_message.startswith(f"watchdog: {reason}")
    time.sleep(0.1)
    held = [s.snapshot().x.copy() for s in sessions]
    steps = [s.snapshot().steps for s in sessions]
    time.sleep(0.3)  # the autopilot still pushes (some 15 mm in that time when it may move)
    for session, x, n in zip(sessions, held, steps, strict=True):
        snap = session.snapshot()
        assert not snap.safety_ok and snap.steps > n + 100  # the loop goes on, at rest
        assert not session.station.robot.interface.qd_target.any()  # commanded to zero
        # the joint targets held; the servos give a little under the person's push
        assert np.linalg.norm(snap.x - x) < 3e-3
    sessions[0].recover()
    x = sessions[0].snapshot().x.copy()
    wait_until(
        lambda: np.linalg.norm(sessions[0].snapshot().x - x) > 1e-3,
        30.0,
        "the recovered arm to move",
    )
    assert not any(s.snapshot().safety_ok for s in sessions[1:])


@pytest.mark.parametrize("watched", [WATCHDOG_STALL], indirect=True)
def test_a_stall_beyond_the_bound_stops_every_robot(watched):
    manager, sessions = watched
    time.sleep(0.2)
    fault_once(sessions[0], lambda: time.sleep(3 * WATCHDOG_STALL))
    assert_stopped_until_recover(sessions, "the loop stalled")
    assert manager.watchdog.trips >= 1


@pytest.mark.parametrize("watched", [math.inf], indirect=True)
def test_a_step_that_raises_stops_its_session_alone_and_the_others_go_on(watched):
    """A fault stays in its session: its robot is stopped (and says why) until recover, while
    the other session of the same loop keeps its steps, its real time and its motion."""
    manager, (other, faulty) = watched
    time.sleep(0.2)

    def fail() -> None:
        raise RuntimeError("a broken step")

    reason = "a loop step raised RuntimeError: a broken step"
    fault_once(faulty, fail)
    assert_stopped_until_recover([faulty], reason)
    assert manager.watchdog.reason == reason
    snap = other.snapshot()
    assert snap.safety_ok and snap.safety_message == ""
    steps, x = snap.steps, snap.x.copy()
    wait_until(lambda: other.snapshot().steps > steps + 300, 30.0, "300 more steps of the other")
    assert np.linalg.norm(other.snapshot().x - x) > 1e-3  # its autopilot still moves it
    assert other.snapshot().rtf > 0.5


@pytest.mark.parametrize("watched", [math.inf], indirect=True)
def test_a_step_that_raises_every_period_leaves_the_other_session_stepping(watched):
    manager, (other, faulty) = watched

    def broken() -> None:
        raise RuntimeError("broken for good")

    faulty._step = broken  # type: ignore[method-assign]
    wait_until(lambda: not faulty.snapshot().safety_ok, 30.0, "the faulty session stopped")
    trips, steps = manager.watchdog.trips, other.snapshot().steps
    wait_until(lambda: other.snapshot().steps > steps + 500, 30.0, "500 more steps of the other")
    assert manager.watchdog.trips > trips + 100  # its every step raised, and was confined
    assert other.snapshot().safety_ok


def test_the_in_process_manager_does_not_stop_on_a_stall():
    """Its loop shares the servers' interpreter and their pauses: only the loop process's
    watchdog has a stall bound."""
    recorder = Recorder(None)
    manager = SessionManager(1, recorder)
    session = manager.create("headless")
    try:
        fault_once(session, lambda: time.sleep(3 * WATCHDOG_STALL))
        steps = session.snapshot().steps
        wait_until(
            lambda: session.snapshot().steps > steps + 300, 30.0, "300 more steps after the stall"
        )
        assert session.snapshot().safety_ok
    finally:
        manager.close_all()
        recorder.close()


@pytest.mark.parametrize("watched", [math.inf], indirect=True)
def test_the_command_pipe_closing_stops_every_robot(watched):
    manager, sessions = watched
    time.sleep(0.2)
    ours, theirs = multiprocessing.Pipe()
    theirs.close()  # the servers' end, as when their process dies
    slots = SnapshotSlots.create(1)
    try:
        assert serve(Loop(manager, SnapshotWriter(slots, lambda *_: None)), ours) is False
    finally:
        slots.close()
        slots.unlink()
    assert_stopped_until_recover(sessions, "the servers' process is gone")


def test_killing_the_servers_stops_every_robot_and_writes_the_trial(tmp_path):
    demo = start_demo(DemoOptions(data=tmp_path, no_viewer=True))
    process, base = demo.process, demo.base
    with httpx.Client(base_url=base, timeout=10) as http:
        sid = http.post("/api/sessions", json={"autopilot": True}).json()["id"]
        trial_id = http.post(
            f"/api/sessions/{sid}/trial", json={"action": "start", "volunteer_id": "v1"}
        ).json()["trial_id"]
        time.sleep(1.0)
    process.send_signal(signal.SIGKILL)
    output = process.communicate(timeout=30)[0]  # the loop process held the pipe till its end
    assert "; every robot stopped" in output  # this, or a stall on the shared machine before
    with sqlite3.connect(tmp_path / "pbsc.sqlite3") as db:
        (status,) = db.execute("SELECT status FROM trials WHERE id = ?", (trial_id,)).fetchone()
        (rows,) = db.execute(
            "SELECT COUNT(*) FROM samples WHERE trial_id = ?", (trial_id,)
        ).fetchone()
    assert status == "stopped"  # ended by the loop process, not 'interrupted' at a next start
    assert rows >= 500
