"""The FastAPI server: REST over the live sessions and the recorded trials, the feedback page
and its WebSocket (app.live.rest.feedback).

REST (documented at /docs): sessions (`/api/sessions`, one's state, mode, parameters, path,
handle, trial, autopilot, recover, reset, delete) and trials (`/api/trials`, one's metadata and
metrics, its samples as CSV or Parquet). Every body is a pydantic model with its constraints; a bad
request gets a 4xx whose `detail` names the field, never a 500 (non-finite numbers are refused
explicitly, since JSON NaN literals parse).

Errors are mapped once, by exception handlers on the app (REFUSALS): the domain's errors
(SessionError, ParameterError, SessionNotFound, ServerFull, RecordingUnavailable) become their
status code with `{"detail": ...}`, prefixed by the field a route names with `refusals_name`.
The routes take their session from the dependency `SessionFor` (the session or 404).

Access: with a `token`, every request but the static assets and the API docs must carry it
(`Authorization: Bearer TOKEN` or `?token=TOKEN`), else 401, a WebSocket handshake included
(app.live.rest.guard.TokenGuard). No request parameter reaches a filesystem path: the page and the
assets are served from the fixed folder app/live/rest/web_assets/ (Starlette's StaticFiles refuses
paths out of it), session ids are only looked up in the manager and trial ids are integers.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from importlib import resources
from pathlib import Path as FilePath
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Path, Query, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import (
    FileResponse,
    JSONResponse,
    RedirectResponse,
    Response,
    StreamingResponse,
)
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, create_model, model_validator
from starlette.exceptions import HTTPException as StarletteHTTPException

from app import __version__
from app.live.handles import SessionHandle, Sessions
from app.live.manager import ServerFull, SessionNotFound
from app.live.protocol.registry import Study
from app.live.rest import feedback
from app.live.rest.guard import TokenGuard
from app.live.session import HANDLE_REACH, InvalidInput, SessionError
from app.live.snapshot import SNAPSHOT_FIELDS, Snapshot, field_docs, json_types, to_json
from app.loop.shapes import Shape, points_path, shaped_path
from app.loop.trial import Hand
from app.recording.export import parquet_bytes, samples_table
from app.recording.recorder import RecordedTrials, RecordingUnavailable
from controller import LawParams, ParameterError
from controller.params import Mode

WEB_ASSETS = FilePath(str(resources.files("app.live.rest") / "web_assets"))
"""The feedback page's folder, package data of app.live (found in a wheel install as in a
checkout; a real folder, since StaticFiles serves from one)."""
REFUSALS: dict[type[Exception], int] = {
    SessionNotFound: 404,
    SessionError: 409,
    InvalidInput: 422,
    ParameterError: 422,
    ServerFull: 503,
    RecordingUnavailable: 503,
}
"""Status code of each domain error (the most specific class of an error decides)."""
NAMED = (SessionError, ParameterError)
"""The errors about a request's field: their detail is prefixed by the field the route names."""

Finite = Annotated[float, Field(allow_inf_nan=False)]
Position = Annotated[list[Finite], Field(min_length=3, max_length=3)]
SessionId = Annotated[str, Path(min_length=1, max_length=64, description="session id")]
TrialId = Annotated[int, Path(ge=1, le=2**63 - 1, description="trial id (SQLite integer)")]


class Body(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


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


class FieldProblem(BaseModel):
    field: str = Field(description="where: body.params.v_max, path.session_id, ...")
    message: str
    type: str


class Problem(BaseModel):
    """A refused request (every 4xx and 503)."""

    detail: str = Field(description="what is wrong, naming the field")
    errors: list[FieldProblem] | None = Field(
        default=None, description="422 only: each invalid field"
    )


PROBLEMS = {
    401: "the access token is missing or wrong",
    404: "no such session or trial",
    409: "refused in the session's current state (a trial is running, or none is)",
    422: "invalid input (a wrong type, a non-finite number, a value out of range, bad JSON)",
    503: "the server is full, or the database cannot be read",
}


def _problems(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` for these refusal status codes."""
    return {code: {"model": Problem, "description": PROBLEMS[code]} for code in codes}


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


def _location(location: tuple[Any, ...]) -> str:
    return ".".join(str(part) for part in location)


# Dependencies -------------------------------------------------------------------------------


def _manager(request: Request) -> Sessions:
    manager: Sessions = request.app.state.manager
    return manager


def _recorder(request: Request) -> RecordedTrials:
    recorder: RecordedTrials = request.app.state.recorder
    return recorder


def _session(session_id: SessionId, request: Request) -> SessionHandle:
    """The session `session_id`; SessionNotFound (404) if there is none."""
    return _manager(request).get(session_id)


def _trial(trial_id: TrialId, request: Request) -> dict[str, Any]:
    """The trial `trial_id`'s metadata; 404 if there is none."""
    found = _recorder(request).trial(trial_id)
    if found is None:
        raise HTTPException(404, f"trial_id: no trial {trial_id}")
    return found


Manager = Annotated[Sessions, Depends(_manager)]
RecorderOf = Annotated[RecordedTrials, Depends(_recorder)]
SessionFor = Annotated[SessionHandle, Depends(_session)]
"""The session of the path's `session_id`, or 404."""
TrialFor = Annotated[dict[str, Any], Depends(_trial)]
"""The metadata of the path's `trial_id`, or 404."""


def refusals_name(field: str) -> Any:
    """A route dependency: the route's SessionError and ParameterError are about `field`."""

    def name(request: Request) -> None:
        request.state.refused_field = field

    return Depends(name)


# Routes -------------------------------------------------------------------------------------

pages = APIRouter(include_in_schema=False)


@pages.get("/")
def index() -> RedirectResponse:
    return RedirectResponse("/docs")


@pages.get("/feedback")
def feedback_page() -> FileResponse:
    return FileResponse(WEB_ASSETS / "feedback.html", media_type="text/html")


sessions = APIRouter(prefix="/api")


@sessions.get("/params", summary="every law parameter with its default, range and unit")
def params_table() -> list[dict[str, Any]]:
    return LawParams.table()


@sessions.get("/sessions", summary="live sessions")
def list_sessions(manager: Manager) -> list[SessionSummary]:
    return [_summary(s) for s in manager.list()]


@sessions.post(
    "/sessions", status_code=201, summary="create a headless session",
    response_model=SessionState, responses=_problems(422, 503),
    dependencies=[refusals_name("params")],
)  # fmt: skip
def create_session(manager: Manager, body: CreateSession | None = None) -> dict[str, Any]:
    body = body or CreateSession()
    params = LawParams().replace(**body.params)
    session = manager.create("headless", mode=body.mode, params=params)
    if body.autopilot:
        session.set_autopilot(True)
    return _state(session)


@sessions.get(
    "/sessions/{session_id}/state", summary="latest state of a session",
    response_model=SessionState, responses=_problems(404, 422),
)  # fmt: skip
def get_state(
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
    return sessions.post(
        f"/sessions/{{session_id}}/{action}",
        summary=summary,
        response_model=SessionState,
        responses=_problems(404, 409, 422) if conflicts else _problems(404, 422),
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


@sessions.delete(
    "/sessions/{session_id}", status_code=204, summary="end a session",
    responses=_problems(404, 422),
)  # fmt: skip
def delete_session(session: SessionFor) -> None:
    session.close()


trials = APIRouter(prefix="/api/trials")


@trials.get(
    "", summary="recorded trials, newest first (metadata and metrics)", responses=_problems(503)
)
def list_trials(recorder: RecorderOf) -> list[dict[str, Any]]:
    return recorder.trials()


@trials.get(
    "/{trial_id}", summary="a trial's metadata, metrics and sample count",
    responses=_problems(404, 422, 503),
)  # fmt: skip
def get_trial(found: TrialFor) -> dict[str, Any]:
    return found


@trials.get(
    "/{trial_id}/samples.csv",
    summary="a trial's samples as CSV (columns app.loop.station.SAMPLE_COLUMNS)",
    response_class=StreamingResponse,
    responses=_problems(404, 422, 503),
)
def samples_csv(trial_id: TrialId, found: TrialFor, recorder: RecorderOf) -> StreamingResponse:
    return StreamingResponse(
        recorder.samples_csv(trial_id),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="trial-{trial_id}.csv"'},
    )


@trials.get(
    "/{trial_id}/samples.parquet",
    summary="a trial's samples as Parquet (zstd; the CSV's columns, float64)",
    response_class=Response,
    responses={200: {"content": {"application/vnd.apache.parquet": {}}},
               **_problems(404, 422, 503)},
)  # fmt: skip
def samples_parquet(trial_id: TrialId, found: TrialFor, recorder: RecorderOf) -> Response:
    return Response(
        parquet_bytes(samples_table(recorder.samples(trial_id))),
        media_type="application/vnd.apache.parquet",
        headers={"Content-Disposition": f'attachment; filename="trial-{trial_id}.parquet"'},
    )


# Errors -------------------------------------------------------------------------------------

Handler = Callable[[Request, Exception], Coroutine[Any, Any, Response]]


def _refusal(status: int) -> Handler:
    """The handler of a domain error: `status`, `{"detail": message}`, the message prefixed by
    the route's field (`refusals_name`) for the errors about a field."""

    async def refuse(request: Request, error: Exception) -> Response:
        field = getattr(request.state, "refused_field", None)
        named = field is not None and isinstance(error, NAMED)
        return JSONResponse({"detail": f"{field}: {error}" if named else str(error)}, status)

    return refuse


async def _invalid(request: Request, error: Exception) -> Response:
    # FastAPI's default echoes the input, which may be NaN and not serialisable.
    assert isinstance(error, RequestValidationError)
    errors = [
        {"field": _location(e["loc"]), "message": e["msg"], "type": e["type"]}
        for e in error.errors()
    ]
    detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
    return JSONResponse({"detail": detail, "errors": errors}, status_code=422)


async def _undecodable(request: Request, error: Exception) -> Response:
    assert isinstance(error, StarletteHTTPException)
    if error.status_code != 400:
        return await http_exception_handler(request, error)
    # FastAPI's only 400 here: a body it could not decode (not UTF-8); a 422 as bad JSON.
    message = "could not be decoded as UTF-8 JSON"
    return JSONResponse(
        {"detail": f"body: {message}",
         "errors": [{"field": "body", "message": message, "type": "body_undecodable"}]},
        status_code=422,
    )  # fmt: skip


def create_app(
    manager: Sessions,
    recorder: RecordedTrials,
    token: str | None = None,
    study: Study | None = None,
) -> FastAPI:
    """The app over `manager`'s sessions and `recorder`'s database; with `token`, every request
    but the assets and the docs must carry it (`TokenGuard`); `study`: the participants and
    protocols (None: a study of its own on `recorder`)."""
    # Here, not at the top: the study's routes use this module's Problem.
    from app.live.rest.participants import STUDY_REFUSALS
    from app.live.rest.participants import router as study_routes

    app = FastAPI(
        title="pbsc live",
        description="Performance-based shared control on a simulated FR3: live sessions, "
        "their trials and the study's feedback display.",
        version=__version__,
        responses=_problems(401) if token is not None else None,
    )
    app.state.manager = manager
    app.state.recorder = recorder
    app.state.study = study or Study(recorder)
    app.mount("/assets", StaticFiles(directory=WEB_ASSETS), name="assets")
    if token is not None:
        app.add_middleware(TokenGuard, token=token)
    app.add_exception_handler(RequestValidationError, _invalid)
    app.add_exception_handler(StarletteHTTPException, _undecodable)
    for error, status in (REFUSALS | STUDY_REFUSALS).items():
        app.add_exception_handler(error, _refusal(status))
    for router in (pages, sessions, trials, feedback.router, study_routes):
        app.include_router(router)
    return app
