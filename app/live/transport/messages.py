"""The protocol between the servers and the loop process (app.live.transport.loop_process): one record
per command, the replies, and what the loop process publishes without being asked.

The servers' side (app.live.transport.proxies) sends a command and waits for its reply: `Done` with the
command's value and the session's snapshot right after it (so that a state read after a command
shows the command), or `Failed` with the domain exception the command raised in the loop
process (SessionError, ParameterError, ServerFull, SessionNotFound ...), raised again on the
servers' side, so the REST status codes and bodies are the in-process ones. Each command runs
on the loop process's `SessionManager` there (`run`).

Unasked, the loop process sends `Started` (or `Refused`) once, then a `Published` every
PUBLISH_PERIOD with the snapshots built since the last one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from app.live.manager import SessionManager
from app.live.session import Session
from app.live.snapshot import Snapshot
from app.loop.trial import TRIAL_LOOPS
from controller import LawParams, Path


@dataclass(frozen=True, slots=True)
class Done:
    """A command's success."""

    value: Any
    """What the command returns (a trial id, a `Created`, a flush's outcome; None mostly)."""
    snapshot: Snapshot | None
    """The session's snapshot right after the command (None for the manager's commands)."""


@dataclass(frozen=True, slots=True)
class Failed:
    """A command's refusal: the exception it raised, raised again by the servers."""

    error: Exception
    """The domain exception, with its message."""


Reply = Done | Failed


@dataclass(frozen=True, slots=True)
class Created:
    """A new session as the servers see it; what of it never changes, or changes only by
    their own commands (the path)."""

    id: str
    """Session id."""
    kind: str
    """"viewer" or "headless"."""
    path: Path
    """The path it traces (the study's circle)."""
    center: np.ndarray
    """Centre of the path's bounding box (m, (3,)): the handle's reach is measured from it."""
    ee_home: np.ndarray
    """EE position the robot starts from and a reset returns it to (m, (3,))."""


# The manager's commands -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Create:
    """SessionManager.create: a new session, its loop running."""

    kind: str
    """"viewer" or "headless"."""
    mode: str
    """Mode of its law."""
    params: LawParams | None
    """Its law's parameters (None: the defaults)."""

    def run(self, manager: SessionManager) -> Done:
        session = manager.create(self.kind, self.mode, self.params)
        created = Created(session.id, session.kind, session.path, session.center, session.ee_home)
        return Done(created, session.snapshot())


@dataclass(frozen=True, slots=True)
class CloseAll:
    """SessionManager.close_all: every session ended (on shutdown)."""

    def run(self, manager: SessionManager) -> Done:
        manager.close_all()
        return Done(None, None)


@dataclass(frozen=True, slots=True)
class Flush:
    """Recorder.flush: wait until everything queued so far is written."""

    timeout: float
    """Longest wait (s)."""

    def run(self, manager: SessionManager) -> Done:
        return Done(manager.recorder.flush(self.timeout), None)


@dataclass(frozen=True, slots=True)
class Shutdown:
    """End every session, release the arm, write every recorded sample, then exit."""


# A session's commands -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class SessionCommand:
    """A command to the session `session_id`; SessionNotFound if there is none."""

    session_id: str
    """Session id."""

    def run(self, manager: SessionManager) -> Done:
        session = manager.get(self.session_id)
        value = self.apply(session)
        return Done(value, session.snapshot())

    def apply(self, session: Session) -> Any:
        """The command on `session`; what it returns."""
        raise NotImplementedError


@dataclass(frozen=True, slots=True)
class SetHandle(SessionCommand):
    position: Any
    """Hand handle position as given (world m, (3,)); the session checks it."""

    def apply(self, session: Session) -> None:
        session.set_handle(self.position)


@dataclass(frozen=True, slots=True)
class ReleaseHandle(SessionCommand):
    def apply(self, session: Session) -> None:
        session.release_handle()


@dataclass(frozen=True, slots=True)
class SetMode(SessionCommand):
    mode: str
    """standalone | shared | impedance"""

    def apply(self, session: Session) -> None:
        session.set_mode(self.mode)


@dataclass(frozen=True, slots=True)
class SetParams(SessionCommand):
    changes: dict[str, Any]
    """LawParams fields and their new values."""

    def apply(self, session: Session) -> None:
        session.set_params(**self.changes)


@dataclass(frozen=True, slots=True)
class SetPath(SessionCommand):
    path: Path
    """The path to trace from now on."""

    def apply(self, session: Session) -> None:
        session.set_path(self.path)


@dataclass(frozen=True, slots=True)
class StartTrial(SessionCommand):
    volunteer_id: str
    """The volunteer's label."""
    hand: str
    """dominant | non-dominant"""
    loops: int = TRIAL_LOOPS
    """Loops of the path the trial lasts."""

    def apply(self, session: Session) -> int:
        return session.start_trial(self.volunteer_id, self.hand, self.loops)


@dataclass(frozen=True, slots=True)
class StopTrial(SessionCommand):
    def apply(self, session: Session) -> None:
        session.stop_trial()


@dataclass(frozen=True, slots=True)
class Reset(SessionCommand):
    def apply(self, session: Session) -> None:
        session.reset()


@dataclass(frozen=True, slots=True)
class Recover(SessionCommand):
    def apply(self, session: Session) -> None:
        session.recover()


@dataclass(frozen=True, slots=True)
class SetAutopilot(SessionCommand):
    on: bool
    """Whether a simulated volunteer pushes instead of the handle."""

    def apply(self, session: Session) -> None:
        session.set_autopilot(self.on)


@dataclass(frozen=True, slots=True)
class CloseSession(SessionCommand):
    def apply(self, session: Session) -> None:
        session.close()


Command = Create | CloseAll | Flush | Shutdown | SessionCommand


# Unasked, from the loop process ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Started:
    """The loop process is up: its recorder's state."""

    db_path: FilePath | None
    """The database (None: recording off)."""
    recording: bool
    """Whether trials are being written."""
    message: str
    """Where to, or why not."""


@dataclass(frozen=True, slots=True)
class Refused:
    """The loop process could not start (an unreachable arm, bad arm parameters)."""

    message: str
    """Why, on one line."""


@dataclass(frozen=True, slots=True)
class Published:
    """The snapshots built since the last `Published`, and the recorder's state."""

    snapshots: tuple[Snapshot, ...]
    """One per session with a new snapshot."""
    recording: bool
    """Whether trials are being written."""
    message: str
    """Where to, or why not."""
