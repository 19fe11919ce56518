"""The Viser viewer in a real Chromium: the arm is drawn, a mouse drag of the hand handle moves
the EE, the GUI's mode switch reaches the session, tabs get their own sessions up to the cap.

A real SessionManager (cap 2, recording off), the Viewer and the FastAPI server on free
127.0.0.1 ports; what the browser did is read back over REST. Chromium renders WebGL in software
here, so waits are generous.
"""

from __future__ import annotations

import json
import time
import urllib.request
from collections.abc import Callable, Iterator

import imageio.v3 as iio
import numpy as np
import pytest
from conftest import (
    CANVAS_AT_DPR_1,
    FIXED_DPR,
    PAGE_TIMEOUT_MS,
    VIEWPORT,
    ServedApp,
    WaitTimeout,
    served_app,
    wait_until,
)

from app.live.protocol.registry import Study
from app.live.view.scene import HANDLE_SCALE
from app.live.view.viewer import Viewer
from app.tools.harness import free_port
from robot.look import look

GUI_WAIT = PAGE_TIMEOUT_MS / 1000
"""Liveness bound (s) of what a tab's click, drag or close sets off: the GUI's own bound."""

pytestmark = [pytest.mark.browser, pytest.mark.slow]

SCREENSHOT = "/tmp/pbsc_viewer.png"
CHANGED = 40
"""A pixel has changed between two screenshots when a channel differs by more than this."""
LABEL_AT = 60
"""Pixels from the hand handle's projection within which its label's bottom-left corner (its
anchor) must be drawn; measured 17 px (the label sits 2 cm above the handle)."""


@pytest.fixture(scope="module")
def viewer_and_app() -> Iterator[tuple[Viewer, ServedApp]]:
    """The viewer and the app served in a thread (REST, feedback), over one SessionManager
    (cap 2, recording off)."""
    with served_app(None) as app:
        # the capsules: a light scene for software WebGL (the meshed look:
        # test_robot_look_browser.py)
        viewer = Viewer(
            app.manager, port=free_port(), feedback_url=f"{app.base}/feedback",
            drawn=look(meshes=False), study=Study(app.manager.recorder),
        )  # fmt: skip
        viewer.start()
        yield viewer, app
        viewer.stop()


@pytest.fixture
def viewer(viewer_and_app: tuple[Viewer, ServedApp]) -> Viewer:
    return viewer_and_app[0]


@pytest.fixture
def state(viewer_and_app: tuple[Viewer, ServedApp]) -> Callable[[str], dict]:
    """GET /api/sessions/{id}/state."""

    def get(session_id: str) -> dict:
        url = f"{viewer_and_app[1].base}/api/sessions/{session_id}/state"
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
    wait_until(lambda: not viewer.sessions(), GUI_WAIT, "the tabs' sessions to be freed")


def _open_tab(contexts: list, browser, viewer: Viewer, viewport: dict = VIEWPORT, query: str = ""):
    """A new browser context on the viewer (its URL followed by `query`); returns (context,
    page, client id, session)."""
    before = set(viewer.sessions())
    context = browser.new_context(viewport=viewport)
    context.set_default_timeout(PAGE_TIMEOUT_MS)  # every click and wait of the tab
    contexts.append(context)
    page = context.new_page()
    page.goto(viewer.url + query)
    new = wait_until(lambda: set(viewer.sessions()) - before, 30.0, "the tab's session")
    (client_id,) = new
    return context, page, client_id, viewer.sessions()[client_id]


def _close_tab(viewer: Viewer, context, session) -> None:
    context.close()
    wait_until(lambda: session not in viewer.manager.list(), GUI_WAIT, "the session to be freed")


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

    wait_until(view_spread, 20.0, "the 3-D view to show the arm (it looks blank)")
    page.screenshot(path=SCREENSHOT)
    _close_tab(viewer, context, session)


FOLDERS = ("Control", "Trial", "Study", "Path", "Feedback display", "Law parameters", "Live")
"""The GUI's folders, top to bottom."""
FIRST_VISIT = {"width": 1400, "height": 900}
"""A laptop's browser window (CSS px), where every folder's header must show."""
HEADER_SHOWN = """e => {
  const r = e.getBoundingClientRect();
  const hit = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
  return r.bottom <= innerHeight && !!hit && (e.contains(hit) || hit === e.parentElement);
}"""
"""JS: whether an element is in the window and on top where it is (not clipped by the GUI
panel's scrolling, nor covered)."""
SEEN = 0.6
"""Share of the circle that must be seen from the first camera (about 80 % is)."""


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mask of the pixels that differ between two screenshots (CHANGED)."""
    return np.abs(a - b).max(axis=2) > CHANGED


def _settled(page, changed_from: np.ndarray | None = None) -> np.ndarray:
    """RGB pixels of the page once it has stopped changing (two screenshots 0.5 s apart with no
    pixel changed), and, given `changed_from`, differs from it (what was changed has arrived).

    No pixel, not a small mean difference: the label's own appearance (1748 pixels changed, by
    152 on average) moves the mean over the window by only 0.21, so the former bound (mean
    < 0.3) took a view still changing in up to ~2500 such pixels for a still one. Settled, the
    view's screenshots are identical (measured: every pair of dozens, idle and with both cores
    busy), except when Viser lowers its resolution (FIXED_DPR)."""
    shots: list[np.ndarray] = []

    def still() -> bool:
        shots[:] = [*shots[-1:], iio.imread(page.screenshot())[..., :3].astype(int)]
        if changed_from is not None and _changed(shots[-1], changed_from).sum() < 20:
            return False
        return len(shots) == 2 and not _changed(shots[1], shots[0]).any()

    try:
        wait_until(still, GUI_WAIT, "the 3-D view to show the change and settle", 0.5)
    except WaitTimeout as timeout:  # say what kept changing
        moving = _changed(shots[-1], shots[0])
        rows, cols = np.nonzero(moving)
        where = f" in x {cols.min()}-{cols.max()}, y {rows.min()}-{rows.max()}" if len(rows) else ""
        raise WaitTimeout(f"{timeout}; the last two shots: {len(rows)} px changed{where}") from None
    return shots[-1]


def _seen_share(camera, points: np.ndarray, shown: np.ndarray, hidden: np.ndarray) -> float:
    """Share of `points` (world m) whose pixel, within 2 px, differs between two screenshots
    with and without what is drawn there."""
    differs = _changed(shown, hidden)
    seen = []
    for x, y in (np.rint(_project(camera, p)).astype(int) for p in points):
        seen.append(bool(differs[max(0, y - 2) : y + 3, max(0, x - 2) : x + 3].any()))
    return float(np.mean(seen))


def test_a_first_visit_sees_the_task_and_every_folder(contexts, browser, viewer: Viewer) -> None:
    """At 1400x900: the how-to text and every folder's header show without scrolling; from the
    first camera the blue circle is mostly seen (through the translucent forearm) and the hand
    handle's label is drawn over the arm."""
    context, page, client_id, session = _open_tab(contexts, browser, viewer, FIRST_VISIT, FIXED_DPR)
    page.get_by_text("Law parameters").wait_for()
    assert page.get_by_text("How to").first.is_visible()
    for name in FOLDERS:
        header = page.get_by_text(name, exact=True).first
        shown = header.evaluate(HEADER_SHOWN)
        assert shown, f"the {name} folder's header is not in the 1400x900 window"

    page.add_style_tag(content="#webgl-software-rendering { display: none }")
    scene = viewer.tab_scene(client_id)
    camera = viewer.server.get_clients()[client_id].camera
    with_all = _settled(page)
    scene.path_node.visible = False
    without_path = _settled(page, with_all)
    scene.path_node.visible = True
    path = session.path
    ring = np.array([path.point(s) for s in np.linspace(0.0, 1.0, 120, endpoint=False)])
    share = _seen_share(camera, ring, with_all, without_path)
    assert share >= SEEN, f"only {share:.0%} of the circle is seen from the first camera"

    # The label: what hiding it changes; showing it again must give back the shot with it, so
    # that nothing else changed meanwhile (the view's resolution did, before FIXED_DPR).
    shown = _settled(page, without_path)
    scene.handle_label.visible = False
    hidden = _settled(page, shown)
    scene.handle_label.visible = True
    again = _settled(page, hidden)
    assert page.evaluate(CANVAS_AT_DPR_1), "the 3-D view is not drawn at FIXED_DPR"
    other = _changed(shown, again)
    rows, cols = np.nonzero(other)
    assert not other.any(), (
        f"{other.sum()} pixels changed besides the label, in x {cols.min()}-{cols.max()}, "
        f"y {rows.min()}-{rows.max()}"
    )
    label = _changed(shown, hidden)
    assert label.sum() > 100, "the hand handle's label is not seen"
    rows, cols = np.nonzero(label)
    at = _project(camera, session.snapshot().handle)
    corner = np.hypot(cols.min() - at[0], rows.max() - at[1])
    assert corner < LABEL_AT, (
        f"the label's bottom-left corner ({cols.min()}, {rows.max()}) is {corner:.0f} px from "
        f"the handle's projection {np.round(at)}"
    )
    _close_tab(viewer, context, session)


def test_mouse_drag_of_the_handle_moves_the_ee(contexts, browser, viewer: Viewer, state) -> None:
    context, page, client_id, session = _open_tab(contexts, browser, viewer)
    # The EE starts on the circle and the pull below is off it, where in the shared mode the
    # robot's own command weighs against the person's by their performances (in one CI run the
    # EE went 4.8 cm along the path instead); standalone follows the pull alone (v_s = v_h).
    session.set_mode("standalone")
    page.get_by_role("button", name="Top-down").click()
    client = viewer.server.get_clients()[client_id]
    wait_until(
        lambda: abs(client.camera.fov - np.radians(25.0)) < 1e-3, GUI_WAIT, "the top-down camera"
    )
    time.sleep(2.0)  # the camera report settles after the browser has moved it
    x0 = np.array(state(session.id)["x"])
    grab = _project(client.camera, x0 + np.array([0.6 * HANDLE_SCALE, 0.0, 0.0]))
    target = _project(client.camera, x0 + np.array([0.6 * HANDLE_SCALE + 0.04, 0.0, 0.0]))
    page.mouse.move(*grab)
    page.mouse.down()
    page.mouse.move(*target, steps=6)
    wait_until(lambda: state(session.id)["handle_active"], GUI_WAIT, "the handle to be grabbed")
    time.sleep(2.0)
    held = state(session.id)
    page.mouse.up()
    pull = np.array(held["handle"]) - x0
    assert pull[0] > 0.02 and abs(pull[2]) < 1e-6, f"handle moved by {pull} from the EE"
    moved = np.array(held["x"]) - x0
    assert moved @ pull / np.linalg.norm(pull) > 0.01, f"EE moved by {moved}, pulled by {pull}"
    wait_until(lambda: not state(session.id)["handle_active"], GUI_WAIT, "the handle released")
    _close_tab(viewer, context, session)


def test_mode_switch_in_the_gui_changes_the_sessions_mode(
    contexts, browser, viewer: Viewer, state
) -> None:
    context, page, _, session = _open_tab(contexts, browser, viewer)
    assert state(session.id)["mode"] == "shared"
    page.get_by_label("Mode", exact=True).click()
    page.get_by_role("option", name="impedance").click()
    wait_until(lambda: state(session.id)["mode"] == "impedance", GUI_WAIT, "the mode to change")
    _close_tab(viewer, context, session)


def test_tabs_get_their_own_sessions_up_to_the_cap(contexts, browser, viewer: Viewer) -> None:
    first, _, id_a, a = _open_tab(contexts, browser, viewer)
    second, _, id_b, b = _open_tab(contexts, browser, viewer)
    assert id_a != id_b and a.id != b.id and a.station.robot is not b.station.robot
    a.set_handle(a.snapshot().x + np.array([0.0, 0.04, 0.0]))
    wait_until(lambda: a.snapshot().x[1] > 0.005, 30.0, "session a to move")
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
