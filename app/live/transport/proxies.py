"""The servers' side of the loop processes (app.live.transport.loop_process): `LoopProcesses`
starts them and `LoopProcess` talks to one; `RemoteManager`, `RemoteSession` and `RemoteRecorder`
offer the API of SessionManager, Session and the Recorder's reads (app.live.session_api), so the
servers do not know where the loop runs.

    loops = LoopProcesses(LoopConfig(cap=4, model="bundled", db_path=path), per_process=2)
    manager, recorder = RemoteManager(loops, cap=4, model="bundled"), loops.recorder
    session = manager.create("viewer")      # a round trip; ServerFull as in process
    session.set_mode("impedance")           # a round trip; SessionError as in process
    session.snapshot()                      # no round trip: the latest its loop published
    loops.shutdown()                        # sessions ended, recordings written, processes gone

The sessions are shared out over the processes, a new one to the process with the most free
places. Each process has one GIL and one loop thread, which steps its sessions one after the
other from one wake-up per period; the processes step at once, on as many cores as there are
(how many sessions `pbsc demo` puts in each, and why: docs/live.md). A command waits for its
reply (a process runs its commands one at a time, in order, microseconds each but a session's
creation). Snapshots are read from the loop process's shared memory (app.live.transport.shared)
and come with each reply; the newest by `wall_time` is kept, so a state read after a command
shows it.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing
import threading
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from pathlib import Path as FilePath
from typing import Any

import numpy as np

from app.live.manager import SessionRegistry
from app.live.session_api import SessionNotFound
from app.live.snapshot import Snapshot, to_json
from app.live.transport import loop_process
from app.live.transport.loop_process import LoopConfig
from app.live.transport.messages import (
    CloseAll,
    Created,
    Done,
    Failed,
    FlushRecording,
    LoopCommand,
    LoopReply,
    NewSession,
    NotStarted,
    Published,
    Recording,
    SessionCall,
    Shutdown,
    Started,
    Texts,
)
from app.live.transport.shared import SnapshotReader, SnapshotSlots
from app.loop.shapes import path_center
from app.loop.trial import TRIAL_LOOPS
from app.recording.recorder import RecordedTrials, TrialIds
from controller import LawParams, Path
from controller.errors import PbscError
from controller.params import DT

log = logging.getLogger(__name__)

LOOP_START_TIMEOUT = 120.0
"""Wall time (s) the servers wait for a loop process to be up (imports, a real arm's
connection and its force bias, the recorder's writer process)."""
SHUTDOWN_TIMEOUT = 30.0
"""Wall time (s) the servers wait for a loop process to end its sessions and exit."""


class LoopRefused(PbscError, RuntimeError):
    """A loop process could not start; the message says why, on one line."""


class LoopGone(PbscError, RuntimeError):
    """The loop process has ended: no session can be commanded."""


class LoopProcess:
    """One loop process, started with `config`, its trials numbered from `trial_ids`; the
    constructor returns at once, `wait_started` waits until it is up (or raises LoopRefused)."""

    def __init__(self, config: LoopConfig, trial_ids: TrialIds) -> None:
        self.cap = config.cap
        self.phase = config.phase
        self.snapshots = SnapshotSlots.create(config.cap)
        """Its sessions' snapshots (shared memory), unlinked once it has ended."""
        context = multiprocessing.get_context("spawn")  # a fresh interpreter: no servers' threads
        self._commands, child_commands = context.Pipe()
        self._published, child_published = context.Pipe(duplex=False)
        self._process = context.Process(
            target=loop_process.main,
            args=(config, trial_ids, child_commands, child_published, self.snapshots.name),
            name="pbsc-loop", daemon=True,
        )  # fmt: skip
        self._process.start()
        self.pid = self._process.pid
        """Its process id (for the operating system's tools)."""
        child_commands.close()  # so that the child's end of life closes our ends
        child_published.close()
        self._lock = threading.Lock()
        self._lock_texts = threading.Lock()
        self._texts: dict[str, list[Texts]] = {}
        """Texts of sessions not yet followed (they come before the reply that creates one)."""
        self._listeners: dict[str, RemoteSession] = {}
        self._ended = False
        self.db_path: FilePath | None = None
        self.recording = (False, "the loop process is starting")
        """(ok, message) of its recorder, as it last published them."""
        self.on_recording: Callable[[], None] = lambda: None
        """Called (listener thread) when `recording` may have changed."""

    def wait_started(self) -> None:
        """Wait for the process's first word; LoopRefused with its reason if it did not start."""
        started = self._first(self._published)
        self.db_path = started.db_path
        self.recording = (started.recording, started.message)
        listener = threading.Thread(
            target=self._listen, args=(self._published,), name="loop-snapshots", daemon=True
        )
        listener.start()

    def call(self, command: LoopCommand) -> Done:
        """Run `command` in the loop process; its refusal raised here, LoopGone if it ended."""
        with self._lock:
            try:
                self._commands.send(command)
                reply: LoopReply = self._commands.recv()
            except (EOFError, OSError) as error:
                raise LoopGone("the loop process has ended") from error
        if isinstance(reply, Failed):
            raise reply.error
        return reply

    def follow(self, session: RemoteSession) -> None:
        """Give `session` the texts the loop sends of it (those come so far first)."""
        with self._lock_texts:
            self._listeners[session.id] = session
            pending = self._texts.pop(session.id, [])
        for texts in pending:
            session.offer_texts(texts)

    def unfollow(self, session_id: str) -> None:
        with self._lock_texts:
            self._listeners.pop(session_id, None)
            self._texts.pop(session_id, None)

    def flush(self, timeout: float) -> bool:
        """Wait until everything its recorder queued so far is written; False on timeout."""
        done: bool = self.call(FlushRecording(timeout)).value
        return done

    def shutdown(self) -> None:
        """End every session, release the arm and write every recorded sample; idempotent."""
        if self._process.is_alive():
            try:
                self.call(Shutdown())
            except LoopGone:
                pass
        self._process.join(SHUTDOWN_TIMEOUT)
        if self._process.is_alive():  # stuck, in its clean-up (which ignores SIGTERM) too
            log.error("the loop process did not end in %s s; killed", SHUTDOWN_TIMEOUT)
            self._process.kill()
            self._process.join(SHUTDOWN_TIMEOUT)
        self._commands.close()
        with self._lock_texts:
            if self._ended:
                return
            self._ended = True
            readers = list(self._listeners.values())
        for session in readers:
            session.ended()
        self.snapshots.unlink()
        try:
            self.snapshots.close()
        except BufferError:  # a reader's view still alive: the mapping goes with this process
            log.warning("the snapshots of loop process %s stay mapped until exit", self.pid)

    def _first(self, published: Connection) -> Started:
        """The loop process's first word: Started, or LoopRefused with its reason."""
        if not published.poll(LOOP_START_TIMEOUT):
            self._process.terminate()
            raise LoopRefused(f"the loop process did not start in {LOOP_START_TIMEOUT:g} s")
        try:
            first = published.recv()
        except EOFError:
            self._process.join(SHUTDOWN_TIMEOUT)
            raise LoopRefused(
                f"the loop process ended at its start (exit {self._process.exitcode})"
            ) from None
        if isinstance(first, NotStarted):
            self._process.join(SHUTDOWN_TIMEOUT)
            raise LoopRefused(first.message)
        assert isinstance(first, Started)
        return first

    def _listen(self, published: Connection) -> None:
        """Hand each session's texts to it, keep the recorder's state (listener thread)."""
        with published:
            while True:
                try:
                    message: Published = published.recv()
                except (EOFError, OSError):
                    return
                if isinstance(message, Recording):
                    recording = (message.ok, message.message)
                    if recording != self.recording:
                        self.recording = recording
                        self.on_recording()
                    continue
                with self._lock_texts:
                    session = self._listeners.get(message.session_id)
                    if session is None and not self._ended:
                        self._texts.setdefault(message.session_id, []).append(message)
                if session is not None:
                    session.offer_texts(message)


class LoopProcesses:
    """The servers' loop processes, at most `per_process` sessions each (1 <= per_process <=
    config.cap): ceil(config.cap / per_process) of them, `config.cap` sessions shared out over
    them (their caps differ by one at most), their trials numbered in one sequence, all
    recording to `config.db_path`; LoopRefused if one cannot start (the others are then ended).
    Their loops' periods are staggered, process i stepping i/count of a period after process 0,
    so that on fewer cores than processes they take turns instead of waking together and
    waiting for each other (docs/soak.md)."""

    def __init__(self, config: LoopConfig, per_process: int = 1) -> None:
        if not (isinstance(per_process, int) and 1 <= per_process <= config.cap):
            raise ValueError(
                f"sessions per loop process = {per_process!r} is out of range [1, {config.cap}]"
            )
        count = -(-config.cap // per_process)
        trial_ids = TrialIds()
        caps = [config.cap // count + (i < config.cap % count) for i in range(count)]
        self.loops = [
            LoopProcess(dataclasses.replace(config, cap=cap, phase=i * DT / count), trial_ids)
            for i, cap in enumerate(caps)
        ]
        try:
            for loop in self.loops:
                loop.wait_started()
        except LoopRefused:
            self.shutdown()
            raise
        self.recorder = RemoteRecorder(self.loops)
        """The database the loop processes record to, read here."""

    def shutdown(self) -> None:
        """End every session, release the arm and write every recorded sample; idempotent."""
        for loop in self.loops:
            loop.shutdown()


class RemoteSession:
    """A session of the loop process, with Session's API (app.live.session_api.SessionHandle)."""

    def __init__(
        self, loop: LoopProcess, created: Created, snapshot: Snapshot, manager: RemoteManager
    ) -> None:
        self.id = created.id
        self.kind = created.kind
        self.path: Path = created.path
        self.center = created.center
        self.ee_home = created.ee_home
        self.closed = False
        self.loop = loop
        """The loop process it runs in."""
        self._manager = manager
        self._snapshot = snapshot
        self._reader: SnapshotReader | None = SnapshotReader(
            loop.snapshots, created.slot, created.id
        )
        self._offer_lock = threading.Lock()
        self._params = LawParams.from_dict(snapshot.params)
        self._params_dict = snapshot.params

    @property
    def mode(self) -> str:
        return self._snapshot.mode

    @property
    def params(self) -> LawParams:
        snapshot_params = self._snapshot.params
        if snapshot_params != self._params_dict:
            self._params, self._params_dict = LawParams.from_dict(snapshot_params), snapshot_params
        return self._params

    def set_handle(self, p: np.ndarray | Sequence[float]) -> None:
        self._call("set_handle", p)

    def release_handle(self) -> None:
        self._call("release_handle")

    def set_mode(self, mode: str) -> None:
        self._call("set_mode", mode)

    def set_params(self, **changes: Any) -> None:
        self._call("set_params", **changes)

    def set_path(self, path: Path) -> None:
        self._call("set_path", path)
        self.path = path
        self.center = path_center(path)

    def start_trial(self, volunteer_id: str, hand: str, loops: int = TRIAL_LOOPS) -> int:
        trial_id: int = self._call("start_trial", volunteer_id, hand, loops)
        return trial_id

    def stop_trial(self) -> None:
        self._call("stop_trial")

    def reset(self) -> None:
        self._call("reset")

    def recover(self) -> None:
        self._call("recover")

    def set_autopilot(self, on: bool) -> None:
        self._call("set_autopilot", on)

    def snapshot(self) -> Snapshot:
        """The latest state the loop published (no round trip: read from shared memory)."""
        with self._offer_lock:
            reader = self._reader
            if reader is not None:
                published = reader.read()
                # strictly newer: a reply's snapshot is kept over the slot's of its publish
                if published is not None and published.wall_time > self._snapshot.wall_time:
                    self._snapshot = published
            return self._snapshot

    def state(self, names: tuple[str, ...]) -> dict[str, Any]:
        """The fields `names` of the latest state the loop published, as strict JSON values,
        read from the slot's numbers without its trail (SnapshotReader.fields)."""
        with self._offer_lock:
            reader = self._reader
            if reader is not None:
                published = reader.fields(names)
                if published is not None and published[0] > self._snapshot.wall_time:
                    return published[1]
            return to_json(self._snapshot, names)

    def close(self) -> None:
        """End the session in the loop process; idempotent."""
        if self.closed:
            return
        try:
            self._call("close")
        except (SessionNotFound, LoopGone):
            pass
        self.ended()

    def ended(self) -> None:
        """The session is gone from the loop process: no more snapshots, no more commands."""
        self.closed = True
        with self._offer_lock:
            self._reader = None  # its slot may go to another session, its segment away
        self.loop.unfollow(self.id)
        self._manager.forget(self)

    def offer(self, snapshot: Snapshot) -> None:
        """Keep `snapshot` if it is newer than the one kept (any thread)."""
        with self._offer_lock:
            if snapshot.wall_time >= self._snapshot.wall_time:
                self._snapshot = snapshot

    def offer_texts(self, texts: Texts) -> None:
        """The session's texts of one version, for the numbers of that version (listener)."""
        with self._offer_lock:
            if self._reader is not None:
                self._reader.offer_texts(texts.version, texts.values)

    def _call(self, method: str, *args: Any, **kwargs: Any) -> Any:
        """Run the session's `method` in the loop process; its value."""
        done = self.loop.call(SessionCall(self.id, method, args, kwargs))
        if done.snapshot is not None:
            self.offer(done.snapshot)
        return done.value


class RemoteManager(SessionRegistry[RemoteSession]):
    """The sessions of the loop processes, with SessionManager's API
    (app.live.session_api.Sessions): at most `cap` of them, simulated from the MJCF `model` (or one
    real arm)."""

    def __init__(self, loops: LoopProcesses, cap: int, model: str) -> None:
        super().__init__()
        self.cap = cap
        self.model = model
        self._loops = loops.loops
        self._creating = dict.fromkeys(self._loops, 0)
        """Creations under way, per loop process (so that two at once go to different ones)."""

    def create(
        self, kind: str = "viewer", mode: str = "shared", params: LawParams | None = None
    ) -> RemoteSession:
        """A new session with its loop running, in the loop process with the most free places;
        ServerFull (that process's refusal) when `cap` sessions are live."""
        with self._lock:
            loop = max(self._loops, key=self._free_places)
            self._creating[loop] += 1
        try:
            done = loop.call(NewSession(kind, mode, params))
            assert isinstance(done.value, Created) and done.snapshot is not None
            session = RemoteSession(loop, done.value, done.snapshot, self)
            with self._lock:
                self._sessions[session.id] = session
        finally:
            with self._lock:
                self._creating[loop] -= 1
        loop.follow(session)
        return session

    def close_all(self) -> None:
        """End every session (their running trials 'stopped'); on shutdown."""
        for loop in self._loops:
            try:
                loop.call(CloseAll())
            except LoopGone:
                pass
        for session in self.list():
            session.ended()

    def forget(self, session: RemoteSession) -> None:
        with self._lock:
            self._sessions.pop(session.id, None)

    def _free_places(self, loop: LoopProcess) -> int:
        """Sessions `loop` can still take (under the lock)."""
        live = sum(session.loop is loop for session in self._sessions.values())
        return loop.cap - live - self._creating[loop]


class RemoteRecorder(RecordedTrials):
    """The database the loop processes' recorders write, read here (app.recording's reads);
    `ok` while every one records, `message` the first one's or the first failure's, as they
    last published them; `flush` waits for each."""

    def __init__(self, loops: Sequence[LoopProcess]) -> None:
        self.db_path = loops[0].db_path
        self._loops = loops
        for loop in loops:
            loop.on_recording = self._refresh
        self.ok, self.message = self._status()

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until everything the loop processes queued so far is written; False on
        timeout (of any)."""
        return all([loop.flush(timeout) for loop in self._loops])

    def _refresh(self) -> None:
        self.ok, self.message = self._status()

    def _status(self) -> tuple[bool, str]:
        statuses = [loop.recording for loop in self._loops]
        failing = [status for status in statuses if not status[0]]
        return (failing or statuses)[0]
