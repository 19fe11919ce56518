"""The feedback WebSocket under bad input and faults, against a real `pbsc demo` server.

Abuse of one session's socket (non-JSON, binary frames, wrong types, NaN/Infinity literals,
deep nesting, a 10 MB message, 5000 handle messages then 5000 bad ones as fast as the client
can send) gets an error per bad message or, for the oversized one, a close (1009); meanwhile
another session's socket keeps receiving states, every one in order, that session's loop runs
on and REST answers it. A feedback tab closed mid-drag (the socket dropped without a release)
lets go of the handle, and the robot comes to rest.

The Viser server's own WebSocket (app.live.view.viewer.Viewer on a free port, a raw client
speaking its subprotocol): garbage text and binary frames, msgpack of the wrong shape, a 10 MB
frame, and floods of valid and of garbage messages; each garbage message ends that connection
(Viser's handler raises and the connection closes with 1011), its tab's session is closed, and
another client's tab keeps being drawn while its session keeps stepping.

No assertion here is a speed: the rates, gaps and real-time factors are printed, figures for
the soak (docs/soak.md) on a machine that is not shared.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time

import httpx
import msgspec
import numpy as np
import pytest
import viser
import websockets
from conftest import wait_until

from app.live.manager import SessionManager
from app.live.view.viewer import Viewer
from app.recording.recorder import Recorder
from app.tools.harness import DemoOptions

FLOOD = 5000
BIG = 10 * 1024 * 1024

BAD_MESSAGES = [
    ("hello{", "a message must be a JSON object"),
    (b"\x00\xff\x80binary", "a message must be a JSON text frame"),
    ("[1, 2]", "a message must be a JSON object"),
    ('"handle"', "a message must be a JSON object"),
    ("42", "a message must be a JSON object"),
    ("null", "a message must be a JSON object"),
    ("[" * 2000 + "]" * 2000, "a message must be a JSON object"),
    ('{"x": 0.5}', "type: unknown message type None"),
    ('{"type": 5}', "type: unknown message type 5"),
    ('{"type": "' + "h" * 3000 + '"}', "type: unknown message type 'hhh"),
    ('{"type": "handle"}', "x: must be a number"),
    ('{"type": "handle", "x": "0.5", "y": 0}', "x: must be a number"),
    ('{"type": "handle", "x": true, "y": 0}', "x: must be a number"),
    ('{"type": "handle", "x": [0.5], "y": 0}', "x: must be a number"),
    ('{"type": "handle", "x": 0.5, "y": null}', "y: must be a number"),
    ('{"type": "handle", "x": NaN, "y": 0}', "x: must be finite"),
    ('{"type": "handle", "x": 0.5, "y": Infinity}', "y: must be finite"),
    ('{"type": "handle", "x": -Infinity, "y": 0}', "x: must be finite"),
    ('{"type": "handle", "x": 1e400, "y": 0}', "x: must be finite"),
    ('{"type": "handle", "x": 1' + "0" * 3000 + ', "y": 0}', "x: must be finite"),
    ('{"type": "handle", "x": 5.0, "y": 0.0}', "position: handle position is"),
]


DEMO_OPTIONS = DemoOptions(max_sessions=4)
"""The module's `demo` (conftest)."""


def ws_url(base: str, sid: str) -> str:
    return base.replace("http", "ws", 1) + f"/ws/sessions/{sid}"


class Watcher:
    """A well-behaved feedback page and a REST client on one session, each in its own thread:
    the (wall time received, seq, session clock t, rtf) of every state, and the (wall time
    sent, latency, status) of every GET state."""

    def __init__(self, base: str, sid: str) -> None:
        self.base, self.sid = base, sid
        self.states: list[tuple[float, int, float, float]] = []
        self.rest: list[tuple[float, float, int]] = []
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=lambda: asyncio.run(self._stream())),
            threading.Thread(target=self._poll),
        ]

    def __enter__(self) -> Watcher:
        for thread in self._threads:
            thread.start()
        return self

    def __exit__(self, *_) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=10)

    async def _stream(self) -> None:
        async with websockets.connect(ws_url(self.base, self.sid)) as ws:
            while not self._stop.is_set():
                message = json.loads(await ws.recv())
                if message["type"] == "state":
                    self.states.append(
                        (time.monotonic(), message["seq"], message["t"], message["rtf"])
                    )

    def _poll(self) -> None:
        with httpx.Client(base_url=self.base, timeout=10) as client:
            while not self._stop.is_set():
                start = time.monotonic()
                status = client.get(f"/api/sessions/{self.sid}/state").status_code
                self.rest.append((start, time.monotonic() - start, status))
                time.sleep(0.05)

    def during(self, start: float, end: float) -> dict[str, float]:
        """Figures of the states received in [start, end] (wall time), timed by the session's
        clock t (the server's, at 1 s per s: the test process's own scheduling does not
        count): their rate, the longest gap between two, the lowest rtf, whether each came
        in order (seq one more, t no earlier than the last's), how far the session's clock
        advanced; and the REST latencies and statuses."""
        states = np.array([s for s in self.states if start <= s[0] <= end])
        _, seq, t, rtf = states.T
        latencies = [lat for t0, lat, _ in self.rest if start <= t0 <= end]
        return {
            "states": len(states),
            "in_order": bool(np.all(np.diff(seq) == 1) and np.all(np.diff(t) >= 0)),
            "advanced_s": round(float(t[-1] - t[0]), 3),
            "rest_statuses": sorted({status for t0, _, status in self.rest if start <= t0 <= end}),
            "rate_hz": round(float((seq[-1] - seq[0]) / (t[-1] - t[0])), 1),
            "max_gap_s": round(float(np.max(np.diff(t))), 3),
            "min_rtf": round(float(rtf.min()), 3),
            "rest_requests": len(latencies),
            "rest_max_s": round(max(latencies), 3),
            "rest_median_s": round(float(np.median(latencies)), 4),
        }


async def _expect_error(ws, prefix: str) -> str:
    while (message := json.loads(await ws.recv()))["type"] != "error":
        pass
    assert message["message"].startswith(prefix), (prefix, message["message"])
    return message["message"]


async def _abuse(base: str, sid: str, center: list[float], http: httpx.Client) -> dict:
    """Every kind of abuse on session `sid`'s socket; what it took."""
    figures = {}
    async with websockets.connect(ws_url(base, sid), max_size=None) as ws:
        await ws.recv()
        for payload, prefix in BAD_MESSAGES:
            await ws.send(payload)
            await _expect_error(ws, prefix)
        figures["bad_messages"] = len(BAD_MESSAGES)
        # Still open, and still obeyed.
        await ws.send(json.dumps({"type": "handle", "x": center[0] + 0.02, "y": center[1]}))
        await asyncio.sleep(0.1)
        state = http.get(f"/api/sessions/{sid}/state").json()
        assert state["handle_active"] and state["handle"][:2] == [center[0] + 0.02, center[1]]

    async with websockets.connect(ws_url(base, sid), max_size=None) as ws:
        await ws.recv()
        start = time.monotonic()
        with pytest.raises(websockets.ConnectionClosed) as closed:
            await ws.send('{"type": "handle", "x": ' + " " * BIG + '0, "y": 0}')
            while True:
                await ws.recv()
        figures["big_closed_after_s"] = time.monotonic() - start
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
    await asyncio.sleep(0.1)
    assert not http.get(f"/api/sessions/{sid}/state").json()["handle_active"]

    async with websockets.connect(ws_url(base, sid), max_size=None) as ws:
        await ws.recv()
        start = time.monotonic()
        for k in range(FLOOD):
            y = center[1] - 0.04 + 0.08 * k / (FLOOD - 1)
            await ws.send(json.dumps({"type": "handle", "x": center[0], "y": y}))
        figures["flood_send_s"] = time.monotonic() - start
        last = [center[0], center[1] + 0.04]
        await asyncio.to_thread(
            wait_until, lambda: http.get(f"/api/sessions/{sid}/state").json()["handle"][:2] == last,
            30.0, "the last handle of a flood to land",
        )  # fmt: skip
        figures["flood_landed_s"] = time.monotonic() - start

        start = time.monotonic()
        for _ in range(FLOOD):
            await ws.send('{"type": "handle", "x": NaN, "y": 0}')
        errors = 0
        while errors < FLOOD:
            errors += json.loads(await ws.recv())["type"] == "error"
        figures["bad_flood_answered_s"] = time.monotonic() - start
    return figures


def test_abuse_of_one_socket_leaves_the_others_alone(demo, http):
    abused, watched = (http.post("/api/sessions", json={}).json() for _ in range(2))
    center = abused["path"]["center"]
    with Watcher(demo.base, watched["id"]) as watcher:
        time.sleep(1.5)
        start = time.monotonic()
        figures = asyncio.run(_abuse(demo.base, abused["id"], center, http))
        end = time.monotonic()
        time.sleep(0.5)
    before = watcher.during(start - 1.2, start)
    during = watcher.during(start, end)
    print(f"\nabuse ({end - start:.1f} s): {figures}\nwatched before: {before}\nduring: {during}")
    # Invariants, not speeds (how fast the stream and REST answer under abuse is a figure for
    # the soak, docs/soak.md): the watched session's stream went on, every state in order, its
    # loop ran on, and REST answered it throughout.
    assert during["states"] > 2 and during["in_order"], during
    assert during["rest_requests"] > 0 and during["rest_statuses"] == [200], during
    assert during["advanced_s"] > 0.0, "the watched session's loop ran during the abuse"
    steps = http.get(f"/api/sessions/{abused['id']}/state").json()["steps"]
    wait_until(
        lambda: http.get(f"/api/sessions/{abused['id']}/state").json()["steps"] > steps, 10.0,
        "the abused session's loop to step on",
    )  # fmt: skip


def test_the_feedback_socket_declines_compression(demo, http):
    """The page's offer of permessage-deflate (browsers and this client make it) is declined:
    the states are small, and compressing each costs the servers CPU for nothing (docs/live.md,
    "The feedback display")."""
    sid = http.post("/api/sessions", json={}).json()["id"]

    async def extensions() -> str | None:
        async with websockets.connect(ws_url(demo.base, sid), compression="deflate") as ws:
            assert json.loads(await ws.recv())["type"] == "hello"
            assert ws.response is not None
            return ws.response.headers.get("Sec-WebSocket-Extensions")

    try:
        assert asyncio.run(extensions()) is None
    finally:
        http.delete(f"/api/sessions/{sid}")


def test_tab_closed_mid_drag_releases_and_robot_rests(demo, http):
    state = http.post("/api/sessions", json={}).json()
    sid, c = state["id"], np.array(state["path"]["center"])

    async def drag_then_drop() -> None:
        ws = await websockets.connect(ws_url(demo.base, sid))
        await ws.recv()
        for k in range(40):  # 0.8 s of dragging clockwise, ahead of the EE
            theta = -0.08 * k - 0.5
            await ws.send(json.dumps({"type": "handle", "x": c[0] + 0.05 * math.cos(theta),
                                      "y": c[1] + 0.05 * math.sin(theta)}))  # fmt: skip
            await asyncio.sleep(0.02)
        held = http.get(f"/api/sessions/{sid}/state").json()
        assert held["handle_active"] and np.linalg.norm(held["f"]) > 1.0, held["f"]
        ws.transport.abort()  # the tab is gone: no close frame, no release message

    asyncio.run(drag_then_drop())
    dropped = time.monotonic()

    def state() -> dict:
        return http.get(f"/api/sessions/{sid}/state").json()

    wait_until(lambda: not state()["handle_active"], 30.0, "the dropped tab's handle released")
    released = time.monotonic() - dropped

    def at_rest() -> bool:
        """|f| < 0.05 N and the EE slower than 2 mm/s (by the session's clock) between two
        states, the handle released in both."""
        a = state()
        time.sleep(0.05)
        b = state()
        assert not a["handle_active"] and not b["handle_active"], "stays released"
        dx = np.linalg.norm(np.subtract(b["x"], a["x"]))
        speed = dx / max(b["t"] - a["t"], 1e-9)
        return float(np.linalg.norm(b["f"])) < 0.05 and speed < 2e-3

    wait_until(at_rest, 20.0, "the released robot to come to rest")
    print(f"\nreleased after {released:.3f} s, at rest after {time.monotonic() - dropped:.3f} s")


# The Viser server --------------------------------------------------------------------------

VISER_PROTOCOL = f"viser-v{viser.__version__}"
CAMERA = msgspec.msgpack.encode(
    {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [1.0, 0.0, 0.5],
     "fov": 1.0, "near": 0.01, "far": 100.0, "image_height": 480, "image_width": 640,
     "look_at": [0.4, 0.0, 0.3], "up_direction": [0.0, 0.0, 1.0]}
)  # fmt: skip
VISER_GARBAGE = [
    ("a text frame", 1011),
    (b"\x00\xff\x80 not msgpack", 1011),
    (msgspec.msgpack.encode([1, 2, 3]), 1011),
    (msgspec.msgpack.encode({"type": "NoSuchMessage"}), 1011),
    (msgspec.msgpack.encode({"type": "ViewerCameraMessage", "fov": "wide"}), 1011),
    (bytes(BIG), 1011),
    # A well-formed message for no GUI element: ignored, the connection stays.
    (msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": 5, "updates": None}), None),
]
"""(message, close code it gets; None: ignored, the connection stays open)."""


@pytest.fixture(scope="module")
def viewer():
    """A Viser viewer on a free port over a manager of its own (cap 4, recording off)."""
    manager = SessionManager(cap=4, recorder=Recorder(None))
    viewer = Viewer(manager, port=0, feedback_url="http://127.0.0.1:1/feedback")
    viewer.start()
    yield viewer
    viewer.stop()
    manager.close_all()


class ViserTab:
    """A raw Viser client in its own thread, a tab without a browser: the wall times of the
    messages it receives."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.received: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()))

    def __enter__(self) -> ViserTab:
        self._thread.start()
        return self

    def __exit__(self, *_) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    async def _run(self) -> None:
        async with websockets.connect(self.url, subprotocols=[VISER_PROTOCOL], max_size=None) as ws:
            await ws.send(CAMERA)  # as a browser does first
            while not self._stop.is_set():
                try:
                    await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                self.received.append(time.monotonic())


async def _viser_abuse(url: str) -> dict[str, object]:
    """Each garbage message on a connection of its own, then floods; how each ended."""

    async def ends(ws) -> int | None:
        """The code of the close frame Viser sends; None if none within 2 s. (The closing
        itself may take Viser's close timeout, 10 s: frames it never read are queued ahead of
        the client's close frame.)"""
        deadline = time.monotonic() + 2.0  # an observation window: None is an outcome
        while ws.protocol.close_rcvd is None and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        return None if ws.protocol.close_rcvd is None else ws.protocol.close_rcvd.code

    def connect(subprotocol: str | None = VISER_PROTOCOL):
        # Unbounded queue: the client keeps reading what Viser sends, its close frame too.
        return websockets.connect(
            url, subprotocols=[subprotocol] if subprotocol else None, max_size=None,
            max_queue=None, close_timeout=1.0,
        )  # fmt: skip

    outcome: dict[str, object] = {}
    async with connect(None) as ws:
        outcome["no subprotocol"] = await ends(ws)
    for k, (garbage, _) in enumerate(VISER_GARBAGE):
        async with connect() as ws:
            try:
                await ws.send(garbage)
            except websockets.ConnectionClosed:
                pass
            start = time.monotonic()
            outcome[f"garbage {k}"] = await ends(ws)
            outcome[f"garbage {k} s"] = round(time.monotonic() - start, 2)
    async with connect() as ws:
        start = time.monotonic()
        for _ in range(FLOOD):
            await ws.send(CAMERA)
        outcome["camera flood s"] = round(time.monotonic() - start, 3)
        await asyncio.sleep(0.2)
        outcome["open after camera flood"] = ws.close_code is None
    async with connect() as ws:
        sent = 0
        try:
            for _ in range(FLOOD):
                await ws.send(b"\xc1" * 64)  # 0xc1: never used in msgpack
                sent += 1
        except websockets.ConnectionClosed:
            pass
        outcome["garbage flood sent before close"] = sent
        outcome["garbage flood"] = await ends(ws)
    return outcome


def test_viser_garbage_ends_only_its_connection(viewer):
    url = f"ws://127.0.0.1:{viewer.port}"
    with ViserTab(url) as good:
        wait_until(lambda: len(viewer.sessions()) == 1, 20.0, "the good client's tab's session")
        (session,) = viewer.sessions().values()
        time.sleep(1.0)
        steps_before, start = session.snapshot().steps, time.monotonic()
        outcome = asyncio.run(_viser_abuse(url))
        end = time.monotonic()
        steps = session.snapshot().steps - steps_before
        gaps = np.diff([t for t in good.received if start <= t <= end])
        rtf = session.snapshot().rtf
        received = len(good.received)
        wait_until(lambda: len(good.received) > received, 30.0, "the good tab's next update")
    print(f"\nviser abuse ({end - start:.1f} s): {outcome}\ngood tab: {len(gaps) + 1} "
          f"messages, longest gap {gaps.max():.3f} s; its session: {steps} steps "
          f"({steps / 1000 / (end - start):.2f} of real time), rtf {rtf:.2f}")  # fmt: skip
    assert outcome["no subprotocol"] == 1002
    for k, (_, code) in enumerate(VISER_GARBAGE):
        assert outcome[f"garbage {k}"] == code, (k, outcome)
    assert outcome["open after camera flood"]
    assert outcome["garbage flood"] == 1011
    # The good tab was never cut off: its updates kept coming during the abuse and after it,
    # and its session's loop ran on. How long the gaps are and how close to real time the
    # loop kept (0.86 of it seen in one CI run) are figures for the soak (docs/soak.md), not
    # targets of this test.
    assert len(gaps) > 0 and steps > 0
    # every tab closed, the good one last
    wait_until(lambda: not viewer.manager.list(), 30.0, "the abusive tabs' sessions to close")
