"""Invariants of the law over random positions, forces and parameters (hypothesis)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import Circle, LawParams, Polyline, make_law
from controller.follower import follow
from controller.params import MODES
from controller.performance import Context, directness, smoothness
from controller.vec import angle

CIRCLE = Circle((0.5, 0.0, 0.4), 0.05)
FIGURE = Polyline(
    [(0.0, 0.0, 0.0), (0.05, 0.03, 0.01), (0.1, 0.0, 0.0), (0.05, -0.03, -0.01)], closed=True
)

coordinate = st.floats(-0.12, 0.12, allow_nan=False)
position = st.tuples(coordinate, coordinate, st.floats(-0.05, 0.05)).map(np.array)
force = st.tuples(*[st.floats(-60.0, 60.0)] * 3).map(np.array)
forces = st.lists(force, min_size=1, max_size=40)
params = st.builds(
    LawParams,
    attraction=st.floats(0.0, 10.0),
    v_max=st.floats(0.01, 0.5),
    cutoff_hz=st.floats(0.5, 100.0),
    smoothness_weight=st.floats(0.01, 1.0),
    directness_weight=st.floats(0.0, 1.0),
    smoothness_slope=st.floats(0.0, 5.0),
    directness_slope=st.floats(0.1, 5.0),
    input_gate=st.booleans(),
)


@settings(max_examples=150, deadline=None)
@given(mode=st.sampled_from(MODES), p=params, offset=position, fs=forces)
def test_every_eta_is_in_unit_interval_and_v_s_is_bounded(mode, p, offset, fs):
    law = make_law(mode, p, CIRCLE)
    x = CIRCLE.center + offset
    for f in fs:
        c = law.step(x, f)
        for eta in (c.eta_h, c.eta_r, c.eta_s, c.eta_exec, *c.factors_h, *c.factors_exec):
            assert 0.0 <= eta <= 1.0
        assert np.linalg.norm(c.v_s) <= p.v_max * (1 + 1e-12)
        assert np.all(np.isfinite(c.v_s))
        x = x + c.v_s * p.dt


@settings(max_examples=200, deadline=None)
@given(path=st.sampled_from([CIRCLE, FIGURE]), offset=position)
def test_the_goal_lies_on_the_path_ahead_of_s_near(path, offset):
    x = (CIRCLE.center if path is CIRCLE else np.array([0.05, 0.0, 0.0])) + offset
    goal = follow(path, x, dilation=1.02, rho_min=0.015)
    assert path.distance(goal.x_d[None, :])[0] < 1e-12
    ahead = (goal.s_c - goal.s_near) % 1.0
    assert 0.0 < ahead <= 0.5 + 1e-12 if path is CIRCLE else 0.0 < ahead < 1.0
    if path is CIRCLE:
        rel = x - CIRCLE.center
        farthest = math.hypot(math.hypot(rel[0], rel[1]) + CIRCLE.radius, rel[2])
    else:
        farthest = np.max(np.linalg.norm(FIGURE.points - x, axis=1))
    enclosing = farthest <= goal.rho
    if not enclosing:
        assert math.isclose(np.linalg.norm(x - goal.x_d), goal.rho, rel_tol=1e-9, abs_tol=1e-12)


@settings(max_examples=100, deadline=None)
@given(offset=position, fs=forces)
def test_standalone_executes_v_h_with_no_disagreement(offset, fs):
    law = make_law("standalone", LawParams(v_max=2.0), CIRCLE)
    for f in fs:
        c = law.step(CIRCLE.center + offset, f * 0.1)
        np.testing.assert_array_equal(c.v_s, c.v_h)
        if np.linalg.norm(c.v_h) > 1e-9:
            assert angle(c.v_h, c.v_s) < 1e-7


@settings(max_examples=60, deadline=None)
@given(offset=position, fs=forces)
def test_with_the_gate_on_zero_force_makes_v_s_decay_to_zero(offset, fs):
    law = make_law("shared", LawParams(), CIRCLE)
    x = CIRCLE.center + offset
    for f in fs:
        law.step(x, f)
    previous = math.inf
    for _ in range(2000):
        c = law.step(x, np.zeros(3))
        speed = float(np.linalg.norm(c.v_s))
        assert speed <= previous + 1e-15
        previous = speed
    assert previous < 1e-9


vector = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda v: math.hypot(*v) > 1e-6)


@settings(max_examples=200, deadline=None)
@given(vector, vector, vector, st.floats(0.0, 5.0))
def test_factors_are_the_exponential_of_the_angle(v, v_prev, tangent, slope):
    """The factors write the angle out for speed: it must be controller.vec.angle's."""
    context = Context(v_prev, tangent)
    assert smoothness(v, context, slope) == math.exp(-slope * angle(v_prev, v))
    assert directness(v, context, slope) == math.exp(-slope * angle(tangent, v))
