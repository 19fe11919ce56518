"""Many periods in one compiled call (app/live/periods.py): sessions stepped in batches record
exactly what the same sessions record period by period, and the scheduler runs them so; with
slots, the periods write the snapshots' numbers that Python would publish, and a thread that
waits for a session ends its batch."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from conftest import Texts, wait_until

from app.live import lanes, periods, slot, trail
from app.live import scheduler as scheduler_module
from app.live import session as session_module
from app.live.scheduler import LoopScheduler
from app.live.session import Session
from app.live.transport.shared import SnapshotReader, SnapshotWriter
from app.recording.recorder import Recorder
from controller.params import DT
from robot.params import SensorParams
from robot.robot import Robot


class ByHand:
    """A scheduler that steps nobody: the test steps its sessions itself."""

    def add(self, member: object) -> None:
        pass

    def remove(self, member: object) -> None:
        pass


@pytest.fixture
def recorder(tmp_path):
    recorder = Recorder(tmp_path / "pbsc.sqlite3")
    yield recorder
    recorder.close()


def _sessions(recorder, monkeypatch, tag, loops=2, on_publish=None):
    """An autopilot session in a trial of `loops`, an autopilot session without one, an idle
    session, and an autopilot session whose sensor draws noise and a drift (a second of them at
    a time); publishing to `on_publish`."""
    monkeypatch.setattr(session_module.secrets, "randbits", lambda bits: 20261224)
    noisy = Robot(sensor=SensorParams(noise_std=0.5, drift=0.2, seed=7))
    made = [
        Session(f"{tag}{i}", "headless", robot, recorder, scheduler=ByHand(),
                on_publish=on_publish)
        for i, robot in enumerate([Robot(), Robot(), Robot(), noisy])
    ]  # fmt: skip
    made[0].set_autopilot(True)
    made[0].start_trial("v1", "dominant", loops=loops)
    made[1].set_autopilot(True)
    made[3].set_autopilot(True)
    return made


def _in_batches(sessions, periods_in_all, monkeypatch):
    """Step `sessions` for `periods_in_all` periods as their scheduler does, in batches wherever
    they offer lanes, back to back (the deadlines long past, no lag too large); returns how many
    periods ran in batches."""
    monkeypatch.setattr(scheduler_module, "MAX_LAG", math.inf)
    scheduler = LoopScheduler(DT)
    out = np.zeros(lanes.OUT)
    stepped = batched = turn = 0
    deadline = previous = 0.0
    while stepped < periods_in_all:
        for s in sessions:  # the batch ends where the test does
            s._next_publish = min(s._next_publish, deadline + (periods_in_all - stepped - 1) * DT)
        ran = scheduler._periods(tuple(sessions), deadline, previous, turn, out)
        if ran:
            assert out[lanes.TURN] == (turn + ran) % len(sessions), "the first turns each period"
            deadline, previous = out[lanes.NEXT_DEADLINE], out[lanes.PREVIOUS]
            turn = int(out[lanes.TURN])
            batched += ran
        else:
            for s in sessions:
                s.tick(0.0)
            deadline += DT
            ran = 1
        stepped += ran
        for s in sessions:
            s.after_burst(time.perf_counter())
    assert stepped == periods_in_all
    return batched


def test_batches_record_what_ticks_record(recorder, monkeypatch):
    by_tick = _sessions(recorder, monkeypatch, "a")
    in_batches = _sessions(recorder, monkeypatch, "b")
    count = 9000  # past the trial's end (2 loops of about 3.7 s) and its rows' last block
    for _ in range(count):
        for s in by_tick:
            s.tick(0.0)
    batched = _in_batches(in_batches, count, monkeypatch)
    assert batched > 0.8 * count, "the plans and the trial's follow-ups are the only breaks"
    for one, other in zip(by_tick, in_batches, strict=True):
        assert one.station.t == other.station.t
        assert np.array_equal(one.station.state.x, other.station.state.x)
        assert np.array_equal(one._trail.points(), other._trail.points())
        assert one._stats.hist.sum() == other._stats.hist.sum() == count
        assert one._trial_status == other._trial_status
    assert by_tick[0]._trial_status == in_batches[0]._trial_status == "completed"
    assert recorder.flush()
    ids = [s._trial_id for s in (by_tick[0], in_batches[0])]
    rows = [recorder.samples(i) for i in ids]
    assert len(rows[0]) > 7000 and np.array_equal(rows[0], rows[1])


def test_a_session_whose_period_needs_python_offers_no_lane(recorder, monkeypatch):
    dragged, _, idle, _ = _sessions(recorder, monkeypatch, "c")
    dragged.set_autopilot(False)
    dragged.set_handle(dragged.station.state.x)
    assert dragged.begin_periods(time.perf_counter()) is None
    assert dragged._lock.acquire(blocking=False), "no lane, no lock held"
    dragged._lock.release()
    lane = idle.begin_periods(time.perf_counter())
    assert lane is not None and lane[lanes.AUTOPILOT] == 0 and lane[lanes.BLOCK] == 0
    assert not idle._lock.acquire(blocking=False), "a lane holds the session until its end"
    idle.end_periods(0)
    assert idle._lock.acquire(blocking=False)
    idle._lock.release()


@pytest.fixture
def batches(monkeypatch):
    """The periods of each compiled call (`periods.run`) from here on."""
    ran_in: list[int] = []
    real = periods.run

    def counted(*args):
        ran = real(*args)
        ran_in.append(ran)
        return ran

    monkeypatch.setattr(periods, "run", counted)
    return ran_in


def test_the_scheduler_steps_autopilot_sessions_in_batches(recorder, batches):
    calls = batches
    scheduler = LoopScheduler(DT)
    sessions = [
        Session(f"d{i}", "headless", Robot(), recorder, scheduler=scheduler) for i in range(2)
    ]
    for s in sessions:
        s.set_autopilot(True)
        s.start_trial("v1", "dominant", loops=2)
    start = time.perf_counter()
    wait_until(lambda: sum(calls) > 1000, 10.0, "a thousand periods stepped in batches")
    elapsed = time.perf_counter() - start
    for s in sessions:
        snap = s.snapshot()
        assert snap.trial_status == "running" and snap.dropped == 0
        # a batch runs to the next snapshot at most, so the snapshots stay as fresh
        assert time.perf_counter() - snap.wall_time - s._loop_start < 0.1
    assert max(calls) <= math.ceil(session_module.PUBLISH_PERIOD / DT)
    assert sum(calls) <= elapsed / DT + 50, "no period stepped ahead of the wall clock"
    for s in sessions:
        s.close()
    assert recorder.flush()
    for s in sessions:
        t = recorder.samples(s._trial_id)[:, 0]
        assert np.allclose(np.diff(t), DT), "every period recorded, in order"


def test_a_member_whose_lane_raises_is_reported_and_the_others_go_on(recorder):
    faults = []
    scheduler = LoopScheduler(DT, on_fault=lambda reason, member: faults.append((reason, member)))
    good = Session("e0", "headless", Robot(), recorder, scheduler=scheduler)
    bad = Session("e1", "headless", Robot(), recorder, scheduler=scheduler)

    def broken(deadline):
        raise RuntimeError("a broken lane")

    bad.begin_periods = broken
    steps = good.snapshot().steps
    wait_until(lambda: good.snapshot().steps > steps + 100, 10.0, "the good session's periods")
    assert faults and all(member is bad for _, member in faults)
    assert "RuntimeError: a broken lane" in faults[0][0]
    assert good._lock.acquire(blocking=False), "no lock left held"
    good._lock.release()
    good.close()
    bad.close()


# The snapshots' numbers written by the compiled periods ---------------------------------------


TRIAL_ONLY = ("loops", "loop_count", "trial_time")
"""The slot's fields the periods write only in a trial."""


def _published(slots, recorder, monkeypatch):
    """The four sessions of `_sessions`, their trial of 4 loops, the idle one in impedance and
    the noisy one in standalone, publishing to `slots`."""
    writer = SnapshotWriter(slots, Texts())
    made = _sessions(recorder, monkeypatch, "f", loops=4, on_publish=writer.publish)
    made[2].set_mode("impedance")
    made[3].set_mode("standalone")
    return made, writer


def test_the_periods_write_the_numbers_that_python_publishes(slots, recorder, monkeypatch):
    """After any period, `write_numbers` leaves the slot as Python's publish of the same state
    leaves it: the same bits in every field it writes (the disagreement and rho within 1e-12,
    wall_time but for its clock), the others untouched, the counter two on. In a trial, out of
    one, idle, with a noisy sensor, in all three modes, the trail's ring wrapped."""
    sessions, writer = _published(slots, recorder, monkeypatch)
    count = 11_000  # past 500 trail points (10 s) and past the trial's start
    _in_batches(sessions, count, monkeypatch)
    assert sessions[0]._trial_status == "running"
    for session in sessions:
        assert session._trail.ring[trail.COUNT] == trail.TRAIL_LENGTH
        words = slots.headers.base[writer.slot_of(session.id)]
        session._publish()
        by_python = words.copy()
        lane = session.begin_periods(time.perf_counter())
        assert lane is not None and lane[lanes.SLOT] == words.ctypes.data
        numbers = words.view(np.float64)[slot.HEADER :]
        for name in slot.MOVING:  # made wrong, so that each must be written again
            if session._running_trial() is not None or name not in TRIAL_ONLY:
                numbers[slot.AT[name] : slot.AT[name] + slot.NUMBER_FIELDS[name]] = -1.25
        now = session._loop_start + by_python.view(np.float64)[slot.HEADER + slot.AT["wall_time"]]
        periods.write_numbers(lane, session.station.tick.table, session._clock, now)
        session.end_periods(0)
        by_kernel = words.copy()
        assert by_kernel[0] == by_python[0] + 2 and (by_kernel[1:3] == by_python[1:3]).all()
        ours = by_kernel.view(np.float64)[slot.HEADER :]
        python = by_python.view(np.float64)[slot.HEADER :]
        for name, size in slot.NUMBER_FIELDS.items():
            at = slot.AT[name]
            a, b = ours[at : at + size], python[at : at + size]
            if name in ("disagreement", "rho", "wall_time"):
                assert np.allclose(a, b, rtol=1e-12, atol=0, equal_nan=True), name
            else:
                assert a.tobytes() == b.tobytes(), (session.id, name, a, b)
    assert {s.station.mode for s in sessions} == {"shared", "impedance", "standalone"}


def test_a_thread_waiting_for_a_session_ends_its_batch(slots, recorder, monkeypatch):
    """A batch with a slot runs to the statistics' window's end, hundreds of periods; a thread
    that comes to wait for one of its sessions' locks ends it after that period."""
    sessions, _ = _published(slots, recorder, monkeypatch)
    session = sessions[2]  # idle: its first period needs no Python (an autopilot's plan would)
    deadline = time.perf_counter()
    lane = session.begin_periods(deadline)
    assert lane is not None and lane[lanes.PERIODS] > 100
    table = lane[None, :].copy()
    out, left = np.zeros(lanes.OUT), np.zeros(1, dtype=np.int64)
    session._lock.waiters[0] = 1  # as `__enter__` counts a thread
    try:
        ran = periods.run(table, deadline, DT, math.inf, math.inf, deadline, 0, out, left)
    finally:
        session._lock.waiters[0] = 0
        session.end_periods(0)
    assert ran == 1
    waiter = threading.Thread(target=lambda: session.set_mode("standalone"))
    with session._lock:
        waiter.start()
        wait_until(lambda: session._lock.waiting, 5.0, "the command counted as waiting")
    waiter.join(5.0)
    assert session.station.mode == "standalone" and not session._lock.waiting


def test_with_slots_a_batch_runs_past_the_snapshots_which_stay_fresh(slots, recorder, batches):
    """On a real loop thread: sessions with slots run in batches longer than PUBLISH_PERIOD, and
    their slots' snapshots, whole and with the texts, are PUBLISH_PERIOD apart all the same."""
    calls = batches
    texts = Texts()
    writer = SnapshotWriter(slots, texts)
    scheduler = LoopScheduler(DT)
    sessions = [
        Session(f"g{i}", "headless", Robot(), recorder, scheduler=scheduler,
                on_publish=writer.publish)
        for i in range(2)
    ]  # fmt: skip
    for s in sessions:
        s.set_autopilot(True)
    readers = [SnapshotReader(slots, writer.slot_of(s.id), s.id) for s in sessions]
    reader_ids = dict(zip(readers, (s.id for s in sessions), strict=True))
    seen: list[set[int]] = [set(), set()]
    end = time.perf_counter() + 2.0
    while time.perf_counter() < end:
        for reader, steps in zip(readers, seen, strict=True):
            texts.give(reader, reader_ids[reader])
            read = reader.read()
            assert read is not None and read.autopilot and read.id == reader_ids[reader]
            steps.add(read.steps)
            assert time.perf_counter() - read.wall_time - sessions[0]._loop_start < 0.2
        time.sleep(0.002)
    for s in sessions:
        s.close()
    assert max(calls) > 2 * math.ceil(session_module.PUBLISH_PERIOD / DT)
    for steps in seen:  # 2 s of snapshots 15 ms apart
        assert len(steps) > 0.5 * 2.0 / session_module.PUBLISH_PERIOD
