"""The EE trail's ring buffer (app.live.trail.Trail)."""

from __future__ import annotations

import numpy as np

from app.live.trail import Trail


def test_keeps_every_nth_position_oldest_first_and_wraps():
    trail = Trail(np.zeros(3), length=3, every=2)
    assert trail.points().tolist() == [[0.0, 0.0, 0.0]]
    for k in range(1, 9):  # positions 2, 4, 6, 8 are kept; the buffer holds 3
        trail.step(np.full(3, float(k)))
    assert trail.points()[:, 0].tolist() == [4.0, 6.0, 8.0]
    trail.points()[0] = -1.0
    assert trail.points()[0, 0] == 4.0, "a copy"


def test_reset_puts_every_kept_position_at_the_new_place():
    trail = Trail(np.zeros(3), length=4, every=1)
    trail.step(np.ones(3))
    trail.reset(np.full(3, 5.0))
    assert trail.points().tolist() == [[5.0, 5.0, 5.0]] * 2


def test_the_kept_positions_are_the_last_ones_at_every_step():
    trail = Trail(np.zeros(3), length=3, every=1)
    kept = [0.0]
    for k in range(1, 10):
        trail.step(np.full(3, float(k)))
        kept = [*kept, float(k)][-3:]
        assert trail.points()[:, 0].tolist() == kept, k
