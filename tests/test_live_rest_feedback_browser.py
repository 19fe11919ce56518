"""The feedback display in Debian's Chromium (Playwright): it receives live updates over its
WebSocket, a pointer drag on it moves the session's hand handle (read back through REST), and a
first visit can follow its instruction through a trial's first loop."""

from __future__ import annotations

import math
import re

import httpx
import imageio.v3 as iio
import numpy as np
import pytest
from conftest import wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_feedback_page_updates_and_a_drag_moves_the_handle(app_in_thread, browser):
    base = app_in_thread.base
    http = httpx.Client(base_url=base, timeout=10)
    sid = http.post("/api/sessions", json={"mode": "standalone"}).json()["id"]
    page = browser.new_page(viewport={"width": 800, "height": 600})
    page.goto(f"{base}/feedback?session={sid}")
    page.wait_for_function("Number(document.getElementById('updates').textContent) > 0")
    start = int(page.text_content("#updates"))
    # Updates keep coming (their rate is a figure of the machine's load: docs/live.md).
    page.wait_for_function(
        f"Number(document.getElementById('updates').textContent) >= {start + 30}", timeout=60_000
    )
    assert page.text_content("#status") == "live"
    x0 = [float(v) for v in page.get_attribute("#view", "data-x").split(",")]

    center = http.get(f"/api/sessions/{sid}/state").json()["path"]["center"]
    goal = (center[0] + 0.05, center[1] - 0.02)  # 2 cm clockwise of the EE's start
    px, py = page.evaluate(f"toScreen({goal[0]}, {goal[1]})")
    page.mouse.move(400, 300)
    page.mouse.down()
    page.mouse.move(px, py, steps=5)
    state = wait_until(
        lambda: (s := http.get(f"/api/sessions/{sid}/state").json())["handle_active"]
        and np.allclose(s["handle"][:2], goal, atol=0.001) and s,
        30.0, "the drag's last handle position to reach the session",
    )  # fmt: skip
    assert state["handle"][2] == pytest.approx(center[2])
    page.wait_for_function(f"Number(document.getElementById('view').dataset.x.split(',')[1])"
                           f" < {x0[1] - 0.005}")  # fmt: skip
    page.mouse.up()
    wait_until(
        lambda: not http.get(f"/api/sessions/{sid}/state").json()["handle_active"],
        30.0, "the released handle to reach the session",
    )  # fmt: skip
    page.close()
    http.close()


LEAD = 0.6
"""How far (rad) ahead of the yellow dot the mouse is put along the circle."""
TRIAL_TIMEOUT = 120.0
"""Wall seconds the loop may take (a liveness bound)."""


def _colour(shot: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    """Mask of the pixels of `shot` within 40 of colour `rgb` in each channel."""
    return np.abs(shot[..., :3].astype(int) - np.array(rgb)).max(axis=2) < 40


def _dot(shot: np.ndarray) -> np.ndarray | None:
    """(x, y) pixel of the yellow dot (feedback.js: #ffd166, 8 px radius): the yellow pixels
    whose neighbours 3 px away are yellow too, which the 2 px trail of the same colour has not."""
    yellow = _colour(shot, (255, 209, 102))
    core = yellow.copy()
    for axis in (0, 1):
        for shift in (-3, 3):
            core &= np.roll(yellow, shift, axis=axis)
    rows, cols = np.nonzero(core)
    return np.array([cols.mean(), rows.mean()]) if len(rows) else None


def test_a_first_visit_follows_the_pages_instruction(app_in_thread, browser):
    """A new tab, as a new user sees it: the instruction under the circle says what to drag,
    which way and how often; dragging the yellow dot as it says, found by its colour on the
    screen, makes the trial's loop counter advance. The trial is started by the experimenter
    (the 3-D view's Start trial; REST here)."""
    base = app_in_thread.base
    http = httpx.Client(base_url=base, timeout=10)
    sid = http.post("/api/sessions", json={"mode": "shared"}).json()["id"]
    page = browser.new_page(viewport={"width": 800, "height": 600})
    page.goto(f"{base}/feedback?session={sid}")
    said = page.locator("#instruction-text")
    said.wait_for()
    found = re.fullmatch(
        r"Drag the yellow dot around the blue circle, (clockwise|counter-clockwise), (\d+) times\.",
        said.inner_text(),
    )
    assert found, said.inner_text()
    turn = 1.0 if found[1] == "clockwise" else -1.0  # clockwise on the screen: y grows down
    assert int(found[2]) == 4  # the trial's loops (TRIAL_LOOPS)

    shot = iio.imread(page.screenshot())
    rows, cols = np.nonzero(_colour(shot, (76, 141, 255)))  # the blue circle (#4c8dff)
    center = np.array([cols.mean(), rows.mean()])
    radius = float(np.hypot(cols - center[0], rows - center[1]).mean())
    assert radius > 50, f"the blue circle is {radius:.0f} px"

    started = http.post(f"/api/sessions/{sid}/trial", json={"action": "start"})
    assert started.status_code == 200, started.text
    page.locator("#instruction").wait_for(state="hidden")
    dot = _dot(iio.imread(page.screenshot()))
    assert dot is not None, "no yellow dot on the screen"
    page.mouse.move(*dot)
    page.mouse.down()

    def lead_or_looped() -> bool:
        if page.inner_text("#loops") != "0":
            return True
        dot = _dot(iio.imread(page.screenshot()))
        if dot is not None:
            angle = math.atan2(dot[1] - center[1], dot[0] - center[0]) + turn * LEAD
            page.mouse.move(
                center[0] + radius * math.cos(angle), center[1] + radius * math.sin(angle), steps=2
            )
        return False

    wait_until(lead_or_looped, TRIAL_TIMEOUT, "the trial's first loop, traced as the page says")
    page.mouse.up()
    assert page.is_visible("#loops") and page.inner_text("#loop-total") == "4"
    state = http.get(f"/api/sessions/{sid}/state").json()
    assert state["trial_status"] == "running" and state["loop_count"] >= 1
    http.post(f"/api/sessions/{sid}/trial", json={"action": "stop"})
    page.locator("#instruction").wait_for()  # between trials it says what to do again
    page.close()
    http.delete(f"/api/sessions/{sid}")
    http.close()
