"""REST over the live sessions (`/api/sessions`: list, create, one's state, mode, parameters,
path, handle, trial, autopilot, recover, reset, delete) and the law's parameters
(`/api/params`). Every body is a pydantic model with its constraints; the routes take their
session from the dependency `SessionFor` (the session or 404). SESSION_REFUSALS: the status
code of each of the sessions' errors.

What only reads, without waiting (the dependencies, the list, a session's state from its
loop's shared memory, the parameters' table), is `async def` and runs on the event loop; the
commands, which wait for their session's loop, run in the threadpool. A sync route or
dependency costs a hop to a worker thread and back, a thread's wake-up and two handovers of the
GIL each (what that cost a GET state: docs/live.md); and a read on the event loop answers while
every worker waits on a command.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request
from pydantic import BaseModel, Field, create_model, model_validator

from app.live.rest.problems import Body, Finite, Position, SessionId, problems, refusals_name
from app.live.session_api import (
    HANDLE_REACH,
    InvalidInput,
    ServerFull,
    SessionError,
    SessionHandle,
    SessionNotFound,
    Sessions,
)
from app.live.snapshot import SNAPSHOT_FIELDS, Snapshot, field_docs, json_types, to_json
from app.loop.conditions import Hand
from app.loop.shapes import Shape, points_path, shaped_path
from controller import LawParams, ParameterError
from controller.params import Mode

SESSION_REFUSALS: dict[type[Exception], int] = {
    SessionNotFound: 404,
    SessionError: 409,
    InvalidInput: 422,
    ParameterError: 422,
    ServerFull: 503,
}
"""Status code of each of the sessions' errors (the most specific class of an error decides)."""


class CreateSession(Body):
    """A headless session, optionally driven by a simulated volunteer (app.loop.person)."""

    autopilot: bool = Field(default=False, description="a simulated volunteer pushes the forearm")
    mode: Mode = Field(default="shared", description="mode of the law")
    params: dict[str, Finite | bool] = Field(
        default_factory=dict, description="law parameters to change (names of LawParams)"
    )


class ModeBody(Body):
    mode: Mode = Field(description="mode of the law (refused during a trial)")


class ParamsBody(Body):
    params: dict[str, Finite | bool] = Field(
        description="law parameters to change; see GET /api/params for names and ranges"
    )


class HandleBody(Body):
    """Move the hand handle (like a drag), or release it; exactly one of the two."""

    position: Position | None = Field(
        default=None, description=f"handle position, world m, within {HANDLE_REACH} m of the centre"
    )
    release: bool = Field(default=False, description="let go: no force, the handle follows the EE")

    @model_validator(mode="after")
    def _one_of(self) -> HandleBody:
        if (self.position is None) == (not self.release):
            raise ValueError("give either position: [x, y, z] or release: true")
        return self


class PathBody(Body):
    """The path to trace from now on: a built-in shape, or a closed polyline of points (at least
    3, each within app.loop.shapes.PATH_REACH of the EE's home, horizontal unless three_d);
    exactly one of the two."""

    shape: Shape | None = Field(default=None, description="a built-in path")
    points: list[Position] | None = Field(
        default=None, max_length=10_000, description="vertices of a closed polyline, world m"
    )
    three_d: bool = Field(default=False, description="the points may leave the horizontal plane")

    @model_validator(mode="after")
    def _one_of(self) -> PathBody:
        if (self.shape is None) == (self.points is None):
            raise ValueError("give either shape or points")
        return self


class TrialBody(Body):
    action: Literal["start", "stop"] = Field(description="start a trial, or stop the running one")
    volunteer_id: str = Field(
        default="anonymous", min_length=1, max_length=64, pattern=r"^[\w.\- ]+$",
        description="label of the volunteer (letters, digits, _ . - and spaces)",
    )  # fmt: skip
    hand: Hand = Field(default="dominant", description="hand used")


class AutopilotBody(Body):
    on: bool = Field(description="a simulated volunteer pushes the forearm instead of the handle")


class SessionSummary(BaseModel):
    id: str
    kind: str
    mode: str
    autopilot: bool
    trial_status: str
    trial_id: int | None


def _snapshot_model() -> type[BaseModel]:
    """`SessionState`: the snapshot's fields with their JSON types and docstrings; the trail is
    sent only when asked for (`?trail=true`), else null."""
    docs = field_docs(Snapshot)
    types = json_types()
    definitions: dict[str, Any] = {
        name: (types[name], Field(description=docs[name])) for name in SNAPSHOT_FIELDS
    }
    definitions["trail"] = (
        types["trail"] | None,
        Field(default=None, description=f"{docs['trail']} Only with ?trail=true."),
    )
    description = " ".join((Snapshot.__doc__ or "").split())
    return create_model("SessionState", __doc__=description, **definitions)


SessionState = _snapshot_model()


def _state(session: SessionHandle, trail: bool = False) -> dict[str, Any]:
    """The session's snapshot as SessionState's JSON (the trail only if asked for)."""
    snapshot = session.snapshot()
    names = SNAPSHOT_FIELDS if trail else SNAPSHOT_FIELDS[:-1]
    return to_json(snapshot, names)


def _summary(session: SessionHandle) -> SessionSummary:
    s = session.snapshot()
    return SessionSummary(
        id=session.id, kind=session.kind, mode=s.mode, autopilot=s.autopilot,
        trial_status=s.trial_status, trial_id=s.trial_id,
    )  # fmt: skip


# Dependencies -------------------------------------------------------------------------------


async def _manager(request: Request) -> Sessions:
    manager: Sessions = request.app.state.manager
    return manager


Manager = Annotated[Sessions, Depends(_manager)]


async def _session(session_id: SessionId, manager: Manager) -> SessionHandle:
    """The session `session_id`; SessionNotFound (404) if there is none."""
    return manager.get(session_id)


SessionFor = Annotated[SessionHandle, Depends(_session)]
"""The session of the path's `session_id`, or 404."""


# Routes -------------------------------------------------------------------------------------

router = APIRouter(prefix="/api")


@router.get("/params", summary="every law parameter with its default, range and unit")
async def params_table() -> list[dict[str, Any]]:
    return LawParams.table()


@router.get("/sessions", summary="live sessions")
async def list_sessions(manager: Manager) -> list[SessionSummary]:
    return [_summary(s) for s in manager.list()]


@router.post(
    "/sessions", status_code=201, summary="create a headless session",
    response_model=SessionState, responses=problems(422, 503),
    dependencies=[refusals_name("params")],
)  # fmt: skip
def create_session(manager: Manager, body: CreateSession | None = None) -> dict[str, Any]:
    body = body or CreateSession()
    params = LawParams().replace(**body.params)
    session = manager.create("headless", mode=body.mode, params=params)
    if body.autopilot:
        session.set_autopilot(True)
    return _state(session)


@router.get(
    "/sessions/{session_id}/state", summary="latest state of a session",
    response_model=SessionState, responses=problems(404, 422),
)  # fmt: skip
async def get_state(
    session: SessionFor,
    trail: Annotated[bool, Query(description="include the EE trail")] = False,
) -> dict[str, Any]:
    return _state(session, trail)


def _command(
    action: str, summary: str, refuses: str | None = None, conflicts: bool = False
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """The route of a session command, `POST /api/sessions/{id}/<action>`, answering the
    session's state; its refusals name the field `refuses`; `conflicts`: the session's state can
    refuse it (409)."""
    return router.post(
        f"/sessions/{{session_id}}/{action}",
        summary=summary,
        response_model=SessionState,
        responses=problems(404, 409, 422) if conflicts else problems(404, 422),
        dependencies=[refusals_name(refuses)] if refuses else None,
    )


@_command("mode", "switch the mode (not during a trial)", refuses="mode", conflicts=True)
def set_mode(session: SessionFor, body: ModeBody) -> dict[str, Any]:
    session.set_mode(body.mode)
    return _state(session)


@_command("params", "change law parameters", refuses="params", conflicts=True)
def set_params(session: SessionFor, body: ParamsBody) -> dict[str, Any]:
    session.set_params(**body.params)
    return _state(session)


@_command("handle", "move or release the hand handle", refuses="position")
def set_handle(session: SessionFor, body: HandleBody) -> dict[str, Any]:
    if body.position is None:  # then release is true (HandleBody)
        session.release_handle()
    else:
        session.set_handle(body.position)
    return _state(session)


@_command("path", "choose the path traced (not during a trial)", conflicts=True)
def set_path(session: SessionFor, body: PathBody) -> dict[str, Any]:
    home = session.ee_home
    if body.shape is not None:
        session.set_path(shaped_path(body.shape, home))
    else:
        session.set_path(points_path(body.points, home, body.three_d))
    return _state(session)


@_command("trial", "start or stop a trial", refuses="action", conflicts=True)
def trial(session: SessionFor, body: TrialBody) -> dict[str, Any]:
    if body.action == "start":
        session.start_trial(body.volunteer_id, body.hand)
    else:
        session.stop_trial()
    return _state(session)


@_command("autopilot", "switch the simulated volunteer")
def autopilot(session: SessionFor, body: AutopilotBody) -> dict[str, Any]:
    session.set_autopilot(body.on)
    return _state(session)


@_command("recover", "leave the safety error state")
def recover(session: SessionFor) -> dict[str, Any]:
    session.recover()
    return _state(session)


@_command("reset", "robot home, law at rest")
def reset(session: SessionFor) -> dict[str, Any]:
    session.reset()
    return _state(session)


@router.delete(
    "/sessions/{session_id}", status_code=204, summary="end a session",
    responses=problems(404, 422),
)  # fmt: skip
def delete_session(session: SessionFor) -> None:
    session.close()
