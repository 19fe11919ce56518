"""Sessions on the real robot model: the real-time loop, the snapshot, commands, cap, close."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from conftest import fill_to_cap, wait_until

from app.live.manager import SessionManager
from app.live.scheduler import LOOP_NICE, LOOP_PRIORITY, MAX_LAG
from app.live.session import PUBLISH_PERIOD
from app.live.session_api import SessionError, SessionNotFound
from app.live.snapshot import Snapshot
from app.live.trail import TRAIL_LENGTH
from app.recording.recorder import WRITER_NICE, Recorder
from controller import ParameterError
from controller.params import DT


@pytest.fixture
def recorder(tmp_path):
    recorder = Recorder(tmp_path / "pbsc.sqlite3")
    yield recorder
    recorder.close()


@pytest.fixture
def manager(recorder):
    manager = SessionManager(2, recorder)
    yield manager
    manager.close_all()


def test_cap_then_server_full_then_free(manager):
    first, _ = fill_to_cap(manager)
    manager.close(first.id)
    assert first.closed and first.id not in [s.id for s in manager.list()]
    with pytest.raises(SessionNotFound):
        manager.get(first.id)
    manager.create("viewer")


def test_loop_accounts_for_every_period_and_publishes_snapshots(manager):
    before = time.perf_counter()
    session = manager.create("headless")
    after = time.perf_counter()
    seen = set()
    while time.perf_counter() - after < 1.0:
        seen.add(session.snapshot().steps)
        time.sleep(0.005)
    snap = session.snapshot()
    now = time.perf_counter()
    assert isinstance(snap, Snapshot)
    assert len(seen) > 1, "the snapshot follows the loop"
    # Every 1 ms period of wall time is stepped or counted as dropped, never run ahead (the
    # snapshot may be a publish period old, and the loop up to MAX_LAG behind before it drops).
    periods = snap.steps + snap.dropped
    assert (now - after - PUBLISH_PERIOD - MAX_LAG) * 1e3 <= periods <= (now - before) * 1e3 + 1
    # How close to real time it keeps depends on the machine's load (a figure for the soak,
    # docs/soak.md); ahead of it, never.
    assert snap.steps > 0 and snap.rtf < 1.05
    assert snap.x.shape == (3,) and snap.q.shape == (7,) and snap.trail.shape[1] == 3
    assert 1 <= len(snap.trail) <= TRAIL_LENGTH


def test_handle_pulls_the_ee_and_release_lets_go(manager):
    session = manager.create("headless", mode="standalone")
    x0 = session.snapshot().x.copy()
    session.set_handle(x0 + [0.0, -0.02, 0.0])
    snap = session.snapshot()
    assert snap.handle_active and np.allclose(snap.handle, x0 + [0.0, -0.02, 0.0])
    wait_until(lambda: session.snapshot().x[1] < x0[1] - 0.005, 30.0, "the EE pulled 5 mm")
    assert session.snapshot().f_person[1] < -1.0
    session.release_handle()
    wait_until(lambda: not session.snapshot().f_person.any(), 30.0, "no person force")
    assert not session.snapshot().handle_active


@pytest.mark.parametrize(
    ("position", "message"),
    [([np.nan, 0.0, 0.5], "finite"), ([5.0, 0.0, 0.5], "at most"), ([0.5, 0.0], "3 finite")],
)
def test_set_handle_refuses_bad_positions(manager, position, message):
    session = manager.create("headless")
    with pytest.raises(SessionError, match=message):
        session.set_handle(position)


def test_mode_and_params_are_validated_and_held_during_a_trial(manager):
    session = manager.create("headless")
    session.set_mode("impedance")
    session.set_params(v_max=0.1)
    assert session.snapshot().mode == "impedance" and session.params.v_max == 0.1
    assert session.snapshot().params["v_max"] == 0.1
    with pytest.raises(ParameterError, match="mode"):
        session.set_mode("fast")
    with pytest.raises(ParameterError, match="v_max"):
        session.set_params(v_max=5.0)
    with pytest.raises(ParameterError, match="dt"):
        session.set_params(dt=0.002)
    with pytest.raises(ParameterError, match="bogus"):
        session.set_params(bogus=1.0)
    with pytest.raises(SessionError, match="hand"):
        session.start_trial("v1", "left")
    trial_id = session.start_trial("v1", "dominant")
    assert session.snapshot().trial_status == "running"
    assert session.snapshot().trial_id == trial_id
    with pytest.raises(SessionError, match="running"):
        session.set_mode("shared")
    with pytest.raises(SessionError, match="running"):
        session.set_params(v_max=0.2)
    with pytest.raises(SessionError, match="running"):
        session.start_trial("v1", "dominant")
    session.stop_trial()
    assert session.snapshot().trial_status == "stopped"
    with pytest.raises(SessionError, match="no trial"):
        session.stop_trial()


def test_reflex_error_shows_and_recovers(manager):
    session = manager.create("headless")
    session.station.robot.reflex.trip("force reflex: test")
    wait_until(lambda: not session.snapshot().safety_ok, 30.0, "the reflex to stop it")
    assert session.snapshot().safety_message == "force reflex: test"
    session.recover()
    wait_until(lambda: session.snapshot().safety_ok, 30.0, "the recovery")


def test_autopilot_pushes_along_the_circle(manager):
    session = manager.create("headless")
    session.set_autopilot(True)
    time.sleep(1.5)
    snap = session.snapshot()
    assert snap.autopilot and snap.handle_active
    assert np.linalg.norm(snap.f_person) > 1.0
    assert snap.s_near > 0.02, "moved clockwise along the circle"
    session.set_autopilot(False)
    assert not session.snapshot().autopilot


def test_close_ends_a_running_trial_and_frees_the_slot(manager, recorder):
    session = manager.create("viewer")
    session.set_handle(session.snapshot().x + [0.0, -0.02, 0.0])
    trial_id = session.start_trial("v2", "non-dominant")
    time.sleep(0.3)
    start = time.perf_counter()
    manager.close(session.id)
    assert time.perf_counter() - start < 5.0
    steps = session.snapshot().steps
    time.sleep(0.05)
    assert session._steps == steps and session.snapshot().closed, "no step after close"
    assert manager.list() == []
    assert recorder.flush()
    trial = recorder.trial(trial_id)
    assert trial["status"] == "stopped" and trial["hand"] == "non-dominant"
    assert trial["samples"] >= 200 and trial["metrics"]["complete"] is False


def test_the_session_stepped_first_turns_with_every_period(recorder):
    manager = SessionManager(3, recorder)
    sessions = [manager.create("headless") for _ in range(3)]
    for session in sessions:  # a handle each: every period through `tick` (no batches)
        session.set_handle(session.ee_home)
    calls = []
    recording = threading.Event()

    def spy(session):
        tick = session.tick

        def spied(late):
            if recording.is_set():  # in the loop thread's order
                calls.append(session.id)
            tick(late)

        return spied

    for session in sessions:
        session.tick = spy(session)
    recording.set()
    time.sleep(0.2)
    recording.clear()
    manager.close_all()
    # Each period steps all three once: the calls, cut into threes where the periods start (the
    # recording began somewhere in one), are rotations of the sessions' order, the first
    # advancing by one each period. (Until 2026-12-17 a catch-up burst went on with the members
    # it began with, so a session created during one joined up to MAX_BURST periods late.)
    ids = [s.id for s in sessions]
    rotations = [ids[k:] + ids[:k] for k in range(3)]

    def periods(start):
        return [calls[k : k + 3] for k in range(start, len(calls) - 2, 3)]

    cuts = [periods(start) for start in range(3)]
    orders = next((chunks for chunks in cuts if all(c in rotations for c in chunks)), None)
    assert orders is not None and len(orders) > 50, calls[:12]
    firsts = [ids.index(order[0]) for order in orders]
    assert all((b - a) % 3 == 1 for a, b in zip(firsts, firsts[1:], strict=False)), firsts


@pytest.mark.parametrize("phase", [0.0, 0.25 * DT, 0.75 * DT])
def test_the_periods_start_at_the_phase_of_the_monotonic_clock(recorder, phase):
    """What staggers the loop processes: every deadline is `phase` past a whole period of
    time.perf_counter (CLOCK_MONOTONIC, one clock for every process)."""
    manager = SessionManager(1, recorder, phase=phase)
    session = manager.create("headless")
    session.set_handle(session.ee_home)  # every period through `tick` (no batches)
    deadlines = []
    tick = session.tick

    def spied(late):
        deadlines.append(time.perf_counter() - late)  # microseconds after the deadline
        tick(late)

    session.tick = spied  # type: ignore[method-assign]
    time.sleep(0.2)
    manager.close_all()
    offsets = np.array([(d - phase) % DT for d in deadlines[10:]])
    offsets = np.minimum(offsets, DT - offsets)  # distance to the nearest phase point
    assert len(offsets) > 100 and np.median(offsets) < 2e-5, np.median(offsets)


def test_a_phase_outside_the_period_is_refused(recorder):
    with pytest.raises(ValueError, match=r"phase = 0.001 s is out of range \[0, 0.001\)"):
        SessionManager(1, recorder, phase=DT)


def test_the_loop_thread_ends_with_the_last_session_and_starts_with_the_next(manager):
    session = manager.create("headless")
    loop = manager._scheduler._thread
    assert loop.is_alive()
    session.close()
    loop.join(timeout=5)
    assert not loop.is_alive() and manager._scheduler._thread is None
    again = manager.create("headless")
    steps = again.snapshot().steps
    wait_until(lambda: again.snapshot().steps > steps + 50, 30.0, "50 more steps")
    assert manager._scheduler._thread is not loop


def test_the_loop_runs_ahead_of_the_recording_writer_for_the_cores(manager, recorder):
    manager.create("headless")
    loop = manager._scheduler._thread
    mine = os.getpriority(os.PRIO_PROCESS, 0)
    time.sleep(0.1)  # the loop thread sets its own priority as it starts
    policy = os.sched_getscheduler(loop.native_id)
    if os.geteuid() == 0:
        assert policy == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
    if policy & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO:
        assert os.sched_getparam(loop.native_id).sched_priority == LOOP_PRIORITY
    else:  # not permitted: nice LOOP_NICE if that is, else unchanged
        assert os.getpriority(os.PRIO_PROCESS, loop.native_id) in (mine, LOOP_NICE)
    assert os.getpriority(os.PRIO_PROCESS, recorder._writer.pid) == min(mine + WRITER_NICE, 19)
