"""The EE trail a view draws behind the EE: a ring buffer of its last positions."""

from __future__ import annotations

import numpy as np

TRAIL_PERIOD_STEPS = 20
TRAIL_LENGTH = 500
"""The trail: the EE position every TRAIL_PERIOD_STEPS steps (50 Hz), the last 10 s."""


class Trail:
    """The last `length` EE positions (m), one every `every` steps, starting from `x0`."""

    def __init__(
        self, x0: np.ndarray, length: int = TRAIL_LENGTH, every: int = TRAIL_PERIOD_STEPS
    ) -> None:
        self._points = np.repeat(np.asarray(x0, dtype=float)[None, :], length, axis=0)
        self._every = every
        self._steps = 0
        self._next = 0
        self._count = 1

    def step(self, x: np.ndarray) -> None:
        """One control step at EE position `x` (m, (3,)); kept every `every` steps. Copies into
        the buffer: allocates nothing."""
        self._steps += 1
        if self._steps % self._every:
            return
        self._points[self._next] = x
        self._next = (self._next + 1) % len(self._points)
        self._count = min(self._count + 1, len(self._points))

    def reset(self, x: np.ndarray) -> None:
        """Every kept position to `x` (m): the robot was sent home."""
        self._points[:] = x

    def points(self) -> np.ndarray:
        """A copy of the kept positions, (N, 3) m, oldest first (two slices of the ring, not an
        index array: a publish, 66 a second per session, copies it)."""
        start = self._next - self._count
        if start >= 0:
            return self._points[start : self._next].copy()
        return np.concatenate((self._points[start:], self._points[: self._next]))
