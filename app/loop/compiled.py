"""The law's 1 kHz step compiled by numba, for the standalone and shared modes and the impedance
mode with IC `force_field`, on a `Circle`: the same `Command` as controller/'s law, from one
compiled call per period, and the period's sample row written by one more.

Per step (`_step`), as `controller.law.Law.step` with `Standalone`, `Shared` or `Impedance`:

1. the follower on the circle in closed form (Sec. 2.4, `Circle.nearest`, `Circle.goal`):
   s_near, d, rho, s_c, the goal x_d and the unit tangent at s_near;
2. the admittance of the measured force, eq. (2), with its dead-band: v_h;
3. the robot's command v_r = K_a (x_d - x), eq. (3);
4. the performance of v_h and of v_r, eq. (6): smoothness against the v_s executed
   `smoothness_lag` periods before, eq. (7), and directness, eq. (8);
5. standalone: v_s = saturate(v_h), eta_s its performance; shared: raw = eta_r v_r + eta_h v_h
   (eq. 4), eta_s the performance of raw, v = eta_s raw (eq. 5) or zero while the input gate is
   shut, then the low-pass and the saturation: v_s; impedance: the field f_field =
   sigma(d) (-F_n n + F_t t) of `ForceField.force` (d and n from x - P(s_near), t the tangent of
   step 1, none in the band), the second admittance, of f + f_field, with its own velocity and
   dead-band, then the saturation: v_s, eta_s its performance;
6. eta_exec, the performance of the executed v_s (eta_s itself outside shared); v_s joins the
   executed commands.

controller/'s pure-python law stays the reference: replay and the oracle tests use it, and
tests/test_loop_compiled.py checks this step against it. The impedance mode's other IC
(`reference_point`) and any other path are stepped by that law (`station_law` picks).

Written in Python on floats, the law's step is mostly the interpreter's calls; compiled, the
arithmetic is a small part of it and the rest is building the `Command` (figures in
docs/live.md). The signatures are given, so the kernels compile when this
module is imported, or load from numba's cache in app/loop/__pycache__, and never at a first
step inside the 1 kHz loop (as robot/interface.py). A kernel reads nothing of another module
but 2 pi (EPS is one of the constants it is given): numba freezes globals into the compiled
code, and its cache, keyed on this file alone, would not see them change. For the same reason
tests/test_loop_compiled.py checks the row layout below against app/loop/samples.py.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.loop.samples import FACTOR_NAMES
from controller import Command, LawParams, ParameterError, Path, make_law
from controller.admittance import Admittance
from controller.law import Law
from controller.paths import TWO_PI, Circle
from controller.vec import EPS

COMPILED_MODES = ("standalone", "shared", "impedance")
"""The modes `_step` implements; each one's code, the `mode` it is given, is its index here."""
STANDALONE, SHARED, IMPEDANCE = range(3)
COMPILED_ICS = ("force_field",)
"""The impedance mode's fields `_step` implements; `reference_point` keeps controller/'s law."""

# Slots of a law's constants (from its LawParams and circle).
(CX, CY, CZ, RADIUS, SIGN, START_ANGLE, DILATION, RHO_MIN, ATTRACTION, DECAY, GAIN, DEADBAND,
 SMOOTHNESS_WEIGHT, SMOOTHNESS_SLOPE, DIRECTNESS_WEIGHT, DIRECTNESS_SLOPE, LOWPASS, V_MAX, GATE,
 THRESHOLD, ZERO_NORM, BAND_RADIUS, FIELD_RANGE, FIELD_NORMAL_FORCE, FIELD_TANGENTIAL_FORCE,
 CONSTANTS) = range(26)  # fmt: skip
# Slots of its state: the admittance's v_h, the low-pass's output (shared), the total
# admittance's velocity (impedance), the cursor into the executed commands, and those:
# `smoothness_lag` v_s, the oldest at the cursor.
V_HUMAN, V_FILTERED, V_TOTAL, CURSOR, EXECUTED = 0, 3, 6, 9, 10
# The law's values of one sample row, in SAMPLE_COLUMNS order (v_hx to exec_directness).
V_H, V_R, V_S, X_D, F_FIELD = 0, 3, 6, 9, 12
S_NEAR, ETA_H, ETA_R, ETA_S, ETA_EXEC = range(15, 20)
FACTORS_H, FACTORS_R, FACTORS_S, FACTORS_EXEC = 20, 22, 24, 26
LAW_VALUES = 28

# The helpers have no signatures of their own: they compile into the two kernels below, which
# are all a process loads from the cache.


@njit(cache=True)
def _angle(a, b):
    """angle(a, b) = atan2(|a x b|, a . b), in [0, pi] (controller.vec.angle)."""
    ax, ay, az = a
    bx, by, bz = b
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    cross = math.sqrt(cx * cx + cy * cy + cz * cz)
    return math.atan2(cross, ax * bx + ay * by + az * bz)


@njit(cache=True)
def _angle_factor(a, b, slope):
    """exp(-slope angle(a, b)), as eqs. (7) and (8)."""
    return math.exp(-slope * _angle(a, b))


@njit(cache=True)
def _norm(v):
    """|v| of a 3-vector."""
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


@njit(cache=True)
def _saturate(v, limit):
    """v scaled down so that |v| <= limit (controller.vec.saturate)."""
    n = _norm(v)
    if n > limit:
        k = limit / n
        return (v[0] * k, v[1] * k, v[2] * k)
    return v


@njit(cache=True)
def _admittance(f, state, at, constants):
    """One period of eq. (2) under force f (N), its velocity (m/s) in state[at : at + 3]: updates
    and returns it; a force of norm below the dead-band is seen as zero
    (controller.admittance.Admittance)."""
    c = constants
    f0, f1, f2 = f
    gain = c[GAIN]
    if c[DEADBAND] != 0.0 and math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) < c[DEADBAND]:
        gain = 0.0
    a = c[DECAY]
    v = (a * state[at] + gain * f0, a * state[at + 1] + gain * f1, a * state[at + 2] + gain * f2)
    state[at], state[at + 1], state[at + 2] = v
    return v


@njit(cache=True)
def _force_field(x, near, tangent, constants):
    """IC force_field's f_field (N) at x (m) (controller.law.ForceField.force): sigma(d)
    (-F_n e_n / d + F_t t), e_n = x - near, d = |e_n|, t the unit tangent at the nearest point
    `near`; sigma = sin^2(pi (d - r_h) / (2 (r_r - r_h))) from 0 at r_h to 1 at r_r. Zero in
    the band d <= r_h, so never divided by d = 0."""
    c = constants
    e0, e1, e2 = x[0] - near[0], x[1] - near[1], x[2] - near[2]
    d = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    band, reach = c[BAND_RADIUS], c[FIELD_RANGE]
    if d <= band:
        return (0.0, 0.0, 0.0)
    sigma = 1.0
    if d < reach:
        # 0.25 TWO_PI is pi / 2 exactly, and the product is formed in ForceField's order
        sigma = math.sin(0.25 * TWO_PI * (d - band) / (reach - band)) ** 2
    normal, along = sigma * c[FIELD_NORMAL_FORCE] / d, sigma * c[FIELD_TANGENTIAL_FORCE]
    t0, t1, t2 = tangent
    return (along * t0 - normal * e0, along * t1 - normal * e1, along * t2 - normal * e2)


@njit(cache=True)
def _performance(v, before, tangent, constants, out, at):
    """eq. (6) of command v: returns eta and writes its factors, smoothness (eq. 7, against
    `before`, 1 when `before` is zero) and directness (eq. 8), into out[at], out[at + 1]; all
    zero for a zero command (controller.performance.Performance)."""
    if _norm(v) < constants[ZERO_NORM]:
        out[at] = out[at + 1] = 0.0
        return 0.0
    smooth = 1.0
    if _norm(before) >= constants[ZERO_NORM]:
        smooth = _angle_factor(before, v, constants[SMOOTHNESS_SLOPE])
    direct = _angle_factor(tangent, v, constants[DIRECTNESS_SLOPE])
    out[at], out[at + 1] = smooth, direct
    total = constants[SMOOTHNESS_WEIGHT] * smooth + constants[DIRECTNESS_WEIGHT] * direct
    return min(total, 1.0)


@njit("void(f8[:], f8[:], f8[::1], f8[::1], i8, f8[::1])", cache=True)
def _step(x, f, constants, state, mode, out):
    """Steps 1-6 of the module docstring for EE position x (m) and measured force f (N), (3,)
    each; `mode` is STANDALONE, SHARED or IMPEDANCE. Updates `state` and writes the law's values
    of the sample row (LAW_VALUES, by the slots above) into `out`."""
    c = constants
    # 1. the follower: Circle.nearest, then Circle.goal, Circle.point and Circle.tangent
    cx, cy, cz, radius, sign, start = c[CX], c[CY], c[CZ], c[RADIUS], c[SIGN], c[START_ANGLE]
    dx, dy, dz = x[0] - cx, x[1] - cy, x[2] - cz
    r = math.hypot(dx, dy)
    s_near = ((math.atan2(dy, dx) - start) * sign / TWO_PI) % 1.0
    d = math.hypot(r - radius, dz)
    rho = c[DILATION] * d if d >= c[RHO_MIN] else c[RHO_MIN]
    if r * radius == 0.0:
        s_c = (s_near + 0.5) % 1.0
    else:
        cos_phi = (r * r + radius * radius + dz * dz - rho * rho) / (2.0 * r * radius)
        s_c = (s_near + math.acos(max(-1.0, min(1.0, cos_phi))) / TWO_PI) % 1.0
    th = start + sign * TWO_PI * s_c
    x_d = (cx + radius * math.cos(th), cy + radius * math.sin(th), cz)
    th = start + sign * TWO_PI * s_near
    tangent = (-sign * math.sin(th), sign * math.cos(th), 0.0)

    # 2. the admittance, eq. (2)
    f0, f1, f2 = f[0], f[1], f[2]
    v_h = _admittance((f0, f1, f2), state, V_HUMAN, c)

    # 3. the robot's command, eq. (3)
    k = c[ATTRACTION]
    v_r = (k * (x_d[0] - x[0]), k * (x_d[1] - x[1]), k * (x_d[2] - x[2]))

    # 4. the performances of v_h and v_r
    cursor = EXECUTED + 3 * int(state[CURSOR])
    before = (state[cursor], state[cursor + 1], state[cursor + 2])
    eta_h = _performance(v_h, before, tangent, c, out, FACTORS_H)
    eta_r = _performance(v_r, before, tangent, c, out, FACTORS_R)

    # 5. the mode's v_s, and 6. eta_exec
    f_field = (0.0, 0.0, 0.0)
    if mode == SHARED:
        raw = (eta_r * v_r[0] + eta_h * v_h[0], eta_r * v_r[1] + eta_h * v_h[1],
               eta_r * v_r[2] + eta_h * v_h[2])  # fmt: skip
        eta_s = _performance(raw, before, tangent, c, out, FACTORS_S)
        gate_open = c[GATE] == 0.0 or math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) > c[THRESHOLD]
        b = c[LOWPASS]
        g = (1.0 - b) * eta_s if gate_open else 0.0
        y = (b * state[V_FILTERED] + g * raw[0], b * state[V_FILTERED + 1] + g * raw[1],
             b * state[V_FILTERED + 2] + g * raw[2])  # fmt: skip
        state[V_FILTERED], state[V_FILTERED + 1], state[V_FILTERED + 2] = y
        v_s = _saturate(y, c[V_MAX])
        eta_exec = _performance(v_s, before, tangent, c, out, FACTORS_EXEC)
    else:
        v = v_h
        if mode == IMPEDANCE:
            # the field from Circle.point(s_near), as ForceField's offset, not from d of step 1
            near = (cx + radius * math.cos(th), cy + radius * math.sin(th), cz)
            f_field = _force_field(x, near, tangent, c)
            total = (f0 + f_field[0], f1 + f_field[1], f2 + f_field[2])
            v = _admittance(total, state, V_TOTAL, c)
        v_s = _saturate(v, c[V_MAX])
        eta_s = eta_exec = _performance(v_s, before, tangent, c, out, FACTORS_S)
        out[FACTORS_EXEC], out[FACTORS_EXEC + 1] = out[FACTORS_S], out[FACTORS_S + 1]
    state[cursor], state[cursor + 1], state[cursor + 2] = v_s
    state[CURSOR] = (state[CURSOR] + 1.0) % ((state.shape[0] - EXECUTED) // 3)

    for i in range(3):
        out[V_H + i] = v_h[i]
        out[V_R + i] = v_r[i]
        out[V_S + i] = v_s[i]
        out[X_D + i] = x_d[i]
        out[F_FIELD + i] = f_field[i]
    out[S_NEAR], out[ETA_H], out[ETA_R] = s_near, eta_h, eta_r
    out[ETA_S], out[ETA_EXEC] = eta_s, eta_exec


@njit("void(f8[:], f8, f8[:], f8[:], f8[:], f8[:], f8[::1], f8[:], b1)", cache=True)
def write_row(out, t, x, handle, f, f_person, law, q, safety_ok):
    """One sample row into `out`, in SAMPLE_COLUMNS order: t (s), x (m), handle (m), f (N),
    f_person (N), the law's LAW_VALUES, q (rad, (7,)) and safety_ok."""
    out[0] = t
    for i in range(3):
        out[1 + i] = x[i]
        out[4 + i] = handle[i]
        out[7 + i] = f[i]
        out[10 + i] = f_person[i]
    out[13 : 13 + LAW_VALUES] = law
    for i in range(7):
        out[13 + LAW_VALUES + i] = q[i]
    out[20 + LAW_VALUES] = 1.0 if safety_ok else 0.0


class CompiledLaw:
    """The law of `mode`, one of COMPILED_MODES (impedance with an IC of COMPILED_ICS), on a
    `Circle`, stepped by `_step`: what a `Station` uses of `controller.law.Law` (`mode`,
    `params`, `path`, `factor_names`, `step`, `reset`), with the same `Command`s."""

    factor_names = FACTOR_NAMES

    def __init__(self, mode: str, params: LawParams, path: Circle) -> None:
        if not compiles(mode, params):
            raise ParameterError(
                f"the compiled law steps the modes {', '.join(COMPILED_MODES)} (impedance with "
                f"ic {', '.join(COMPILED_ICS)} only), got mode {mode!r} with ic {params.ic!r}"
            )
        self.mode = mode
        self.params = params
        self.path = path
        p = params
        human = Admittance(p.mass, p.damping, p.dt, p.force_deadband)
        weights = p.smoothness_weight + p.directness_weight
        constants = np.empty(CONSTANTS)
        constants[[CX, CY, CZ]] = path.center
        constants[[RADIUS, SIGN, START_ANGLE]] = (
            path.radius,
            -1.0 if path.clockwise else 1.0,
            path.start_angle,
        )
        constants[[DILATION, RHO_MIN, ATTRACTION]] = (p.dilation, p.rho_min, p.attraction)
        constants[[DECAY, GAIN, DEADBAND]] = (human.a, human.gain, human.deadband)
        constants[[SMOOTHNESS_WEIGHT, SMOOTHNESS_SLOPE, DIRECTNESS_WEIGHT, DIRECTNESS_SLOPE]] = (
            p.smoothness_weight / weights,
            p.smoothness_slope,
            p.directness_weight / weights,
            p.directness_slope,
        )
        constants[LOWPASS] = math.exp(-2.0 * math.pi * p.cutoff_hz * p.dt)  # as Shared's
        constants[[V_MAX, GATE, THRESHOLD]] = (p.v_max, p.input_gate, p.input_threshold)
        constants[ZERO_NORM] = EPS
        constants[[BAND_RADIUS, FIELD_RANGE, FIELD_NORMAL_FORCE, FIELD_TANGENTIAL_FORCE]] = (
            p.band_radius,
            p.field_range,
            p.field_normal_force,
            p.field_tangential_force,
        )
        self.constants = constants
        """The `_step` kernel's constants, by the slots above."""
        self.mode_code = COMPILED_MODES.index(mode)
        """The `_step` kernel's mode: the index of `mode` in COMPILED_MODES."""
        self.state = np.zeros(EXECUTED + 3 * p.smoothness_lag)
        """The `_step` kernel's state, by the slots above."""
        self.values = np.zeros(LAW_VALUES)
        """The last step's values of the sample row (LAW_VALUES, SAMPLE_COLUMNS order); the
        last `Command`'s vectors are views of it."""

    def reset(self) -> None:
        """Back to rest: every internal velocity zero."""
        self.state[:] = 0.0

    def step(self, x: np.ndarray, f: np.ndarray) -> Command:
        """One period: EE position x (m) and measured force f (N), float arrays (3,), in; the
        command record out."""
        # A new buffer per step, not one reused: the Command's vectors are views of it, and a
        # caller may keep a Command.
        out = np.empty(LAW_VALUES)
        _step(x, f, self.constants, self.state, self.mode_code, out)
        self.values = out
        return command(out)


def command(out: np.ndarray) -> Command:
    """The `Command` of one step's values `out` (LAW_VALUES), its vectors views of `out`."""
    s_near, eta_h, eta_r, eta_s, eta_exec, h0, h1, r0, r1, s0, s1, e0, e1 = out[S_NEAR:].tolist()
    return Command(
        out[V_H : V_H + 3], out[V_R : V_R + 3], out[V_S : V_S + 3], out[X_D : X_D + 3],
        s_near, eta_h, eta_r, eta_s, eta_exec, (h0, h1), (r0, r1), (s0, s1), (e0, e1),
        out[F_FIELD : F_FIELD + 3],
    )  # fmt: skip


def compiles(mode: str, params: LawParams) -> bool:
    """`_step` implements the law of `mode` with `params` (on a `Circle`): a mode of
    COMPILED_MODES, with an IC of COMPILED_ICS in the impedance mode."""
    return mode in COMPILED_MODES and (mode != "impedance" or params.ic in COMPILED_ICS)


def station_law(mode: str, params: LawParams, path: Path) -> Law | CompiledLaw:
    """The law a `Station` steps: the compiled one where it applies (`compiled`: standalone,
    shared and impedance with IC force_field, on a `Circle`), controller/'s otherwise
    (`make_law` refuses an unknown mode)."""
    if isinstance(path, Circle) and compiles(mode, params):
        return CompiledLaw(mode, params, path)
    return make_law(mode, params, path)
