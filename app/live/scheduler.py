"""The 1 kHz loop thread, its real-time priority, and the interpreter's and the CPUs' tuning it
needs.

`LoopScheduler` knows nothing of sessions: it steps anything that implements `Periodic`, period
by period, or many periods in one compiled call (app.live.periods) when every member offers its
next periods as a lane (app.live.lanes).
"""

from __future__ import annotations

import functools
import gc
import math
import os
import struct
import sys
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from app.live.lanes import LANE, NEXT_DEADLINE, OUT, PREVIOUS, TURN

MAX_LAG = 0.1
"""Wall time (s) the loop may fall behind before it gives up catching up and drops the lag."""
MAX_BURST = 20
"""Periods run back to back at most before the loop calls `after_burst`."""
SWITCH_INTERVAL = 5e-4
"""CPython's GIL switch interval (s) once a session runs, instead of its default 5 ms: a thread
busy in Python (the recorder, a request, the viewer) is made to pass the GIL on after this
long, so the loop that wakes up on time waits at most about this much for it."""
LOOP_PRIORITY = 10
"""Real-time priority (SCHED_FIFO, 1-99) of the loop thread where permitted (root here), as
libfranka runs its control loop: the operating system runs it as soon as it wakes, ahead of the
server's other threads, the recording writer and the browsers (docs/soak.md)."""
HELPER_PRIORITY = 5
"""Real-time priority (SCHED_FIFO) of a loop process's other threads, where permitted: the
commands, the sender, the recorder's feeder and listener. Below the loop thread's, so they
never delay a step that is due; real-time all the same, because each holds the GIL the loop
thread needs for a few microseconds at a time, and a holder that waits behind the servers' or
the browsers' threads for a core keeps the loop waiting as long (a priority inversion:
docs/soak.md, "The loops in processes of their own")."""
CPU_LATENCY = "/dev/cpu_dma_latency"
"""Linux's PM QoS request for the CPUs' wake-up latency (us, an int32 written to it), held as
long as the file stays open."""
LOOP_NICE = -10
"""Nice value of the loop thread (and of the helpers) where the real-time policy is not
permitted but this is."""


class Periodic(Protocol):
    """What the loop steps: a session, seen from its loop thread."""

    def tick(self, late: float) -> None:
        """Run one period's step, which starts `late` s after its deadline."""

    def drop(self, periods: int) -> None:
        """The loop fell MAX_LAG behind and gives up `periods` periods."""

    def after_burst(self, now: float) -> None:
        """Work that is not every step (statistics, the snapshot), after a burst of steps that
        ended at wall time `now` (s, `time.perf_counter`)."""

    def begin_periods(self, deadline: float) -> np.ndarray | None:
        """The member's next periods, the first due at `deadline` (s, wall time), as a lane
        (app.live.lanes) for app.live.periods's `run`, the member kept from any other change
        until `end_periods`; None if its next period needs `tick`."""

    def end_periods(self, periods: int) -> None:
        """After `run` stepped `periods` periods of the lane `begin_periods` gave (0: none)."""


class LoopScheduler:
    """The 1 kHz loop: one thread that, every period `dt` (s), steps each of its members once,
    against the wall clock, catching up in bursts of at most MAX_BURST periods when late and
    dropping the lag past MAX_LAG. The thread runs while there are members: it starts with the
    first and ends after the last.

    One thread for all of a manager's sessions, not one per session: on few cores, loop threads
    contend for the GIL, preempt each other mid-burst and starve one another in turn (measured
    in docs/soak.md, "Through the server: one loop thread for all sessions"). Here a step's
    lateness is how late it starts, the steps of the members before it in the same period
    included; so the member that goes first turns with every period, and none is always last.
    """

    def __init__(
        self,
        dt: float,
        on_fault: Callable[[str, Periodic | None], None] | None = None,
        stall_bound: float = math.inf,
        phase: float = 0.0,
    ) -> None:
        """The periods start `phase` s (0 <= phase < dt) after whole multiples of `dt` on the
        monotonic clock, which every process of the machine shares: loop processes given
        phases spread over the period step in turn, not all at once (app.live.transport.proxies).

        `on_fault(reason, member)` (its manager's, which trips the watchdog, app.live.watchdog) is
        told, between two steps, of a stall, more than `stall_bound` s between the starts of two
        periods' steps (the time a robot runs on one command; member None: every member), and of
        a step that raises (the member whose step it was; the others' steps of that period run
        all the same); without it, a step that raises ends the loop thread. A stall, not the
        lateness against the wall clock: a robot whose own clock paces the loop (libfranka's
        `readOnce`) at a little under the wall clock's rate, as a simulator on a busy machine
        does, falls behind steadily without a stall."""
        if not 0.0 <= phase < dt:
            raise ValueError(f"phase = {phase!r} s is out of range [0, {dt:g})")
        self.dt = dt
        self.phase = phase
        self._on_fault = on_fault
        self._stall_bound = stall_bound
        self._members: tuple[Periodic, ...] = ()
        self._table = np.zeros((0, LANE), dtype=np.int64)
        """The members' lanes of a batch (`_periods`), one row each; the loop thread's own."""
        self._left = np.zeros(0, dtype=np.int64)
        """The members `run` left to step in a batch's last period."""
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def add(self, member: Periodic) -> None:
        """Step `member` from the next period on; the loop thread starts with the first."""
        with self._lock:
            self._members = (*self._members, member)
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="sessions-loop", daemon=True)
                self._thread.start()

    def remove(self, member: Periodic) -> None:
        """Stop stepping `member`; the loop thread ends with the last (the step in progress,
        if any, completes first)."""
        with self._lock:
            self._members = tuple(m for m in self._members if m is not member)

    def _idle(self) -> bool:
        """No member left: the thread is done (under the lock, so an add starts a new one)."""
        with self._lock:
            if self._members:
                return False
            self._thread = None
            return True

    def _run(self) -> None:
        raise_priority()
        clock = time.perf_counter
        dt = self.dt
        turn = 0
        out = np.zeros(OUT)
        previous = clock()
        deadline = (math.floor(previous / dt) + 1) * dt + self.phase
        while True:
            members = self._members
            if not members:
                if self._idle():
                    return
                continue
            now = clock()
            if now < deadline:
                ran = self._periods(members, deadline, previous, turn, out)
                if ran:
                    deadline, previous, turn = out[NEXT_DEADLINE], out[PREVIOUS], int(out[TURN])
                    now = clock()
                    for member in members:
                        member.after_burst(now)
                elif clock() < deadline:
                    time.sleep(max(0.0, deadline - clock()))
                continue
            for _ in range(MAX_BURST):
                members = self._members  # one added or removed counts from the next period on
                if deadline > now or not members:
                    break
                if now - previous > self._stall_bound:
                    self._fault(
                        f"the loop stalled {1e3 * (now - previous):.1f} ms between two steps, "
                        f"beyond {1e3 * self._stall_bound:g} ms",
                        None,
                    )
                previous = now
                late = now - deadline
                if late > MAX_LAG:
                    dropped = int(late / dt)
                    for member in members:
                        member.drop(dropped)
                    deadline += dropped * dt
                    continue
                turn = (turn + 1) % len(members)
                for member in members[turn:] + members[:turn]:
                    try:
                        member.tick(clock() - deadline)
                    except Exception as error:  # any: the loop outlives it, its robot stops
                        self._step_failed(error, member)
                deadline += dt
                now = clock()
            for member in members:
                member.after_burst(now)

    def _periods(
        self,
        members: tuple[Periodic, ...],
        deadline: float,
        previous: float,
        turn: int,
        out: np.ndarray,
    ) -> int:
        """The periods from `deadline` on in one compiled call, if every member offers a lane:
        how many ran (0 if one did not, or the first period needs Python for all), `run`'s
        report in `out` (the next deadline: after the last period, which the members `run` left
        in it complete here, by `tick`). A member whose `begin_periods`, `end_periods` or
        `tick` raises is reported to `on_fault` (without it, the error ends the loop thread)
        and its periods are stepped by `tick`."""
        if len(self._table) != len(members):
            self._table = np.zeros((len(members), LANE), dtype=np.int64)
            self._left = np.zeros(len(members), dtype=np.int64)
        table, left = self._table, self._left
        left[:] = 0
        begun: list[Periodic] = []
        ran = 0
        try:
            for member in members:
                lane = self._begin(member, deadline)
                if lane is None:
                    break
                table[len(begun)] = lane
                begun.append(member)
            if len(begun) == len(members):
                from app.live.periods import run  # loaded by the members' first lanes' makers

                ran = run(table, deadline, self.dt, MAX_LAG, self._stall_bound, previous, turn,
                          out, left)  # fmt: skip
        finally:
            for member, skipped in zip(begun, left, strict=False):
                try:
                    member.end_periods(ran - int(skipped))
                except Exception as error:  # any: the loop outlives it, its robot stops
                    self._step_failed(error, member)
        if ran and left.any():
            period_deadline = out[NEXT_DEADLINE]
            for member, skipped in zip(members, left, strict=True):
                if skipped:
                    try:
                        member.tick(time.perf_counter() - period_deadline)
                    except Exception as error:  # any: as in the period-by-period loop
                        self._step_failed(error, member)
            out[NEXT_DEADLINE] = period_deadline + self.dt
        return ran

    def _step_failed(self, error: Exception, member: Periodic) -> None:
        if self._on_fault is None:
            raise error
        self._fault(f"a loop step raised {type(error).__name__}: {error}", member)

    def _begin(self, member: Periodic, deadline: float) -> np.ndarray | None:
        try:
            return member.begin_periods(deadline)
        except Exception as error:  # any: as a step that raises
            self._step_failed(error, member)
            return None

    def _fault(self, reason: str, member: Periodic | None) -> None:
        if self._on_fault is not None:
            self._on_fault(reason, member)


@functools.cache
def tune_interpreter() -> None:
    """Once per process, before its first session: the GIL switch interval to SWITCH_INTERVAL,
    and `gc.freeze()` of every object alive then (the imported modules, the servers), so that the
    cyclic collector's full passes, which hold the GIL throughout and so stall the loop, scan
    only what came later, not the tens of thousands of objects of Viser, FastAPI and MuJoCo
    (the pass times are in docs/live.md, with the command that measures them)."""
    sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
    gc.freeze()


_cpu_latency: list[int] = []
"""The open CPU_LATENCY file of this process (at most one), kept open for its life."""


def hold_cpus_awake() -> bool:
    """Once per process, before its first session, where permitted (root): ask the kernel for
    CPU idle states of no exit latency (0 us to CPU_LATENCY, as cyclictest does) for as long as
    the process lives, so an idle CPU polls for work instead of halting, and a loop thread that
    wakes runs at once. Measured in docs/live.md ("Idle CPUs"): on this VM a halted CPU's wake
    made a 1 kHz sleep loop late by 0.47 ms at p99 and cost it 51 us of CPU a period, against
    0.08 ms and 20 us. Returns whether it holds (False: not permitted, or no such file)."""
    if _cpu_latency:
        return True
    try:
        descriptor = os.open(CPU_LATENCY, os.O_WRONLY)
    except OSError:
        return False
    os.write(descriptor, struct.pack("i", 0))
    _cpu_latency.append(descriptor)
    return True


def parse_cpus(text: str) -> frozenset[int]:
    """The CPUs of a list such as "1", "2,3" or "0-3" (ValueError naming what is wrong)."""
    cpus: set[int] = set()
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        try:
            low, high = int(first), int(last if dash else first)
        except ValueError:
            raise ValueError(f"{text!r} is not a CPU list such as 1, 2,3 or 0-3") from None
        if not 0 <= low <= high:
            raise ValueError(f"{text!r}: {part.strip()!r} is not a CPU or a range of CPUs")
        cpus.update(range(low, high + 1))
    return frozenset(cpus)


def format_cpus(cpus: frozenset[int]) -> str:
    """`cpus` as a list `parse_cpus` reads ("0,2,3")."""
    return ",".join(map(str, sorted(cpus)))


def keep_to_cpus(cpus: frozenset[int]) -> None:
    """Every thread of this process to run only on `cpus`; the threads and processes they start
    later inherit that. Used to keep a core for the loop processes (`pbsc demo --loop-cpus`,
    docs/live.md): on a kernel without full preemption a woken real-time thread waits for the
    next preemption point of whatever runs on its core, so the loops' cores run nothing else."""
    for task in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(task), cpus)
        except ProcessLookupError:  # a thread that ended meanwhile
            pass


def raise_priority(thread_id: int = 0, priority: int = LOOP_PRIORITY) -> None:
    """The thread `thread_id` (a native id; 0: the calling thread) to SCHED_FIFO at `priority`,
    not inherited by processes or threads it would start; where that is not permitted, to nice
    LOOP_NICE; where neither is (an unprivileged user), left as it is.

    A real-time thread that never slept would keep a core; these sleep between periods or wait
    for work, and the kernel caps real-time threads at 95 % of each core (sched_rt_runtime_us)
    anyway."""
    try:
        os.sched_setscheduler(
            thread_id, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority)
        )
        return
    except (AttributeError, OSError):
        pass
    try:
        os.setpriority(os.PRIO_PROCESS, thread_id or threading.get_native_id(), LOOP_NICE)
    except (AttributeError, OSError):
        pass
