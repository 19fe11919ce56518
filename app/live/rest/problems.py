"""What every REST route shares: the refusal body (`Problem`) and its OpenAPI description, the
base of every request body (`Body`), the path parameters, and the handlers that turn the
domain's errors into their status codes.

Errors are mapped once, by exception handlers on the app (app.live.rest.app): each room's table
of refusals (a domain error and its status code) gets `refusal(status)`, which answers
`{"detail": ...}`, prefixed by the field a route names with `refusals_name` for the errors
about a field (NAMED). A body that fails validation gets a 422 naming each field (`invalid`),
never FastAPI's default, which echoes the input (possibly a NaN that does not serialise).
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine, Mapping
from typing import Annotated, Any

from fastapi import Depends, Path, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.live.session_api import SessionError
from controller import ParameterError

NAMED = (SessionError, ParameterError)
"""The errors about a request's field: their detail is prefixed by the field the route names."""

Finite = Annotated[float, Field(allow_inf_nan=False)]
Position = Annotated[list[Finite], Field(min_length=3, max_length=3)]
SessionId = Annotated[str, Path(min_length=1, max_length=64, description="session id")]
TrialId = Annotated[int, Path(ge=1, le=2**63 - 1, description="trial id (SQLite integer)")]


class Body(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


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
"""What each refusal status means on the sessions' and the trials' routes."""


def problems(
    *codes: int, descriptions: Mapping[int, str] = PROBLEMS
) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` for these refusal status codes, each with its description."""
    return {code: {"model": Problem, "description": descriptions[code]} for code in codes}


def refusals_name(field: str) -> Any:
    """A route dependency: the route's SessionError and ParameterError are about `field`."""

    def name(request: Request) -> None:
        request.state.refused_field = field

    return Depends(name)


# Handlers -----------------------------------------------------------------------------------

Handler = Callable[[Request, Exception], Coroutine[Any, Any, Response]]


def refusal(status: int) -> Handler:
    """The handler of a domain error: `status`, `{"detail": message}`, the message prefixed by
    the route's field (`refusals_name`) for the errors about a field."""

    async def refuse(request: Request, error: Exception) -> Response:
        field = getattr(request.state, "refused_field", None)
        named = field is not None and isinstance(error, NAMED)
        return JSONResponse({"detail": f"{field}: {error}" if named else str(error)}, status)

    return refuse


async def invalid(request: Request, error: Exception) -> Response:
    # FastAPI's default echoes the input, which may be NaN and not serialisable.
    assert isinstance(error, RequestValidationError)
    errors = [
        {"field": _location(e["loc"]), "message": e["msg"], "type": e["type"]}
        for e in error.errors()
    ]
    detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
    return JSONResponse({"detail": detail, "errors": errors}, status_code=422)


async def undecodable(request: Request, error: Exception) -> Response:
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


def _location(location: tuple[Any, ...]) -> str:
    return ".".join(str(part) for part in location)
