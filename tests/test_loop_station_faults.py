"""Non-finite values anywhere in the loop never reach the servos; the reflex stops the robot,
says why, and recover works (on the real FR3 model)."""

import time

import numpy as np
import pytest
from conftest import wait_until

from app.live.manager import SessionManager
from app.loop.station import Station
from app.recording.recorder import Recorder
from robot.robot import Robot

NAN3 = np.full(3, np.nan)


def push_along(station: Station, steps: int, force: float = 10.0) -> None:
    for _ in range(steps):
        s_near, _ = station.path.nearest(station.state.x)
        station.step(force * station.path.tangent(s_near))


def assert_finite_everywhere(station: Station) -> None:
    data = station.robot.plant.data
    assert np.all(np.isfinite(data.ctrl)) and np.all(np.isfinite(data.qpos))
    assert np.all(np.isfinite(station.last.v_s)) and np.all(np.isfinite(station.last.v_h))


@pytest.mark.parametrize("mode", ["standalone", "shared", "impedance"])
def test_a_nan_from_the_force_sensor_stops_the_robot_and_recover_restarts_it(mode):
    station = Station(Robot(), mode)
    push_along(station, 300)
    plant = station.robot.plant
    plant.sensor.bias[:] = NAN3  # a fault of the sensor: every reading non-finite
    push_along(station, 50)
    assert not station.state.safety_ok
    assert "non-finite force" in station.state.safety_message
    plant.sensor.bias[:] = 0.0
    for _ in range(500):  # still tripped: the robot holds and the law comes to rest
        station.step(np.zeros(3))
        assert_finite_everywhere(station)
    assert np.linalg.norm(station.state.xd) < 1e-3 and np.linalg.norm(station.last.v_s) < 1e-6
    station.robot.recover()
    station.law.reset()
    start = station.state.x.copy()
    push_along(station, 500)
    assert station.state.safety_ok and np.linalg.norm(station.state.x - start) > 0.02


def test_a_nan_person_force_never_reaches_the_plant():
    station = Station(Robot(), "shared")
    push_along(station, 200)
    station.step(NAN3)
    assert not station.state.safety_ok and "non-finite person force" in station.state.safety_message
    assert np.all(np.isfinite(station.robot.plant.data.xfrc_applied))
    for _ in range(200):
        station.step(NAN3)
        assert_finite_everywhere(station)


def test_pushing_into_full_stretch_stays_finite_and_inside_the_joint_limits():
    station = Station(Robot(), "standalone")
    kin = station.robot.kinematics
    for _ in range(6000):
        command = station.step(np.array([40.0, 0.0, -10.0]))  # away from the base, saturated
        assert np.all(np.isfinite(command.v_s))
    q = station.state.q
    assert np.all(q >= kin.lower - 1e-6) and np.all(q <= kin.upper + 1e-6)
    assert_finite_everywhere(station)


def test_the_live_session_says_why_it_stopped_and_recovers():
    recorder = Recorder(None)
    manager = SessionManager(cap=1, recorder=recorder)
    session = manager.create("headless")
    try:
        plant = session.station.robot.plant
        plant.sensor.bias[:] = NAN3  # a fault of the sensor: every reading non-finite
        wait_until(lambda: not session.snapshot().safety_ok, 30.0, "the reflex to stop it")
        snap = session.snapshot()
        assert not snap.safety_ok and "non-finite force" in snap.safety_message
        assert np.all(np.isfinite(snap.v_s))
        plant.sensor.bias[:] = 0.0
        session.recover()
        assert session.snapshot().safety_ok
        x0 = session.snapshot().x
        session.set_handle(x0 + np.array([0.0, -0.04, 0.0]))
        time.sleep(1.0)
        snap = session.snapshot()
        assert snap.safety_ok and np.linalg.norm(snap.x - x0) > 0.01
    finally:
        manager.close_all()
        recorder.close()
