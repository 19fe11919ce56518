"""The station: one loop step on the real FR3, its recorded row and loop counting."""

import sys
import threading
import time

import numpy as np
import pytest

from app.loop.samples import COLUMN, SAMPLE_COLUMNS, trace_from_samples, vector_columns
from app.loop.station import ForearmSpring, Station
from app.loop.trial import LoopCounter
from robot.robot import Robot
from robot.sensor import SensorParams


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


def test_a_loop_step_never_lets_another_thread_take_the_gil():
    """The live server's loop shares the GIL with REST, the feedback streams and Viser; a step
    that released it (MuJoCo's bindings do, in every call) handed it to them for up to a
    switch interval. Here a thread waits for the GIL all along: with a 1 s switch
    interval it can only run when a step releases it."""
    station = Station(Robot(sensor=SensorParams(noise_std=0.5, seed=1)), "shared")
    f = np.array([2.0, -6.0, 1.0])
    station.step(f)  # the sensor's first block of noise is drawn here
    ran = [0]
    stop = threading.Event()

    def greedy() -> None:
        while not stop.is_set():
            time.sleep(1e-4)  # then waits for the GIL, and counts when it gets it
            ran[0] += 1

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1.0)
    try:
        thread = threading.Thread(target=greedy, daemon=True)
        thread.start()
        end = time.perf_counter() + 0.05
        while time.perf_counter() < end:  # pure Python: keeps the GIL
            pass
        before = ran[0]
        for _ in range(300):
            station.step(f)
        after = ran[0]
    finally:
        stop.set()
        sys.setswitchinterval(interval)
    thread.join()
    assert after == before, "a loop step released the GIL"
