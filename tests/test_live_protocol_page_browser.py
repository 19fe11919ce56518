"""The participant's protocol page in Debian's Chromium (Playwright), step by step without the
tracing (tests/test_live_protocol_run_browser.py runs the whole protocol by mouse): the corner
shows the protocol's trial, never a database id or a counter; the step text lies off the circle;
the rest countdown is one line; the end questionnaire is a page of its own that no text
overlaps, at a laptop's 1280x800 and a phone's 390x844, with dark selects, TLX scales that start
unanswered (a click at their middle answers them) and grouped by mode, and what is missing
named as its rows are.
"""

from __future__ import annotations

import re
from contextlib import closing

import httpx
import imageio.v3 as iio
import numpy as np
import pytest
from conftest import wait_until
from page_layout import fits_the_width, overlaps, text_boxes

from app.loop.conditions import assign
from app.recording.participants import ParticipantStore
from app.recording.protocol_schema import ProtocolTrialRow
from controller.params import MODES

pytestmark = [pytest.mark.browser, pytest.mark.slow]

SIZES = ({"width": 1280, "height": 800}, {"width": 390, "height": 844})
"""A laptop's window and a phone's (CSS px)."""
THUMB = np.array([76, 141, 255])
"""The TLX sliders' thumb colour (feedback.css)."""
UNANSWERED = 21
"""The end questionnaire's items: 3 ranks and 6 TLX items for each of 3 labels."""


@pytest.fixture
def http(app_in_thread):
    """A client of the app that deletes its sessions after the test (the cap is 2)."""
    with httpx.Client(base_url=app_in_thread.base, timeout=10) as client:
        yield client
        for session in client.get("/api/sessions").json():
            client.delete(f"/api/sessions/{session['id']}")


def _begin(http, loops: int = 2, rest: float = 30.0) -> tuple[dict, str]:
    """A new participant and their protocol on a new session: (participant, session id)."""
    participant = http.post("/api/participants", json={"loops": loops, "rest": rest}).json()
    sid = http.post("/api/sessions", json={"mode": "shared"}).json()["id"]
    began = http.post(f"/api/participants/{participant['id']}/protocol", json={"session_id": sid})
    assert began.status_code == 201, began.text
    return participant, sid


def _at_the_questionnaire(http, db) -> str:
    """A session whose protocol is at the end questionnaire: a participant whose six trials are
    stored as done (rows of protocol_trials; their trials are not run, their ids unused), begun
    on a new session, resumes there. The session id."""
    participant = http.post("/api/participants", json={"loops": 2, "rest": 1.0}).json()
    pid = participant["id"]
    with closing(ParticipantStore(db)) as store:
        for c in assign(pid, participant["seed"]).conditions:
            store.add_trial(ProtocolTrialRow(
                100_000 * pid + c.position, pid, c.position, c.hand, c.mode, c.label,
                "complete", 0,
            ))  # fmt: skip
    sid = http.post("/api/sessions", json={"mode": "shared"}).json()["id"]
    began = http.post(f"/api/participants/{pid}/protocol", json={"session_id": sid})
    assert began.status_code == 201 and began.json()["participant"]["step"] == "final"
    return sid


def _thumb_pixels(slider) -> int:
    """Pixels of a slider's thumb colour (feedback.css: #4c8dff) in a screenshot of it."""
    pixels = iio.imread(slider.screenshot())[..., :3].astype(int)
    return int((np.abs(pixels - THUMB).max(axis=2) < 40).sum())


def _no_overlap(page, where: str) -> None:
    boxes = text_boxes(page)
    assert boxes, f"{where}: no visible text"
    assert not overlaps(boxes), f"{where}: overlapping text boxes {overlaps(boxes)[:5]}"
    assert fits_the_width(page), f"{where}: the page is wider than the window"


def test_the_participants_page_shows_the_protocols_trial_and_no_ids(app_in_thread, browser, http):
    # A trial outside the protocol first, so that the database's trial ids (2, ...) are not the
    # protocol's positions (1, ...).
    warmup = http.post("/api/sessions", json={"mode": "shared"}).json()["id"]
    http.post(f"/api/sessions/{warmup}/trial", json={"action": "start", "volunteer_id": "w"})
    http.post(f"/api/sessions/{warmup}/trial", json={"action": "stop"})
    http.delete(f"/api/sessions/{warmup}")
    participant, sid = _begin(http)
    page = browser.new_page(viewport={"width": 960, "height": 720})
    page.goto(f"{app_in_thread.base}/feedback?session={sid}")
    page.locator("#start").wait_for()
    page.wait_for_function("Number(document.getElementById('updates').textContent) > 3")
    corner = page.inner_text("#hud")
    assert re.fullmatch(r"trial 1 of 6 · mode [ABC]", corner.strip()), corner
    assert not page.is_visible("#updates") and not page.is_visible("#instruction")
    _no_overlap(page, "ready")

    page.click("#start")
    state = wait_until(
        lambda: (s := http.get(f"/api/sessions/{sid}/state").json())["trial_status"] == "running"
        and s, 30.0, "the protocol's first trial to run",
    )  # fmt: skip
    assert state["trial_id"] >= 2
    page.wait_for_function("document.getElementById('loops').offsetParent !== null")
    corner = page.inner_text("#hud")
    assert f"trial {state['trial_id']}" not in corner and "trial 1 of 6" in corner, corner
    assert "loop 0/2" in corner
    _no_overlap(page, "running")

    # The trial stopped short (kept, incomplete): the comfort question, off the circle.
    http.post(f"/api/sessions/{sid}/trial", json={"action": "stop"})
    page.locator("[data-comfort='4']").wait_for()
    for size in ({"width": 960, "height": 720}, *SIZES):
        page.set_viewport_size(size)
        page.wait_for_timeout(200)  # the canvas takes its new size
        _no_overlap(page, f"the comfort question at {size}")
    page.set_viewport_size({"width": 960, "height": 720})
    page.click("[data-comfort='4']")

    # The rest: its countdown on one line, the last trial's loops gone from the corner.
    page.locator("#rest").wait_for()
    assert re.fullmatch(r"rest: \d+ s", page.inner_text("#rest")), page.inner_text("#rest")
    line = page.evaluate(
        "(() => { const r = document.getElementById('rest'); return [r.getClientRects().length,"
        " r.getBoundingClientRect().height, parseFloat(getComputedStyle(r).lineHeight)]; })()"
    )
    assert line[1] < 1.5 * line[2], f"the rest line wraps: {line}"
    assert page.inner_text("#hud").strip() == ""
    assert page.text_content("#step").startswith("trial 2 of 6")
    _no_overlap(page, "rest")
    for mode in MODES:
        assert mode not in page.inner_text("body").lower()
    page.close()


def test_the_questionnaire_is_a_page_of_its_own_at_both_sizes(app_in_thread, browser, http):
    sid = _at_the_questionnaire(http, app_in_thread.db)
    for size in SIZES:
        page = browser.new_page(viewport=size)
        page.goto(f"{app_in_thread.base}/feedback?session={sid}")
        page.locator("#submit-final").wait_for()
        assert not page.is_visible("#view") and not page.is_visible("#hud")
        _no_overlap(page, f"the questionnaire at {size}")
        # Grouped by mode: a heading per label, its six scales under it.
        headings = page.locator("[data-mode] h3").all_inner_texts()
        assert headings == ["Mode A", "Mode B", "Mode C"]
        assert page.locator("[data-mode='B'] [data-tlx]").count() == 6
        # Dark selects.
        background = page.eval_on_selector(
            "[data-rank='A']", "s => getComputedStyle(s).backgroundColor"
        )
        assert sum(map(int, re.findall(r"\d+", background)[:3])) < 3 * 80, background
        # Nothing looks answered: no thumb, "not answered".
        first = page.locator("[data-item='A.mental']")
        assert first.locator(".tlx-value").inner_text() == "not answered"
        assert _thumb_pixels(page.locator("[data-tlx='A.mental']")) == 0

        page.click("#submit-final")
        missing = page.locator("[data-problem]")
        missing.wait_for()
        text = missing.inner_text()
        rows = [
            *page.locator(".rank-row label").all_inner_texts(),
            *page.locator(".tlx-title").all_inner_texts(),
        ]
        assert len(rows) == UNANSWERED and "Mental demand (A)" in rows
        assert text == f"Answer or skip these {UNANSWERED} items: " + ", ".join(rows)
        assert page.locator(".missing-item").count() == UNANSWERED
        _no_overlap(page, f"the questionnaire's missing items at {size}")

        # A click at the middle of a scale (its initial value, 50) answers it.
        slider = page.locator("[data-tlx='A.mental']")
        slider.scroll_into_view_if_needed()
        box = slider.bounding_box()
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        assert first.locator(".tlx-value").inner_text() == "50"
        assert first.get_attribute("data-answered") == "1"
        assert slider.get_attribute("data-touched") == "1"
        assert _thumb_pixels(slider) > 50
        # The list follows the answers: the answered row has left it, unoutlined.
        assert f"these {UNANSWERED - 1} items" in missing.inner_text()
        assert "Mental demand (A)" not in missing.inner_text()
        assert "missing-item" not in first.get_attribute("class")
        page.check("[data-skip='A.physical']")
        assert f"these {UNANSWERED - 2} items" in missing.inner_text()
        page.click("#submit-final")
        assert f"these {UNANSWERED - 2} items" in missing.inner_text()
        page.close()
