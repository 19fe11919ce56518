"""The feedback WebSocket under bad input and faults, against a real `pbsc demo` server.

Abuse of one session's socket (non-JSON, binary frames, wrong types, NaN/Infinity literals,
deep nesting, a 10 MB message, 5000 handle messages then 5000 bad ones as fast as the client
can send) gets an error per bad message or, for the oversized one, a close (1009); meanwhile
another session's socket keeps receiving states at its normal rate, that session's loop holds
real time and REST answers promptly. A feedback tab closed mid-drag (the socket dropped without
a release) lets go of the handle, and the robot comes to rest.

The Viser server's own WebSocket (app.live.view.viewer.Viewer on a free port, a raw client speaking its
subprotocol): garbage text and binary frames, msgpack of the wrong shape, a 10 MB frame, and
floods of valid and of garbage messages; each garbage message ends that connection (Viser's
handler raises and the connection closes with 1011), its tab's session is closed, and another
client's tab keeps being drawn while its session keeps stepping in real time.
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
from conftest import running_demo

from app.live.manager import SessionManager
from app.live.view.viewer import Viewer
from app.recording.recorder import Recorder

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


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_demo(tmp_path_factory.mktemp("data"), "--max-sessions", "4") as demo:
        yield demo.base


def ws_url(base: str, sid: str) -> str:
    return base.replace("http", "ws", 1) + f"/ws/sessions/{sid}"


class Watcher:
    """A well-behaved feedback page and a REST client on one session, each in its own thread:
    the (wall time received, seq, session clock t, rtf) of every state, and the latency of
    every GET state."""

    def __init__(self, base: str, sid: str) -> None:
        self.base, self.sid = base, sid
        self.states: list[tuple[float, int, float, float]] = []
        self.rest: list[tuple[float, float]] = []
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
                        (time.perf_counter(), message["seq"], message["t"], message["rtf"])
                    )

    def _poll(self) -> None:
        with httpx.Client(base_url=self.base, timeout=10) as client:
            while not self._stop.is_set():
                start = time.perf_counter()
                assert client.get(f"/api/sessions/{self.sid}/state").status_code == 200
                self.rest.append((start, time.perf_counter() - start))
                time.sleep(0.05)

    def during(self, start: float, end: float) -> dict[str, float]:
        """Figures of the states received in [start, end] (wall time), timed by the session's
        clock t (the server's, at 1 s per s: the test process's own scheduling does not
        count): their rate, the longest gap between two, the lowest rtf; and the REST
        latencies."""
        states = np.array([s for s in self.states if start <= s[0] <= end])
        _, seq, t, rtf = states.T
        latencies = [lat for t0, lat in self.rest if start <= t0 <= end]
        return {
            "states": len(states),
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
        start = time.perf_counter()
        with pytest.raises(websockets.ConnectionClosed) as closed:
            await ws.send('{"type": "handle", "x": ' + " " * BIG + '0, "y": 0}')
            while True:
                await ws.recv()
        figures["big_closed_after_s"] = time.perf_counter() - start
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
    await asyncio.sleep(0.1)
    assert not http.get(f"/api/sessions/{sid}/state").json()["handle_active"]

    async with websockets.connect(ws_url(base, sid), max_size=None) as ws:
        await ws.recv()
        start = time.perf_counter()
        for k in range(FLOOD):
            y = center[1] - 0.04 + 0.08 * k / (FLOOD - 1)
            await ws.send(json.dumps({"type": "handle", "x": center[0], "y": y}))
        figures["flood_send_s"] = time.perf_counter() - start
        last = [center[0], center[1] + 0.04]
        deadline = time.perf_counter() + 2.0
        while http.get(f"/api/sessions/{sid}/state").json()["handle"][:2] != last:
            assert time.perf_counter() < deadline, "the last handle of a flood lands"
            await asyncio.sleep(0.01)
        figures["flood_landed_s"] = time.perf_counter() - start

        start = time.perf_counter()
        for _ in range(FLOOD):
            await ws.send('{"type": "handle", "x": NaN, "y": 0}')
        errors = 0
        while errors < FLOOD:
            errors += json.loads(await ws.recv())["type"] == "error"
        figures["bad_flood_answered_s"] = time.perf_counter() - start
    return figures


def test_abuse_of_one_socket_leaves_the_others_alone(server, http):
    abused, watched = (http.post("/api/sessions", json={}).json() for _ in range(2))
    center = abused["path"]["center"]
    with Watcher(server, watched["id"]) as watcher:
        time.sleep(1.5)
        start = time.perf_counter()
        figures = asyncio.run(_abuse(server, abused["id"], center, http))
        end = time.perf_counter()
        time.sleep(0.5)
    before = watcher.during(start - 1.2, start)
    during = watcher.during(start, end)
    print(f"\nabuse ({end - start:.1f} s): {figures}\nwatched before: {before}\nduring: {during}")
    assert during["rate_hz"] > 40, during
    assert during["max_gap_s"] < 0.25 and during["min_rtf"] > 0.9, during
    assert during["rest_requests"] > 5 and during["rest_max_s"] < 1.0, during
    assert http.get(f"/api/sessions/{abused['id']}/state").json()["rtf"] > 0.9


def test_tab_closed_mid_drag_releases_and_robot_rests(server, http):
    state = http.post("/api/sessions", json={}).json()
    sid, c = state["id"], np.array(state["path"]["center"])

    async def drag_then_drop() -> None:
        ws = await websockets.connect(ws_url(server, sid))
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
    start = time.perf_counter()
    samples = []
    while time.perf_counter() - start < 1.5:
        s = http.get(f"/api/sessions/{sid}/state").json()
        samples.append((time.perf_counter() - start, s["t"], s["handle_active"],
                        float(np.linalg.norm(s["f"])), np.array(s["x"])))  # fmt: skip
        time.sleep(0.02)
    wall, t, active, force, x = zip(*samples, strict=True)
    speed = np.linalg.norm(np.diff(np.array(x), axis=0), axis=1) / np.maximum(np.diff(t), 1e-9)
    released_at = wall[active.index(False)] if False in active else math.inf
    calm = [w for w, f in zip(wall, force, strict=True) if f < 0.05]
    resting = [w for w, v in zip(wall[1:], speed, strict=True) if v < 2e-3]
    print(f"\nreleased after {released_at:.3f} s; |f| < 0.05 N after {calm[0]:.3f} s; "
          f"EE speed < 2 mm/s after {resting[0]:.3f} s; speed at 1-1.5 s "
          f"<= {speed[np.array(wall[1:]) > 1.0].max() * 1e3:.2f} mm/s")  # fmt: skip
    assert released_at < 0.5
    assert not any(active[active.index(False) :]), "stays released"
    assert max(f for w, f in zip(wall, force, strict=True) if w > 1.0) < 0.05
    assert speed[np.array(wall[1:]) > 1.0].max() < 2e-3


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
                self.received.append(time.perf_counter())


async def _viser_abuse(url: str) -> dict[str, object]:
    """Each garbage message on a connection of its own, then floods; how each ended."""

    async def ends(ws) -> int | None:
        """The code of the close frame Viser sends; None if none within 2 s. (The closing
        itself may take Viser's close timeout, 10 s: frames it never read are queued ahead of
        the client's close frame.)"""
        deadline = time.perf_counter() + 2.0
        while ws.protocol.close_rcvd is None and time.perf_counter() < deadline:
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
            start = time.perf_counter()
            outcome[f"garbage {k}"] = await ends(ws)
            outcome[f"garbage {k} s"] = round(time.perf_counter() - start, 2)
    async with connect() as ws:
        start = time.perf_counter()
        for _ in range(FLOOD):
            await ws.send(CAMERA)
        outcome["camera flood s"] = round(time.perf_counter() - start, 3)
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
        deadline = time.perf_counter() + 20
        while len(viewer.sessions()) != 1:
            assert time.perf_counter() < deadline, "the good client's tab has a session"
            time.sleep(0.1)
        (session,) = viewer.sessions().values()
        time.sleep(1.0)
        steps_before, start = session.snapshot().steps, time.perf_counter()
        outcome = asyncio.run(_viser_abuse(url))
        end = time.perf_counter()
        steps = session.snapshot().steps - steps_before
        time.sleep(0.5)
        gaps = np.diff([t for t in good.received if start <= t <= end])
        rtf = session.snapshot().rtf
    print(f"\nviser abuse ({end - start:.1f} s): {outcome}\ngood tab: {len(gaps) + 1} "
          f"messages, longest gap {gaps.max():.3f} s; its session: {steps} steps "
          f"({steps / 1000 / (end - start):.2f} of real time), rtf {rtf:.2f}")  # fmt: skip
    assert outcome["no subprotocol"] == 1002
    for k, (_, code) in enumerate(VISER_GARBAGE):
        assert outcome[f"garbage {k}"] == code, (k, outcome)
    assert outcome["open after camera flood"]
    assert outcome["garbage flood"] == 1011
    # The good tab was never cut off: its updates kept coming, at most seconds apart on a busy
    # machine (2.0-2.3 s seen, at ~10 a second), far inside Viser's 20 s ping timeout. How
    # long the gaps are is a figure for the soak (docs/soak.md), not for this test.
    assert gaps.max() < 5.0 and len(gaps) > 2 * (end - start)
    assert steps / 1000 / (end - start) > 0.9 and rtf > 0.9
    deadline = time.perf_counter() + 10
    while len(viewer.manager.list()) > 0:  # every tab closed, the good one last
        assert time.perf_counter() < deadline, "the abusive tabs' sessions are closed"
        time.sleep(0.1)
