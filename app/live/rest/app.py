"""The FastAPI server: REST over the live sessions and the recorded trials, the feedback page
and its WebSocket (app.live.rest.feedback).

REST (documented at /docs): sessions (`/api/sessions`, one's state, mode, parameters, path,
handle, trial, autopilot, recover, reset, delete) and trials (`/api/trials`, one's metadata and
metrics, its samples as CSV or Parquet). Every body is a pydantic model with its constraints; a bad
request gets a 4xx whose `detail` names the field, never a 500 (non-finite numbers are refused
explicitly, since JSON NaN literals parse).

The routes live in the room's modules: sessions.py, trials.py, participants.py (the participants'
protocol), feedback.py (the feedback socket); this module puts them together with the pages and
maps every room's errors once, by exception handlers (REFUSALS; app.live.rest.problems).

Pages: `/feedback` (the feedback page of `?session=ID`) and `/`, which leads to it.

Access: with a `token`, every request but the static assets and the API docs must carry it
(`Authorization: Bearer TOKEN` or `?token=TOKEN`), else 401, a WebSocket handshake included
(app.live.rest.guard.TokenGuard). No request parameter reaches a filesystem path: the page and the
assets are served from the fixed folder app/live/rest/web_assets/ (Starlette's StaticFiles refuses
paths out of it), session ids are only looked up in the manager and trial ids are integers.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path as FilePath

from fastapi import APIRouter, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from app import __version__
from app.live.protocol.registry import Study
from app.live.rest import feedback, participants, sessions, trials
from app.live.rest.guard import TokenGuard
from app.live.rest.problems import invalid, problems, refusal, undecodable
from app.live.session_api import Sessions
from app.recording.recorder import RecordedTrials

WEB_ASSETS = FilePath(str(resources.files("app.live.rest") / "web_assets"))
"""The feedback page's folder, package data of app.live.rest (found in a wheel install as in a
checkout; a real folder, since StaticFiles serves from one)."""
REFUSALS: dict[type[Exception], int] = (
    sessions.SESSION_REFUSALS | trials.TRIAL_REFUSALS | participants.PARTICIPANT_REFUSALS
)
"""Status code of each domain error (the most specific class of an error decides)."""

pages = APIRouter(include_in_schema=False)


@pages.get("/")
def index(request: Request) -> RedirectResponse:
    """The feedback page, what a visitor of the server's address expects, with the query as
    given (?session=ID, ?token=TOKEN); without a session the page says where to get one (the
    link in the 3-D view). The API's documentation stays at /docs."""
    query = request.url.query
    return RedirectResponse("/feedback" + (f"?{query}" if query else ""), status_code=307)


@pages.get("/feedback")
def feedback_page() -> FileResponse:
    return FileResponse(WEB_ASSETS / "feedback.html", media_type="text/html")


def create_app(
    manager: Sessions,
    recorder: RecordedTrials,
    token: str | None = None,
    study: Study | None = None,
) -> FastAPI:
    """The app over `manager`'s sessions and `recorder`'s database; with `token`, every request
    but the assets and the docs must carry it (`TokenGuard`); `study`: the participants and
    protocols (None: a study of its own on `recorder`)."""
    app = FastAPI(
        title="pbsc live",
        description="Performance-based shared control on a simulated FR3: live sessions, "
        "their trials and the study's feedback display.",
        version=__version__,
        responses=problems(401) if token is not None else None,
    )
    app.state.manager = manager
    app.state.recorder = recorder
    app.state.study = study or Study(recorder)
    app.mount("/assets", StaticFiles(directory=WEB_ASSETS), name="assets")
    if token is not None:
        app.add_middleware(TokenGuard, token=token)
    app.add_exception_handler(RequestValidationError, invalid)
    app.add_exception_handler(StarletteHTTPException, undecodable)
    for error, status in REFUSALS.items():
        app.add_exception_handler(error, refusal(status))
    for router in (pages, sessions.router, trials.router, feedback.router, participants.router):
        app.include_router(router)
    return app
