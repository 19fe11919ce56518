"""The loop's statistics of one session: overruns, dropped periods, the real-time factor over a
window, and a histogram of step lateness with its median, 99th percentile and peak.

The loop thread is the only writer (`step`, `drop`, `update`, and `count_step` inside a batch of
compiled periods, app.live.periods); any thread may ask for a restart (`restart`), which the loop
thread carries out at its next `update`, so the figures are never zeroed under its feet. See
docs/soak.md ("The loop's lateness statistics") for how they are read.
"""

from __future__ import annotations

import numpy as np

RTF_WINDOW = 0.5
"""Wall time (s) over which the real-time factor and the largest step lateness are measured."""
LATE_BIN = 1e-4
LATE_BINS = 1000
"""The lateness histogram: LATE_BINS bins of LATE_BIN s (0 to 100 ms) and one overflow bin."""
_BINS_PER_S = 1.0 / LATE_BIN
OVERRUNS, WINDOW_STEPS, WINDOW_LATE_MAX, BOOK = range(4)
"""A `LoopStats`'s counts of every step (`LoopStats.book`): steps more than a period late,
steps and the largest lateness (s) of the window."""


def count_step(hist: np.ndarray, book: np.ndarray, late: float, dt: float) -> None:
    """A step that started `late` s after its deadline, in a loop of period `dt` (s), counted in
    `hist` and `book` (a `LoopStats`'s); plain enough for numba (app.live.periods compiles it)
    and allocates nothing."""
    if late > dt:
        book[OVERRUNS] += 1.0
    if late > book[WINDOW_LATE_MAX]:
        book[WINDOW_LATE_MAX] = late
    hist[min(int(late * _BINS_PER_S), LATE_BINS)] += 1
    book[WINDOW_STEPS] += 1.0


class LoopStats:
    """The statistics of a loop of period `dt` (s) whose clock started at `start` (s).

    Readable at any time: `overruns` (steps started more than a period late) and `dropped`
    (periods given up), counted since the start or the last restart; `rtf` (simulated time over
    wall time) and `late_max` (largest lateness, s) of the last RTF_WINDOW; `late_p50`,
    `late_p99` (upper edge of its LATE_BIN bin) and `late_peak`, in s, since the start or the
    last restart, updated every RTF_WINDOW."""

    def __init__(self, dt: float, start: float) -> None:
        self.dt = dt
        self.book = np.zeros(BOOK)
        """OVERRUNS, WINDOW_STEPS, WINDOW_LATE_MAX (`count_step`)."""
        self.dropped = 0
        self.rtf = 1.0
        self.late_max = 0.0
        self.late_p50 = self.late_p99 = self.late_peak = 0.0
        self.hist = np.zeros(LATE_BINS + 1, dtype=np.int64)
        """Steps by step-start lateness (LATE_BIN s bins, the last one >= LATE_BINS bins)."""
        self._restart = False
        self._window_start = start

    @property
    def overruns(self) -> int:
        """Steps started more than a period late, since the start or the last restart."""
        return int(self.book[OVERRUNS])

    def step(self, late: float) -> None:
        """A step that started `late` s after its deadline (loop thread; allocates nothing)."""
        count_step(self.hist, self.book, late, self.dt)

    def drop(self, periods: int) -> None:
        """The loop gave up `periods` periods (loop thread)."""
        self.dropped += periods

    def restart(self) -> None:
        """Count from zero again, from the loop thread's next `update` (any thread)."""
        self._restart = True

    @property
    def window_end(self) -> float:
        """Wall time (s) from which the next `update` closes the window."""
        return self._window_start + RTF_WINDOW

    def update(self, now: float) -> bool:
        """Carry out a restart, and close the window once RTF_WINDOW has passed at wall time
        `now` (s): its real-time factor and largest lateness, and the percentiles (loop
        thread, after a burst of steps: not every step). Returns whether the figures
        changed (a restart, or the window closed)."""
        restarted = self._restart
        if restarted:
            self._restart = False
            self.hist[:] = 0
            self.book[OVERRUNS] = self.dropped = 0
            self.late_p50 = self.late_p99 = self.late_peak = 0.0
            self._open_window(now)
        if now - self._window_start < RTF_WINDOW:
            return restarted
        book = self.book
        self.rtf = book[WINDOW_STEPS] * self.dt / (now - self._window_start)
        self.late_max = book[WINDOW_LATE_MAX]
        counts = np.cumsum(self.hist)
        if counts[-1]:
            p50, p99 = np.searchsorted(counts, (0.5 * counts[-1], 0.99 * counts[-1]))
            self.late_p50, self.late_p99 = (p50 + 1) * LATE_BIN, (p99 + 1) * LATE_BIN
        self.late_peak = max(self.late_peak, book[WINDOW_LATE_MAX])
        self._open_window(now)
        return True

    def _open_window(self, now: float) -> None:
        self._window_start = now
        self.book[WINDOW_STEPS] = self.book[WINDOW_LATE_MAX] = 0.0
