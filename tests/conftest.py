"""Shared fixtures: a real `pbsc demo` server in its own process (app.tools.harness), the app
served in a thread, Debian's Chromium through Playwright, and the one wait of every test."""

from __future__ import annotations

import contextlib
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest

from app.live.demo import DB_NAME
from app.tools.harness import DemoOptions, start_demo, stop_demo

T = TypeVar("T")

CHROMIUM = "/usr/bin/chromium"
"""Debian's Chromium (`apt-get install -y chromium`); Playwright's own download does not work
offline."""
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
"""Headless on a machine without a GPU: Viser's 3-D view renders in software WebGL."""
PAGE_TIMEOUT_MS = 120_000
"""How long a Viser tab may take to show its GUI or carry out a click: software WebGL in two
other tabs can hold both cores of the test machine for tens of seconds (a click on the mode
selector ran past Playwright's default 30 s in one CI run, and a third tab's "Server full" past
60 s in another, on a slow day: that whole run took 24 min against 17). A liveness bound."""
VIEWPORT = {"width": 1280, "height": 800}
"""The Viser tabs' size (px)."""
FIXED_DPR = "/?fixedDpr=1"
"""Viser's URL parameter that holds the 3-D view's device-pixel ratio at 1, for the tests
that compare screenshots. Without it Viser's client lowers the ratio by itself (App.tsx's
AdaptiveDprMonitor: 1 -> 0.875 -> 0.75, once it has counted 10 runs of 250 ms of frames below
38 FPS; software WebGL draws 4) at a moment that depends on the machine's speed, and the whole
view is drawn again at the new resolution: in one measured run it stepped between the shots
with and without the label and changed 708 pixels of edges and grid lines from x 9 to the
bottom of the window besides the label's, 2477 in all, as in the fresh-clone CI failure."""
CANVAS_AT_DPR_1 = """() => { const c = document.querySelector('canvas[data-engine]');
  return c.width === c.clientWidth && c.height === c.clientHeight; }"""
"""JS: whether the 3-D view's canvas is drawn at a device-pixel ratio of 1."""


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Chromium through Playwright, one per test module; skips, saying why, without either."""
    playwright = pytest.importorskip("playwright.sync_api")
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install -y chromium)")
    with playwright.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


def wait_until(predicate: Callable[[], T], timeout: float, what: str, period: float = 0.05) -> T:
    """Call `predicate` every `period` s until it returns something truthy, and return that.

    `timeout` (s, time.monotonic) is a liveness bound, not a speed target: it only turns a hang
    into a failure, so it is set far beyond what the wait takes on a loaded machine. Past it,
    TimeoutError (an AssertionError too, a failed test) saying `what` was awaited. A predicate
    may act as well as look (move the mouse one step, then say whether the trial ended)."""
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            raise WaitTimeout(f"{what}: not within {timeout} s (a liveness bound)")
        time.sleep(period)
    return value


@pytest.fixture
def slots() -> Iterator[Any]:
    """A segment of 4 snapshot slots (app.live.transport.shared), removed after the test."""
    from app.live.transport.shared import SnapshotSlots

    made = SnapshotSlots.create(4)
    yield made
    made.close()
    made.unlink()


class Texts:
    """What a snapshot writer sends (app.live.transport.shared), kept as the servers' listener
    would."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, int, dict[str, Any]]] = []

    def __call__(self, session_id: str, version: int, values: dict[str, Any]) -> None:
        self.sent.append((session_id, version, values))

    def give(self, reader: Any, session_id: str | None = None) -> None:
        """Every text sent (of `session_id` only, if given) to `reader`."""
        for sent_by, version, values in self.sent:
            if session_id in (None, sent_by):
                reader.offer_texts(version, values)


class WaitTimeout(TimeoutError, AssertionError):
    """What `wait_until` waited for did not come within its liveness bound."""


def fill_to_cap(manager: Any) -> tuple[Any, Any]:
    """A viewer and a headless session of `manager` (an in-process SessionManager or a
    RemoteManager, cap 2), the next one refused as "server full": (viewer, headless)."""
    from app.live.manager import ServerFull

    sessions = manager.create("viewer"), manager.create("headless")
    with pytest.raises(ServerFull, match="server full"):
        manager.create("viewer")
    return sessions


def poll_json(
    http: httpx.Client, url: str, done: Callable[[Any], bool], timeout: float, what: str
) -> Any:
    """GET `url` until its JSON body satisfies `done`, and return that body (`wait_until`)."""

    def body() -> Any:
        got = http.get(url).json()
        return got if done(got) else None

    return wait_until(body, timeout, what)


@contextlib.contextmanager
def serving(app: Any) -> Iterator[str]:
    """`app` (ASGI) served by uvicorn in a thread on a free 127.0.0.1 port: its base URL."""
    import uvicorn

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    wait_until(lambda: server.started, 30.0, "uvicorn serving the app")
    try:
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"
    finally:
        server.should_exit = True
        thread.join(timeout=5)


@dataclass
class ServedApp:
    """The app (REST and the feedback page) served in a thread over a SessionManager of its
    own."""

    base: str
    """Base URL."""
    manager: Any
    """Its app.live.manager.SessionManager."""
    db: Path | None
    """Its database (None: recording off)."""


@contextlib.contextmanager
def served_app(db: Path | None, cap: int = 2) -> Iterator[ServedApp]:
    """The app over a SessionManager of `cap` sessions recording to `db`, served by `serving`;
    on leaving, every session closed and the recorder too."""
    from app.live.manager import SessionManager
    from app.live.rest.app import create_app
    from app.recording.recorder import Recorder

    recorder = Recorder(db)
    manager = SessionManager(cap, recorder)
    try:
        with serving(create_app(manager, recorder)) as base:
            yield ServedApp(base, manager, db)
    finally:
        manager.close_all()
        recorder.close()


@pytest.fixture(scope="module")
def app_in_thread(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServedApp]:
    """`served_app` for the module, cap 2, recording to a fresh database."""
    with served_app(tmp_path_factory.mktemp("data") / DB_NAME) as served:
        yield served


@dataclass
class Demo:
    """A `pbsc demo --no-viewer` started by `running_demo`."""

    base: str
    """Base URL of REST and the feedback page."""
    data: Path
    """Folder of its database."""
    output: str = ""
    """What it printed, once it has stopped."""

    @property
    def db(self) -> Path:
        return self.data / DB_NAME


@contextlib.contextmanager
def running_demo(data: Path, options: DemoOptions | None = None) -> Iterator[Demo]:
    """`pbsc demo --no-viewer` with `options`, its database under `data`, for a `with` block;
    on leaving it, SIGINT, and the server must stop cleanly (exit status 0). A failure inside
    the block carries what the server printed."""
    started = start_demo(replace(options or DemoOptions(), data=data, no_viewer=True))
    demo = Demo(started.base, data)
    failure: BaseException | None = None
    try:
        yield demo
    except BaseException as error:
        failure = error
        raise
    finally:
        stop_demo(started.process, signal.SIGINT, 20.0)
        demo.output = started.process.communicate()[0]
        if failure is not None:
            failure.add_note(f"what the demo printed:\n{demo.output}")
    assert started.process.returncode == 0, demo.output


@pytest.fixture(scope="module")
def demo(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Demo]:
    """`running_demo` for the module, with the module's DEMO_OPTIONS (a DemoOptions; none
    given: the demo's defaults)."""
    options = getattr(request.module, "DEMO_OPTIONS", None)
    with running_demo(tmp_path_factory.mktemp("data"), options) as running:
        yield running


@pytest.fixture
def http(demo: Demo) -> Iterator[httpx.Client]:
    """A client of the module's `demo` that deletes every session after the test."""
    with httpx.Client(base_url=demo.base, timeout=10) as client:
        yield client
        for session in client.get("/api/sessions").json():
            client.delete(f"/api/sessions/{session['id']}")
