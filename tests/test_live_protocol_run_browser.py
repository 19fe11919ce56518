"""One participant through the whole protocol in Debian's Chromium (Playwright): six trials
traced by a real mouse drag on the feedback page, every questionnaire item answered there (one
explicitly skipped), then the stored order checked against the balanced Latin square, the page
checked never to have shown a mode name, and `pbsc study --db` run on the database.

The trials have 2 loops (the protocol's loop count is a parameter of the participant, 4 by
default) and a 1 s rest, so the whole test stays near a minute. With PBSC_SCREENSHOTS=DIR the
screenshots docs/protocol.md shows are written to DIR (docs/img/protocol in the repository).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import sqlite3
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import httpx
import pytest
from conftest import wait_until

from app.loop.conditions import assign
from controller.params import MODES

pytestmark = [pytest.mark.browser, pytest.mark.slow]

LEAD = 0.5
"""How far (rad) the mouse runs ahead of the EE along the circle."""
TRIAL_TIMEOUT = 120.0
"""Wall seconds a trial may take before the test gives up (a liveness bound)."""


class Shots:
    """Screenshots of the page, kept in `folder` and copied to $PBSC_SCREENSHOTS if set."""

    def __init__(self, page, folder: Path) -> None:
        self.page, self.folder = page, folder
        self.target = os.environ.get("PBSC_SCREENSHOTS")

    def take(self, name: str, full_page: bool = False) -> None:
        """`full_page`: the whole page, scrolled, rather than the window."""
        file = self.folder / f"{name}.png"
        self.page.screenshot(path=str(file), full_page=full_page)
        if self.target:
            Path(self.target).mkdir(parents=True, exist_ok=True)
            shutil.copy(file, Path(self.target) / file.name)


def _seen(page, texts: list[str]) -> None:
    """Keep what the participant sees now (the page's visible text)."""
    texts.append(page.inner_text("body"))


def _trace(page, center: list[float], radius: float, texts: list[str]) -> None:
    """Drag the mouse around the circle, clockwise, LEAD ahead of the EE, until the trial ends
    (the comfort question appears)."""
    ee = [float(v) for v in page.get_attribute("#view", "data-x").split(",")]
    page.mouse.move(*page.evaluate(f"toScreen({ee[0]}, {ee[1]})"))
    page.mouse.down()
    steps = itertools.count(1)

    def lead_or_ended() -> bool:
        if page.locator("[data-comfort]").count():
            return True
        ee = [float(v) for v in page.get_attribute("#view", "data-x").split(",")]
        angle = math.atan2(ee[1] - center[1], ee[0] - center[0]) - LEAD
        goal = (center[0] + radius * math.cos(angle), center[1] + radius * math.sin(angle))
        page.mouse.move(*page.evaluate(f"toScreen({goal[0]}, {goal[1]})"), steps=2)
        if next(steps) % 50 == 0:
            _seen(page, texts)
        return False

    wait_until(lead_or_ended, TRIAL_TIMEOUT, "the traced trial to end", period=0.0)
    page.mouse.up()


def test_one_participant_runs_the_whole_protocol_in_the_browser(app_in_thread, browser, tmp_path):
    base, db_path = app_in_thread.base, app_in_thread.db
    http = httpx.Client(base_url=base, timeout=10)
    participant = http.post("/api/participants", json={"loops": 2, "rest": 1.0}).json()
    pid = participant["id"]
    sid = http.post("/api/sessions", json={"mode": "shared"}).json()["id"]
    began = http.post(f"/api/participants/{pid}/protocol", json={"session_id": sid})
    assert began.status_code == 201, began.text
    path = http.get(f"/api/sessions/{sid}/state").json()["path"]

    page = browser.new_page(viewport={"width": 960, "height": 720})
    page.goto(f"{base}/feedback?session={sid}")
    shots = Shots(page, tmp_path)
    texts: list[str] = []
    expected = assign(pid, participant["seed"]).conditions
    for c in expected:
        start = page.locator("#start")
        start.wait_for(timeout=10_000)
        assert page.text_content("#step") == (
            f"trial {c.position} of 6 - use your {c.hand} hand - trace clockwise"
        )
        _seen(page, texts)
        if c.position == 1:
            shots.take("1-ready")
        start.click()
        page.wait_for_function("document.getElementById('question').children.length === 0")
        _trace(page, path["center"], path["radius"], texts)
        _seen(page, texts)
        if c.position == 1:
            shots.take("3-comfort")
        if c.position == 2:
            page.click("#skip-comfort")
        else:
            page.click(f"[data-comfort='{1 + c.position}']")
        if c.position == 1:
            page.locator("#rest").wait_for()
            _seen(page, texts)
            shots.take("4-rest")

    page.locator("[data-rank]").first.wait_for(timeout=10_000)
    page.click("#submit-final")  # nothing answered yet: the page names what is missing
    assert "Answer or skip these 21 items: Rank of mode A" in page.inner_text("#question")
    for label, rank in zip("ABC", ("2", "1", "skip"), strict=True):
        page.select_option(f"[data-rank='{label}']", rank)
    sliders = page.locator("[data-tlx]")
    for i in range(sliders.count()):
        key = sliders.nth(i).get_attribute("data-tlx")
        if key == "C.frustration":
            page.check(f"[data-skip='{key}']")
        else:
            sliders.nth(i).fill(str(5 * (i % 21)))
    assert not page.is_visible("[data-problem]")  # all answered or skipped: nothing missing
    _seen(page, texts)
    shots.take("5-questionnaire", full_page=True)
    page.click("#submit-final")
    page.wait_for_function("document.getElementById('step').textContent.startsWith('done')")
    _seen(page, texts)
    shots.take("6-done")
    page.close()

    # The participant never saw a mode name; the experimenter's view has them.
    for text in texts:
        for mode in MODES:
            assert mode not in text.lower(), f"the page showed {mode!r}: {text}"
    view = http.get(f"/api/sessions/{sid}/protocol").json()
    assert [s["mode"] for s in view["order"]] == [c.mode for c in expected]
    assert all(len(s["trials"]) == 1 and s["trials"][0][1] == "complete" for s in view["order"])
    http.close()

    # The stored order is the Latin square's, and every answer is there.
    with closing(sqlite3.connect(db_path)) as db:
        stored = json.loads(db.execute(
            "SELECT assignment_json FROM participants WHERE id = ?", (pid,)
        ).fetchone()[0])  # fmt: skip
        run = db.execute(
            "SELECT p.position, p.hand, p.mode, p.label, t.hand, t.mode, t.status FROM "
            "protocol_trials p JOIN trials t ON t.id = p.trial_id ORDER BY p.trial_id"
        ).fetchall()
        answers = db.execute("SELECT item, label, value, skipped FROM answers").fetchall()
    square = assign(pid, participant["seed"])
    assert stored["order"] == [[c.hand, c.mode, c.label] for c in square.conditions]
    assert stored["labels"] == square.labels
    assert run == [(c.position, c.hand, c.mode, c.label, c.hand, c.mode, "completed")
                   for c in expected]  # fmt: skip
    comfort = [(v, s) for item, _, v, s in answers if item == "comfort"]
    assert comfort == [(2.0, 0), (None, 1), (4.0, 0), (5.0, 0), (6.0, 0), (7.0, 0)]
    assert sorted((label, v) for item, label, v, _ in answers if item == "rank") == [
        ("A", 2.0), ("B", 1.0), ("C", None)
    ]  # fmt: skip
    assert sum(item.startswith("tlx_") for item, *_ in answers) == 18
    assert ("tlx_frustration", "C", None, 1) in answers

    # The report of that database has this participant's trials and answers.
    out = tmp_path / "report"
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "study", "--db", str(db_path), "--out", str(out)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    report = (out / "report.md").read_text()
    assert "P001" in report and "Questionnaire" in report and "Friedman" in report
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete_trials"] == 6
    assert summary["protocol"]["answers"] == 27
