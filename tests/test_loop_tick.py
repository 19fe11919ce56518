"""The compiled period (app/loop/tick.py) against the same period stepped call by call with
controller/'s reference law: every column of every recorded row the same, within 1e-9 relative
(1e-12 absolute near zero), in closed loop on the real FR3 model with a simulated person, in
every mode it steps, with the ideal and the FR3 sensor; and its faults as the Station's."""

import numpy as np
import pytest

from app.loop.compiled import COMPILED_MODES
from app.loop.person import Person, default_person
from app.loop.samples import SAMPLE_COLUMNS
from app.loop.station import Station
from app.loop.tick import Tick
from app.loop.trial import Trial
from controller import LawParams, Polyline, make_law
from robot.params import FR3_SENSOR, ReflexParams, SensorParams
from robot.robot import Robot

RTOL, ATOL = 1e-9, 1e-12
STEPS = 4000


def call_by_call(robot: Robot, mode: str, params: LawParams) -> Station:
    """A station that steps each period call by call, with controller/'s law: the reference."""
    station = Station(robot, mode, params)
    station.tick = None
    station.law = make_law(mode, params, station.path)
    station.reset()
    return station


def run(station: Station, person: Person, steps: int = STEPS) -> np.ndarray:
    """A trial of `steps` periods under `person`, every row recorded."""
    station.bind_person(person)
    rows = np.full((steps, len(SAMPLE_COLUMNS)), np.nan)
    trial = Trial(station, loops=100)
    for k in range(steps):
        trial.step_person(person, station.t, rows[k])
    return rows


@pytest.mark.parametrize("sensor", ["ideal", "fr3"])
@pytest.mark.parametrize("mode", COMPILED_MODES)
def test_the_compiled_period_records_the_reference_rows(mode, sensor):
    params = LawParams(band_radius=0.001, field_range=0.003)  # the field acts in impedance
    sensors = {"ideal": SensorParams(), "fr3": FR3_SENSOR.replace(seed=5)}
    stations = []
    for reference in (False, True):
        robot = Robot()
        robot.set_sensor(sensors[sensor])
        station = call_by_call(robot, mode, params) if reference else Station(robot, mode, params)
        stations.append(station)
    compiled, reference = stations
    assert isinstance(compiled.tick, Tick) and reference.tick is None
    rows = [run(s, default_person(s.path, seed=3)) for s in stations]
    assert not np.isnan(rows[0]).any()
    for column, name in enumerate(SAMPLE_COLUMNS):
        np.testing.assert_allclose(rows[0][:, column], rows[1][:, column], rtol=RTOL,
                                   atol=ATOL, err_msg=name)  # fmt: skip
    travelled = np.linalg.norm(np.diff(rows[0][:, 1:4], axis=0), axis=1).sum()
    assert travelled > 0.1, "the person moved the arm along the path"
    np.testing.assert_allclose(compiled.state.q, reference.state.q, rtol=RTOL, atol=ATOL)


def test_a_person_on_a_polyline_and_a_mode_switch_keep_the_same_steps():
    """The person's Python path (a polyline: no compiled step) under the compiled period, and
    a mode switch, which makes a new compiled period bound to the same person."""
    robot = Robot()
    station = Station(robot, "shared")
    person = default_person(station.path, seed=4)
    station.bind_person(person)
    for _ in range(300):
        station.step_person(person, station.t)
    station.configure(mode="standalone")
    assert station.tick is not None and station.tick.person is person
    square = Polyline([(0.45, -0.05, 0.4), (0.55, -0.05, 0.4), (0.55, 0.05, 0.4)], closed=True)
    station.configure(path=square)
    assert station.tick is None  # the law on a polyline is controller/'s
    station.configure(path=person.path)
    assert station.tick is not None and station.tick.person is person
    for _ in range(300):
        station.step_person(person, station.t)
    assert station.state.safety_ok and np.isfinite(station.state.x).all()


def test_a_non_finite_force_trips_the_reflex_with_the_reference_message():
    messages, states = [], []
    for reference in (False, True):
        robot = Robot()
        station = call_by_call(robot, "shared", LawParams()) if reference else Station(robot)
        for _ in range(50):
            station.step(np.array([0.0, 5.0, 0.0]))
        station.step(np.array([np.nan, 1.0, 0.0]))
        assert not station.state.safety_ok
        assert not robot.plant.person_force.any(), "nothing non-finite reaches the plant"
        for _ in range(500):  # held: the robot comes to rest
            station.step(np.array([0.0, 5.0, 0.0]))
        assert np.linalg.norm(station.state.xd) < 1e-3
        messages.append(station.state.safety_message)
        states.append(station.state)
    assert messages[0] == messages[1] == "non-finite person force [nan  1.  0.]"
    np.testing.assert_allclose(states[0].x, states[1].x, rtol=RTOL, atol=ATOL)


def test_the_force_reflex_holds_the_robot_as_the_reference_does():
    states = []
    for reference in (False, True):
        robot = Robot(reflex=ReflexParams(force_limit=10.0))
        station = call_by_call(robot, "standalone", LawParams()) if reference else Station(robot)
        if not reference:
            station.configure(mode="standalone")
        for k in range(400):
            station.step(np.array([0.0, 4.0 if k < 200 else 12.0, 0.0]))
        states.append(station.state)
    assert [s.safety_message for s in states] == ["force reflex: |f| = 12.0 N > 10 N"] * 2
    np.testing.assert_allclose(states[0].x, states[1].x, rtol=RTOL, atol=ATOL)


def test_a_tick_refuses_an_array_it_cannot_address():
    station = Station(Robot())
    assert station.tick is not None
    with pytest.raises(ValueError, match="C-contiguous"):
        station.tick._bind(0, np.zeros((7, 2))[:, 0])
