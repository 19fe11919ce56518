"""The feedback display in Debian's Chromium (Playwright): it receives live updates over its
WebSocket, and a pointer drag on it moves the session's hand handle (read back through REST)."""

from __future__ import annotations

import httpx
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
