"""The snapshots through shared memory: a session's snapshot reads back field for field, its
texts go only when they change, a reader never sees a torn slot (Python's writes or the compiled
periods'), a slot freed by a session's end is not read as that session's, and no segment
outlives its loop processes."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import Texts, wait_until

from app.live import lanes, periods
from app.live.scheduler import LoopScheduler
from app.live.session import PUBLISH_PERIOD, Session
from app.live.snapshot import SNAPSHOT_FIELDS, Snapshot, to_json
from app.live.trail import TRAIL_LENGTH
from app.live.transport.loop_process import LoopConfig
from app.live.transport.proxies import LoopProcesses, RemoteManager
from app.live.transport.shared import (
    SEGMENT_PREFIX,
    TEXT_FIELDS,
    SnapshotReader,
    SnapshotSlots,
    SnapshotWriter,
)
from app.loop.tick import F, Q, X
from app.recording.recorder import Recorder
from app.tools.harness import DemoOptions, start_demo
from controller.params import DT
from robot.robot import Robot

SHM = Path("/dev/shm")


@pytest.fixture
def session(slots):
    """A session publishing to `slots`, stepped by hand (not by a loop thread)."""
    texts = Texts()
    writer = SnapshotWriter(slots, texts)
    recorder = Recorder(None)
    scheduler = LoopScheduler(DT)
    session = Session(
        "5e55104a", "headless", Robot(), recorder, scheduler=scheduler,
        on_publish=writer.publish,
    )  # fmt: skip
    scheduler.remove(session)
    with session._lock:  # a batch of its periods under way ends for it
        pass
    yield session, writer, texts
    session.close()
    recorder.close()


def assert_same(read: Snapshot, snapshot: Snapshot) -> None:
    for name in SNAPSHOT_FIELDS:
        ours, theirs = getattr(read, name), getattr(snapshot, name)
        if isinstance(theirs, np.ndarray):
            assert ours.shape == theirs.shape and np.array_equal(ours, theirs), name
        else:
            assert ours == theirs, name
            assert isinstance(ours, bool) == isinstance(theirs, bool), name


def run(session: Session, steps: int) -> None:
    """`steps` ticks, then a publish (as the loop thread's burst would end)."""
    for _ in range(steps):
        session.tick(0.0)
    session.after_burst(time.perf_counter() + PUBLISH_PERIOD)


def test_a_session_snapshot_reads_back_field_for_field(session, slots):
    session, writer, texts = session
    session.set_autopilot(True)
    session.start_trial("v1", "dominant")
    run(session, 700)
    reader = SnapshotReader(slots, writer.slot_of(session.id), session.id)
    texts.give(reader)
    read = reader.read()
    assert read is not None and read is not session.snapshot()
    assert read.steps >= 700 and read.trail.shape == (1 + read.steps // 20, 3)
    assert read.trial_status == "running" and read.disagreement is not None
    assert_same(read, session.snapshot())
    session.stop_trial()
    texts.give(reader)
    assert_same(reader.read(), session.snapshot())


NOT_TRAIL = tuple(name for name in SNAPSHOT_FIELDS if name != "trail")


def test_fields_are_the_snapshots_json_without_its_trail(session, slots):
    """What the feedback socket sends at 50 Hz, read from the slot's head: the same JSON as
    the whole snapshot's, at rest (no command yet, no disagreement), in a trial, and with
    non-finite numbers (strict JSON: None)."""
    session, writer, texts = session
    reader = SnapshotReader(slots, writer.slot_of(session.id), session.id)
    assert reader.fields(NOT_TRAIL) is None  # no texts yet
    texts.give(reader)
    published = [session.snapshot()]
    session.set_autopilot(True)
    session.start_trial("v1", "dominant")
    run(session, 300)
    published.append(session.snapshot())
    published.append(dataclasses.replace(published[-1], rtf=math.inf, late_max_ms=math.nan))
    for snapshot in published:
        writer.publish(snapshot)
        texts.give(reader)
        wall_time, values = reader.fields(NOT_TRAIL)
        assert wall_time == snapshot.wall_time
        assert values == to_json(snapshot, NOT_TRAIL)
        assert json.loads(json.dumps(values, allow_nan=False)) == values
    assert values["rtf"] is None and values["late_max_ms"] is None
    assert published[0].disagreement is None and published[1].trial_status == "running"
    with pytest.raises(ValueError, match="trail"):
        reader.fields(("x", "trail"))


def test_its_texts_are_sent_only_when_they_change(session):
    session, _, texts = session
    assert [version for _, version, _ in texts.sent] == [1]
    for _ in range(5):
        run(session, 20)  # numbers change, texts do not
    assert len(texts.sent) == 1
    session.set_params(v_max=0.1)
    session.set_mode("impedance")
    run(session, 20)
    assert [version for _, version, _ in texts.sent] == [1, 2, 3]
    _, _, latest = texts.sent[-1]
    assert set(latest) == set(TEXT_FIELDS)
    assert latest["mode"] == "impedance" and latest["params"]["v_max"] == 0.1


def test_numbers_wait_for_the_texts_of_their_version(session, slots):
    session, writer, texts = session
    reader = SnapshotReader(slots, writer.slot_of(session.id), session.id)
    assert reader.read() is None  # no texts yet: nothing whole to show
    texts.give(reader)
    first = reader.read()
    session.set_mode("impedance")  # version 2, not yet given to the reader
    assert reader.read() is first  # the last whole one, not today's numbers with old texts
    texts.give(reader)
    assert reader.read().mode == "impedance"


def patterned(base: Snapshot, k: int) -> Snapshot:
    """`base` with every vector, the trail, t, steps and wall_time equal to k."""
    return dataclasses.replace(
        base, t=float(k), steps=k, wall_time=float(k), q=np.full(7, float(k)),
        **{name: np.full(3, float(k)) for name in ("x", "handle", "f_person", "f", "v_h", "v_r",
                                                   "v_s", "x_d")},
        trail=np.full((TRAIL_LENGTH, 3), float(k)),
    )  # fmt: skip


FIRST = 10**6
"""The writer's first k, above any step count of the session's own snapshot."""


@contextlib.contextmanager
def written_in_another_process(write: Callable[[int], None]) -> Iterator[None]:
    """`write(k)` for k = FIRST + 1, FIRST + 2, ... as fast as it goes, in a forked process,
    while the block runs."""
    stop = multiprocessing.get_context("fork").Event()

    def loop() -> None:
        k = FIRST
        while not stop.is_set():
            k += 1
            write(k)

    child = multiprocessing.get_context("fork").Process(target=loop, daemon=True)
    child.start()
    try:
        yield
    finally:
        stop.set()
        child.join(10)


def test_a_reader_never_sees_a_torn_snapshot(session, slots):
    """A writer in another process rewrites the slot as fast as it can, every number of
    publish k equal to k; every read, each a whole copy (or its head: `fields`), holds one k
    throughout."""
    session, writer, texts = session
    base = session.snapshot()
    reader = SnapshotReader(slots, writer.slot_of(session.id), session.id)
    texts.give(reader)
    seen, heads = set(), set()
    with written_in_another_process(lambda k: writer.publish(patterned(base, k))):
        end = time.monotonic() + 3.0
        while time.monotonic() < end or len(seen) < 100 or len(heads) < 100:
            read = reader.read()
            assert read is not None
            k = read.steps
            if k < FIRST:  # the session's own, before the writer's first
                continue
            seen.add(k)
            assert read.t == read.wall_time == float(k)
            for vector in (read.q, read.x, read.handle, read.f, read.v_s, read.x_d, read.trail):
                assert (vector == float(k)).all(), (k, vector)
            assert read.trail.shape == (TRAIL_LENGTH, 3)
            head = reader.fields(("t", "steps", "x", "q", "x_d"))
            if head is None:  # the writer descheduled mid-write past READ_TRIES (a busy machine)
                continue
            wall_time, values = head
            k = values["steps"]
            if k >= FIRST:
                heads.add(k)
                assert values["t"] == wall_time == float(k)
                assert values["x"] == values["x_d"] == [float(k)] * 3, k
                assert values["q"] == [float(k)] * 7, k
    assert len(seen) >= 100 and len(heads) >= 100  # it read while the writer wrote


def test_a_reader_never_sees_a_torn_write_of_the_compiled_periods(session, slots):
    """As above, the writer the compiled periods' `write_numbers`: in another process, the
    session's arrays all set to k, then written, k after k; every read holds one k."""
    session, writer, texts = session
    lane = session.begin_periods(time.perf_counter())
    assert lane is not None and lane[lanes.SLOT]
    tick, clock = session.station.tick, session._clock
    arrays = (tick.values, tick.inputs, session._trail.buffer,
              *(tick._arrays[slot] for slot in (X, Q, F)))  # fmt: skip

    def write(k: int) -> None:
        for array in arrays:
            array[...] = k
        clock[lanes.T] = k
        periods.write_numbers(lane, tick.table, clock, float(k))

    reader = SnapshotReader(slots, writer.slot_of(session.id), session.id)
    texts.give(reader)
    seen = set()
    try:
        with written_in_another_process(write):
            end = time.monotonic() + 3.0
            while time.monotonic() < end or len(seen) < 100:
                read = reader.read()
                assert read is not None
                if read.t >= FIRST:  # not the session's own, before the writer's first
                    seen.add(read.t)
                    numbers = [read.q, read.x, read.f, read.f_person, read.v_h, read.v_s]
                    numbers += [read.x_d, read.trail, [*read.factors.values(), read.eta_s]]
                    for vector in numbers:
                        assert (np.asarray(vector) == read.t).all(), (read.t, vector)
    finally:
        session.end_periods(0)
    assert len(seen) >= 100  # it read while the writer wrote


def test_a_slot_another_session_took_is_not_read_as_the_first_one():
    slots = SnapshotSlots.create(1)
    texts = Texts()
    writer = SnapshotWriter(slots, texts)
    recorder = Recorder(None)
    first = Session("0000000a", "headless", Robot(), recorder, on_publish=writer.publish)
    reader = SnapshotReader(slots, writer.slot_of(first.id), first.id)
    texts.give(reader)
    first.close()  # its last snapshot written, its slot given back
    texts.give(reader)
    assert reader.read().closed
    second = Session("0000000b", "headless", Robot(), recorder, on_publish=writer.publish)
    try:
        assert writer.slot_of(second.id) == 0  # the one slot, taken over
        texts.give(reader)
        read = reader.read()
        assert read.id == first.id and read.closed  # its last, not the second's
    finally:
        second.close()
        recorder.close()
        del reader
        slots.close()
        slots.unlink()


def segments(pid: int) -> list[str]:
    return sorted(p.name for p in SHM.glob(f"pbsc-{pid}-*"))


def test_a_segment_whose_creator_is_gone_goes_at_the_next_start():
    """A tree killed at once, its resource tracker with it, leaves its segments: the next
    segment's creation removes them, and only them."""
    ended = multiprocessing.get_context("fork").Process(target=lambda: None)
    ended.start()
    ended.join()
    stale = SHM / f"{SEGMENT_PREFIX}{ended.pid}-0"
    stale.write_bytes(b"\0" * 8)
    alive = SHM / f"{SEGMENT_PREFIX}{os.getpid()}-999"
    alive.write_bytes(b"\0" * 8)
    try:
        slots = SnapshotSlots.create(1)
        slots.close()
        slots.unlink()
        assert not stale.exists() and alive.exists()
    finally:
        stale.unlink(missing_ok=True)
        alive.unlink()


@pytest.mark.slow
def test_the_segments_go_with_the_loop_processes_even_a_killed_one(tmp_path):
    loops = LoopProcesses(LoopConfig(2, "bundled", None), per_process=1)
    manager = RemoteManager(loops, 2, "bundled")
    try:
        ended = manager.create("headless")
        ended.close()  # a session's end frees its slot for the next
        again = manager.create("headless")
        assert again.snapshot().id == again.id and not again.snapshot().closed
        assert ended.snapshot().closed
        assert segments(os.getpid()) == sorted(loop.snapshots.name for loop in loops.loops)
        os.kill(loops.loops[1].pid, signal.SIGKILL)
    finally:
        manager.close_all()
        loops.shutdown()
    assert segments(os.getpid()) == []


@pytest.mark.slow
def test_a_killed_demo_leaves_no_segment(tmp_path):
    demo = start_demo(DemoOptions(data=tmp_path, no_viewer=True))
    process = demo.process
    httpx.post(f"{demo.base}/api/sessions", json={"autopilot": True}, timeout=10)
    assert segments(process.pid)
    process.send_signal(signal.SIGKILL)
    process.communicate(timeout=30)
    # multiprocessing's resource tracker, which outlives them, unlinks what they left
    wait_until(lambda: not segments(process.pid), 30.0, "the segments unlinked")
