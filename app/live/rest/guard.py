"""The access token: an ASGI middleware in front of every route of the live server."""

from __future__ import annotations

import secrets

from fastapi import WebSocket
from fastapi.responses import JSONResponse
from starlette.requests import HTTPConnection
from starlette.types import ASGIApp, Receive, Scope, Send

OPEN_PATHS = frozenset({"/", "/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json"})
"""Paths served without the token: the API docs and the schema, which hold no data."""
OPEN_PREFIX = "/assets/"
"""The page's static script and style (files of this repository), served without the token."""
TOKEN_REFUSED = (
    "token: missing or wrong; send the server's access token as `Authorization: Bearer TOKEN` "
    "or `?token=TOKEN`"
)


class TokenGuard:
    """ASGI middleware: a request (HTTP or WebSocket) must carry `token`, as
    `Authorization: Bearer TOKEN` or a `token` query parameter, unless its path is in
    OPEN_PATHS or under OPEN_PREFIX. A refused request gets 401 naming the field; a refused
    WebSocket handshake gets the same 401 response (or, from a server without the ASGI denial
    response extension, a close with 1008). Comparison is constant-time."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self._token = token.encode()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or self._allowed(HTTPConnection(scope)):
            await self.app(scope, receive, send)
            return
        refusal = JSONResponse(
            {"detail": TOKEN_REFUSED}, status_code=401, headers={"WWW-Authenticate": "Bearer"}
        )
        if scope["type"] == "http":
            await refusal(scope, receive, send)
            return
        websocket = WebSocket(scope, receive, send)
        if "websocket.http.response" in scope.get("extensions", {}):
            await websocket.send_denial_response(refusal)
        else:
            await websocket.close(code=1008, reason="token: missing or wrong")

    def _allowed(self, request: HTTPConnection) -> bool:
        path = request.url.path
        if path in OPEN_PATHS or path.startswith(OPEN_PREFIX):
            return True
        scheme, _, credentials = request.headers.get("authorization", "").partition(" ")
        given = [request.query_params.get("token")]
        if scheme.lower() == "bearer":
            given.append(credentials.strip())
        # Bytes: compare_digest refuses str with non-ASCII characters.
        return any(secrets.compare_digest(value.encode(), self._token) for value in given if value)
