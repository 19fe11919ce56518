"""The feedback display's WebSocket, `/ws/sessions/{id}` (the study's screen,
app/live/rest/web_assets/feedback.html).

It sends a `hello` message (the path, the trail, the handle's reach) and then a `state` message
(`seq` and the snapshot fields WS_KEYS) every WS_PERIOD, and a `path` message whenever the
session's path is changed; the page sends
`{"type": "handle", "x": .., "y": ..}` (world m in the circle's plane) while dragging and
`{"type": "release"}` on pointer up. A bad message gets an `error` message back; a burst of
handle messages is applied at most once per HANDLE_PERIOD (the latest wins); a message larger
than WS_MAX_BYTES closes the connection (1009, by uvicorn's `ws_max_size`, set by app.live.demo).
An unknown session is closed with 4404, an ended one with 1001; when the socket closes, the
handle is released.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Mapping
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from app.live.session_api import (
    HANDLE_REACH,
    SessionError,
    SessionHandle,
    SessionNotFound,
    Sessions,
)
from app.live.snapshot import jsonable, snapshot_fields
from controller.errors import PbscError

WS_PERIOD = 0.02
"""Seconds between two state messages on the feedback WebSocket (50 Hz)."""
WS_KEYS = snapshot_fields(
    "t", "x", "handle", "handle_active", "x_d", "rho", "mode", "autopilot", "trial_status",
    "trial_id", "loops", "loop_count", "trial_loops", "trial_time", "safety_ok",
    "safety_message", "rtf",
)  # fmt: skip
"""Snapshot fields in each `state` message of the feedback WebSocket."""
WS_MAX_BYTES = 4096
"""Largest message (bytes) the feedback WebSocket takes; a handle message is ~50 bytes."""
HANDLE_PERIOD = 1 / 120
"""Seconds between two handle commands from one feedback WebSocket, at most: above a pointer's
event rate (browsers send pointer moves once per display frame, 60-120 Hz)."""

router = APIRouter()
"""The feedback socket; its sessions are the app's `state.manager`."""


@router.websocket("/ws/sessions/{session_id}")
async def stream(websocket: WebSocket, session_id: str) -> None:
    await websocket.accept()
    manager: Sessions = websocket.app.state.manager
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
            "path": jsonable(session.path.as_dict()),
            "reach": HANDLE_REACH,
            "trail": jsonable(snapshot.trail),
        }
    )
    commands = _Commands(session, websocket)
    tasks = [
        asyncio.create_task(_send_states(websocket, session)),
        asyncio.create_task(commands.run()),
    ]
    try:
        while True:
            try:
                commands.put(_decode(await websocket.receive()))
            except BadMessage as problem:
                await websocket.send_json({"type": "error", "message": str(problem)})
            # A burst of queued messages would otherwise hold the event loop, and the
            # other sockets' states, until it is all read.
            await asyncio.sleep(0)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        for task in tasks:
            task.cancel()
        # Whatever the page sent last, a closed page (a tab closed mid-drag) lets go.
        if not session.closed:
            session.release_handle()


async def _send_states(websocket: WebSocket, session: SessionHandle) -> None:
    """A `state` message every WS_PERIOD until the session ends or the socket closes."""
    seq = 0
    path = session.path
    try:
        while not session.closed:
            if session.path is not path:  # chosen between trials: the page redraws it
                path = session.path
                await websocket.send_json({"type": "path", "path": jsonable(path.as_dict())})
            seq += 1
            message = {"type": "state", "seq": seq} | session.state(WS_KEYS)
            websocket.app.state.study.blind(session.id, message)
            await websocket.send_json(message)
            await asyncio.sleep(WS_PERIOD)
        await websocket.close(code=1001, reason="session ended")
    except (WebSocketDisconnect, RuntimeError):
        pass


class BadMessage(PbscError, ValueError):
    """A message from the feedback page that is refused; the text says why, naming the field."""


def _decode(event: Mapping[str, Any]) -> Any:
    """The JSON value of a received WebSocket event; BadMessage if it is not JSON text,
    WebSocketDisconnect if the page went away."""
    if event["type"] == "websocket.disconnect":
        raise WebSocketDisconnect(event.get("code", 1000), event.get("reason"))
    text = event.get("text")
    if text is None:
        raise BadMessage("a message must be a JSON text frame, not binary")
    try:
        return json.loads(text)
    # RecursionError: deeply nested arrays, which fit in WS_MAX_BYTES.
    except (ValueError, RecursionError):
        raise BadMessage("a message must be a JSON object") from None


class _Commands:
    """The handle commands of one feedback WebSocket: the latest one waits here and `run`
    applies it, at most one per HANDLE_PERIOD, so a flood of handle messages costs the session
    (its lock and a snapshot per command) no more than a pointer does; the last one always
    lands."""

    def __init__(self, session: SessionHandle, websocket: WebSocket) -> None:
        self.session = session
        self.websocket = websocket
        self._latest: tuple[float, float] | None = None
        """(x, y) of the handle, or None for a release."""
        self._ready = asyncio.Event()

    def put(self, message: Any) -> None:
        """Take one decoded message from the page; BadMessage if it is not a command."""
        if not isinstance(message, dict):
            raise BadMessage("a message must be a JSON object")
        kind = message.get("type")
        if kind == "release":
            self._latest = None
        elif kind == "handle":
            position = []
            for key in ("x", "y"):
                value = message.get(key)
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise BadMessage(f"{key}: must be a number (m), got {_short(value)}")
                try:
                    number = float(value)
                except OverflowError:  # an integer of hundreds of digits
                    number = math.inf
                if not math.isfinite(number):
                    raise BadMessage(f"{key}: must be finite, got {_short(value)}")
                position.append(number)
            self._latest = (position[0], position[1])
        else:
            raise BadMessage(
                f"type: unknown message type {_short(kind)}; expected 'handle' or 'release'"
            )
        self._ready.set()

    async def run(self) -> None:
        """Apply the latest command whenever there is one, then wait HANDLE_PERIOD."""
        try:
            while True:
                await self._ready.wait()
                self._ready.clear()
                if self._latest is None:
                    self.session.release_handle()
                else:
                    try:
                        self.session.set_handle((*self._latest, float(self.session.center[2])))
                    except SessionError as error:
                        await self.websocket.send_json(
                            {"type": "error", "message": f"position: {error}"}
                        )
                await asyncio.sleep(HANDLE_PERIOD)
        except (WebSocketDisconnect, RuntimeError):
            pass


def _short(value: Any, limit: int = 40) -> str:
    """repr of a received value, cut to `limit` characters (an error message echoes it)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 3]}..."
