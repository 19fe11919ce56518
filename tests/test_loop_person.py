"""The simulated person: parameters, the minimum-jerk hand, the arm's impedance, each behaviour
and its switch, and closed loop through the real plant."""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from app.loop import person as person_module
from app.loop.person import (
    Person,
    PersonParams,
    SubmovementOverflow,
    default_person,
    min_jerk,
    non_dominant,
    person_step,
)
from app.loop.station import Station
from app.study.trials import thread_robot
from controller import Circle, LawParams, Polyline
from controller.params import ParameterError

PATH = Circle((0.5, 0.0, 0.5), 0.05, clockwise=True)
START = PATH.point(0.0)
ZERO = np.zeros(3)
QUIET = dict(tremor=0.0, aim_noise=0.0, speed_noise=0.0)

REFERENCE = pathlib.Path(__file__).parent / "reference" / "person.npz"
"""Every 100th force (N) and hand (m) of each of REFERENCE_PEOPLE over `reference_trace`, as
the pure-Python Person of commit 8369449 gave them (before its per-step part was compiled)."""
HEXAGON = Polyline([PATH.point(k / 6) for k in range(6)], closed=True)
REFERENCE_PEOPLE = {
    "typical": (PersonParams(), PATH, 11),
    "non-dominant": (non_dominant(PersonParams(), 0.5), PATH, 12),
    "timid with a ceiling": (PersonParams(timidity=0.6, force_ceiling=3.0), PATH, 13),
    "typical on a polyline": (PersonParams(), HEXAGON, 14),
}
"""(params, path, seed) of each person of the stored reference."""


def reference_trace(seconds: float = 20.0):
    """Times (s), EE positions (m) and velocities (m/s) of an EE going round PATH at a pace
    that swings from stopped to twice a person's (so a timid person surges and lets go), on a
    radius and a height that wobble; scalar libm only, so the trace is the same on any machine
    with the same libm."""
    n = round(seconds * 1000)
    t = [k * 0.001 for k in range(n)]
    phase, xs = 0.0, []
    for tk in t:
        phase += 0.001 * 0.09 * max(0.0, 1.0 + 1.2 * math.sin(2 * math.pi * tk / 7.0))
        r = 0.05 * (1.0 + 0.06 * math.sin(2 * math.pi * tk / 3.1))
        th = -phase / PATH.radius
        xs.append((0.5 + r * math.cos(th), r * math.sin(th), 0.5 + 0.002 * math.sin(tk * 2.7)))
    x = np.array(xs)
    xd = np.zeros_like(x)
    xd[1:] = (x[1:] - x[:-1]) / 0.001
    return t, x, xd


def recorded(person: Person, every: int = 100):
    """Every `every`-th force (N) and hand (m) of `person` over `reference_trace`."""
    forces, hands = [], []
    for k, (t, x, xd) in enumerate(zip(*reference_trace(), strict=True)):
        f = person.force(t, x, xd)
        if k % every == 0:
            forces.append(f)
            hands.append(person.hand.copy())
    return np.array(forces), np.array(hands)


def forces(person: Person, seconds: float, x=START, xd=ZERO, t0: float = 0.0) -> np.ndarray:
    """Forces (N) over `seconds` from time t0 (s) with the EE held at x, moving at xd (m/s)."""
    steps = range(round(seconds * 1000))
    return np.array([person.force(t0 + k * 0.001, x, xd) for k in steps])


def closed_loop(params: PersonParams, mode: str, seconds: float, law: LawParams | None = None):
    """EE positions (m) and measured forces (N) of one person on the bundled FR3."""
    station = Station(thread_robot(), mode, law)
    station.reset()
    person = Person(params, station.path, seed=1)
    xs, fs = [], []
    for _ in range(round(seconds * 1000)):
        state = station.state
        station.step(person.force(station.t, state.x, state.xd))
        xs.append(station.state.x.copy())  # the state's arrays are live (Station.state)
        fs.append(station.state.f.copy())
    assert station.state.safety_ok
    return station, np.array(xs), np.array(fs)


def test_a_value_out_of_range_is_refused_naming_field_value_and_range():
    with pytest.raises(ParameterError, match=r"delay = 0\.9 is out of range \[0, 0\.4\]"):
        PersonParams(delay=0.9)
    with pytest.raises(ParameterError, match="replan_max"):
        PersonParams(replan_min=0.3, replan_max=0.2)
    with pytest.raises(ParameterError, match="unknown person parameter 'effort'"):
        PersonParams.from_dict({"effort": 70.0})


def test_minimum_jerk_profile_by_hand():
    # 10 t^3 - 15 t^4 + 6 t^5 at t = 1/2: 1.25 - 0.9375 + 0.1875 = 0.5; rate 30 t^2 (1 - t)^2
    assert min_jerk(0.5) == (0.5, 1.875)
    assert min_jerk(0.0) == (0.0, 0.0)
    assert min_jerk(1.0) == (1.0, 0.0) and min_jerk(1.7) == (1.0, 0.0)


def test_same_seed_same_forces_and_reset_replays_them():
    a, b = default_person(PATH, seed=3), default_person(PATH, seed=3)
    first = forces(a, 1.0)
    np.testing.assert_array_equal(first, forces(b, 1.0))
    a.reset()
    np.testing.assert_array_equal(first, forces(a, 1.0))
    assert not np.array_equal(first, forces(default_person(PATH, seed=4), 1.0))


def test_the_force_is_the_arms_spring_and_damper_between_hand_and_forearm():
    p = PersonParams(**QUIET, stiffness=250.0, damping=8.0)
    person = Person(p, PATH, seed=0)
    x, xd = START + np.array([0.0, 0.002, 0.0]), np.array([0.0, -0.03, 0.0])
    hands, fs = [], []
    for k in range(400):
        fs.append(person.force(k * 0.001, x, xd))
        hands.append(person.hand.copy())
    hands = np.array(hands)
    v_hand = np.gradient(hands, 0.001, axis=0)
    expected = 250.0 * (hands - x) + 8.0 * (v_hand - xd)
    np.testing.assert_allclose(np.array(fs)[5:-5], expected[5:-5], atol=2e-3)
    # the hand starts on the forearm and moves along the path's direction of travel
    assert np.linalg.norm(hands[0] - x) == 0.0
    assert (hands[-1] - hands[0]) @ PATH.tangent(0.0) > 0.005


@pytest.mark.slow
def test_the_radius_trait_sets_the_sign_and_size_of_the_mean_radial_error():
    errors = {}
    for bias in (-0.08, 0.0, 0.08):
        station, xs, _ = closed_loop(PersonParams(radius_bias=bias), "standalone", 10.0)
        r = np.hypot(*(xs[3000:, :2] - station.path.center[:2]).T)
        errors[bias] = float(np.mean(r) - station.path.radius)
    # 8 % of 5 cm is 4 mm, outside for a positive bias and inside for a negative one
    assert errors[0.08] == pytest.approx(0.004, abs=0.0015)
    assert errors[-0.08] == pytest.approx(-0.004, abs=0.0015)
    assert abs(errors[0.0]) < 0.0015


def force_along_after_a_pull(phase_correction: float) -> float:
    """The person's mean force along the path (N) after the robot drags the EE 3 cm ahead (as
    the IC reference or the shared blend can), the EE moving at the person's own pace before
    and after."""
    params = PersonParams(**QUIET, phase_correction=phase_correction)
    person = Person(params, PATH, seed=0)
    length = 2 * math.pi * PATH.radius
    along = []
    for k in range(3000):
        t = k * 0.001
        s = (params.speed * t + (0.03 if t >= 1.0 else 0.0)) / length
        f = person.force(t, PATH.point(s), params.speed * PATH.tangent(s))
        along.append(f @ PATH.tangent(s))
    return float(np.mean(along[1500:]))


def test_pulled_ahead_it_re_plans_from_what_it_sees_and_resists_when_switched_off():
    # re-planning from sight, the next submovements start from where the EE now is and the
    # person pushes on as before; on their own timing only, the hand stays 3 cm behind and the
    # arm holds the forearm back by about K_arm x 3 cm = 9 N
    corrected, stubborn = force_along_after_a_pull(1.0), force_along_after_a_pull(0.0)
    assert corrected > stubborn + 5.0
    assert stubborn < 0.0


def test_pulled_outward_it_aims_back_inside_and_not_when_switched_off():
    outward = START + np.array([0.01, 0.0, 0.0])  # the EE pulled 1 cm outside the circle
    for correction, inward in ((0.3, True), (0.0, False)):
        person = Person(PersonParams(**QUIET, correction=correction), PATH, seed=0)
        forces(person, 1.0, x=outward)
        radial = float(np.hypot(*(person.hand[:2] - PATH.center[:2])))
        assert (radial < 0.05 - 0.002) is inward  # aims inside its own 5 cm circle


def test_a_timid_person_pushes_too_little_then_surges_when_the_robot_stays_stopped():
    timid = PersonParams(**QUIET, timidity=0.8)
    f = np.linalg.norm(forces(Person(timid, PATH, seed=0), 3.0), axis=1)
    steady = np.linalg.norm(forces(Person(timid.replace(surge_gain=0.0), PATH, 0), 3.0), axis=1)
    confident = np.linalg.norm(forces(Person(timid.replace(timidity=0.0), PATH, 0), 3.0), axis=1)
    assert np.max(f[:150]) < 0.3 * np.max(confident[:150])  # too little force at first
    assert np.max(f) > 2.0 * np.max(steady)  # the robot stays stopped: it surges


def test_a_timid_person_lets_go_when_the_robot_feels_too_fast():
    timid = PersonParams(**QUIET, timidity=0.8)
    person = Person(timid, PATH, seed=0)
    forces(person, 2.0)  # stalled: surges
    surged = person.drive
    fast = 3.0 * timid.speed * PATH.tangent(0.0)
    forces(person, 0.5, xd=fast, t0=2.0)
    assert person.drive < surged
    assert person.drive >= 1.0 - timid.timidity


def test_across_loops_it_accommodates_to_the_loop_the_robot_made():
    def radius_scale_after_two_loops(rate: float) -> float:
        person = Person(PersonParams(**QUIET, accommodation=rate), PATH, seed=0)
        big = Circle(PATH.center, 0.055, clockwise=True)  # the robot made it trace 10 % larger
        for k in range(9500):  # two loops in 9 s, then a little more
            s = (k / 9000 * 2.0) % 1.0
            person.force(k * 0.001, big.point(s), ZERO)
        return person._radius_scale

    assert radius_scale_after_two_loops(0.0) == 1.0
    assert radius_scale_after_two_loops(0.2) == pytest.approx(1.0 + 0.1 * (1 - 0.8**2), abs=0.01)


def test_tremor_is_a_narrow_band_around_its_frequency_of_its_std():
    p = PersonParams(aim_noise=0.0, speed_noise=0.0, tremor=0.5, tremor_hz=9.0, stiffness=10.0,
                     damping=0.0, max_lead=0.005)  # fmt: skip
    f = forces(Person(p, PATH, 0), 20.0)[2000:, 2]
    spectrum = np.abs(np.fft.rfft(f - f.mean())) ** 2
    hz = np.fft.rfftfreq(len(f), 0.001)
    assert 7.5 < hz[np.argmax(spectrum)] < 10.5
    assert np.std(f) == pytest.approx(0.5, rel=0.25)


def test_the_non_dominant_hand_is_worse_and_can_be_as_good():
    d = PersonParams()
    n = non_dominant(d, 1.0)
    assert n.aim_noise > d.aim_noise and n.delay > d.delay and n.tremor > d.tremor
    assert n.correction < d.correction and n.speed < d.speed
    assert non_dominant(d, 0.0) == d
    with pytest.raises(ParameterError, match=r"asymmetry = 1\.5 is out of range \[0, 1\]"):
        non_dominant(d, 1.5)


@pytest.mark.slow
def test_closed_loop_a_typical_person_traces_at_a_human_speed_and_force():
    station, xs, fs = closed_loop(PersonParams(), "standalone", 6.0)
    speed = np.linalg.norm(np.diff(xs[2000:], axis=0), axis=1).mean() / 0.001
    assert 0.06 < speed < 0.11
    # f = B v through the admittance: 83.3 N s/m x ~0.08 m/s
    assert 4.0 < np.linalg.norm(fs[2000:], axis=1).mean() < 10.0
    assert station.path.progress(xs)[-1] > 1.0


@pytest.mark.slow
def test_a_field_that_pulls_the_forearm_off_the_intent_raises_force_and_disagreement():
    # a person tracing 15 % outside (7.5 mm) against the IC's tunnel of 5 mm, no reference
    person = PersonParams(radius_bias=0.15)
    field = LawParams(ic="reference_point", reference_speed=0.0)
    _, _, alone = closed_loop(person, "standalone", 6.0, field)
    station, _, pulled = closed_loop(person, "impedance", 6.0, field)
    assert (
        np.linalg.norm(pulled[2000:], axis=1).mean() > np.linalg.norm(alone[2000:], axis=1).mean()
    )
    assert math.isfinite(station.last.eta_exec)


def test_a_force_ceiling_caps_the_push_and_rises_with_the_surges():
    timid = PersonParams(**QUIET, timidity=0.5, force_ceiling=2.0, surge_gain=0.0)
    f = np.linalg.norm(forces(Person(timid, PATH, seed=0), 2.0), axis=1)
    assert f.max() == pytest.approx(2.0)  # the hand leads the held forearm by far more
    free = np.linalg.norm(forces(Person(timid.replace(force_ceiling=None), PATH, 0), 2.0), axis=1)
    assert free.max() > 2.0 * f.max()
    person = Person(timid.replace(surge_gain=0.7), PATH, seed=0)
    f = np.linalg.norm(forces(person, 2.0), axis=1)
    assert person.ceiling == pytest.approx(2.0 * person.drive / 0.5)
    assert f.max() == pytest.approx(person.ceiling, rel=1e-6) and person.ceiling > 2.0


@pytest.mark.parametrize("name", list(REFERENCE_PEOPLE))
def test_forces_and_hands_are_those_of_the_stored_reference(name):
    params, path, seed = REFERENCE_PEOPLE[name]
    forces, hands = recorded(Person(params, path, seed))
    stored = np.load(REFERENCE)
    np.testing.assert_allclose(forces, stored[f"{name}: force"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(hands, stored[f"{name}: hand"], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("name", ["typical", "timid with a ceiling"])
def test_the_kernel_and_after_step_leave_the_person_as_force_does(name):
    params, path, seed = REFERENCE_PEOPLE[name]
    by_force, by_kernel = Person(params, path, seed), Person(params, path, seed)
    args = by_kernel.compiled_step_args()
    kernel_steps = 0
    for t, x, xd in zip(*reference_trace(), strict=True):
        expected = by_force.force(t, x, xd)
        if by_kernel.plan_due(t):
            got = by_kernel.force(t, x, xd)
        else:
            got = np.empty(3)
            by_kernel.after_step(person_step(t, x, xd, *args, got))
            kernel_steps += 1
        np.testing.assert_array_equal(got, expected)
        np.testing.assert_array_equal(by_kernel.hand, by_force.hand)
    assert kernel_steps > 0.98 * len(reference_trace()[0])
    for a, b in zip(args, by_force.compiled_step_args(), strict=True):
        np.testing.assert_array_equal(a, b)
    python_state = ("_next_plan", "_end", "_phase", "_planned_t", "_expected_trail",
                    "_radial_aim", "_radius_scale", "_speed", "_stalled")  # fmt: skip
    for attribute in python_state:
        assert getattr(by_kernel, attribute) == getattr(by_force, attribute), attribute


def test_only_a_person_on_a_circle_has_the_kernels_arguments():
    with pytest.raises(ParameterError, match="on a Circle, not on a Polyline"):
        Person(PersonParams(), HEXAGON, 0).compiled_step_args()


def test_the_submovement_rows_suffice_for_the_densest_plans():
    # a 1.5-s submovement every 50 ms: 30 under way, the most any parameters give
    dense = PersonParams(duration=1.5, replan_min=0.05, replan_max=0.05)
    forces(Person(dense, PATH, seed=0), 5.0)


def test_more_submovements_than_rows_is_an_error_that_says_so(monkeypatch):
    monkeypatch.setattr(person_module, "move_capacity", lambda params: 1)
    # the second plan comes 0.15-0.3 s after the first, whose 0.4 s are not over
    with pytest.raises(SubmovementOverflow, match=r"1 submovements under way at t = 0\.\d+ s"):
        forces(Person(PersonParams(), PATH, seed=0), 1.0)


@given(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_the_kernels_planar_distance_is_pythons_to_the_last_bit(x, y):
    assume(not 0.0 < max(abs(x), abs(y)) < 2.0**-1022)  # below the normal range, left out
    assert person_module._hypot(x, y) == math.hypot(x, y)
