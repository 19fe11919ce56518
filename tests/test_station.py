"""The station: one loop step on the real FR3, its recorded row and loop counting."""

import numpy as np
import pytest

from app.station import (
    COLUMN,
    SAMPLE_COLUMNS,
    ForearmSpring,
    LoopCounter,
    Station,
    trace_from_samples,
    vector_columns,
)
from robot.robot import Robot


@pytest.fixture(scope="module")
def station():
    return Station(Robot(), "shared")


def test_the_study_circle_starts_at_the_ee_home(station):
    np.testing.assert_allclose(station.path.point(0.0), station.robot.ee_home, atol=1e-12)
    assert station.path.radius == 0.05 and station.path.clockwise


def test_a_step_records_every_column_of_its_command(station):
    station.reset()
    f = np.array([0.0, -8.0, 0.0])
    for _ in range(50):
        command = station.step(f)
    row = np.full(len(SAMPLE_COLUMNS), np.nan)
    handle = station.state.x + f / 200.0
    station.record(command, f, handle, row)
    assert np.all(np.isfinite(row))
    assert row[COLUMN["t"]] == pytest.approx(0.05)
    np.testing.assert_array_equal(row[vector_columns("v_s")], command.v_s)
    np.testing.assert_array_equal(row[vector_columns("handle")], handle)
    np.testing.assert_array_equal(row[vector_columns("f")], station.state.f)
    assert row[COLUMN["eta_exec"]] == command.eta_exec
    assert row[COLUMN["exec_directness"]] == command.factors_exec[1]
    assert row[COLUMN["safety_ok"]] == 1.0
    trace = trace_from_samples(np.stack([row, row + np.eye(len(row))[0]]))
    np.testing.assert_array_equal(trace.v_h[0], command.v_h)
    assert trace.factors["h_smoothness"][0] == command.factors_h[0]


def test_the_forearm_spring_caps_its_force():
    spring = ForearmSpring(stiffness=200.0, max_force=40.0)
    x = np.zeros(3)
    np.testing.assert_allclose(spring.force(np.array([0.05, 0.0, 0.0]), x), [10.0, 0.0, 0.0])
    assert np.linalg.norm(spring.force(np.array([0.0, 1.0, 0.0]), x)) == pytest.approx(40.0)


def test_the_loop_counter_unwraps_s_across_zero_both_ways():
    counter = LoopCounter(0.9)
    for s in np.arange(0.9, 3.3, 0.01) % 1.0:
        counter.update(s)
    assert counter.loops == pytest.approx(2.39, abs=1e-9)
    for s in np.arange(0.29, -0.2, -0.01) % 1.0:
        counter.update(s)
    assert counter.loops == pytest.approx(2.39 - 0.48, abs=1e-9)
