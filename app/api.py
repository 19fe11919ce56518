"""The FastAPI server: REST over the live sessions and the recorded trials, the feedback page
and its WebSocket.

REST (documented at /docs): sessions (`/api/sessions`, one's state, mode, parameters, handle,
trial, autopilot, recover, reset, delete) and trials (`/api/trials`, one's metadata and metrics,
its samples as CSV). Every body is a pydantic model with its constraints; a bad request gets a
4xx whose `detail` names the field, never a 500 (non-finite numbers are refused explicitly,
since JSON NaN literals parse).

The feedback display (the study's screen): `/feedback?session=ID` serves web_assets/feedback.html;
its script opens `/ws/sessions/{id}`, which sends a `hello` message (the path, the trail, the
handle's reach) and then a `state` message every WS_PERIOD; the page sends
`{"type": "handle", "x": .., "y": ..}` (world m in the circle's plane) while dragging and
`{"type": "release"}` on pointer up. A bad message gets an `error` message back.
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path as FilePath
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import FastAPI, HTTPException, Path, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, model_validator

from app.recording import Recorder, RecordingUnavailable, finite_or_none
from app.session import (
    HANDLE_REACH,
    ServerFull,
    Session,
    SessionError,
    SessionManager,
    SessionNotFound,
)
from controller import LawParams, ParameterError

WEB_ASSETS = FilePath(__file__).resolve().parents[1] / "web_assets"
WS_PERIOD = 0.02
"""Seconds between two state messages on the feedback WebSocket (50 Hz)."""
WS_KEYS = (
    "t", "x", "handle", "handle_active", "x_d", "rho", "mode", "autopilot", "trial_status",
    "trial_id", "loops", "loop_count", "trial_time", "safety_ok", "safety_message", "rtf",
)  # fmt: skip
"""Snapshot keys in each `state` message of the feedback WebSocket."""

Mode = Literal["standalone", "shared", "impedance"]
Hand = Literal["dominant", "non-dominant"]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Position = Annotated[list[Finite], Field(min_length=3, max_length=3)]
SessionId = Annotated[str, Path(min_length=1, max_length=64, description="session id")]
TrialId = Annotated[int, Path(ge=1, description="trial id")]


class Body(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class CreateSession(Body):
    """A headless session, optionally driven by a simulated volunteer (app.volunteer)."""

    autopilot: bool = Field(False, description="a simulated volunteer pushes the forearm")
    mode: Mode = Field("shared", description="mode of the law")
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
        None, description=f"handle position, world m, within {HANDLE_REACH} m of the centre"
    )
    release: bool = Field(False, description="let go: no force, the handle follows the EE")

    @model_validator(mode="after")
    def _one_of(self) -> HandleBody:
        if (self.position is None) == (not self.release):
            raise ValueError("give either position: [x, y, z] or release: true")
        return self


class TrialBody(Body):
    action: Literal["start", "stop"] = Field(description="start a trial, or stop the running one")
    volunteer_id: str = Field(
        "anonymous", min_length=1, max_length=64, pattern=r"^[\w.\- ]+$",
        description="label of the volunteer (letters, digits, _ . - and spaces)",
    )  # fmt: skip
    hand: Hand = Field("dominant", description="hand used")


class AutopilotBody(Body):
    on: bool = Field(description="a simulated volunteer pushes the forearm instead of the handle")


class SessionSummary(BaseModel):
    id: str
    kind: str
    mode: str
    autopilot: bool
    trial_status: str
    trial_id: int | None


class SessionState(BaseModel):
    """The latest snapshot of a session (units: m, N, m/s, s; performances in [0, 1])."""

    id: str
    kind: str
    mode: str
    autopilot: bool
    params: dict[str, float | bool]
    path: dict[str, Any]
    trial_status: str = Field(description="idle | running | completed | stopped")
    trial_id: int | None
    volunteer_id: str
    hand: str
    loops: float = Field(description="progress along the path since the trial's start (loops)")
    loop_count: int = Field(description="loops completed in the trial")
    trial_time: float = Field(description="time since the trial's start (s)")
    metrics: dict[str, Any] | None = Field(description="the last ended trial's metrics")
    t: float = Field(description="session clock (s)")
    q: list[float] = Field(description="measured joint positions (rad)")
    x: list[float] = Field(description="EE position (m)")
    handle: list[float] = Field(description="hand handle position (m)")
    handle_active: bool
    f_person: list[float] = Field(description="the person's push on the forearm (N)")
    f: list[float] = Field(description="measured force (N)")
    v_h: list[float] = Field(description="human command (m/s)")
    v_r: list[float] = Field(description="robot command (m/s)")
    v_s: list[float] = Field(description="executed command (m/s)")
    x_d: list[float] = Field(description="goal of the path follower (m)")
    rho: float = Field(description="radius of the sphere S (m)")
    s_near: float
    eta_h: float
    eta_r: float
    eta_s: float
    eta_exec: float
    factors: dict[str, float]
    disagreement: float | None = Field(description="100 angle(v_h, v_s) / pi (%)")
    safety_ok: bool
    safety_message: str
    rtf: float = Field(description="real-time factor of the loop over the last 0.5 s")
    overruns: int = Field(description="steps started more than one period late")
    dropped: int = Field(description="steps given up when the loop fell too far behind")
    late_max_ms: float = Field(description="largest step lateness over the last 0.5 s (ms)")
    steps: int
    recording: bool
    recording_message: str
    closed: bool
    trail: list[list[float]] | None = Field(None, description="EE at 50 Hz, last 10 s (m)")


def _jsonable(value: Any) -> Any:
    """numpy arrays to lists, non-finite floats to None (strict JSON)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return finite_or_none(value)


def _state(session: Session, trail: bool = False) -> dict[str, Any]:
    snapshot = dict(session.snapshot())
    if not trail:
        snapshot.pop("trail")
    return _jsonable(snapshot)


def _summary(session: Session) -> SessionSummary:
    s = session.snapshot()
    return SessionSummary(
        id=session.id, kind=session.kind, mode=s["mode"], autopilot=s["autopilot"],
        trial_status=s["trial_status"], trial_id=s["trial_id"],
    )  # fmt: skip


def _location(location: tuple) -> str:
    return ".".join(str(part) for part in location)


def create_app(manager: SessionManager, recorder: Recorder) -> FastAPI:
    """The app over `manager`'s sessions and `recorder`'s database."""
    app = FastAPI(
        title="pbsc live",
        description="Performance-based shared control on a simulated FR3: live sessions, "
        "their trials and the study's feedback display.",
        version="0.1.0",
    )
    app.mount("/assets", StaticFiles(directory=WEB_ASSETS), name="assets")

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, error: RequestValidationError) -> JSONResponse:
        # FastAPI's default echoes the input, which may be NaN and not serialisable.
        errors = [
            {"field": _location(e["loc"]), "message": e["msg"], "type": e["type"]}
            for e in error.errors()
        ]
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        return JSONResponse({"detail": detail, "errors": errors}, status_code=422)

    def session_or_404(session_id: str) -> Session:
        try:
            return manager.get(session_id)
        except SessionNotFound as error:
            raise HTTPException(404, str(error)) from None

    @app.get("/", include_in_schema=False)
    def index() -> RedirectResponse:
        return RedirectResponse("/docs")

    @app.get("/feedback", include_in_schema=False)
    def feedback() -> FileResponse:
        return FileResponse(WEB_ASSETS / "feedback.html", media_type="text/html")

    @app.get("/api/params", summary="every law parameter with its default, range and unit")
    def params_table() -> list[dict[str, Any]]:
        return LawParams.table()

    @app.get("/api/sessions", summary="live sessions")
    def list_sessions() -> list[SessionSummary]:
        return [_summary(s) for s in manager.list()]

    @app.post("/api/sessions", status_code=201, summary="create a headless session")
    def create_session(body: CreateSession | None = None) -> SessionState:
        body = body or CreateSession()
        try:
            params = LawParams().replace(**body.params)
        except ParameterError as error:
            raise HTTPException(422, f"params: {error}") from None
        try:
            session = manager.create("headless", mode=body.mode, params=params)
        except ServerFull as error:
            raise HTTPException(503, str(error)) from None
        if body.autopilot:
            session.set_autopilot(True)
        return _state(session)

    @app.get("/api/sessions/{session_id}/state", summary="latest state of a session")
    def get_state(
        session_id: SessionId,
        trail: Annotated[bool, Query(description="include the EE trail")] = False,
    ) -> SessionState:
        return _state(session_or_404(session_id), trail)

    @app.post("/api/sessions/{session_id}/mode", summary="switch the mode (not during a trial)")
    def set_mode(session_id: SessionId, body: ModeBody) -> SessionState:
        session = session_or_404(session_id)
        try:
            session.set_mode(body.mode)
        except SessionError as error:
            raise HTTPException(409, f"mode: {error}") from None
        return _state(session)

    @app.post("/api/sessions/{session_id}/params", summary="change law parameters")
    def set_params(session_id: SessionId, body: ParamsBody) -> SessionState:
        session = session_or_404(session_id)
        try:
            session.set_params(**body.params)
        except ParameterError as error:
            raise HTTPException(422, f"params: {error}") from None
        except SessionError as error:
            raise HTTPException(409, f"params: {error}") from None
        return _state(session)

    @app.post("/api/sessions/{session_id}/handle", summary="move or release the hand handle")
    def set_handle(session_id: SessionId, body: HandleBody) -> SessionState:
        session = session_or_404(session_id)
        if body.release:
            session.release_handle()
        else:
            try:
                session.set_handle(body.position)
            except SessionError as error:
                raise HTTPException(422, f"position: {error}") from None
        return _state(session)

    @app.post("/api/sessions/{session_id}/trial", summary="start or stop a trial")
    def trial(session_id: SessionId, body: TrialBody) -> SessionState:
        session = session_or_404(session_id)
        try:
            if body.action == "start":
                session.start_trial(body.volunteer_id, body.hand)
            else:
                session.stop_trial()
        except SessionError as error:
            raise HTTPException(409, f"action: {error}") from None
        return _state(session)

    @app.post("/api/sessions/{session_id}/autopilot", summary="switch the simulated volunteer")
    def autopilot(session_id: SessionId, body: AutopilotBody) -> SessionState:
        session = session_or_404(session_id)
        session.set_autopilot(body.on)
        return _state(session)

    @app.post("/api/sessions/{session_id}/recover", summary="leave the safety error state")
    def recover(session_id: SessionId) -> SessionState:
        session = session_or_404(session_id)
        session.recover()
        return _state(session)

    @app.post("/api/sessions/{session_id}/reset", summary="robot home, law at rest")
    def reset(session_id: SessionId) -> SessionState:
        session = session_or_404(session_id)
        session.reset()
        return _state(session)

    @app.delete("/api/sessions/{session_id}", status_code=204, summary="end a session")
    def delete_session(session_id: SessionId) -> None:
        session_or_404(session_id).close()

    def read(query, *args):
        try:
            return query(*args)
        except RecordingUnavailable as error:
            raise HTTPException(503, str(error)) from None

    @app.get("/api/trials", summary="recorded trials, newest first (metadata and metrics)")
    def list_trials() -> list[dict[str, Any]]:
        return read(recorder.trials)

    @app.get("/api/trials/{trial_id}", summary="a trial's metadata, metrics and sample count")
    def get_trial(trial_id: TrialId) -> dict[str, Any]:
        found = read(recorder.trial, trial_id)
        if found is None:
            raise HTTPException(404, f"trial_id: no trial {trial_id}")
        return found

    @app.get(
        "/api/trials/{trial_id}/samples.csv",
        summary="a trial's samples as CSV (columns app.station.SAMPLE_COLUMNS)",
        response_class=StreamingResponse,
    )
    def samples_csv(trial_id: TrialId) -> StreamingResponse:
        if read(recorder.trial, trial_id) is None:
            raise HTTPException(404, f"trial_id: no trial {trial_id}")
        return StreamingResponse(
            read(recorder.samples_csv, trial_id),
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="trial-{trial_id}.csv"'},
        )

    @app.websocket("/ws/sessions/{session_id}")
    async def stream(websocket: WebSocket, session_id: str) -> None:
        await websocket.accept()
        try:
            session = manager.get(session_id)
        except SessionNotFound as error:
            await websocket.send_json({"type": "error", "message": str(error)})
            await websocket.close(code=4404, reason="unknown session")
            return
        snapshot = session.snapshot()
        await websocket.send_json(
            {
                "type": "hello",
                "session": session.id,
                "path": _jsonable(session.path.as_dict()),
                "reach": HANDLE_REACH,
                "trail": _jsonable(snapshot["trail"]),
            }
        )
        sender = asyncio.create_task(_send_states(websocket, session))
        try:
            while True:
                text = await websocket.receive_text()
                try:
                    message = json.loads(text)
                except ValueError:
                    message = None
                problem = _apply_message(session, message)
                if problem is not None:
                    await websocket.send_json({"type": "error", "message": problem})
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            sender.cancel()
            if not session.closed:
                session.release_handle()

    return app


async def _send_states(websocket: WebSocket, session: Session) -> None:
    """A `state` message every WS_PERIOD until the session ends or the socket closes."""
    seq = 0
    try:
        while not session.closed:
            snapshot = session.snapshot()
            seq += 1
            message = {"type": "state", "seq": seq} | {key: snapshot[key] for key in WS_KEYS}
            await websocket.send_json(_jsonable(message))
            await asyncio.sleep(WS_PERIOD)
        await websocket.close(code=1001, reason="session ended")
    except (WebSocketDisconnect, RuntimeError):
        pass


def _apply_message(session: Session, message: Any) -> str | None:
    """Apply one message from the feedback page; the problem with it, or None."""
    if not isinstance(message, dict):
        return "a message must be a JSON object"
    kind = message.get("type")
    if kind == "release":
        session.release_handle()
        return None
    if kind != "handle":
        return f"type: unknown message type {kind!r}; expected 'handle' or 'release'"
    for key in ("x", "y"):
        value = message.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"{key}: must be a number (m), got {value!r}"
        if not math.isfinite(value):
            return f"{key}: must be finite, got {value!r}"
    plane_z = float(session.path.center[2])
    try:
        session.set_handle((float(message["x"]), float(message["y"]), plane_z))
    except SessionError as error:
        return f"position: {error}"
    return None
