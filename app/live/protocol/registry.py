"""The participants of one live server (app.recording.participants) and the protocol running
on each session (app.live.protocol.run), for the REST routes (app.live.rest.participants) and
the Viser GUI (app.live.view.experimenter).

    study = Study(recorder, seed=0)
    row = study.create_participant()          # the next numerical id; no name
    run = study.begin(row.id, session)        # their protocol on a live session
    study.run_of(session.id) -> ProtocolRun   # NoProtocol if none
    study.export(row.id) -> bytes             # a zip: metadata, samples, answers
    study.withdraw(row.id, confirm=row.id)    # everything of theirs deleted, logged
"""

from __future__ import annotations

import csv
import io
import json
import threading
import zipfile
from typing import Any

from app.live.protocol.run import ProtocolError, ProtocolRun
from app.live.session_api import SessionHandle
from app.loop.conditions import assign, assignment_from_json
from app.loop.trial import TRIAL_LOOPS
from app.recording.participants import ParticipantStore, ParticipantStoreError
from app.recording.protocol_schema import AnswerRow, ParticipantRow, WithdrawalRow
from app.recording.recorder import RecordedTrials, RecordingUnavailable
from controller.errors import PbscError

REST_SECONDS = 30.0
"""Default rest between two trials (s)."""


class ParticipantNotFound(PbscError, KeyError):
    """No participant with that id."""

    def __str__(self) -> str:
        return str(self.args[0])


class ParticipantWithdrawn(ProtocolError):
    """The participant was withdrawn: nothing of theirs is left to read or run."""


class InvalidRequest(PbscError, ValueError):
    """A study request's argument out of its range; the message names it."""


class NoProtocol(PbscError, KeyError):
    """No protocol on that session."""

    def __str__(self) -> str:
        return str(self.args[0])


class Study:
    """The participants in `recorder`'s database and the protocols running on live sessions;
    new participants' orders and labels are drawn from `seed`."""

    def __init__(self, recorder: RecordedTrials, seed: int = 0) -> None:
        self.recorder = recorder
        self.seed = seed
        self._lock = threading.Lock()
        self._store: ParticipantStore | None = None
        self._runs: dict[str, ProtocolRun] = {}
        """Session id -> the protocol on it (finished ones too, until another begins)."""

    @property
    def store(self) -> ParticipantStore:
        """The store on the recorder's database; RecordingUnavailable when recording is off."""
        with self._lock:
            if self._store is None:
                if self.recorder.db_path is None:
                    raise RecordingUnavailable(f"participants: {self.recorder.message}")
                try:
                    self._store = ParticipantStore(self.recorder.db_path)
                except ParticipantStoreError as error:
                    raise RecordingUnavailable(str(error)) from None
            return self._store

    def close(self) -> None:
        with self._lock:
            if self._store is not None:
                self._store.close()
                self._store = None

    # Participants ---------------------------------------------------------------------------

    def create_participant(
        self, loops: int = TRIAL_LOOPS, rest: float = REST_SECONDS
    ) -> ParticipantRow:
        """A new participant with the next id and a fresh order and labels; `loops` per trial
        (in [2, 100]), `rest` s between trials (in [0, 600])."""
        if not (isinstance(loops, int) and 2 <= loops <= 100):
            raise InvalidRequest(f"loops = {loops!r} is out of range [2, 100]")
        if not (0.0 <= rest <= 600.0):
            raise InvalidRequest(f"rest = {rest!r} is out of range [0, 600] s")
        seed = self.seed
        return self.store.create(seed, loops, rest, lambda pid: assign(pid, seed).as_json())

    def participant(self, pid: int) -> ParticipantRow:
        """Participant `pid`'s row; ParticipantWithdrawn or ParticipantNotFound."""
        row = self.store.participant(pid)
        if row is not None:
            return row
        if self.store.withdrawal(pid) is not None:
            raise ParticipantWithdrawn(f"participant {pid} was withdrawn: their data is deleted")
        raise ParticipantNotFound(f"participant_id: no participant {pid}")

    def participants(self) -> list[ParticipantRow]:
        return self.store.participants()

    def answers(self, pid: int) -> list[AnswerRow]:
        self.participant(pid)
        return self.store.answers_of(pid)

    # Protocols ------------------------------------------------------------------------------

    def begin(self, pid: int, session: SessionHandle) -> ProtocolRun:
        """Participant `pid`'s protocol on `session`, from their first step not done."""
        row = self.participant(pid)
        store = self.store
        if row.status in ("done", "aborted"):
            raise ProtocolError(f"participant {pid}'s protocol is {row.status}")
        with self._lock:
            for sid, run in self._runs.items():
                if not run.finished and not run.session.closed:
                    if sid == session.id:
                        raise ProtocolError(
                            f"session {sid} runs participant {run.row.id}'s protocol; abort it "
                            "first"
                        )
                    if run.row.id == pid:
                        raise ProtocolError(f"participant {pid}'s protocol runs on session {sid}")
            assignment = assignment_from_json(pid, row.seed, row.assignment_json)
            run = ProtocolRun(store, session, row, assignment)
            self._runs[session.id] = run
            return run

    def run_of(self, session_id: str) -> ProtocolRun:
        with self._lock:
            run = self._runs.get(session_id)
        if run is None:
            raise NoProtocol(f"session_id: no protocol on session {session_id}")
        return run

    def blind(self, session_id: str, message: dict[str, Any]) -> None:
        """Put the running protocol's label in place of the mode in a feedback `state`
        message: the participant's page never receives a mode name."""
        with self._lock:
            run = self._runs.get(session_id)
        if run is not None and "mode" in message:
            message["mode"] = run.condition.label

    # Export and withdrawal ------------------------------------------------------------------

    def export(self, pid: int) -> bytes:
        """Participant `pid`'s archive (zip): participant.json (their row, order, labels and
        protocol trials with each trial's metadata), answers.csv, samples/trial-<id>.csv."""
        row = self.participant(pid)
        self.recorder.flush()
        steps = self.store.trials_of(pid)
        buffer = io.BytesIO()
        with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
            person: dict[str, Any] = row._asdict()
            person["assignment"] = json.loads(person.pop("assignment_json"))
            metadata = {
                "participant": person,
                "trials": [
                    step._asdict() | {"trial": self.recorder.trial(step.trial_id)} for step in steps
                ],
            }
            archive.writestr("participant.json", json.dumps(metadata, indent=2) + "\n")
            archive.writestr("answers.csv", _answers_csv(self.store.answers_of(pid)))
            for step in steps:
                archive.writestr(
                    f"samples/trial-{step.trial_id}.csv",
                    "".join(self.recorder.samples_csv(step.trial_id)),
                )
        return buffer.getvalue()

    def withdraw(self, pid: int, confirm: int) -> WithdrawalRow:
        """Delete everything of participant `pid`, once `confirm` repeats their id; a protocol
        of theirs still running is aborted first. The deletion is logged (withdrawals)."""
        self.participant(pid)
        if confirm != pid:
            raise InvalidRequest(
                f"confirm = {confirm!r}: repeat the participant id {pid} to confirm"
            )
        with self._lock:
            runs = [(sid, r) for sid, r in self._runs.items() if r.row.id == pid]
        for sid, run in runs:
            if not run.finished:
                run.abort()
            with self._lock:
                self._runs.pop(sid, None)
        self.recorder.flush()
        return self.store.withdraw(pid)


def _answers_csv(answers: list[AnswerRow]) -> str:
    text = io.StringIO()
    writer = csv.writer(text)
    writer.writerow(AnswerRow._fields)
    writer.writerows(answers)
    return text.getvalue()
