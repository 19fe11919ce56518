"""The metrics of a trial on traces whose answers are known by construction."""

import math

import numpy as np
import pytest

from controller import Circle, ParameterError, Polyline
from controller.metrics import (
    MetricParams,
    Trace,
    disagreement_series,
    loop_boundaries,
    trial_metrics,
)

CIRCLE = Circle((0.0, 0.0, 0.0), 0.05)
DT = 1e-3


def circle_trace(loops=4.5, period=3.0, radius=0.05, force=5.0, **overrides) -> Trace:
    """Constant-speed clockwise traversal: one loop every `period` s."""
    n = int(round(loops * period / DT))
    t = np.arange(n) * DT
    theta = -2 * math.pi * t / period
    x = np.stack([radius * np.cos(theta), radius * np.sin(theta), np.zeros(n)], axis=1)
    tangent = np.stack([np.sin(theta), -np.cos(theta), np.zeros(n)], axis=1)
    v = 2 * math.pi * radius / period * tangent
    fields = dict(
        t=t, x=x, f=force * tangent, v_h=v.copy(), v_s=v.copy(),
        eta_h=np.full(n, 0.9), eta_r=np.full(n, 0.8), eta_s=np.full(n, 0.7),
        eta_exec=np.linspace(0.0, 1.0, n),
        factors={"exec_smoothness": np.full(n, 0.6)},
    )  # fmt: skip
    fields.update(overrides)
    return Trace(**fields)


def test_loops_are_segmented_and_the_first_discarded():
    m = trial_metrics(circle_trace(), CIRCLE)
    assert m.complete and m.loops_completed == 4
    assert m.loop_times == pytest.approx((3.0, 3.0, 3.0), abs=2 * DT)
    assert m.completion_time == pytest.approx(9.0, abs=2 * DT)
    # eta_exec rises linearly over 13.5 s; the analysed window is [3, 12) s
    assert m.eta_exec == pytest.approx(7.5 / 13.5, abs=1e-3)
    assert m.eta_h == pytest.approx(0.9) and m.eta_h_std == pytest.approx(0.0, abs=1e-12)
    assert m.factors["exec_smoothness"] == pytest.approx((0.6, 0.0))


def test_loop_boundaries_given_by_the_caller_are_the_ones_used():
    trace = circle_trace()
    bounds = loop_boundaries(CIRCLE.progress(trace.x), MetricParams().loops)
    assert trial_metrics(trace, CIRCLE, bounds=bounds) == trial_metrics(trace, CIRCLE)
    # fewer boundaries than loops: an incomplete trial, whatever the samples say
    assert not trial_metrics(trace, CIRCLE, bounds=bounds[:2]).complete


def test_rmspe_of_a_circle_ten_percent_too_large_is_ten_percent():
    m = trial_metrics(circle_trace(radius=0.055), CIRCLE)
    assert m.rmspe == pytest.approx(10.0, rel=1e-9)
    assert trial_metrics(circle_trace(), CIRCLE).rmspe == pytest.approx(0.0, abs=1e-9)


def test_force_intervention_level_and_command_variation():
    base = circle_trace(force=5.0)
    m = trial_metrics(base, CIRCLE)
    assert m.force == pytest.approx(5.0) and m.force_std == pytest.approx(0.0, abs=1e-9)
    assert m.intervention_level == pytest.approx(100.0)
    assert m.command_variation == pytest.approx(0.0)
    # |f| switches between 0.5 N (not contributing) and 5 N every 50 ms
    n = len(base.t)
    magnitude = np.where((np.arange(n) // 50) % 2 == 0, 5.0, 0.5)
    m = trial_metrics(circle_trace(f=base.f / 5.0 * magnitude[:, None]), CIRCLE)
    assert m.intervention_level == pytest.approx(50.0, abs=0.1)
    # a 5 N sample 100 ms after another 5 N sample: no variation; the period is 100 ms
    assert m.command_variation == pytest.approx(0.0)
    magnitude = np.where((np.arange(n) // 100) % 2 == 0, 5.0, 6.0)
    m = trial_metrics(circle_trace(f=base.f / 5.0 * magnitude[:, None]), CIRCLE)
    assert m.command_variation == pytest.approx(100.0)  # every 100 ms earlier is the other level


def test_disagreement_is_the_normalised_angle_between_v_h_and_v_s():
    base = circle_trace()
    rotated = np.stack([-base.v_h[:, 1], base.v_h[:, 0], base.v_h[:, 2]], axis=1)  # +90 deg
    m = trial_metrics(circle_trace(v_h=rotated), CIRCLE)
    assert m.disagreement == pytest.approx(50.0)
    assert m.contribution == pytest.approx(math.sqrt(2) * 2 * math.pi * 0.05 / 3.0)
    series = disagreement_series(
        np.array([[1.0, 0, 0], [1.0, 0, 0], [0.0, 0, 0]]),
        np.array([[0.0, 2, 0], [-1.0, 0, 0], [1.0, 0, 0]]),
    )
    np.testing.assert_allclose(series[:2], [50.0, 100.0])
    assert np.isnan(series[2])
    zero = circle_trace(v_h=np.zeros_like(base.v_h))
    assert math.isnan(trial_metrics(zero, CIRCLE).disagreement)  # never both non-zero


def test_a_short_trial_is_reported_incomplete_not_averaged():
    m = trial_metrics(circle_trace(loops=2.5), CIRCLE)
    assert not m.complete and m.loops_completed == 2
    assert m.loop_times == pytest.approx((3.0,), abs=2 * DT)
    m = trial_metrics(circle_trace(loops=0.8), CIRCLE)
    assert not m.complete and m.loops_completed == 0
    assert math.isnan(m.rmspe) and math.isnan(m.completion_time)


def test_other_paths_use_distance_over_characteristic_size():
    square = Polyline([(0, 0, 0), (0.1, 0, 0), (0.1, 0.1, 0), (0, 0.1, 0)], closed=True)
    n = 4000
    s = np.linspace(0, 1.0, n, endpoint=False) * 4
    pts = np.array([square.point(v % 1.0) for v in s]) + np.array([0, 0, 0.004])
    trace = circle_trace(loops=4.0 * n * DT / 12.0, period=3.0)
    trace = Trace(
        t=trace.t[:n], x=pts, f=trace.f[:n], v_h=trace.v_h[:n], v_s=trace.v_s[:n],
        eta_h=trace.eta_h[:n], eta_r=trace.eta_r[:n], eta_s=trace.eta_s[:n],
        eta_exec=trace.eta_exec[:n],
    )  # fmt: skip
    m = trial_metrics(trace, square, MetricParams(loops=3))
    assert m.rmspe == pytest.approx(100 * 0.004 / (0.4 / (2 * math.pi)), rel=1e-6)


def test_inconsistent_traces_and_parameters_are_refused():
    base = circle_trace()
    with pytest.raises(ParameterError, match="trace.f has 3 samples"):
        circle_trace(f=base.f[:3])
    with pytest.raises(ParameterError, match="strictly increasing"):
        circle_trace(t=base.t[::-1].copy())
    with pytest.raises(ParameterError, match="discard"):
        MetricParams(loops=2, discard=2)
