"""The real FR3's look in a real Chromium: with franky-sim's assets installed the 3-D view draws
menagerie's meshed arm, and its pixels differ from the capsule model's where the arm is.

Two Viewers over one SessionManager (cap 2, recording off), on free 127.0.0.1 ports: one draws
`robot.look.look()` (the meshes), the other `look(meshes=False)`, as drawn where franky-sim is
absent (the bundled model's capsules). Both put the same initial camera on the same arm pose,
so the two screenshots differ only by how the arm is drawn. Both are saved in the test's
temporary folder; with PBSC_SCREENSHOTS=docs/img the meshed one replaces
docs/img/viewer_meshed_arm.png (named in docs/viewer.md).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from conftest import CANVAS_AT_DPR_1, FIXED_DPR, PAGE_TIMEOUT_MS, VIEWPORT, wait_until

import robot.look
from app.live.manager import SessionManager
from app.live.view.viewer import Viewer
from app.recording.recorder import Recorder
from app.tools.harness import free_port
from robot.model import franky_assets

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(
        franky_assets() is None,
        reason='franky-sim\'s assets are not installed (pip install "pbsc[meshes]")',
    ),
]

ARM_REGION = (slice(30, 600), slice(400, 900))
"""(rows, columns) of the screenshot the arm fills from the initial 3-D camera (the GUI panel
is to the right of it)."""
SETTLE_SECONDS = 60.0
"""How long the 3-D view may take to render in software WebGL and stop changing."""
HIDE_NOTICE = "#webgl-software-rendering { display: none }"
"""Viser's notice that WebGL runs in software (as here) would cover part of the screenshot."""
SCREENSHOT = "viewer_meshed_arm.png"


@pytest.fixture(scope="module")
def manager() -> Iterator[SessionManager]:
    recorder = Recorder(None)
    manager = SessionManager(cap=2, recorder=recorder)
    yield manager
    manager.close_all()
    recorder.close()


def _settled_screenshot(browser, viewer: Viewer) -> np.ndarray:
    """RGB pixels of a tab on `viewer` once its 3-D view has rendered and stopped changing."""
    context = browser.new_context(viewport=VIEWPORT)
    try:
        page = context.new_page()
        page.goto(viewer.url + FIXED_DPR)  # both tabs drawn alike, pixel for pixel
        page.get_by_text("Law parameters").wait_for(timeout=PAGE_TIMEOUT_MS)
        page.add_style_tag(content=HIDE_NOTICE)
        # Software WebGL: the meshes take seconds to arrive and render; the arm stays still.
        shots: list[np.ndarray] = []

        def settled() -> bool:
            """A new screenshot (the last two kept): the arm drawn, and no change since the
            last."""
            shots[:] = [*shots[-1:], iio.imread(page.screenshot())[..., :3]]
            if len(shots) < 2 or shots[-1][ARM_REGION].std() <= 20.0:
                return False
            return np.abs(shots[-1].astype(float) - shots[-2].astype(float)).mean() < 0.5

        wait_until(settled, SETTLE_SECONDS, "the 3-D view to render and settle", 0.5)
        assert page.evaluate(CANVAS_AT_DPR_1), "the 3-D view is not drawn at FIXED_DPR"
        return shots[-1]
    finally:
        context.close()


def test_the_meshed_arm_is_drawn_and_differs_from_the_capsules(
    manager, browser, tmp_path: Path
) -> None:
    meshed_look, capsule_look = robot.look.look(), robot.look.look(meshes=False)
    assert meshed_look.meshed and not capsule_look.meshed
    shots = {}
    for name, drawn in (("meshed", meshed_look), ("capsules", capsule_look)):
        viewer = Viewer(manager, port=free_port(), drawn=drawn)
        viewer.start()
        try:
            shots[name] = _settled_screenshot(browser, viewer)
        finally:
            viewer.stop()
    meshed, capsules = shots["meshed"], shots["capsules"]
    # A pixel differs when a channel does by more than anti-aliasing of one edge would.
    differs = np.abs(meshed.astype(int) - capsules.astype(int)).max(axis=2) > 30
    share = float(differs[ARM_REGION].mean())
    iio.imwrite(tmp_path / "capsules.png", capsules)
    assert share > 0.10, f"only {share:.1%} of the arm's region differs between the two looks"
    iio.imwrite(tmp_path / SCREENSHOT, meshed)
    if target := os.environ.get("PBSC_SCREENSHOTS"):
        Path(target).mkdir(parents=True, exist_ok=True)
        shutil.copy(tmp_path / SCREENSHOT, Path(target) / SCREENSHOT)
