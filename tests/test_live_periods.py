"""Many periods in one compiled call (app/live/periods.py): sessions stepped in batches record
exactly what the same sessions record period by period, and the scheduler runs them so."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest import wait_until

from app.live import lanes, periods
from app.live import scheduler as scheduler_module
from app.live import session as session_module
from app.live.scheduler import LoopScheduler
from app.live.session import Session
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


def _sessions(recorder, monkeypatch, tag):
    """An autopilot session in a trial, an autopilot session without one, an idle session, and
    an autopilot session whose sensor draws noise and a drift (a second of them at a time)."""
    monkeypatch.setattr(session_module.secrets, "randbits", lambda bits: 20261224)
    made = [
        Session(f"{tag}{i}", "headless", Robot(), recorder, scheduler=ByHand()) for i in range(3)
    ]
    noisy = Robot(sensor=SensorParams(noise_std=0.5, drift=0.2, seed=7))
    made.append(Session(f"{tag}3", "headless", noisy, recorder, scheduler=ByHand()))
    made[0].set_autopilot(True)
    made[0].start_trial("v1", "dominant", loops=2)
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


def test_the_scheduler_steps_autopilot_sessions_in_batches(recorder, monkeypatch):
    calls = []

    def counted(*args):
        ran = real(*args)
        calls.append(ran)
        return ran

    real = periods.run
    monkeypatch.setattr(periods, "run", counted)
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
