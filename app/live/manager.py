"""The live sessions of one server: at most a cap of them, stepped by one loop thread.

manager = SessionManager(cap=4, recorder=Recorder(path), model="bundled")
manager = SessionManager(cap=1, recorder=..., arm=FrankaRobot(address))   # one real arm
session = manager.create("viewer")     # or "headless"; raises ServerFull at the cap
manager.get(session_id) -> Session     # raises SessionNotFound
manager.list() -> list[Session]
manager.close(session_id)              # ends its loop (and a running trial, 'stopped')
manager.close_all()                    # on shutdown
manager.watchdog.trip(reason)          # every robot stopped (app.live.watchdog)
"""

from __future__ import annotations

import math
import secrets
import threading
from collections.abc import Callable
from typing import Generic, Protocol, TypeVar

from app.live.scheduler import LoopScheduler, Periodic, hold_cpus_awake, tune_interpreter
from app.live.session import KINDS, Session
from app.live.session_api import ServerFull, SessionError, SessionNotFound
from app.live.snapshot import Snapshot
from app.live.watchdog import Watchdog
from app.recording.recorder import Recorder
from controller import LawParams, ParameterError
from controller.params import DT, MODES
from robot.robot import Robot
from robot.seam import Arm


class Closable(Protocol):
    """A session as its registry sees it: something to end."""

    def close(self) -> None: ...


S = TypeVar("S", bound=Closable)


class SessionRegistry(Generic[S]):
    """The live sessions by id, of this process's manager or of the loop processes' proxy
    (app.live.transport.proxies.RemoteManager)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._sessions: dict[str, S] = {}

    def get(self, session_id: str) -> S:
        """The live session `session_id`; SessionNotFound otherwise."""
        session = self._sessions.get(session_id)
        if session is None:
            raise SessionNotFound(f"no session {session_id!r} (ended, or never created)")
        return session

    def close(self, session_id: str) -> None:
        """End the session `session_id`; SessionNotFound if there is none."""
        self.get(session_id).close()

    def list(self) -> list[S]:
        with self._lock:
            return list(self._sessions.values())


class SessionManager(SessionRegistry[Session]):
    """At most `cap` live sessions, all stepped by one `LoopScheduler` (why one:
    app.live.scheduler). Each session gets its own simulated robot (MJCF `model`), or, given
    an `arm` (a real FR3 behind the robot seam), the one session there can be gets that arm,
    sent home at its start and stopped at its end.

    The loop's `watchdog` stops the robot of a session whose step raises (the others go on),
    and every session's robot when the loop stalls more than `stall_bound` s between two steps
    (default: never; a loop process sets WATCHDOG_STALL, app.live.watchdog). Its periods start
    `phase` s into each period of the monotonic clock (app.live.scheduler.LoopScheduler). Each
    session's snapshots go to `on_publish` too, as they are published."""

    def __init__(
        self,
        cap: int,
        recorder: Recorder,
        model: str = "bundled",
        arm: Arm | None = None,
        stall_bound: float = math.inf,
        phase: float = 0.0,
        on_publish: Callable[[Snapshot], int | None] | None = None,
    ) -> None:
        if not (isinstance(cap, int) and 1 <= cap <= 64):
            raise ParameterError(f"session cap = {cap!r} is out of range [1, 64]")
        if arm is not None and cap != 1:
            raise ParameterError(f"session cap = {cap!r} with one arm; it must be 1")
        super().__init__()
        self.arm = arm
        self.cap = cap
        self.recorder = recorder
        self.model = model
        self._reserved = 0
        self._on_publish = on_publish
        self.watchdog = Watchdog(self.list)
        self._scheduler = LoopScheduler(DT, self._fault, stall_bound, phase)

    def create(
        self, kind: str = "viewer", mode: str = "shared", params: LawParams | None = None
    ) -> Session:
        """A new session with its loop running; ServerFull when `cap` sessions are live."""
        if kind not in KINDS:
            raise SessionError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
        if mode not in MODES:
            raise ParameterError(f"mode must be one of {', '.join(MODES)}, got {mode!r}")
        tune_interpreter()
        hold_cpus_awake()
        with self._lock:
            if len(self._sessions) + self._reserved >= self.cap:
                raise ServerFull(
                    f"server full: all {self.cap} sessions are in use; "
                    "close another tab or try again later"
                )
            self._reserved += 1
        try:
            robot: Arm
            if self.arm is None:
                robot = Robot(model=self.model)
            else:
                robot = self.arm
                robot.reset()
            session_id = secrets.token_hex(4)
            session = Session(
                session_id, kind, robot, self.recorder, mode, params,
                on_close=self._forget, scheduler=self._scheduler, on_publish=self._on_publish,
            )  # fmt: skip
            with self._lock:
                self._sessions[session.id] = session
        finally:
            with self._lock:
                self._reserved -= 1
        return session

    def close_all(self) -> None:
        """End every session (their running trials 'stopped'); on shutdown."""
        for session in self.list():
            session.close()

    def _fault(self, reason: str, member: Periodic | None) -> None:
        """A fault of the loop: of one session's step (`member`), which alone is stopped, or
        of the whole loop (None: a stall), which stops every session."""
        if member is None:
            self.watchdog.trip(reason)
        else:
            assert isinstance(member, Session)
            self.watchdog.trip(reason, (member,))

    def _forget(self, session: Session) -> None:
        with self._lock:
            self._sessions.pop(session.id, None)
        if self.arm is not None:  # the session's loop has stopped: nothing commands the arm
            self.arm.stop("no session")
