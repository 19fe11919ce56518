"""The EE trail a view draws behind the EE: a ring buffer of its last positions."""

from __future__ import annotations

import numpy as np

TRAIL_PERIOD_STEPS = 20
TRAIL_LENGTH = 500
"""The trail: the EE position every TRAIL_PERIOD_STEPS steps (50 Hz), the last 10 s."""
STEPS, NEXT, COUNT, RING = range(4)
"""A `Trail`'s ring (`Trail.ring`): the steps seen, the next point's index, the points kept."""


def keep(points: np.ndarray, ring: np.ndarray, x: np.ndarray, every: int) -> None:
    """One control step at EE position `x` (m, (3,)) into the ring of `points` ((N, 3))
    described by `ring` (a `Trail`'s), kept every `every` steps; plain enough for numba
    (app.live.periods compiles it) and allocates nothing."""
    ring[STEPS] += 1
    if ring[STEPS] % every:
        return
    points[ring[NEXT]] = x
    ring[NEXT] = (ring[NEXT] + 1) % len(points)
    ring[COUNT] = min(ring[COUNT] + 1, len(points))


class Trail:
    """The last `length` EE positions (m), one every `every` steps, starting from `x0`."""

    def __init__(
        self, x0: np.ndarray, length: int = TRAIL_LENGTH, every: int = TRAIL_PERIOD_STEPS
    ) -> None:
        self.buffer = np.repeat(np.asarray(x0, dtype=float)[None, :], length, axis=0)
        """The kept positions, a ring buffer (`ring` says where it starts)."""
        self.every = every
        self.ring = np.zeros(RING, dtype=np.int64)
        """STEPS, NEXT, COUNT (`keep`)."""
        self.ring[COUNT] = 1

    def step(self, x: np.ndarray) -> None:
        """One control step at EE position `x` (m, (3,)); kept every `every` steps. Copies into
        the buffer: allocates nothing."""
        keep(self.buffer, self.ring, x, self.every)

    def reset(self, x: np.ndarray) -> None:
        """Every kept position to `x` (m): the robot was sent home."""
        self.buffer[:] = x

    def points(self) -> np.ndarray:
        """A copy of the kept positions, (N, 3) m, oldest first (two slices of the ring, not an
        index array: a publish, 66 a second per session, copies it)."""
        points, end = self.buffer, int(self.ring[NEXT])
        start = end - int(self.ring[COUNT])
        if start >= 0:
            return points[start:end].copy()
        return np.concatenate((points[start:], points[:end]))
