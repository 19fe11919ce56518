"""A live session: one robot, its law and its trial, stepped at 1 kHz by a `LoopScheduler`.

The API the viewer (app.live.view) and the REST server (app.live.rest) use, declared in
app.live.session_api (SessionHandle). Sessions are made by a `SessionManager` (app.live.manager);
under `pbsc demo` in a loop process (app.live.transport.loop_process), where the servers reach them
through `RemoteSession` (app.live.transport.proxies).

    session.id: str; session.kind: "viewer" | "headless"; session.path: Path (the study's circle
        until set_path)
    session.params: LawParams; session.mode: str; session.closed: bool
    session.set_handle(p)       # hand handle position, world m, (3,); the forearm spring pulls
    session.release_handle()    # no force: the handle follows the EE
    session.set_mode(mode)      # "standalone" | "shared" | "impedance" (not during a trial)
    session.set_params(**changes)   # validated by LawParams (not during a trial)
    session.set_path(path)      # a controller Path, e.g. from app.loop.shapes (not during a trial)
    session.start_trial(volunteer_id, hand, loops=4) -> trial id   # hand dominant | non-dominant
    session.stop_trial()        # status 'stopped'; a trial also ends itself after TRIAL_LOOPS
    session.reset()             # robot home, law at rest, loop statistics from zero (stops a trial)
    session.recover()           # leave the safety reflex's error state
    session.set_autopilot(on)   # a simulated volunteer pushes instead of the handle
    session.halt(reason)        # the watchdog's stop: the robot at rest, stopped until recover
    session.ee_home: np.ndarray # where the robot starts and a reset returns it (m, (3,))
    session.snapshot() -> Snapshot  # latest state, published every PUBLISH_PERIOD (see below)
    session.close()

Commands raise `SessionError` (a ValueError) with a message meant for the user, e.g. a mode
change during a trial, or its subclass `InvalidInput` for an argument out of range (a handle
beyond reach); `controller.ParameterError` for bad parameters.

Threads: the loop thread steps the session once per period (`tick`, the `Periodic` interface of
app.live.scheduler), or many periods at once (`begin_periods`, `end_periods`: app.live.periods).
Every command takes the session's lock for microseconds; the loop thread takes it for one
control step or one batch of periods at a time, so a command lands between two steps (a
waiting one ends the batch after its period and makes the next period a single step,
`_SessionLock`). The loop never waits on a browser or on the disk: views read `snapshot()`,
and a running trial's rows go in blocks of `FLUSH_STEPS` to the recorder's queue
(app.recording.recorder), which writes them to SQLite.

Snapshots: built in Python (`_publish`) after each command, at the statistics' window's end
(RTF_WINDOW, app.live.stats), after a trial's end and its metrics, and PUBLISH_PERIOD apart
otherwise. A session that publishes to a slot (its `on_publish` gives one: a loop process's,
app.live.transport.shared) has the compiled periods write the numbers that move into the slot
PUBLISH_PERIOD apart instead (app.live.periods), and its batches run to the window's end; its
own `snapshot()` is then the last one built in Python, and the slot holds the newer numbers.
"""

from __future__ import annotations

import itertools
import math
import secrets
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from app.live import lanes
from app.live.scheduler import LoopScheduler
from app.live.session_api import HANDLE_REACH, InvalidInput, SessionError
from app.live.snapshot import Snapshot, to_json
from app.live.stats import LoopStats
from app.live.trail import Trail
from app.loop.conditions import HANDS
from app.loop.person import Person, default_person
from app.loop.samples import FACTOR_COLUMNS, SAMPLE_COLUMNS
from app.loop.shapes import path_center
from app.loop.station import ForearmSpring, Station
from app.loop.trial import TRIAL_LOOPS, Trial
from app.recording.recorder import Recorder
from controller import LawParams, ParameterError, Path
from controller.params import DT, MODES
from controller.paths import study_circle
from controller.vec import EPS, angle, norm
from robot.seam import Arm

if TYPE_CHECKING:  # a type only: the real arm's loop process never loads the compiled period
    from app.loop.tick import Tick

KINDS = ("viewer", "headless")
FLUSH_STEPS = 100
"""Rows handed to the recorder at a time (0.1 s at 1 kHz), or up to twice as many: the rows of a
batch of periods (app.live.periods) go on in the block, which holds twice as many, until the
batch ends (at the latest when the block is full)."""
PUBLISH_PERIOD = 0.015
"""Wall time (s) between two snapshots."""
PUBLISH_PHASES = (0.0, 0.25, 0.5, 0.75)
"""The times in PUBLISH_PERIOD at which sessions publish (`Session._next_publish`), taken in
turn: as many as a loop process's sessions by default (SESSIONS_PER_LOOP, app.live.demo), so
that a batch of periods (app.live.periods) ends with one snapshot to build, which fits before
the next period is due (measured in docs/live.md, "Many periods in one compiled call")."""
_publish_phases = itertools.cycle(PUBLISH_PHASES)


class Session:
    """One robot, its law, its trial, stepped at 1 kHz by a `LoopScheduler`: the commands
    (any thread) and the trial's state machine (idle, running, then completed or stopped)."""

    def __init__(
        self,
        session_id: str,
        kind: str,
        robot: Arm,
        recorder: Recorder,
        mode: str = "shared",
        params: LawParams | None = None,
        spring: ForearmSpring | None = None,
        on_close: Callable[[Session], None] | None = None,
        scheduler: LoopScheduler | None = None,
        on_publish: Callable[[Snapshot], int | None] | None = None,
    ) -> None:
        """`scheduler` steps the session (its manager's); None: a loop of its own. `on_publish`
        is given each snapshot as it is published (under the session's lock; a loop process
        writes it to shared memory, app.live.transport.shared), and returns the address of the
        slot (app.live.slot) where the compiled periods may write the numbers of the next
        snapshots, or None (0): those are published in Python, PUBLISH_PERIOD apart."""
        if kind not in KINDS:
            raise SessionError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
        if params is not None and params.dt != DT:
            raise ParameterError(f"dt = {params.dt!r} is fixed at {DT:g} s in a live session")
        self.id = session_id
        self.kind = kind
        self.recorder = recorder
        self.spring = spring or ForearmSpring()
        self.path: Path = study_circle(robot.ee_home)
        self.center = self.path.center
        """Centre of the path's bounding box (m, (3,)): the handle's reach is measured from it."""
        self.station = Station(robot, mode, params, self.path)
        if self.station.tick is not None:
            # the periods' compiled run (app.live.periods, which the scheduler calls): compiled,
            # or loaded from the cache, here, not in the loop thread's first batch
            import app.live.periods  # noqa: F401
        self._on_close = on_close
        self._on_publish = on_publish
        self._lock = _SessionLock()
        self._stop = threading.Event()
        self.closed = False
        # Input: the handle (None while released) or the autopilot's simulated person.
        self._handle: np.ndarray | None = None
        self._person: Person | None = None
        self._person_t0 = 0.0
        self._f_person = np.zeros(3)
        self._last_input = (self.station.state.x, self._f_person)
        self._params_json = (self.station.params, self.station.params.as_dict())
        """The law's parameters and their `as_dict()`, made again when they change (a new
        LawParams: frozen), not at every publish."""
        # Trial state.
        self._trial_id: int | None = None
        self._trial_status = "idle"
        self._trial_labels = ("", "dominant")
        self._trial: Trial | None = None
        self._block = np.empty((2 * FLUSH_STEPS, len(SAMPLE_COLUMNS)))
        """Rows of the running trial not yet handed to the recorder (the first `_filled`)."""
        self._filled = 0
        self._metrics: dict[str, Any] | None = None
        self._stale = False
        """Whether the state changed in a way no command published (a trial's end, its
        metrics): the next `after_burst` publishes."""
        # What the loop thread keeps besides the station.
        self._steps = 0
        self._loop_start = time.perf_counter()
        self._next_publish = self._loop_start
        """Wall time (s) from which the next snapshot is due: PUBLISH_PERIOD apart on the
        monotonic clock at one of PUBLISH_PHASES (the sessions made one after another taking
        them in turn), so that a loop thread's sessions come due in as many groups, each ending
        a batch of periods (app.live.periods) with its snapshots."""
        self._publish_phase = next(_publish_phases) * PUBLISH_PERIOD
        self._stats = LoopStats(DT, self._loop_start)
        self._trail = Trail(self.station.state.x)
        self._clock = np.zeros(lanes.CLOCK_FIELDS)
        self._lane = self._fixed_lane()
        self._lane_of: tuple[Tick | None, Trial | None] = (None, None)
        """The tick and the trial whose arrays' addresses `_lane` holds: `_next_lane` looks them
        up again only when they change, the lookups being most of a lane's making (docs/live.md)."""
        self._publish()
        self._scheduler = scheduler or LoopScheduler(DT)
        self._scheduler.add(self)

    # Commands (any thread) ------------------------------------------------------------------

    @property
    def mode(self) -> str:
        return self.station.mode

    @property
    def params(self) -> LawParams:
        return self.station.params

    @property
    def ee_home(self) -> np.ndarray:
        """EE position the robot starts from and a reset returns it to (m, (3,))."""
        return self.station.robot.ee_home

    def set_handle(self, p: np.ndarray | Sequence[float]) -> None:
        """Put the hand handle at p (world m, (3,)); the forearm spring pulls the EE toward it.
        Refused if not finite or farther than HANDLE_REACH from the path's centre."""
        position = np.array(p, dtype=float)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise InvalidInput(
                f"handle position must be 3 finite numbers (m), got {position.tolist()}"
            )
        distance = float(np.linalg.norm(position - self.center))
        if distance > HANDLE_REACH:
            raise InvalidInput(
                f"handle position is {distance:.3f} m from the path's centre; "
                f"at most {HANDLE_REACH} m"
            )
        with self._lock:
            self._handle = position
            self._publish()

    def release_handle(self) -> None:
        """Let go of the handle: no force from the person; the handle follows the EE."""
        with self._lock:
            self._handle = None
            self._publish()

    def set_mode(self, mode: str) -> None:
        """Switch the law's mode; the new law starts from rest. Refused during a trial."""
        if mode not in MODES:
            raise ParameterError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        with self._lock:
            self._refuse_during_trial("change the mode")
            self.station.configure(mode=mode)
            self._publish()

    def set_params(self, **changes: Any) -> None:
        """Change law parameters (names and ranges of LawParams). Refused during a trial; the
        period dt is the plant's and stays."""
        params = self.station.params.replace(**changes)
        if params.dt != self.station.params.dt:
            raise ParameterError(
                f"dt = {params.dt!r} is fixed at {self.station.params.dt:g} s in a live session"
            )
        with self._lock:
            self._refuse_during_trial("change parameters")
            self.station.configure(params=params)
            self._publish()

    def set_path(self, path: Path) -> None:
        """Trace `path` from now on (stored with each trial, used by its metrics); the law
        starts from rest, the trail and the autopilot's person anew. Refused during a trial."""
        with self._lock:
            self._refuse_during_trial("change the path")
            self.station.configure(path=path)
            self.path = path
            self.center = path_center(path)
            self._trail.reset(self.station.state.x)
            if self._person is not None:
                self._start_person(self._trial_labels[1])
            self._publish()

    def start_trial(self, volunteer_id: str, hand: str, loops: int = TRIAL_LOOPS) -> int:
        """Start recording a trial of `loops` loops from where the EE is; returns its id."""
        if not (isinstance(loops, int) and 2 <= loops <= 100):
            raise InvalidInput(f"loops = {loops!r} is out of range [2, 100]")
        if hand not in HANDS:
            raise InvalidInput(f"hand must be one of {', '.join(HANDS)}, got {hand!r}")
        if not isinstance(volunteer_id, str) or not volunteer_id.strip():
            raise InvalidInput("volunteer_id must be a non-empty string")
        with self._lock:
            self._refuse_during_trial("start another trial")
            trial_id = self.recorder.begin_trial(
                self.id, volunteer_id, hand, self.mode, self.params.as_dict(),
                self.path.as_dict(), loops,
            )  # fmt: skip
            self._trial_id = trial_id
            self._trial_status = "running"
            self._trial_labels = (volunteer_id, hand)
            self._trial = Trial(self.station, loops)
            self._metrics = None
            if self._person is not None:
                self._start_person(hand)
            self._publish()
        return trial_id

    def stop_trial(self) -> None:
        """End the running trial with status 'stopped' (its metrics are still computed)."""
        with self._lock:
            if self._trial_status != "running":
                raise SessionError("no trial is running")
            self._end_trial("stopped")
            self._publish()

    def reset(self) -> None:
        """Robot home, law at rest, handle released; a running trial is stopped. The loop's
        statistics (overruns, dropped, lateness) start again from its next step."""
        with self._lock:
            self._stats.restart()
            if self._trial_status == "running":
                self._end_trial("stopped")
            self._handle = None
            self.station.reset()
            self._trail.reset(self.station.state.x)
            if self._person is not None:
                self._start_person(self._trial_labels[1])
            self._publish()

    def recover(self) -> None:
        """Leave the safety reflex's error state (the robot restarts at rest)."""
        with self._lock:
            self.station.robot.recover()
            self.station.law.reset()
            self._publish()

    def halt(self, reason: str) -> bool:
        """The watchdog's stop (app.live.watchdog): the robot brought to rest and its safety
        state latched with `reason` (`Arm.stop`), between two steps; nothing moves it until
        `recover()`. A robot already stopped stays as it is, with its first reason; returns
        whether this call stopped it."""
        with self._lock:
            robot = self.station.robot
            if not robot.reflex.ok:
                return False
            robot.stop(reason)
            self._publish()
            return True

    def set_autopilot(self, on: bool) -> None:
        """Let a simulated person (app.loop.person) push the forearm instead of the handle."""
        with self._lock:
            if on and self._person is None:
                self._start_person(self._trial_labels[1])
            elif not on:
                self._person = None
                self.station.bind_person(None)
            self._publish()

    def snapshot(self) -> Snapshot:
        """The latest state published in Python: a new one each publish (every PUBLISH_PERIOD,
        or with a slot, at least every RTF_WINDOW; and after each command)."""
        return self._snapshot

    def state(self, names: tuple[str, ...]) -> dict[str, Any]:
        """The fields `names` of the latest snapshot as strict JSON values (`to_json`); a
        session in a loop process reads them without building the whole snapshot (the
        feedback socket's 50 Hz state)."""
        return to_json(self._snapshot, names)

    def close(self) -> None:
        """Stop the loop (a running trial ends 'stopped') and free the session; idempotent."""
        with self._lock:
            if self._stop.is_set():
                return
            self._stop.set()
        # after this, and the step in progress (if any, under the lock), no step runs
        self._scheduler.remove(self)
        with self._lock:
            if self._trial_status == "running":
                self._end_trial("stopped")
            self.closed = True
            self._publish()
        if self._on_close is not None:
            self._on_close(self)

    # The loop thread (app.live.scheduler.Periodic) ------------------------------------------

    def tick(self, late: float) -> None:
        """One scheduled control step that starts `late` s after its deadline. The loop thread
        takes the lock uncounted: it waits for no batch (`_SessionLock`)."""
        self._lock.acquire()
        try:
            if self._stop.is_set():
                return
            self._step()
        finally:
            self._lock.release()
        self._stats.step(late)

    def drop(self, periods: int) -> None:
        """The loop fell behind and gives up `periods` periods."""
        self._stats.drop(periods)

    def begin_periods(self, deadline: float) -> np.ndarray | None:
        """The session's lane (app.live.lanes), holding its lock until `end_periods`, if each
        of its next periods is its compiled period (a simulated robot with its reflex ok, and
        the autopilot's person, or no person, handle or trial); else None, the lock not held.
        The lane allows the periods from the one due at `deadline` (s, wall time) through the
        first due at or after the next snapshot's time."""
        self._lock.acquire()
        try:
            lane = self._next_lane(deadline)
        except BaseException:
            self._lock.release()
            raise
        if lane is None:
            self._lock.release()
        return lane

    def end_periods(self, periods: int) -> None:
        """After `periods` periods of the lane `begin_periods` gave (app.live.periods.run):
        what `tick` does after its step in Python, for the last of them; the lock released."""
        try:
            if periods:
                self._ran_periods(periods)
        finally:
            self._lock.release()

    def after_burst(self, now: float) -> None:
        """The statistics and, every PUBLISH_PERIOD unless the compiled periods wrote it, at
        the statistics' window's end and after a change that no command published, the
        snapshot."""
        if self._stats.update(now) or self._stale or now >= self._next_publish:
            with self._lock:
                self._stale = False
                self._publish()
            phase = self._publish_phase
            self._next_publish = (math.floor((now - phase) / PUBLISH_PERIOD) + 1) * PUBLISH_PERIOD
            self._next_publish += phase

    # Under the lock -------------------------------------------------------------------------

    def _refuse_during_trial(self, what: str) -> None:
        if self._trial_status == "running":
            raise SessionError(f"cannot {what} while trial {self._trial_id} is running")

    def _start_person(self, hand: str) -> None:
        self._person = default_person(self.path, hand=hand, seed=secrets.randbits(31))
        self._person.reset()
        self._person_t0 = self.station.t
        self.station.bind_person(self._person)

    def _end_trial(self, status: str) -> None:
        trial_id = self._running_trial_id()
        self._flush_rows()
        self._trial_status = status
        self._stale = True
        self.recorder.end_trial(trial_id, status, self.path, self._receive_end(trial_id))

    def _running_trial_id(self) -> int:
        """The running trial's id (called only while a trial runs, when it is set)."""
        assert self._trial_id is not None
        return self._trial_id

    def _receive_end(self, trial_id: int) -> Callable[[str, dict[str, Any] | None], None]:
        """The recorder's answer to the end of trial `trial_id`: its metrics, and its status as
        stored ('incomplete' if rows of it could not be written)."""

        def receive(status: str, metrics: dict[str, Any] | None) -> None:
            with self._lock:
                if self._trial_id == trial_id:
                    self._metrics = metrics
                    self._trial_status = status
                    self._stale = True

        return receive

    def _flush_rows(self) -> None:
        if self._filled:
            self.recorder.append(self._running_trial_id(), self._block[: self._filled].copy())
            self._filled = 0

    def _fixed_lane(self) -> np.ndarray:
        """A lane with the addresses of the arrays the session keeps for its life."""
        lane = np.zeros(lanes.LANE, dtype=np.int64)
        trail = self._trail
        lane[lanes.CLOCK] = self._clock.ctypes.data
        lane[lanes.HIST] = self._stats.hist.ctypes.data
        lane[lanes.BOOK] = self._stats.book.ctypes.data
        lane[lanes.BUFFER], lane[lanes.BUFFER_ROWS] = trail.buffer.ctypes.data, len(trail.buffer)
        lane[lanes.RING], lane[lanes.EVERY] = trail.ring.ctypes.data, trail.every
        lane[lanes.BLOCK_ROWS], lane[lanes.COLUMNS] = self._block.shape
        lane[lanes.WAITING] = self._lock.waiters.ctypes.data
        self._clock[lanes.LOOP_START] = self._loop_start
        self._clock[lanes.PUBLISH_EVERY] = PUBLISH_PERIOD
        return lane

    def _next_lane(self, deadline: float) -> np.ndarray | None:
        station = self.station
        tick = station.tick
        if self._lock.waiting or self._stop.is_set() or tick is None:
            return None  # a command waits: the next period through `tick`, which sleeps unlocked
        if not station.state.safety_ok:
            return None
        person = self._person
        trial = self._running_trial()
        if person is not None:
            if tick.person is not person:
                return None
        elif self._handle is not None or trial is not None:
            return None
        lane, clock = self._lane, self._clock
        lane_tick, lane_trial = self._lane_of
        if tick is not lane_tick:
            lane[lanes.TABLE], lane[lanes.INTS] = tick.table.ctypes.data, tick.ints.ctypes.data
        if trial is not lane_trial:
            if trial is None:
                lane[lanes.COUNTER] = lane[lanes.BLOCK] = 0
            else:
                lane[lanes.COUNTER] = trial.counter.state.ctypes.data
                lane[lanes.BLOCK] = self._block.ctypes.data
                clock[lanes.TRIAL_T0], clock[lanes.DONE_AT] = trial.t0, trial.loops_done_at
        self._lane_of = (tick, trial)
        lane[lanes.AUTOPILOT] = person is not None
        clock[lanes.T], clock[lanes.DT] = station.t, station.params.dt
        if person is not None:
            clock[lanes.PERSON_T0], clock[lanes.NEXT_PLAN] = self._person_t0, person.next_plan
        else:
            tick.f_person[:] = self._f_person
        if trial is not None:
            clock[lanes.FILLED] = self._filled
        clock[lanes.STEPS], clock[lanes.NEXT_PUBLISH] = self._steps, self._next_publish
        # through the first period due at or after the next snapshot's time, or with a slot,
        # which the periods write, after the statistics' window's end (within 1e-6 of a
        # period: the same instant, in floats, when the two clocks' multiples meet)
        until = self._stats.window_end if lane[lanes.SLOT] else self._next_publish
        lane[lanes.PERIODS] = max(1, math.ceil((until - deadline) / DT - 1e-6) + 1)
        return lane

    def _ran_periods(self, periods: int) -> None:
        station = self.station
        station.ran_periods(float(self._clock[lanes.T]))
        self._steps += periods
        self._next_publish = float(self._clock[lanes.NEXT_PUBLISH])
        person = self._person
        if person is not None:
            assert station.tick is not None
            self._last_input = (person.hand, station.tick.f_person)
        else:
            self._last_input = (station.state.x, self._f_person)
        trial = self._running_trial()
        if trial is not None:
            trial.counted(periods)
            self._filled = int(self._clock[lanes.FILLED])
            self._rows_stepped(trial)

    def _running_trial(self) -> Trial | None:
        """The trial, while it runs."""
        return self._trial if self._trial_status == "running" else None

    def _step(self) -> None:
        """One control period."""
        station = self.station
        person = self._person
        trial = self._running_trial()
        if person is not None:
            t = station.t - self._person_t0
            if trial is None:
                f_person = station.step_person(person, t)
            else:
                f_person = trial.step_person(person, t, self._block[self._filled])
            handle = person.hand
        else:
            if self._handle is not None:
                handle = self._handle
                f_person = self.spring.force(handle, station.state.x)
            else:
                handle = station.state.x
                f_person = self._f_person
            if trial is None:
                station.step(f_person)
            else:
                trial.step(f_person, handle, self._block[self._filled])
        self._last_input = (handle, f_person)
        self._steps += 1
        self._trail.step(station.state.x)
        if trial is None:
            return
        self._filled += 1
        self._rows_stepped(trial)

    def _rows_stepped(self, trial: Trial) -> None:
        """After the periods whose rows fill the block up to `_filled`: the trial's end, or the
        full block to the recorder."""
        if trial.done:
            self._end_trial("completed")
        elif self._filled >= FLUSH_STEPS:
            self._flush_rows()

    def _publish(self) -> None:
        """Build and keep the snapshot: copies only, every PUBLISH_PERIOD, not every step."""
        station = self.station
        state = station.state
        command = station.last
        p = station.params
        if self._params_json[0] is not p:
            self._params_json = (p, p.as_dict())
        x = state.x.copy()
        if command is None:
            zero = np.zeros(3)
            v_h = v_r = v_s = zero
            s_near, d = self.path.nearest(x)
            x_d = self.path.point(s_near)
            etas = (0.0, 0.0, 0.0, 0.0)
            factors = dict.fromkeys(FACTOR_COLUMNS, 0.0)
        else:
            v_h, v_r, v_s, x_d = command.v_h, command.v_r, command.v_s, command.x_d
            s_near, d = command.s_near, self.path.nearest(x)[1]
            etas = (command.eta_h, command.eta_r, command.eta_s, command.eta_exec)
            values = (*command.factors_h, *command.factors_r, *command.factors_s,
                      *command.factors_exec)  # fmt: skip
            factors = dict(zip(FACTOR_COLUMNS, values, strict=True))
        handle, f_person = self._last_input
        if self._person is None:
            handle = x if self._handle is None else self._handle
        trial = self._trial
        loops = trial.progress if trial is not None else 0.0
        trial_loops = trial.loops if trial is not None else TRIAL_LOOPS
        if trial is None:
            trial_time = 0.0
        elif self._trial_status == "running":
            trial_time = station.t - trial.t0
        else:
            trial_time = trial.steps * p.dt
        volunteer_id, hand = self._trial_labels
        stats = self._stats
        reflex = station.robot.reflex
        self._snapshot = Snapshot(
            id=self.id,
            kind=self.kind,
            mode=station.mode,
            autopilot=self._person is not None,
            params=self._params_json[1],
            path=self.path.as_dict(),
            trial_status=self._trial_status,
            trial_id=self._trial_id,
            volunteer_id=volunteer_id,
            hand=hand,
            loops=loops,
            loop_count=max(0, min(trial_loops, math.floor(loops))),
            trial_loops=trial_loops,
            trial_time=trial_time,
            metrics=self._metrics,
            t=station.t,
            q=state.q.copy(),
            x=x,
            handle=np.array(handle, dtype=float),
            handle_active=self._handle is not None or self._person is not None,
            f_person=np.array(f_person, dtype=float),
            f=state.f.copy(),
            v_h=v_h.copy(),
            v_r=v_r.copy(),
            v_s=v_s.copy(),
            x_d=np.array(x_d, dtype=float),
            rho=max(p.dilation * d, p.rho_min),
            s_near=s_near,
            eta_h=etas[0],
            eta_r=etas[1],
            eta_s=etas[2],
            eta_exec=etas[3],
            factors=factors,
            disagreement=_disagreement(v_h.tolist(), v_s.tolist()),
            # The reflex itself, not the last sensed state: a recover shows at once.
            safety_ok=reflex.ok,
            safety_message=reflex.message,
            rtf=stats.rtf,
            overruns=stats.overruns,
            dropped=stats.dropped,
            late_max_ms=1e3 * stats.late_max,
            late_p50_ms=1e3 * stats.late_p50,
            late_p99_ms=1e3 * stats.late_p99,
            late_peak_ms=1e3 * stats.late_peak,
            steps=self._steps,
            wall_time=time.perf_counter() - self._loop_start,
            recording=self.recorder.ok,
            recording_message=self.recorder.message,
            closed=self.closed,
            trail=self._trail.points(),
        )
        if self._on_publish is not None:
            self._lane[lanes.SLOT] = self._on_publish(self._snapshot) or 0


class _SessionLock:
    """A session's lock, which knows whether a thread waits for it (`waiting`): a batch of
    periods holds it throughout, sleeps included, so the loop thread, on a core of its own or
    above the waiting thread's priority on a shared one, would take it again at once after each
    batch; it leaves a waiting command the next period instead (`Session.begin_periods`), and
    a batch ends after the period in which a thread comes to wait (`waiters`, which the
    compiled periods read)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._count = threading.Lock()
        self.waiters = np.zeros(1, dtype=np.int64)
        """The threads in `__enter__`, counted under a lock of its own."""

    @property
    def waiting(self) -> bool:
        """Whether a thread waits for the lock (or is about to)."""
        return bool(self.waiters[0])

    def __enter__(self) -> None:
        with self._count:
            self.waiters[0] += 1
        try:
            self._lock.acquire()
        finally:
            with self._count:
                self.waiters[0] -= 1

    def __exit__(self, *exc_info: object) -> None:
        self._lock.release()

    def acquire(self, blocking: bool = True) -> bool:
        """Take the lock (`blocking`: wait for it), not counted as waiting."""
        return self._lock.acquire(blocking)

    def release(self) -> None:
        self._lock.release()


def _disagreement(v_h: list[float], v_s: list[float]) -> float | None:
    """100 angle(v_h, v_s) / pi (%), None when either command is zero."""
    if norm(v_h) < EPS or norm(v_s) < EPS:
        return None
    return 100.0 * angle(v_h, v_s) / math.pi
