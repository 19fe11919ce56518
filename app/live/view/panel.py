"""What a tab shows beside its 3-D scene: the feedback panel (the study's screen as a small
image) and the live charts of the performance factors, the force and the disagreement."""

from __future__ import annotations

import math
import time

import numpy as np
import viser
import viser.uplot as uplot

from app.live.snapshot import Snapshot
from app.live.view.scene import ARROWS
from controller import Path

VIEW_RATE_HZ = 30.0
"""Frames per second drawn for every tab (scene, readouts, feedback panel)."""
CHART_SECONDS = 10.0
"""Time span of the live charts (s)."""
CHART_EVERY = 3
"""The charts are re-sent every CHART_EVERY frames (10 Hz): a chart re-draws all its points."""
PANEL_PIXELS = 220
"""Side of the feedback panel's image (px)."""


class FeedbackPanel:
    """The study's screen as a small RGB image: the path, the trail, the goal and the EE, seen
    from above with +x up and +y to the left (as the top-down camera)."""

    def __init__(self, path: Path, pixels: int = PANEL_PIXELS) -> None:
        ring = np.array([path.point(s) for s in np.linspace(0.0, 1.0, 721)])[:, :2]
        self._center = 0.5 * (ring.min(axis=0) + ring.max(axis=0))
        self._scale = 0.6 * pixels / (2.0 * float(np.abs(ring - self._center).max()))
        """Pixels per metre."""
        self._n = pixels
        background = np.full((pixels, pixels, 3), 255, dtype=np.uint8)
        self._paint(background, self._pixels(_densify(ring)), (40, 40, 40), radius=1)
        self._background = background

    def draw(self, trail: np.ndarray, x: np.ndarray, x_d: np.ndarray) -> np.ndarray:
        """The panel for a trail ((N, 3) m, oldest first), the EE x and the goal x_d (m)."""
        image = self._background.copy()
        if len(trail) >= 2:
            self._paint(image, self._pixels(_densify(trail[:, :2])), (200, 30, 160), radius=1)
        self._paint(image, self._pixels(np.asarray(x_d)[None, :2]), (60, 170, 60), radius=3)
        self._paint(image, self._pixels(np.asarray(x)[None, :2]), (38, 100, 210), radius=5)
        return image

    def _pixels(self, xy: np.ndarray) -> np.ndarray:
        """(row, col) integer pixels of world (x, y) points: row grows with -x, col with -y;
        points beyond the panel are put on its border, so the EE never leaves the screen."""
        d = (xy - self._center) * self._scale
        return np.clip(np.rint(self._n / 2 - d).astype(int), 0, self._n - 1)

    def _paint(
        self, image: np.ndarray, rc: np.ndarray, color: tuple[int, int, int], radius: int
    ) -> None:
        offsets = np.array(
            [
                (i, j)
                for i in range(-radius, radius + 1)
                for j in range(-radius, radius + 1)
                if i * i + j * j <= radius * radius + radius
            ]
        )
        points = (rc[:, None, :] + offsets[None, :, :]).reshape(-1, 2)
        inside = np.all((points >= 0) & (points < self._n), axis=1)
        points = points[inside]
        image[points[:, 0], points[:, 1]] = color


def _densify(xy: np.ndarray, step: float = 5e-4) -> np.ndarray:
    """Points every `step` m or closer along a polyline, so that a painted trail is unbroken."""
    gaps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    counts = np.maximum(1, np.ceil(gaps / step).astype(int))
    u = np.concatenate([np.arange(c) / c for c in counts])
    start = np.repeat(np.arange(len(gaps)), counts)
    return np.vstack([xy[start] + u[:, None] * (xy[start + 1] - xy[start]), xy[-1:]])


class Charts:
    """The last CHART_SECONDS of eta_h, eta_r, eta_s, |f| and disagreement, as two uPlots."""

    def __init__(self, gui: viser.GuiApi) -> None:
        self._n = int(CHART_SECONDS * VIEW_RATE_HZ)
        self._data = np.full((6, self._n), np.nan)
        self._count = 0
        self._t0 = time.monotonic()
        empty = tuple(np.zeros(1) for _ in range(4))
        time_axis: uplot.Series = {"label": "t (s)"}
        self.eta = gui.add_uplot(
            empty,
            (
                time_axis,
                {"label": "eta_h", "stroke": css(ARROWS["v_h"].color), "width": 1.5},
                {"label": "eta_r", "stroke": css(ARROWS["v_r"].color), "width": 1.5},
                {"label": "eta_s", "stroke": css(ARROWS["v_s"].color), "width": 1.5},
            ),
            title="performance",
            scales={"x": {"time": False}, "y": {"range": (0.0, 1.0)}},
            aspect=1.8,
        )
        self.force = gui.add_uplot(
            empty[:3],
            (
                time_axis,
                {"label": "|f| (N)", "stroke": css(ARROWS["f"].color), "width": 1.5, "scale": "N"},
                {"label": "disagreement (%)", "stroke": "#555", "width": 1.5, "scale": "%"},
            ),
            title="force and disagreement",
            scales={"x": {"time": False}, "N": {"auto": True}, "%": {"range": (0.0, 100.0)}},
            axes=({}, {"scale": "N"}, {"scale": "%", "side": 1}),
            aspect=1.8,
        )

    def add(self, snap: Snapshot) -> None:
        """Append one frame's values."""
        disagreement = snap.disagreement
        i = self._count % self._n
        self._data[:, i] = (
            time.monotonic() - self._t0,
            snap.eta_h,
            snap.eta_r,
            snap.eta_s,
            float(np.linalg.norm(snap.f)),
            math.nan if disagreement is None else disagreement,
        )
        self._count += 1

    def send(self) -> None:
        """Re-send both charts, oldest sample first."""
        n = min(self._count, self._n)
        order = (np.arange(self._count - n, self._count)) % self._n
        t, eta_h, eta_r, eta_s, f, disagreement = self._data[:, order]
        self.eta.data = (t, eta_h, eta_r, eta_s)
        self.force.data = (t, f, disagreement)


def css(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)
