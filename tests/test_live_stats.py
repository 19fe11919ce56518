"""The loop statistics (app.live.stats.LoopStats) on hand-made lateness sequences."""

from __future__ import annotations

import pytest

from app.live.stats import LATE_BIN, LATE_BINS, RTF_WINDOW, LoopStats

DT = 1e-3


def test_percentiles_rtf_and_overruns_of_a_known_sequence():
    stats = LoopStats(DT, start=0.0)
    # 50 steps 0.05 ms late (bin 0), 49 at 0.25 ms (bin 2), one at 5 ms (bin 50, an overrun).
    for late in [0.05e-3] * 50 + [0.25e-3] * 49 + [5e-3]:
        stats.step(late)
    assert stats.window_end == RTF_WINDOW
    assert not stats.update(RTF_WINDOW - 0.01), "the figures unchanged"
    assert stats.rtf == 1.0 and stats.late_p99 == 0.0, "nothing before the window closes"
    assert stats.update(RTF_WINDOW), "the window closed"
    assert stats.window_end == 2 * RTF_WINDOW
    assert stats.overruns == 1
    assert stats.rtf == pytest.approx(100 * DT / RTF_WINDOW)  # 0.2
    assert stats.late_max == 5e-3 and stats.late_peak == 5e-3
    # Percentiles are the upper edges of their 0.1 ms bins: the 50th step is in bin 0, the 99th
    # in bin 2.
    assert stats.late_p50 == pytest.approx(1 * LATE_BIN)
    assert stats.late_p99 == pytest.approx(3 * LATE_BIN)


def test_the_window_maximum_restarts_but_the_peak_and_the_histogram_do_not():
    stats = LoopStats(DT, start=0.0)
    stats.step(2e-3)
    stats.update(0.5)
    for _ in range(99):
        stats.step(0.0)
    stats.update(1.0)
    assert stats.late_max == 0.0 and stats.late_peak == 2e-3
    assert stats.late_p50 == pytest.approx(LATE_BIN) and stats.late_p99 == pytest.approx(LATE_BIN)
    assert stats.rtf == pytest.approx(99 * DT / 0.5)


def test_lateness_past_the_histogram_goes_to_the_overflow_bin():
    stats = LoopStats(DT, start=0.0)
    stats.step(0.25)  # 250 ms, past the 100 ms of the bins
    stats.update(1.0)
    assert stats.late_p50 == pytest.approx((LATE_BINS + 1) * LATE_BIN)
    assert stats.late_peak == 0.25


def test_restart_zeroes_everything_at_the_next_update():
    stats = LoopStats(DT, start=0.0)
    stats.step(3e-3)
    stats.drop(7)
    stats.update(0.5)
    stats.restart()
    assert stats.overruns == 1 and stats.dropped == 7, "carried out by the loop thread, later"
    assert stats.update(0.6), "the figures restarted"
    assert stats.overruns == stats.dropped == 0
    assert stats.late_p50 == stats.late_p99 == stats.late_peak == 0.0
    stats.step(0.05e-3)
    stats.update(1.1)  # the window restarted at 0.6
    assert stats.rtf == pytest.approx(DT / 0.5) and stats.late_p99 == pytest.approx(LATE_BIN)
