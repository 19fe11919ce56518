"""REST routes of the study: participants (create, list, export, withdraw) and the protocol of
a session, the participant's side (its view, starting a trial, the answers) and the
experimenter's (the true modes, pause, resume, repeat, abort). Their refusals are 4xx with a
`detail` naming the field: PARTICIPANT_REFUSALS.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Path, Query, Request, Response
from pydantic import BaseModel, Field

from app.live.protocol.registry import (
    REST_SECONDS,
    InvalidRequest,
    NoProtocol,
    ParticipantNotFound,
    ParticipantWithdrawn,
    Study,
)
from app.live.protocol.run import (
    COMFORT_RANGE,
    TLX_SCALES,
    InvalidAnswer,
    ProtocolError,
    ProtocolRun,
    TrialOutOfOrder,
)
from app.live.rest.problems import Body, SessionId, problems
from app.live.session_api import Sessions
from app.loop.trial import TRIAL_LOOPS
from app.recording.participants import AlreadyAnswered, ParticipantStoreError
from app.recording.protocol_schema import ParticipantRow

PARTICIPANT_REFUSALS: dict[type[Exception], int] = {
    ParticipantNotFound: 404,
    NoProtocol: 404,
    ProtocolError: 409,
    TrialOutOfOrder: 409,
    AlreadyAnswered: 409,
    ParticipantWithdrawn: 410,
    InvalidAnswer: 422,
    InvalidRequest: 422,
    ParticipantStoreError: 503,
}
"""Status code of each of the study's errors (added to app.live.rest.app's REFUSALS)."""
PARTICIPANT_PROBLEMS = {
    404: "no such participant, session, or protocol on the session",
    409: "refused in the protocol's state (out of order, answered already, a trial running)",
    410: "the participant was withdrawn: their data is deleted",
    422: "invalid input (an answer out of its range, an item missing, a wrong type)",
    503: "the database cannot be read or written",
}

Pid = Annotated[int, Path(ge=1, le=2**63 - 1, description="participant id")]


def _problems(*codes: int) -> dict[int | str, dict[str, Any]]:
    return problems(*codes, descriptions=PARTICIPANT_PROBLEMS)


class NewParticipant(Body):
    loops: int = Field(default=TRIAL_LOOPS, description="loops per trial, the first training")
    rest: float = Field(default=REST_SECONDS, description="rest between trials (s)")


class Participant(BaseModel):
    """A participant: an id and their protocol; no name."""

    id: int
    created_at: float = Field(description="Unix time (s)")
    seed: int = Field(description="the study seed their order and labels come from")
    loops: int
    rest: float = Field(description="s")
    status: str = Field(description="enrolled | in progress | done | aborted")
    assignment: dict[str, Any] = Field(description="row, first_hand, labels, order")


class BeginBody(Body):
    session_id: str = Field(min_length=1, max_length=64, description="the live session")


class StartBody(Body):
    position: int = Field(description="the trial to start, 1 to 6: the next one")


class RatingBody(Body):
    position: int = Field(description="the trial rated, 1 to 6")
    comfort: int | None = Field(
        description=f"{COMFORT_RANGE[0]} (very uncomfortable) to {COMFORT_RANGE[1]} (very "
        "comfortable), or null to skip"
    )


class FinalBody(Body):
    ranking: dict[str, int | None] = Field(
        description="each label A, B, C: its rank by comfort (1 = most comfortable), or null"
    )
    tlx: dict[str, dict[str, float | None]] = Field(
        description="each label: NASA-TLX raw items "
        + ", ".join(key for key, *_ in TLX_SCALES)
        + " (0-100), each a number or null to skip"
    )


class Withdrawal(BaseModel):
    participant_id: int
    withdrawn_at: float = Field(description="Unix time (s)")
    trials: int
    samples: int
    answers: int


def _study(request: Request) -> Study:
    study: Study = request.app.state.study
    return study


StudyOf = Annotated[Study, Depends(_study)]


def _run(session_id: SessionId, study: StudyOf) -> ProtocolRun:
    """The protocol running on the session `session_id`; NoProtocol (404) if none is."""
    return study.run_of(session_id)


RunFor = Annotated[ProtocolRun, Depends(_run)]


def _participant(row: ParticipantRow) -> Participant:
    fields = row._asdict()
    fields["assignment"] = json.loads(fields.pop("assignment_json"))
    return Participant(**fields)


router = APIRouter(prefix="/api")


@router.post(
    "/participants", status_code=201, summary="create a participant (the next id, no name)",
    response_model=Participant, responses=_problems(422, 503),
)  # fmt: skip
def create_participant(study: StudyOf, body: NewParticipant | None = None) -> Participant:
    body = body or NewParticipant()
    return _participant(study.create_participant(body.loops, body.rest))


@router.get("/participants", summary="every participant", responses=_problems(503))
def list_participants(study: StudyOf) -> list[Participant]:
    return [_participant(row) for row in study.participants()]


@router.get(
    "/participants/{participant_id}", summary="a participant, their trials and answers",
    responses=_problems(404, 410, 422, 503),
)  # fmt: skip
def get_participant(participant_id: Pid, study: StudyOf) -> dict[str, Any]:
    row = study.participant(participant_id)
    return {
        "participant": _participant(row).model_dump(),
        "trials": [t._asdict() for t in study.store.trials_of(participant_id)],
        "answers": [a._asdict() for a in study.answers(participant_id)],
    }


@router.get(
    "/participants/{participant_id}/export", summary="a participant's archive (zip)",
    response_class=Response, responses=_problems(404, 410, 422, 503),
)  # fmt: skip
def export_participant(participant_id: Pid, study: StudyOf) -> Response:
    return Response(
        study.export(participant_id),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="participant-{participant_id}.zip"'},
    )


@router.delete(
    "/participants/{participant_id}", summary="withdraw: delete everything of theirs, logged",
    response_model=Withdrawal, responses=_problems(404, 409, 410, 422, 503),
)  # fmt: skip
def withdraw_participant(
    participant_id: Pid,
    study: StudyOf,
    confirm: Annotated[int, Query(description="the participant id again, to confirm")],
) -> Withdrawal:
    row = study.withdraw(participant_id, confirm)
    return Withdrawal(**{k: v for k, v in row._asdict().items() if k != "id"})


@router.post(
    "/participants/{participant_id}/protocol", status_code=201,
    summary="begin (or resume) a participant's protocol on a live session",
    responses=_problems(404, 409, 410, 422, 503),
)  # fmt: skip
def begin_protocol(participant_id: Pid, body: BeginBody, request: Request) -> dict[str, Any]:
    manager: Sessions = request.app.state.manager
    run = _study(request).begin(participant_id, manager.get(body.session_id))
    return asdict(run.experimenter_view())


@router.get(
    "/sessions/{session_id}/protocol", summary="the experimenter's view: true modes, every trial",
    responses=_problems(404, 422),
)  # fmt: skip
def experimenter_view(run: RunFor) -> dict[str, Any]:
    return asdict(run.experimenter_view())


@router.get(
    "/sessions/{session_id}/protocol/participant",
    summary="the participant's view: the step, labels only", responses=_problems(404, 422),
)  # fmt: skip
def participant_view(run: RunFor) -> dict[str, Any]:
    return asdict(run.view())


def _participant_step(action: str, summary: str) -> Callable[[Callable[..., Any]], Any]:
    """The route of a participant's step, `POST /api/sessions/{id}/protocol/<action>`,
    answering the participant's view."""
    return router.post(
        f"/sessions/{{session_id}}/protocol/{action}", summary=summary,
        responses=_problems(404, 409, 422, 503),
    )  # fmt: skip


@_participant_step("start", "start the next trial")
def start_trial(run: RunFor, body: StartBody) -> dict[str, Any]:
    run.start(body.position)
    return asdict(run.view())


@_participant_step("rating", "the comfort rating after a trial")
def rate(run: RunFor, body: RatingBody) -> dict[str, Any]:
    run.rate(body.position, body.comfort)
    return asdict(run.view())


@_participant_step("final", "the end questionnaire: ranking and NASA-TLX per label")
def finish(run: RunFor, body: FinalBody) -> dict[str, Any]:
    run.finish(body.ranking, body.tlx)
    return asdict(run.view())


@router.post(
    "/sessions/{session_id}/protocol/{action}", summary="the experimenter's controls",
    responses=_problems(404, 409, 422, 503),
)  # fmt: skip
def control(
    run: RunFor, action: Annotated[Literal["pause", "resume", "repeat", "abort"], Path()]
) -> dict[str, Any]:
    {"pause": run.pause, "resume": run.resume, "repeat": run.repeat, "abort": run.abort}[action]()
    return asdict(run.experimenter_view())


@router.get("/protocol/tlx", summary="the NASA-TLX scales the end questionnaire asks")
def tlx_scales() -> list[dict[str, str]]:
    return [
        {"key": key, "title": title, "low": low, "high": high}
        for key, title, low, high in TLX_SCALES
    ]
