"""The compiled law (app/loop/compiled.py) against controller/'s reference law: the same
commands, within 1e-9 relative (1e-12 absolute near zero), on traces a simulated person
recorded on the real model and on adversarial inputs, in every mode it covers (the impedance
mode with IC force_field, across the field's band edge r_h and its full-strength range r_r and
exactly on the path)."""

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.loop import compiled
from app.loop.compiled import COMPILED_MODES, CompiledLaw, compiles, station_law
from app.loop.person import default_person
from app.loop.samples import COLUMN, FACTOR_COLUMNS, SAMPLE_COLUMNS, vector_columns
from app.loop.station import Station
from app.loop.trial import Trial
from controller import Circle, Command, LawParams, ParameterError, Polyline, make_law
from controller.law import Impedance, ReferencePoint, Shared, Standalone
from robot.robot import Robot

RTOL, ATOL = 1e-9, 1e-12
CIRCLE = Circle((0.5, 0.0, 0.4), 0.05)
VARIANTS = {
    "default": LawParams(),
    "lag 10": LawParams(smoothness_lag=10),
    "gate off": LawParams(input_gate=False),
    "dead-band 2 N": LawParams(force_deadband=2.0),
    "band 1-3 mm": LawParams(band_radius=0.001, field_range=0.003),
    "no band": LawParams(band_radius=0.0, field_range=0.002),
}
"""The parameters every equivalence test runs with (smoothness_lag 1 is the default; the last
two change only the impedance mode's field: a person's trace crosses both r_h and r_r in the
first, and the field acts from d = 0 on in the second)."""


def assert_same_steps(mode: str, params: LawParams, path: Circle, inputs) -> None:
    """Both laws from rest through the same (x, f) sequence: every field of every step's
    Command the same (each field compared over all the steps at once)."""
    reference, law = make_law(mode, params, path), CompiledLaw(mode, params, path)
    got, expected = [], []
    for x, f in inputs:
        x, f = np.asarray(x, dtype=float), np.asarray(f, dtype=float)
        got.append(law.step(x, f))
        expected.append(reference.step(x, f))
    for name in Command.__slots__:
        np.testing.assert_allclose(
            np.array([getattr(c, name) for c in got], dtype=float),
            np.array([getattr(c, name) for c in expected], dtype=float),
            rtol=RTOL, atol=ATOL, err_msg=name,
        )  # fmt: skip


@pytest.fixture(scope="module")
def robot():
    return Robot()


@pytest.fixture(scope="module", params=list(VARIANTS))
def trace(request, robot):
    """(params, rows) of 3 s in each mode: a simulated person's trial on the real model."""
    params = VARIANTS[request.param]
    traces = {}
    for mode in COMPILED_MODES:
        station = Station(robot, mode, params)
        station.reset()
        person = default_person(station.path, seed=7)
        rows = np.zeros((3000, len(SAMPLE_COLUMNS)))
        trial = Trial(station)
        for row in rows:
            trial.step(person.force(station.t, station.state.x, station.state.xd), person.hand, row)
        traces[mode] = (station.path, rows)
    return params, traces


@pytest.mark.parametrize("mode", COMPILED_MODES)
def test_the_compiled_law_steps_as_the_reference_on_a_persons_trace(trace, mode):
    params, traces = trace
    path, rows = traces[mode]
    assert np.ptp(rows[:, COLUMN["s_near"]]) > 0.3, "the person went round"
    if mode == "impedance":
        d = path.distance(rows[:, vector_columns("x")])
        assert d.min() < 1e-12, "the trace starts on the path"
        assert d.max() > params.band_radius, "the field acted"
    inputs = zip(rows[:, vector_columns("x")], rows[:, vector_columns("f")], strict=True)
    assert_same_steps(mode, params, path, inputs)


def held(x, f, steps=30):
    return [(x, f)] * steps


CENTRE = np.array(CIRCLE.center)
ON_CIRCLE = CIRCLE.point(0.3)
OUTWARD = (CIRCLE.point(0.6) - CENTRE) / CIRCLE.radius
ADVERSARIAL = [
    *held(ON_CIRCLE, (0.0, 0.0, 0.0)),  # no force: nothing moves, every eta zero
    *held(ON_CIRCLE, (0.0, -6.0, 0.0)),
    *held(ON_CIRCLE, (0.6, 0.0, 0.3)),  # below the gate (1 N) and the 2 N dead-band
    *held(ON_CIRCLE, (0.0, 0.0, 0.0)),
    *held(CENTRE, (3.0, 0.0, 0.0)),  # at the centre: the sphere encloses the circle
    *held(CENTRE, (0.0, 0.0, 0.0)),
    *held(CENTRE + (0.0, 0.0, 0.2), (0.0, 0.0, -5.0)),  # above the centre
    *held(CIRCLE.point(0.0), (0.0, -5.0, 0.0)),  # exactly at s = 0
    *held(CENTRE + (1.0, -2.0, 0.5), (-50.0, 60.0, 0.0)),  # far outside; v_s saturated
    *held(CIRCLE.point(0.7) + (0.0, 0.0, 0.01), (2.0, 2.0, 0.0)),
    *held(ON_CIRCLE, (-8.0, 0.0, 0.0), steps=200),  # against the direction of travel
    # the impedance mode's field: d exactly 0 at s = 0 (no band: sigma(0) = 0, no division),
    # then just inside, at and just outside r_h and r_r (default and "band 1-3 mm"), and between,
    # outward with no force and inward with some
    *held(CIRCLE.point(0.0), (0.0, 0.0, 0.0)),
    *[
        (CIRCLE.point(0.6) + side * d * OUTWARD, (0.0, 0.0, 0.0) if side > 0 else (0.5, 0.5, 0.0))
        for edge in (0.001, 0.003, 0.005, 0.010)
        for d in (edge * (1.0 - 1e-12), edge, edge * (1.0 + 1e-12), edge * 1.5)
        for side in (1.0, -1.0)
    ],
    *held(CIRCLE.point(0.6) + (0.0, 0.0, 0.004), (0.0, 0.0, 0.0), steps=50),  # above the path
]


@pytest.mark.parametrize("mode", COMPILED_MODES)
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_the_compiled_law_steps_as_the_reference_on_adversarial_inputs(mode, variant):
    assert_same_steps(mode, VARIANTS[variant], CIRCLE, ADVERSARIAL)


coordinate = st.floats(-0.15, 0.15)
position = st.tuples(coordinate, coordinate, st.floats(-0.05, 0.05)).map(np.array)
force = st.tuples(*[st.floats(-60.0, 60.0)] * 3).map(np.array)


def law_params(field_width: float, **values) -> LawParams:
    """LawParams with field_range = band_radius + field_width (it must exceed band_radius)."""
    band = values.get("band_radius", LawParams().band_radius)
    return LawParams(field_range=band + field_width, **values)


params = st.builds(
    law_params,
    field_width=st.floats(1e-4, 0.02),
    band_radius=st.one_of(st.just(0.0), st.floats(0.0, 0.02)),
    field_normal_force=st.floats(0.0, 50.0),
    field_tangential_force=st.floats(0.0, 50.0),
    attraction=st.floats(0.0, 10.0),
    v_max=st.floats(0.01, 0.5),
    cutoff_hz=st.floats(0.5, 100.0),
    smoothness_weight=st.floats(0.01, 1.0),
    directness_weight=st.floats(0.0, 1.0),
    smoothness_slope=st.floats(0.0, 5.0),
    smoothness_lag=st.integers(1, 20),
    directness_slope=st.floats(0.1, 5.0),
    input_gate=st.booleans(),
    force_deadband=st.floats(0.0, 5.0),
    dilation=st.floats(1.0001, 3.0),
    rho_min=st.floats(1e-3, 0.1),
)
circle = st.builds(
    Circle,
    st.tuples(coordinate, coordinate, coordinate),
    st.floats(0.01, 0.2),
    st.booleans(),
    st.floats(-4.0, 4.0),
)


@settings(max_examples=100, deadline=None)
@given(
    mode=st.sampled_from(COMPILED_MODES),
    p=params,
    path=circle,
    inputs=st.lists(st.tuples(position, force), min_size=1, max_size=40),
)
def test_the_compiled_law_steps_as_the_reference_anywhere(mode, p, path, inputs):
    offset = path.center - CIRCLE.center
    assert_same_steps(mode, p, path, [(x + offset, f) for x, f in inputs])


near_path = st.tuples(
    st.floats(0.0, 1.0),
    *[st.one_of(st.just(0.0), st.floats(-0.03, 0.03))] * 2,
)
"""(s, radial, vertical): a point that far (m) from P(s), outward and up; zero offsets on the
path."""


@settings(max_examples=100, deadline=None)
@given(
    p=params,
    path=circle,
    inputs=st.lists(st.tuples(near_path, force), min_size=1, max_size=40),
)
def test_the_compiled_impedance_steps_as_the_reference_near_the_path(p, path, inputs):
    """Within a few centimetres of the path: in the band, across the transition and beyond."""
    xs = []
    for (s, radial, vertical), f in inputs:
        outward = (path.point(s) - path.center) / path.radius
        xs.append((path.point(s) + radial * outward + (0.0, 0.0, vertical), f))
    assert_same_steps("impedance", p, path, xs)


@pytest.mark.parametrize("mode", COMPILED_MODES)
def test_the_reset_law_starts_again_from_rest(mode):
    p = LawParams(smoothness_lag=3, band_radius=0.001, field_range=0.003)
    law = CompiledLaw(mode, p, CIRCLE)
    for x, f in ADVERSARIAL[:80]:
        law.step(np.asarray(x, dtype=float), np.asarray(f, dtype=float))
    law.reset()
    assert_same_steps(mode, p, CIRCLE, ADVERSARIAL[:80])


def test_a_station_steps_the_compiled_law_where_it_applies():
    square = Polyline([(0.0, 0.0, 0.4), (0.1, 0.0, 0.4), (0.1, 0.1, 0.4)])
    p, reference_point = LawParams(), LawParams(ic="reference_point")
    assert isinstance(station_law("standalone", p, CIRCLE), CompiledLaw)
    assert isinstance(station_law("shared", p, CIRCLE), CompiledLaw)
    assert isinstance(station_law("impedance", p, CIRCLE), CompiledLaw)
    law = station_law("impedance", reference_point, CIRCLE)
    assert isinstance(law, Impedance) and isinstance(law.field, ReferencePoint)
    assert isinstance(station_law("shared", p, square), Shared)
    assert isinstance(station_law("standalone", p, square), Standalone)
    assert isinstance(station_law("impedance", p, square), Impedance)
    assert not compiles("impedance", reference_point) and compiles("shared", reference_point)


def test_the_compiled_law_refuses_what_it_does_not_step():
    with pytest.raises(ParameterError, match="reference_point"):
        CompiledLaw("impedance", LawParams(ic="reference_point"), CIRCLE)


@pytest.mark.parametrize(
    ("mode", "ic"),
    [("shared", "force_field"), ("impedance", "force_field"), ("impedance", "reference_point")],
)
def test_every_column_of_the_row_is_this_steps(robot, mode, ic):
    """The compiled row writer (shared; impedance with force_field, its f_field not zero) and the
    Python one (impedance with reference_point) give the same columns."""
    station = Station(robot, mode, LawParams(ic=ic, band_radius=0.0))
    station.reset()
    f = np.array([0.0, -8.0, 0.0])
    for _ in range(40):
        command = station.step(f)
    handle = station.state.x + f / 200.0
    row = np.full(len(SAMPLE_COLUMNS), np.nan)
    station.record(command, f, handle, row)
    state = station.state
    expected = {"t": [station.t], "x": state.x, "handle": handle, "f": state.f, "f_person": f}
    for name in ("v_h", "v_r", "v_s", "x_d", "f_field"):
        expected[name] = getattr(command, name)
    for name in ("s_near", "eta_h", "eta_r", "eta_s", "eta_exec"):
        expected[name] = [getattr(command, name)]
    factors = (*command.factors_h, *command.factors_r, *command.factors_s, *command.factors_exec)
    expected.update({name: [value] for name, value in zip(FACTOR_COLUMNS, factors, strict=True)})
    expected["q"], expected["safety_ok"] = state.q, [1.0]
    assert isinstance(station.law, CompiledLaw) == (ic == "force_field")
    if ic == "force_field" and mode == "impedance":
        assert np.linalg.norm(command.f_field) > 0.0, "the field acts off the path"
    np.testing.assert_array_equal(row, np.concatenate([expected[n] for n in expected]))


def test_the_kernels_layout_is_the_sample_rows():
    """The kernels write by fixed slots (numba's cache would not see samples.py change)."""
    base = COLUMN["v_hx"]
    for name in ("v_h", "v_r", "v_s", "x_d", "f_field"):
        assert vector_columns(name).start - base == getattr(compiled, name.upper())
    for name in ("s_near", "eta_h", "eta_r", "eta_s", "eta_exec"):
        assert COLUMN[name] - base == getattr(compiled, name.upper())
    for who in ("h", "r", "s", "exec"):
        assert COLUMN[f"{who}_smoothness"] - base == getattr(compiled, f"FACTORS_{who.upper()}")
        assert COLUMN[f"{who}_directness"] == COLUMN[f"{who}_smoothness"] + 1
    assert COLUMN[FACTOR_COLUMNS[-1]] - base + 1 == compiled.LAW_VALUES
    starts = [vector_columns(name).start for name in ("x", "handle", "f", "f_person")]
    assert starts == [1, 4, 7, 10] and base == 13
    assert COLUMN["q1"] == base + compiled.LAW_VALUES
    assert SAMPLE_COLUMNS[-1] == "safety_ok" and len(SAMPLE_COLUMNS) == COLUMN["q1"] + 8


def test_the_kernels_are_ready_at_import():
    """Compiled, or loaded from numba's cache, on import: never at a first step in the loop."""
    code = (
        "import app.loop.compiled as c\n"
        "for f in (c._step, c.write_row):\n"
        "    assert len(f.signatures) == 1, f'{f.__name__} is not compiled'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
