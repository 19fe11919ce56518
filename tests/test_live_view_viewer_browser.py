"""The Viser viewer in a real Chromium: the arm is drawn, a mouse drag of the hand handle moves
the EE, the GUI's mode switch reaches the session, tabs get their own sessions up to the cap.

A real SessionManager (cap 2, recording off), the Viewer and the FastAPI server on free
127.0.0.1 ports; what the browser did is read back over REST. Chromium renders WebGL in software
here, so waits are generous.
"""

from __future__ import annotations

import json
import threading
import time
import urllib.request
from collections.abc import Callable, Iterator

import imageio.v3 as iio
import numpy as np
import pytest
import uvicorn
from conftest import free_port

from app.live.manager import SessionManager
from app.live.rest.app import create_app
from app.live.view.scene import HANDLE_SCALE
from app.live.view.viewer import Viewer
from app.recording.recorder import Recorder
from robot.look import look

pytestmark = pytest.mark.browser

PAGE_TIMEOUT_MS = 60_000
"""How long a tab may take to show its GUI or carry out a click: software WebGL in two other
tabs can hold both cores of the test machine for tens of seconds (a click on the mode
selector ran past Playwright's default 30 s in one CI run)."""
VIEWPORT = {"width": 1280, "height": 800}
SCREENSHOT = "/tmp/pbsc_viewer.png"


def _wait(predicate: Callable[[], object], timeout: float, what: str) -> object:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def servers() -> Iterator[tuple[Viewer, str]]:
    """The viewer and the REST server's base URL, over one SessionManager."""
    recorder = Recorder(None)
    manager = SessionManager(cap=2, recorder=recorder)
    api = uvicorn.Server(
        uvicorn.Config(create_app(manager, recorder), port=free_port(), log_level="warning")
    )
    thread = threading.Thread(target=api.run, daemon=True)
    thread.start()
    _wait(lambda: api.started, 10.0, "the REST server")
    api_url = f"http://127.0.0.1:{api.config.port}"
    # the capsules: a light scene for software WebGL (the meshed look: test_look_browser.py)
    viewer = Viewer(
        manager, port=free_port(), feedback_url=f"{api_url}/feedback", drawn=look(meshes=False)
    )
    viewer.start()
    yield viewer, api_url
    viewer.stop()
    api.should_exit = True
    thread.join(timeout=5.0)
    manager.close_all()
    recorder.close()


@pytest.fixture
def viewer(servers: tuple[Viewer, str]) -> Viewer:
    return servers[0]


@pytest.fixture
def state(servers: tuple[Viewer, str]) -> Callable[[str], dict]:
    """GET /api/sessions/{id}/state."""

    def get(session_id: str) -> dict:
        url = f"{servers[1]}/api/sessions/{session_id}/state"
        with urllib.request.urlopen(url, timeout=5.0) as response:
            return json.load(response)

    return get


@pytest.fixture
def contexts(viewer: Viewer) -> Iterator[list]:
    """The browser contexts a test opens, closed after it even when it fails: a tab left open
    keeps its session, and with the cap at 2 the next tests would find the server full."""
    opened: list = []
    yield opened
    for context in opened:
        context.close()  # a no-op for a context the test closed
    _wait(lambda: not viewer.sessions(), 10.0, "the tabs' sessions to be freed")


def _open_tab(contexts: list, browser, viewer: Viewer):
    """A new browser context on the viewer; returns (context, page, client id, session)."""
    before = set(viewer.sessions())
    context = browser.new_context(viewport=VIEWPORT)
    context.set_default_timeout(PAGE_TIMEOUT_MS)  # every click and wait of the tab
    contexts.append(context)
    page = context.new_page()
    page.goto(viewer.url)
    new = _wait(lambda: set(viewer.sessions()) - before, 30.0, "the tab's session")
    (client_id,) = new
    return context, page, client_id, viewer.sessions()[client_id]


def _close_tab(viewer: Viewer, context, session) -> None:
    context.close()
    _wait(lambda: session not in viewer.manager.list(), 5.0, "the session to be freed")


def _project(camera, point: np.ndarray) -> np.ndarray:
    """Pixel (x, y) of a world point in the browser's canvas (OpenCV camera convention)."""
    w, h = camera.image_width, camera.image_height
    rotation = _rotation(np.asarray(camera.wxyz))
    p = rotation.T @ (np.asarray(point) - np.asarray(camera.position))
    focal = 0.5 * h / np.tan(0.5 * camera.fov)
    return np.array([0.5 * w + focal * p[0] / p[2], 0.5 * h + focal * p[1] / p[2]])


def _rotation(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = wxyz / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_page_shows_the_arm_and_its_session(contexts, browser, viewer: Viewer) -> None:
    context, page, client_id, session = _open_tab(contexts, browser, viewer)
    scene = viewer.tab_scene(client_id)
    assert scene is not None
    assert any(name.endswith("fr3_link7") for name in scene.arm.names)
    page.get_by_text(f"session {session.id}").wait_for()
    page.get_by_text("Law parameters").wait_for()

    def view_spread() -> bool:
        # Software WebGL: the meshes take a few seconds to arrive and render.
        shot = page.screenshot(clip={"x": 100, "y": 150, "width": 700, "height": 600})
        return iio.imread(shot)[..., :3].std() > 20.0

    _wait(view_spread, 20.0, "the 3-D view to show the arm (it looks blank)")
    page.screenshot(path=SCREENSHOT)
    _close_tab(viewer, context, session)


def test_mouse_drag_of_the_handle_moves_the_ee(contexts, browser, viewer: Viewer, state) -> None:
    context, page, client_id, session = _open_tab(contexts, browser, viewer)
    # The EE starts on the circle and the pull below is off it, where in the shared mode the
    # robot's own command weighs against the person's by their performances (in one CI run the
    # EE went 4.8 cm along the path instead); standalone follows the pull alone (v_s = v_h).
    session.set_mode("standalone")
    page.get_by_role("button", name="Top-down").click()
    client = viewer.server.get_clients()[client_id]
    _wait(lambda: abs(client.camera.fov - np.radians(25.0)) < 1e-3, 10.0, "the top-down camera")
    time.sleep(2.0)  # the camera report settles after the browser has moved it
    x0 = np.array(state(session.id)["x"])
    grab = _project(client.camera, x0 + np.array([0.6 * HANDLE_SCALE, 0.0, 0.0]))
    target = _project(client.camera, x0 + np.array([0.6 * HANDLE_SCALE + 0.04, 0.0, 0.0]))
    page.mouse.move(*grab)
    page.mouse.down()
    page.mouse.move(*target, steps=6)
    _wait(lambda: state(session.id)["handle_active"], 10.0, "the handle to be grabbed")
    time.sleep(2.0)
    held = state(session.id)
    page.mouse.up()
    pull = np.array(held["handle"]) - x0
    assert pull[0] > 0.02 and abs(pull[2]) < 1e-6, f"handle moved by {pull} from the EE"
    moved = np.array(held["x"]) - x0
    assert moved @ pull / np.linalg.norm(pull) > 0.01, f"EE moved by {moved}, pulled by {pull}"
    _wait(lambda: not state(session.id)["handle_active"], 5.0, "the handle to be released")
    _close_tab(viewer, context, session)


def test_mode_switch_in_the_gui_changes_the_sessions_mode(
    contexts, browser, viewer: Viewer, state
) -> None:
    context, page, _, session = _open_tab(contexts, browser, viewer)
    assert state(session.id)["mode"] == "shared"
    page.get_by_label("Mode", exact=True).click()
    page.get_by_role("option", name="impedance").click()
    _wait(lambda: state(session.id)["mode"] == "impedance", 10.0, "the mode to change")
    _close_tab(viewer, context, session)


def test_tabs_get_their_own_sessions_up_to_the_cap(contexts, browser, viewer: Viewer) -> None:
    first, _, id_a, a = _open_tab(contexts, browser, viewer)
    second, _, id_b, b = _open_tab(contexts, browser, viewer)
    assert id_a != id_b and a.id != b.id and a.station.robot is not b.station.robot
    a.set_handle(a.snapshot().x + np.array([0.0, 0.04, 0.0]))
    _wait(lambda: a.snapshot().x[1] > 0.005, 30.0, "session a to move")
    assert abs(b.snapshot().x[1]) < 1e-4, "session b moved with a"
    third = browser.new_context(viewport=VIEWPORT)
    contexts.append(third)
    page = third.new_page()
    page.goto(viewer.url)
    page.get_by_text("Server full").first.wait_for(timeout=PAGE_TIMEOUT_MS)
    assert len(viewer.sessions()) == 2
    third.close()
    _close_tab(viewer, first, a)
    _close_tab(viewer, second, b)
