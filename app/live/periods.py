"""Many control periods of a loop's sessions in one compiled call (`run`): the loop thread's sleep
to each deadline, each session's lateness and its compiled period (app.loop.tick.step_period)
with the bookkeeping a `Session.tick` does around it, until one of them needs Python.

Why: between two periods stepped from Python, the interpreter's own work (the scheduler's
loop, the sleep's call, the session's, trial's, station's and tick's layers) costs its time and
evicts the kernel's data from the caches; a loop thread that stays in compiled code from one
period to the next costs less CPU a period (measured in docs/live.md, "Many periods in one
compiled call"). The GIL is released for the whole call.

A session offers its next periods as a lane (app.live.lanes) when each of them would be its
compiled period, autopilot or idle (`Session.begin_periods`); the scheduler (app.live.scheduler)
runs the lanes of all its members together or, if one has none, every member period by period
in Python. `run` stops at a period in which a lane needs Python first (a person's plan due,
the sensor's next draws), after stepping the other lanes in it, so that the Python step, the
slowest, waits for no other (it goes last in that period); after a period whose follow-up needs
Python (a row block full, the trial's loops done, the reflex tripped, a non-finite force, a loop
of the person done, a thread waiting for a lane's lock); when a lateness passes `max_lag` or two
periods' starts are more than `stall_bound` apart; and after the fewest PERIODS of a lane.
Per period and lane, in the order of `Session.tick`: the lateness into the session's
`LoopStats` (`count_step`), the inputs of `Tick.person_step` or `Tick.given`, the compiled
period, the clock and the steps, the row's place and the trial's loop counter (`count_loops`),
the trail (`keep`); and, once its snapshot's time has come, the numbers that move into its
slot (`write_numbers`), so that no batch ends for a snapshot (measured in docs/live.md, "The
snapshots' numbers from the compiled periods").

Every address stays valid while the session holds the lock that `begin_periods` took: its
arrays are its own for its life, filled in place.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from llvmlite import ir
from numba import carray, njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from app.live import lanes as L
from app.live.slot import AT, HEADER, SLOT_FLOATS
from app.live.stats import BOOK, LATE_BINS, OVERRUNS, count_step
from app.live.trail import COUNT, NEXT, RING, keep
from app.loop import compiled
from app.loop.compiled import CX, CY, CZ, DILATION, ETA_H, FACTORS_H, RADIUS, RHO_MIN, V_H, V_S, X_D
from app.loop.person import plan_is_due
from app.loop.samples import FACTOR_COLUMNS
from app.loop.tick import (
    ADDRESS,
    CURSORS,
    F_PERSON,
    GIVEN,
    HAND,
    INPUTS,
    INTS,
    LAW_CONSTANTS,
    LOOP_DONE,
    NONFINITE,
    PERSON,
    PERSON_STATE,
    RECORD,
    REFLEX,
    S_NEAR,
    SAFETY_OK,
    SENSOR_CONSTANTS,
    SLOTS,
    SOURCE,
    T_PERSON,
    T_ROW,
    VALUES,
    F,
    Q,
    X,
    a1,
    f8_pointer,
    i8_pointer,
    step_period,
)
from app.loop.trial import COUNTER, LOOPS, count_loops
from controller.vec import EPS
from robot.kernels import sources_digest
from robot.safety import OK
from robot.sensor import noise_due, walk_due


def _types() -> tuple[Any, Any, Any]:
    """int32, int64 and struct timespec in LLVM's types."""
    i32, i64 = ir.IntType(32), ir.IntType(64)
    return i32, i64, ir.LiteralStructType([i64, i64])


@intrinsic
def _now_ns(typingctx):
    """clock_gettime(CLOCK_MONOTONIC), ns: `time.perf_counter`'s clock."""

    def codegen(context, builder, signature, args):
        i32, i64, timespec = _types()
        clock_gettime = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(i32, [i32, timespec.as_pointer()]), "clock_gettime"
        )
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(clock_gettime, [ir.Constant(i32, 1), ts])
        zero = ir.Constant(i32, 0)
        seconds = builder.load(builder.gep(ts, [zero, zero]))
        nanoseconds = builder.load(builder.gep(ts, [zero, ir.Constant(i32, 1)]))
        return builder.add(builder.mul(seconds, ir.Constant(i64, 10**9)), nanoseconds)

    return types.int64(), codegen


@intrinsic
def _sleep_until_ns(typingctx, deadline):
    """clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) to `deadline` (ns)."""

    def codegen(context, builder, signature, args):
        i32, i64, timespec = _types()
        pointer = timespec.as_pointer()
        clock_nanosleep = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(i32, [i32, i32, pointer, pointer]), "clock_nanosleep"
        )
        ts = cgutils.alloca_once(builder, timespec)
        zero, billion = ir.Constant(i32, 0), ir.Constant(i64, 10**9)
        builder.store(builder.sdiv(args[0], billion), builder.gep(ts, [zero, zero]))
        builder.store(builder.srem(args[0], billion), builder.gep(ts, [zero, ir.Constant(i32, 1)]))
        one = ir.Constant(i32, 1)  # CLOCK_MONOTONIC, TIMER_ABSTIME
        return builder.call(clock_nanosleep, [one, one, ts, ir.Constant(pointer, None)])

    return types.int32(types.int64), codegen


@intrinsic
def _fence(typingctx):
    """A release fence: no store before it moves past a store after it (no instruction on
    x86-64; the compiler's barrier there)."""

    def codegen(context, builder, signature, args):
        builder.fence("release")
        return context.get_dummy_value()

    return types.void(), codegen


@intrinsic
def _store_release(typingctx, address, value):
    """*address = value (int64), a release store: every store before it is seen first."""

    def codegen(context, builder, signature, args):
        pointer = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        builder.store_atomic(args[1], pointer, "release", 8)
        return context.get_dummy_value()

    return types.void(types.int64, types.int64), codegen


# called without the typing context (numba passes it)
now_ns: Any = _now_ns
sleep_until_ns: Any = _sleep_until_ns
fence: Any = _fence
store_release: Any = _store_release


_count_step = njit(cache=True)(count_step)
_keep = njit(cache=True)(keep)
_count_loops = njit(cache=True)(count_loops)
_plan_is_due = njit(cache=True)(plan_is_due)
_walk_due = njit(cache=True)(walk_due)
_noise_due = njit(cache=True)(noise_due)


# AT's entries as the plain ints a kernel reads
(_LOOPS, _LOOP_COUNT, _TRIAL_LOOPS, _TRIAL_TIME, _T, _RHO, _S_NEAR, _DISAGREEMENT, _SAFETY_OK,
 _OVERRUNS, _STEPS, _WALL_TIME, _Q, _X, _HANDLE, _F_PERSON, _F, _V_H, _FACTORS, _TRAIL) = (
    AT[name] for name in ("loops", "loop_count", "trial_loops", "trial_time", "t", "rho",
                          "s_near", "disagreement", "safety_ok", "overruns", "steps",
                          "wall_time", "q", "x", "handle", "f_person", "f", "v_h", "factors",
                          "trail"))  # fmt: skip
# the runs of the slot that copy a run of the law's values (app.loop.compiled's VALUES)
assert [AT[name] - _S_NEAR for name in ("eta_h", "eta_r", "eta_s", "eta_exec")] == [
    k - S_NEAR for k in range(ETA_H, ETA_H + 4)
]
assert [AT[name] - _V_H for name in ("v_r", "v_s", "x_d")] == [3, V_S - V_H, X_D - V_H]
_FACTOR_COUNT = len(FACTOR_COLUMNS)


@njit(cache=True)
def write_numbers(lane, table, clock, now):
    """The numbers of app.live.slot's MOVING into the slot at lane[SLOT] (app.live.lanes)
    after a period of the lane's session at wall time `now` (s), as `Session._publish`
    computes them from the same state; inside the slot's seqlock (app.live.transport.shared):
    the counter made odd, a release fence, the numbers, a release fence and the counter made
    even by a release store, so that the compiler neither drops the odd store nor moves a
    number past either."""
    header = carray(i8_pointer(lane[L.SLOT]), (HEADER,))
    data = carray(f8_pointer(lane[L.SLOT] + 8 * HEADER), (SLOT_FLOATS,))
    seq = header[0]
    store_release(lane[L.SLOT], seq + 1)  # odd: a write is under way
    fence()
    values = a1(table, VALUES)
    x, q, f = a1(table, X), a1(table, Q), a1(table, F)
    inputs = a1(table, INPUTS)
    hand = a1(table, HAND) if lane[L.AUTOPILOT] else x
    constants = a1(table, LAW_CONSTANTS)
    if lane[L.COUNTER]:  # a trial runs
        loops = carray(f8_pointer(lane[L.COUNTER]), (COUNTER,))[LOOPS]
        data[_LOOPS] = loops
        data[_LOOP_COUNT] = max(0.0, min(data[_TRIAL_LOOPS], math.floor(loops)))
        data[_TRIAL_TIME] = clock[L.T] - clock[L.TRIAL_T0]
    data[_T] = clock[L.T]
    dx, dy, dz = x[0] - constants[CX], x[1] - constants[CY], x[2] - constants[CZ]
    d = math.hypot(math.hypot(dx, dy) - constants[RADIUS], dz)
    data[_RHO] = max(constants[DILATION] * d, constants[RHO_MIN])
    for k in range(5):  # s_near, eta_h, eta_r, eta_s, eta_exec
        data[_S_NEAR + k] = values[S_NEAR + k]
    data[_DISAGREEMENT] = _disagreement(values[V_H : V_H + 3], values[V_S : V_S + 3])
    data[_SAFETY_OK] = 1.0 if a1(table, REFLEX)[OK] != 0.0 else 0.0
    data[_OVERRUNS] = carray(f8_pointer(lane[L.BOOK]), (BOOK,))[OVERRUNS]
    data[_STEPS] = clock[L.STEPS]
    data[_WALL_TIME] = now - clock[L.LOOP_START]
    for i in range(7):
        data[_Q + i] = q[i]
    for i in range(3):
        data[_X + i] = x[i]
        data[_HANDLE + i] = hand[i]
        data[_F_PERSON + i] = inputs[F_PERSON + i]
        data[_F + i] = f[i]
    for k in range(12):  # v_h, v_r, v_s, x_d
        data[_V_H + k] = values[V_H + k]
    for k in range(_FACTOR_COUNT):
        data[_FACTORS + k] = values[FACTORS_H + k]
    ring = carray(i8_pointer(lane[L.RING]), (RING,))
    points = carray(f8_pointer(lane[L.BUFFER]), (lane[L.BUFFER_ROWS], 3))
    count, rows = ring[COUNT], lane[L.BUFFER_ROWS]
    data[_TRAIL] = count
    for k in range(count):  # oldest first
        row = (ring[NEXT] - count + k) % rows
        for i in range(3):
            data[_TRAIL + 1 + 3 * k + i] = points[row, i]
    fence()
    store_release(lane[L.SLOT], seq + 2)


@njit(cache=True)
def _disagreement(v_h, v_s):
    """100 angle(v_h, v_s) / pi (%), NaN (the slot's None) when either command is zero
    (app.live.session's `_disagreement`)."""
    if compiled._norm(v_h) < EPS or compiled._norm(v_s) < EPS:
        return math.nan
    return 100.0 * compiled._angle(v_h, v_s) / math.pi


def _kernel(salt: int):
    """`run`, keyed on the kernels it compiles in (robot/kernels.py)."""

    def run(lanes, deadline, dt, max_lag, stall_bound, previous, turn, out, left):
        """Periods of every lane in `lanes` from `deadline` (s, `time.perf_counter`'s clock) on,
        the last period's start `previous` (s) and the lane that went first in it `turn`;
        returns how many ran, and in `out` the next deadline, the last start and the turn. A
        period in which some lanes need Python first, not all, runs the others and ends the
        call: `left` marks the lanes left to step in it, at the deadline in `out`."""
        assert salt
        count = lanes.shape[0]
        ran = 0
        left[:] = 0
        for _ in range(lanes[:, L.PERIODS].min()):
            waiting = 0
            for i in range(count):  # does the lane's next period need Python first?
                left[i] = 0
                lane = lanes[i]
                table = carray(i8_pointer(lane[L.TABLE]), (SLOTS, 4))
                clock = carray(f8_pointer(lane[L.CLOCK]), (L.CLOCK_FIELDS,))
                if lane[L.AUTOPILOT] and _plan_is_due(
                    clock[L.T] - clock[L.PERSON_T0], clock[L.NEXT_PLAN], a1(table, PERSON_STATE)
                ):
                    left[i] = 1
                constants = a1(table, SENSOR_CONSTANTS)
                cursors = carray(i8_pointer(table[CURSORS, ADDRESS]), (2,))
                if _walk_due(constants, cursors) or _noise_due(constants, cursors):
                    left[i] = 1
                waiting += left[i]
            if waiting == count:
                left[:] = 0
                break
            deadline_ns = np.int64(deadline * 1e9)
            if now_ns() < deadline_ns:
                sleep_until_ns(deadline_ns)
            now = now_ns() * 1e-9
            if now - previous > stall_bound or now - deadline > max_lag:
                left[:] = 0
                break  # the scheduler reports the stall, or drops the lag
            previous = now
            turn = (turn + 1) % count
            stop = False
            for k in range(count):  # each lane's period, as `Session.tick`
                if left[(turn + k) % count]:
                    continue
                lane = lanes[(turn + k) % count]
                table = carray(i8_pointer(lane[L.TABLE]), (SLOTS, 4))
                clock = carray(f8_pointer(lane[L.CLOCK]), (L.CLOCK_FIELDS,))
                ints = carray(i8_pointer(lane[L.INTS]), (INTS,))
                late = now_ns() * 1e-9 - deadline
                _count_step(carray(i8_pointer(lane[L.HIST]), (LATE_BINS + 1,)),
                            carray(f8_pointer(lane[L.BOOK]), (BOOK,)), late, dt)  # fmt: skip
                inputs, t, step = a1(table, INPUTS), clock[L.T], clock[L.DT]
                ints[SOURCE] = PERSON if lane[L.AUTOPILOT] else GIVEN
                if lane[L.AUTOPILOT]:
                    inputs[T_PERSON] = t - clock[L.PERSON_T0]
                record = lane[L.BLOCK] != 0
                ints[RECORD] = record
                columns = lane[L.COLUMNS] if record else 0
                at = lane[L.BLOCK] + 8 * columns * int(clock[L.FILLED])
                if record:
                    inputs[T_ROW] = (t + step) - clock[L.TRIAL_T0]
                step_period(table, ints, carray(f8_pointer(at), (columns,)))
                clock[L.T] = t + step
                clock[L.STEPS] += 1.0
                if record:
                    clock[L.FILLED] += 1.0
                    counter = carray(f8_pointer(lane[L.COUNTER]), (COUNTER,))
                    loops = _count_loops(counter, a1(table, VALUES)[S_NEAR])
                    stop = stop or loops >= clock[L.DONE_AT]
                    stop = stop or clock[L.FILLED] == lane[L.BLOCK_ROWS]
                buffer = carray(f8_pointer(lane[L.BUFFER]), (lane[L.BUFFER_ROWS], 3))
                _keep(buffer, carray(i8_pointer(lane[L.RING]), (RING,)), a1(table, X),
                      lane[L.EVERY])  # fmt: skip
                if lane[L.SLOT] and now >= clock[L.NEXT_PUBLISH]:
                    write_numbers(lane, table, clock, now)
                    every = clock[L.PUBLISH_EVERY]
                    clock[L.NEXT_PUBLISH] += every * (
                        math.floor((now - clock[L.NEXT_PUBLISH]) / every) + 1
                    )
                stop = stop or carray(i8_pointer(lane[L.WAITING]), (1,))[0] != 0
                stop = stop or ints[NONFINITE] != 0 or ints[LOOP_DONE] != 0
                stop = stop or ints[SAFETY_OK] == 0
            ran += 1
            if waiting:
                break  # the lanes left step in this period, after the others
            deadline += dt
            if stop:
                break
        out[L.NEXT_DEADLINE], out[L.PREVIOUS], out[L.TURN] = deadline, previous, turn
        return ran

    signature = "i8(i8[:, ::1], f8, f8, f8, f8, f8, i8, f8[::1], i8[::1])"
    return njit(signature, cache=True, nogil=True)(run)


run = _kernel(sources_digest("app.live.lanes", "app.live.slot", "app.live.stats", "app.live.trail",
                              "app.loop.trial", "app.loop.tick", "app.loop.compiled",
                              "app.loop.person", "robot.robot", "robot.kinematics",
                              "robot.sensor", "robot.safety", "robot.interface",
                              "robot.plant"))  # fmt: skip
"""`run(lanes, deadline, dt, max_lag, stall_bound, previous, turn, out, left) -> periods run`
(the module docstring)."""
