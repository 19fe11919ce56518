"""REST and WebSocket over a real uvicorn server on a free 127.0.0.1 port.

Every endpoint, every bad-request case (each a 4xx naming the field, never a 500), the feedback
WebSocket's rate and handle messages, and full trials driven by moving the handle around the
circle in each mode, whose stored metrics equal controller.metrics recomputed from samples.csv.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import io
import json
import math
import subprocess
import sys
import threading
import time

import httpx
import numpy as np
import pytest
import websockets
from conftest import poll_json, serving, wait_until

from app.live.rest.app import WEB_ASSETS as ASSETS
from app.live.snapshot import SNAPSHOT_FIELDS
from app.recording.recorder import finite_or_none
from app.tools.harness import DemoOptions
from controller import path_from_dict
from controller.metrics import Trace, trial_metrics

CAP = 4
DEMO_OPTIONS = DemoOptions(max_sessions=CAP)
"""The module's `demo` (conftest): REST and feedback only, in its own process."""


def new_session(http, **body) -> str:
    response = http.post("/api/sessions", json=body)
    assert response.status_code == 201, response.text
    return response.json()["id"]


def test_session_endpoints(http):
    sid = new_session(http, mode="standalone")
    assert [s["id"] for s in http.get("/api/sessions").json()] == [sid]
    state = http.get(f"/api/sessions/{sid}/state").json()
    assert list(state) == list(SNAPSHOT_FIELDS) and state["trail"] is None
    assert state["mode"] == "standalone" and state["trial_status"] == "idle"
    assert len(http.get(f"/api/sessions/{sid}/state?trail=true").json()["trail"]) >= 1

    assert (
        http.post(f"/api/sessions/{sid}/mode", json={"mode": "impedance"}).json()["mode"]
        == "impedance"
    )
    params = http.post(f"/api/sessions/{sid}/params", json={"params": {"v_max": 0.1}})
    assert params.json()["params"]["v_max"] == 0.1
    names = {row["name"] for row in http.get("/api/params").json()}
    assert {"v_max", "mass", "input_threshold"} <= names

    x = np.array(state["x"])
    target = (x + [0.0, -0.02, 0.0]).tolist()
    moved = http.post(f"/api/sessions/{sid}/handle", json={"position": target}).json()
    assert moved["handle"] == target and moved["handle_active"]
    time.sleep(0.3)
    after = http.get(f"/api/sessions/{sid}/state").json()
    assert after["x"][1] < x[1] - 1e-3, "the spring pulled the EE toward the handle"
    released = http.post(f"/api/sessions/{sid}/handle", json={"release": True}).json()
    assert not released["handle_active"]

    assert http.post(f"/api/sessions/{sid}/autopilot", json={"on": True}).json()["autopilot"]
    assert not http.post(f"/api/sessions/{sid}/autopilot", json={"on": False}).json()["autopilot"]
    assert http.post(f"/api/sessions/{sid}/recover").json()["safety_ok"]
    reset = http.post(f"/api/sessions/{sid}/reset").json()
    assert np.allclose(reset["x"], reset["path"]["center"] + np.array([0.05, 0, 0]), atol=1e-3)

    started = http.post(
        f"/api/sessions/{sid}/trial", json={"action": "start", "volunteer_id": "v7", "hand":
                                            "non-dominant"},
    ).json()  # fmt: skip
    assert started["trial_status"] == "running" and started["hand"] == "non-dominant"
    stopped = http.post(f"/api/sessions/{sid}/trial", json={"action": "stop"}).json()
    assert stopped["trial_status"] == "stopped"
    trial_id = stopped["trial_id"]

    # the trial's row reaches the database with the writer's next commit (COMMIT_PERIOD): until
    # then it is not found, then running until its end is written
    def ended_trial() -> dict | None:
        found = http.get(f"/api/trials/{trial_id}")
        ended = found.status_code == 200 and found.json()["status"] != "running"
        return found.json() if ended else None

    trial = wait_until(ended_trial, 30.0, f"trial {trial_id} written as ended")
    assert trial["status"] == "stopped" and trial["volunteer_id"] == "v7"
    assert trial["mode"] == "impedance" and trial["params"]["v_max"] == 0.1
    assert trial_id in [t["id"] for t in http.get("/api/trials").json()]
    csv = http.get(f"/api/trials/{trial_id}/samples.csv")
    assert csv.headers["content-type"].startswith("text/csv")
    assert len(csv.text.splitlines()) == trial["samples"] + 1

    assert http.delete(f"/api/sessions/{sid}").status_code == 204
    assert http.get(f"/api/sessions/{sid}/state").status_code == 404
    assert http.get("/api/sessions").json() == []


def test_server_full_then_free(http):
    ids = [new_session(http) for _ in range(CAP)]
    full = http.post("/api/sessions", json={})
    assert full.status_code == 503 and "server full" in full.json()["detail"]
    http.delete(f"/api/sessions/{ids[0]}")
    new_session(http)


BAD_BODIES = [
    ("/api/sessions", {"mode": "fast"}, 422, "mode"),
    ("/api/sessions", {"autopilot": "yes"}, 422, "autopilot"),
    ("/api/sessions", {"params": {"mass": -1}}, 422, "mass"),
    ("/api/sessions", {"params": {"bogus": 1}}, 422, "bogus"),
    ("/api/sessions", {"params": {"mass": "heavy"}}, 422, "mass"),
    ("/api/sessions", {"colour": "red"}, 422, "colour"),
    ("{sid}/mode", {"mode": 3}, 422, "mode"),
    ("{sid}/mode", {}, 422, "mode"),
    ("{sid}/params", {"params": {"v_max": 5.0}}, 422, "v_max"),
    ("{sid}/params", '{"params": {"v_max": NaN}}', 422, "v_max"),
    ("{sid}/params", {"params": {"dt": 0.002}}, 422, "dt"),
    ("{sid}/handle", {"position": [5.0, 0.0, 0.5]}, 422, "position"),
    ("{sid}/handle", '{"position": [NaN, 0.0, 0.5]}', 422, "position"),
    ("{sid}/handle", '{"position": [0.5, Infinity, 0.5]}', 422, "position"),
    ("{sid}/handle", {"position": [0.5, 0.0]}, 422, "position"),
    ("{sid}/handle", {"position": "here"}, 422, "position"),
    ("{sid}/handle", {"position": [0.5, "a", 0.5]}, 422, "position"),
    ("{sid}/handle", {}, 422, "position"),
    ("{sid}/handle", {"position": [0.5, 0.0, 0.5], "release": True}, 422, "position"),
    ("{sid}/handle", "{not json", 422, "body"),
    ("{sid}/trial", {"action": "jump"}, 422, "action"),
    ("{sid}/trial", {"action": "start", "hand": "left"}, 422, "hand"),
    ("{sid}/trial", {"action": "start", "volunteer_id": ""}, 422, "volunteer_id"),
    ("{sid}/trial", {"action": "start", "volunteer_id": 12}, 422, "volunteer_id"),
    ("{sid}/trial", {"action": "stop"}, 409, "no trial is running"),
    ("{sid}/autopilot", {"on": "maybe"}, 422, "on"),
]


@pytest.mark.parametrize(("path", "body", "status", "names"), BAD_BODIES)
def test_bad_request_names_the_field(http, path, body, status, names):
    sid = new_session(http)
    url = path.replace("{sid}", f"/api/sessions/{sid}")
    if isinstance(body, str):
        response = http.post(url, content=body, headers={"content-type": "application/json"})
    else:
        response = http.post(url, json=body)
    assert response.status_code == status, response.text
    assert names in response.json()["detail"]


def test_refused_during_a_trial(http):
    sid = new_session(http)
    http.post(f"/api/sessions/{sid}/trial", json={"action": "start"})
    again = http.post(f"/api/sessions/{sid}/trial", json={"action": "start"})
    assert again.status_code == 409 and "running" in again.json()["detail"]
    mode = http.post(f"/api/sessions/{sid}/mode", json={"mode": "impedance"})
    assert mode.status_code == 409 and "mode" in mode.json()["detail"]
    params = http.post(f"/api/sessions/{sid}/params", json={"params": {"v_max": 0.1}})
    assert params.status_code == 409 and "params" in params.json()["detail"]


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/api/sessions/nope/state"),
        ("POST", "/api/sessions/nope/recover"),
        ("POST", "/api/sessions/nope/reset"),
        ("DELETE", "/api/sessions/nope"),
        ("GET", "/api/trials/999999"),
        ("GET", "/api/trials/999999/samples.csv"),
    ],
)
def test_unknown_ids_are_404(http, method, path):
    response = http.request(method, path)
    assert response.status_code == 404
    assert "nope" in response.json()["detail"] or "999999" in response.json()["detail"]


@pytest.mark.parametrize("path", ["/api/trials/abc", "/api/trials/0", "/api/trials/1.5"])
def test_bad_trial_id_is_422(http, path):
    response = http.get(path)
    assert response.status_code == 422 and "trial_id" in response.json()["detail"]


def test_the_servers_own_address_leads_to_the_feedback_page(app_in_thread):
    """A lab visitor opens http://127.0.0.1:8000/: the feedback page, its query kept (without
    a session the page says where to get one); the API's documentation stays at /docs."""
    page = (ASSETS / "feedback.html").read_text()
    with httpx.Client(base_url=app_in_thread.base, timeout=10) as client:
        moved = client.get("/")
        assert moved.status_code == 307 and moved.headers["location"] == "/feedback"
        assert client.get("/?session=s1").headers["location"] == "/feedback?session=s1"
        shown = client.get("/", follow_redirects=True)
        assert shown.status_code == 200 and shown.text == page
        assert str(shown.url) == f"{app_in_thread.base}/feedback"
        assert "/openapi.json" in client.get("/docs").text


def test_the_servers_own_address_keeps_the_token_on_the_way_to_the_feedback_page(tmp_path):
    from app.live.manager import SessionManager
    from app.live.rest.app import create_app
    from app.recording.recorder import Recorder

    recorder = Recorder(tmp_path / "pbsc.sqlite3")
    manager = SessionManager(1, recorder)
    try:
        with serving(create_app(manager, recorder, token="T0ken")) as base:
            with httpx.Client(base_url=base, timeout=10) as client:
                shown = client.get("/", params={"token": "T0ken"}, follow_redirects=True)
                assert shown.status_code == 200 and "<canvas" in shown.text
                assert client.get("/", follow_redirects=True).status_code == 401
    finally:
        manager.close_all()
        recorder.close()


def test_reads_answer_while_every_worker_waits_on_a_command(app_in_thread):
    """The reads run on the event loop, not in the threadpool (app.live.rest.sessions): with
    every worker thread waiting on commands to a session whose lock is held, its state, the
    sessions' list and the parameters still answer; the commands then answer too."""
    import anyio
    from anyio import to_thread

    async def default_workers() -> int:  # the default of every event loop, the server's too
        return int(to_thread.current_default_thread_limiter().total_tokens)

    with httpx.Client(base_url=app_in_thread.base, timeout=30) as client:
        sid = client.post("/api/sessions", json={}).json()["id"]
        lock = app_in_thread.manager.get(sid)._lock  # held as a long step would hold it
        workers = anyio.run(default_workers)
        commands = workers + 4  # the last ones queue for a worker
        lock.acquire()
        held = True
        try:
            with concurrent.futures.ThreadPoolExecutor(commands) as pool:
                posts = [
                    pool.submit(client.post, f"/api/sessions/{sid}/mode", json={"mode": "shared"})
                    for _ in range(commands)
                ]
                wait_until(lambda: lock.waiters[0] >= workers, 20.0, "the workers waiting")
                with httpx.Client(base_url=app_in_thread.base, timeout=5) as reader:
                    state = reader.get(f"/api/sessions/{sid}/state")
                    assert state.status_code == 200 and state.json()["id"] == sid
                    assert [s["id"] for s in reader.get("/api/sessions").json()] == [sid]
                    assert reader.get("/api/params").status_code == 200
                assert not any(post.done() for post in posts)
                lock.release()
                held = False
                assert [post.result().status_code for post in posts] == [200] * commands
        finally:
            if held:
                lock.release()
            client.delete(f"/api/sessions/{sid}")


def test_openapi_documents_the_api(http):
    spec = http.get("/openapi.json").json()
    assert {"/api/sessions", "/api/sessions/{session_id}/handle", "/api/trials/{trial_id}"} <= set(
        spec["paths"]
    )
    handle = spec["components"]["schemas"]["HandleBody"]["properties"]["position"]
    assert "description" in handle


def test_websocket_streams_and_moves_the_handle(http, demo):
    base = demo.base
    sid = new_session(http)
    url = base.replace("http", "ws") + f"/ws/sessions/{sid}"

    async def talk():
        async with websockets.connect(url) as ws:
            hello = json.loads(await ws.recv())
            assert hello["type"] == "hello" and hello["path"]["radius"] == 0.05
            states: list[float] = []
            while len(states) < 30:
                message = json.loads(await ws.recv())
                if message["type"] == "state":
                    states.append(message["t"])
            center = hello["path"]["center"]
            await ws.send(json.dumps({"type": "handle", "x": center[0], "y": center[1] + 0.03}))
            await ws.send('{"type": "handle", "x": NaN, "y": 0}')
            while (message := json.loads(await ws.recv()))["type"] != "error":
                pass
            return states, center, message["message"]

    states, center, error = asyncio.run(talk())
    assert np.all(np.diff(states) >= 0) and states[-1] > states[0], "the stream follows the loop"
    assert error.startswith("x:")
    # The page's socket closed: its handle was released; it was at the sent position before.
    state = http.get(f"/api/sessions/{sid}/state").json()
    assert not state["handle_active"]

    async def unknown():
        async with websockets.connect(base.replace("http", "ws") + "/ws/sessions/nope") as ws:
            await ws.recv()
            with pytest.raises(websockets.ConnectionClosed) as closed:
                await ws.recv()
            return closed.value.rcvd.code

    assert asyncio.run(unknown()) == 4404


def drive_around_circle(base: str, sid: str, lead: float = 0.03, timeout: float = 180.0) -> dict:
    """Move the handle `lead` m ahead of the EE along the circle every ~20 ms until the trial
    ends (as a person tracing it would); return the last state.

    The pace is the round trips': the EE stops when it reaches a handle not yet moved on, so a
    slow machine makes the trial longer, not wrong. `timeout` bounds liveness, not speed."""
    with httpx.Client(base_url=base, timeout=10) as http:
        state = http.get(f"/api/sessions/{sid}/state").json()
        path = state["path"]
        c, radius = np.array(path["center"]), path["radius"]
        ahead = lead / radius
        last = [state]

        def lead_or_ended() -> dict | None:
            """The state once the trial has ended; else the handle moved on, and None."""
            if last[0]["trial_status"] != "running":
                return last[0]
            x = np.array(last[0]["x"])
            theta = math.atan2(x[1] - c[1], x[0] - c[0]) - ahead  # clockwise: angle decreases
            target = c + radius * np.array([math.cos(theta), math.sin(theta), 0.0])
            last[0] = http.post(
                f"/api/sessions/{sid}/handle", json={"position": target.tolist()}
            ).json()
            return None

        ended = wait_until(lead_or_ended, timeout, "the traced trial to end", period=0.02)
        http.post(f"/api/sessions/{sid}/handle", json={"release": True})
        return ended


def recomputed_metrics(csv_text: str, path: dict) -> dict:
    """controller.metrics on the samples.csv columns, by header name."""
    header = csv_text.split("\n", 1)[0].split(",")
    data = np.loadtxt(io.StringIO(csv_text), delimiter=",", skiprows=1, ndmin=2)
    col = {name: data[:, i] for i, name in enumerate(header)}

    def vec(name):
        return np.column_stack([col[f"{name}{axis}"] for axis in "xyz"])

    factor_names = [n for n in header if n.split("_")[0] in ("h", "r", "s", "exec")]
    factor_names = [n for n in factor_names if n.endswith(("smoothness", "directness"))]
    trace = Trace(
        t=col["t"], x=vec("x"), f=vec("f"), v_h=vec("v_h"), v_s=vec("v_s"), eta_h=col["eta_h"],
        eta_r=col["eta_r"], eta_s=col["eta_s"], eta_exec=col["eta_exec"],
        factors={name: col[name] for name in factor_names},
    )  # fmt: skip
    return finite_or_none(trial_metrics(trace, path_from_dict(path)).as_dict())


@pytest.mark.slow
def test_full_trials_in_every_mode(http, demo):
    """Three handle-driven trials (one per mode) and an autopilot one, concurrently."""
    base = demo.base
    runs = {}
    for mode in ("standalone", "shared", "impedance"):
        sid = new_session(http, mode=mode)
        http.post(f"/api/sessions/{sid}/trial", json={"action": "start", "volunteer_id": mode})
        runs[mode] = sid
    autopilot = new_session(http, mode="shared", autopilot=True)
    http.post(f"/api/sessions/{autopilot}/trial", json={"action": "start"})
    threads, last = [], {}
    for mode, sid in runs.items():
        thread = threading.Thread(
            target=lambda m=mode, s=sid: last.__setitem__(m, drive_around_circle(base, s))
        )
        thread.start()
        threads.append(thread)
    for thread in threads:
        thread.join()
    runs["autopilot"] = autopilot
    for mode, sid in runs.items():
        state = poll_json(
            http, f"/api/sessions/{sid}/state", lambda s: s["metrics"] is not None, 60.0,
            f"{mode}: the trial's metrics",
        )  # fmt: skip
        assert state["trial_status"] == "completed" and state["loop_count"] == 4, mode
        trial = http.get(f"/api/trials/{state['trial_id']}").json()
        assert trial["status"] == "completed"
        # Paced by the wall clock: never ahead of it (behind it on a loaded machine is allowed).
        assert state["trial_time"] / (trial["ended_at"] - trial["started_at"]) < 1.02
        assert trial["metrics"]["complete"] and trial["metrics"]["loops_completed"] == 4
        csv = http.get(f"/api/trials/{trial['id']}/samples.csv").text
        assert trial["metrics"] == recomputed_metrics(csv, trial["path"]), mode
        assert trial["metrics"] == state["metrics"]


@pytest.mark.parametrize(
    ("model", "message"),
    [("nope.xml", "does not exist"), ("empty.xml", "lacks the hinge joint(s) fr3_joint1")],
)
def test_a_bad_model_stops_the_demo_at_start_with_a_message(tmp_path, model, message):
    (tmp_path / "empty.xml").write_text("<mujoco><worldbody/></mujoco>")
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "demo", "--no-viewer", "--model",
         str(tmp_path / model), "--data", str(tmp_path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert f"pbsc demo: --model {tmp_path / model}: " in result.stderr and message in result.stderr
