"""A simulated person: an intent of their own, carried out by a hand joined to the robot-held
forearm through the arm's endpoint impedance.

The hand (the arm's equilibrium point, in the sense of Flash 1987) moves along the person's own
intended trajectory; the force the robot measures is the arm's spring and damper between that
hand and the forearm the robot carries,

    f = sat_c(g (K_arm (x_hand - x) + B_arm (v_hand - xdot))) + tremor,

(sat_c scales the push down to norm c when it is larger: a timid person's force ceiling, see
below; no ceiling for a confident person) so when the robot moves the forearm off the
person's intent (the IC field pulling toward the circle, the shared blend, a brake) the force
and the disagreement rise by mechanics. g is the person's drive (1 for a confident person;
below 1 for a timid one, see below).

The intent, per submovement (every `replan_min`..`replan_max` s, from sight `delay` s old):

1. where the person means to be: a phase along the path that advances at their own `speed`.
   They expect the EE they see (`delay` s old) to trail that intent by an amount they learn
   over `forward_tau` s (a forward model of arm and robot); a share `phase_correction` of the
   unexpected part of the trail is given up toward what they see at each submovement, as
   people correct the phase of a rhythm toward what they perceive (1: re-planned from sight;
   0: their own timing only). It is never more than `max_lead` of arc ahead of what they see:
   they wait for the robot rather than run away from it;
2. where the hand goes: that phase `duration` s ahead, on the person's own copy of the path,
   scaled about its centre by (1 + `radius_bias`), moved outward by an aim that grows by a
   share `correction` of the radial error they see at each submovement (the EE inside their
   own shape: aim further out), with a Gaussian aiming error of std `aim_noise` x the
   submovement's amplitude (signal-dependent noise);
3. how: a minimum-jerk displacement of `duration` s from where the last plan would have ended
   to the new target, superposed on the submovements still under way (Flash and Henis 1991).

Behaviours the paper reports, each off at 0:

- correcting direction when braked or pulled: `phase_correction` (above) re-plans from where
  the EE is seen, so a robot that brakes or pulls the forearm changes the next submovement's
  direction ("users ... react by correcting their low efficient inputs", Sec. 2.2);
- timid people (Sec. 4): drive g starts at 1 - `timidity`, too little force, so the robot
  crawls or stops at its input gate; while the felt speed stays below a fifth of their `speed`
  at two plans in a row the drive surges by exp(`surge_gain`) per submovement (up to 1.5),
  and it drops by the share `let_go` when the felt speed exceeds `comfort_ratio` x `speed`
  ("increased force sharply ... just to quickly decrease it again when speed grew out of their
  comfort zone");
- stops (Sec. 4: "applied too little force, probably for fear of damaging the robot ... lack
  of human force often leads to robot intermittent stops"): a timid person's push never
  exceeds a ceiling c that starts at `force_ceiling` and rises and falls with the drive's
  surges and letting go, c = `force_ceiling` g / (1 - `timidity`). Under a pure admittance
  (standalone: v = f/B) a ceiling below what the robot needs to move holds it stopped however
  far the hand leads, until a surge lifts the ceiling; the stop is the trigger of the next
  surge, as an event-triggered intermittent controller acts (Gawthrop, Loram, Lakie and Gollee
  2011);
- accommodation across loops: at the end of each loop of the EE, the person's own radius and
  speed move a share `accommodation` of the way toward what the loop actually was.

`force(t, x, xd)` is called once per control step; `hand` is the hand's position after it.

Its per-step part is compiled by numba, in two kernels on preallocated arrays:
`see_and_watch` (the delay ring of the EE seen, the loop watch) and `hand_and_push` (the hand
from the submovements under way, the push, its ceiling and the tremor); `person_step` is both
on a `Circle`, the path parameter in closed form, and can be called from another kernel (a
compiled 1 kHz tick: `Person.plan_due`, `Person.compiled_step_args` and `Person.after_step`
give its contract). What draws from the random stream stays in Python, in the stream's order:
the plans, every 150-300 ms, and the refill of the tremor's noise block; so do the
accommodation after a loop and, on another path than a circle, the nearest point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from app.loop.conditions import HANDS
from controller.errors import PbscError
from controller.params import DT, ParameterError, RangedParams, ranged
from controller.paths import TWO_PI, Circle, Path

_TREMOR_BANDWIDTH_HZ = 2.0
_NOISE_BLOCK = 1024
_STALL = 0.2
"""Felt speed, in the person's speeds, below which a timid person feels the robot stopped."""
_MAX_DRIVE = 1.5
"""Largest drive a surge reaches (1: a confident person's)."""


@dataclass(frozen=True, slots=True)
class PersonParams(RangedParams):
    """One hand of one person; defaults are a typical healthy dominant hand (docs/study.md
    gives the source of each)."""

    # the intent
    speed: float = ranged(0.09, 0.02, 0.25, "m/s", "the person's own pace along the path")
    speed_noise: float = ranged(0.1, 0.0, 1.0, "", "relative std of the pace per submovement")
    radius_bias: float = ranged(0.0, -0.5, 0.5, "", "relative size error of their own path")
    delay: float = ranged(0.12, 0.0, 0.4, "s", "visual delay: the EE seen is this old")
    replan_min: float = ranged(0.15, 0.05, 1.0, "s", "shortest interval between submovements")
    replan_max: float = ranged(0.30, 0.05, 1.0, "s", "longest interval between submovements")
    duration: float = ranged(0.4, 0.1, 1.5, "s", "duration of one minimum-jerk submovement")
    forward_tau: float = ranged(1.0, 0.05, 10.0, "s", "time to learn how far the EE trails")
    max_lead: float = ranged(0.05, 0.005, 0.3, "m", "largest arc the intent leads the EE seen")
    phase_correction: float = ranged(
        0.5, 0.0, 1.0, "", "share of an unexpected trail of the EE seen given up per plan"
    )
    correction: float = ranged(0.2, 0.0, 1.0, "", "share of the radial error seen aimed off")
    aim_noise: float = ranged(0.1, 0.0, 1.0, "", "std of the aiming error, in amplitudes")

    # the arm
    stiffness: float = ranged(300.0, 10.0, 3000.0, "N/m", "arm endpoint stiffness K_arm")
    damping: float = ranged(10.0, 0.0, 100.0, "N s/m", "arm endpoint damping B_arm")
    tremor: float = ranged(0.3, 0.0, 5.0, "N", "std of the physiological tremor per axis")
    tremor_hz: float = ranged(9.0, 3.0, 15.0, "Hz", "centre frequency of the tremor")

    # the behaviours the paper reports (0: off)
    timidity: float = ranged(0.0, 0.0, 0.95, "", "share of the drive a timid person holds back")
    surge_gain: float = ranged(0.7, 0.0, 3.0, "", "log growth of a timid drive while stalled")
    let_go: float = ranged(0.4, 0.0, 0.9, "", "share of the drive dropped when it feels fast")
    comfort_ratio: float = ranged(1.5, 1.0, 5.0, "", "felt speed, in speeds, where they let go")
    force_ceiling: float | None = ranged(
        None, 0.0, 100.0, "N", "largest push a timid person allows at first (None: no ceiling)",
        low_open=True,
    )  # fmt: skip
    accommodation: float = ranged(0.2, 0.0, 1.0, "", "share of each loop the person adopts")

    kind = "person parameter"

    def __post_init__(self) -> None:
        self._check_ranges()
        if self.replan_max < self.replan_min:
            raise ParameterError(
                f"replan_max = {self.replan_max!r} is out of range "
                f"[{self.replan_min:g}, 1] (must be >= replan_min)"
            )


def _tremor_coefficients(std: float, hz: float, dt: float) -> tuple[float, float, float]:
    """AR(2) y_k = a1 y_{k-1} - a2 y_{k-2} + g e_k with poles r exp(+-i 2 pi hz dt), r from the
    bandwidth, and g chosen so that the stationary std of y is `std` (N)."""
    r = math.exp(-math.pi * _TREMOR_BANDWIDTH_HZ * dt)
    a1 = 2.0 * r * math.cos(2.0 * math.pi * hz * dt)
    a2 = r * r
    variance_per_unit = (1.0 + a2) / ((1.0 - a2) * ((1.0 + a2) ** 2 - a1 * a1))
    return a1, a2, std / math.sqrt(variance_per_unit)


# The per-step part of `Person.force`, compiled by numba: `see_and_watch` and `hand_and_push`,
# and `person_step`, both in one call on a `Circle`. The signatures are given, so the kernels
# compile (or load from numba's cache in app/loop/__pycache__) when this module is imported, never
# at a first step inside the 1 kHz loop; a kernel reads nothing of another module but 2 pi, as
# app/loop/compiled.py says why. The kernels give the forces of the pure-Python statement they
# replaced bit for bit (tests/test_loop_person.py holds that statement's forces): so they
# square through libm's pow, as Python's `** 2` does, not x * x (`_min_jerk` says why), and
# take planar distances with `_hypot`, not libm's hypot.

# Slots of a person's constants (`Person._constants`), fixed for its life; CX to START_ANGLE
# are its path's, a `Circle`'s (NaN on another path).
(CX, CY, CZ, SIGN, START_ANGLE, CENTRE_X, CENTRE_Y, STIFFNESS, DAMPING, DURATION, TREMOR_A1,
 TREMOR_A2, TREMOR_GAIN, SQUARE, CONSTANTS) = range(15)  # fmt: skip
# Slots of its per-step state (`Person._state`): the steps taken, the EE seen at the last one
# (m, (3,)), the origin of the submovements under way (m, (3,)) and how many there are, the
# drive and the push's ceiling (N), the cursor into the noise block, the tremor filter's
# (y_{k-1}, y_{k-2}) per axis, and the loop watch's (`see_and_watch`).
K, SEEN, ORIGIN, MOVES, DRIVE, CEILING, NOISE_K, TREMOR = 0, 1, 4, 7, 8, 9, 10, 11
(LOOP_S, LOOP_PROGRESS, LOOP_NEXT, LOOP_T, LOOP_RADIUS_SUM, LOOP_COUNT, LOOP_MEAN_RADIUS,
 LOOP_DURATION, STATE) = range(17, 26)  # fmt: skip


@njit("UniTuple(f8, 2)(f8, f8)", cache=True)
def _min_jerk(tau, square):
    """`min_jerk` with `square` = 2.0: a literal 2 would let LLVM fold the pow into x * x, which
    differs from libm's pow (what Python's `** 2` calls) in the last bit for some x."""
    if tau >= 1.0:
        return 1.0, 0.0
    t2 = tau * tau
    return t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - tau) ** square


def min_jerk(tau: float) -> tuple[float, float]:
    """Position and rate (per unit duration) of the minimum-jerk profile at tau in [0, 1]
    (Flash and Hogan 1985): 10 tau^3 - 15 tau^4 + 6 tau^5, and its derivative."""
    return _min_jerk(tau, 2.0)


@njit(cache=True)
def _exact_square(v):
    """v^2 as hi + lo exactly (Dekker's product on Veltkamp's halves of v)."""
    split = v * 134217729.0
    hi = split - (split - v)
    lo = v - hi
    square = v * v
    return square, hi * hi - square + 2.0 * hi * lo + lo * lo


@njit("f8(f8, f8)", cache=True)
def _hypot(x, y):
    """sqrt(x^2 + y^2) as CPython's math.hypot computes it (the squares summed exactly in
    double length, then one differential correction of the root: correctly rounded but for
    rare cases), not as libm's hypot, which numba calls and which differs from it in the last
    bit for some 0.5 % of inputs. Inputs below 2^-1022 (no distance here) are not rescaled."""
    x, y = abs(x), abs(y)
    if math.isinf(x) or math.isinf(y):
        return math.inf
    if math.isnan(x) or math.isnan(y):
        return math.nan
    biggest = max(x, y)
    if biggest == 0.0:
        return 0.0
    scale = math.ldexp(1.0, -math.frexp(biggest)[1])
    # total - 1 + (lost_squares + lost_sums): the sum of the scaled squares so far, as exact
    # as CPython keeps it
    total, lost_squares, lost_sums = 1.0, 0.0, 0.0
    for v in (x * scale, y * scale):
        hi, lo = _exact_square(v)
        new_total = total + hi
        lost_sums += (total - new_total) + hi
        lost_squares += lo
        total = new_total
    root = math.sqrt(total - 1.0 + (lost_squares + lost_sums))
    hi, lo = _exact_square(root)
    new_total = total - hi
    lost_sums += (total - new_total) - hi
    lost_squares -= lo
    remainder = new_total - 1.0 + (lost_squares + lost_sums)
    return (root + remainder / (2.0 * root)) / scale


@njit("b1(f8, f8[:], f8, f8[::1], f8[::1], f8[:, ::1])", cache=True)
def see_and_watch(t, x, s_near, constants, state, seen):
    """The step's sight and loop watch, at time t (s), the EE at x (m, (3,)) and at path
    parameter s_near: x joins the delay ring `seen` ((n_seen + 1, 3), m), the EE seen `delay` s
    ago (x itself in the first `delay` s) goes to state[SEEN:SEEN + 3], and the watch unwraps
    s_near and sums the EE's planar distance from the person's centre. Returns True when this
    step completes a loop; its mean distance (m) and duration (s) are then in
    state[LOOP_MEAN_RADIUS] and state[LOOP_DURATION]."""
    n = seen.shape[0]
    k = int(state[K])
    here = k % n
    seen[here, 0], seen[here, 1], seen[here, 2] = x[0], x[1], x[2]
    old = (k - (n - 1)) % n if k >= n - 1 else here
    state[SEEN], state[SEEN + 1], state[SEEN + 2] = seen[old, 0], seen[old, 1], seen[old, 2]
    state[K] = k + 1
    ds = s_near - state[LOOP_S]
    state[LOOP_S] = s_near
    state[LOOP_PROGRESS] += ds - round(ds)
    state[LOOP_RADIUS_SUM] += _hypot(x[0] - constants[CENTRE_X], x[1] - constants[CENTRE_Y])
    state[LOOP_COUNT] += 1.0
    if state[LOOP_PROGRESS] < state[LOOP_NEXT]:
        return False
    state[LOOP_NEXT] += 1.0
    state[LOOP_MEAN_RADIUS] = state[LOOP_RADIUS_SUM] / state[LOOP_COUNT]
    state[LOOP_DURATION] = t - state[LOOP_T]
    state[LOOP_T] = t
    state[LOOP_RADIUS_SUM] = state[LOOP_COUNT] = 0.0
    return True


@njit("void(f8, f8[:], f8[:], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1])",
      cache=True)  # fmt: skip
def hand_and_push(t, x, xd, constants, state, moves, noise, hand, force):
    """The step's hand and force, at time t (s), the EE at x (m) moving at xd (m/s), (3,) each:
    the hand, state[ORIGIN:ORIGIN + 3] plus every submovement's share (`moves`' first
    state[MOVES] rows: start (s), dx, dy, dz (m)), into `hand` (m, (3,)), the finished
    submovements folded into the origin; the push of the arm's spring and damper scaled by the
    drive, held to the ceiling, plus the tremor of noise[state[NOISE_K]] (the cursor moves on),
    into `force` (N, (3,)). The noise block must not be used up (`Person.plan_due`)."""
    c = constants
    duration = c[DURATION]
    hx, hy, hz = state[ORIGIN], state[ORIGIN + 1], state[ORIGIN + 2]
    vx = vy = vz = 0.0
    count = int(state[MOVES])
    done = 0
    for i in range(count):
        pos, rate = _min_jerk((t - moves[i, 0]) / duration, c[SQUARE])
        if pos >= 1.0:
            done += 1
        hx += pos * moves[i, 1]
        hy += pos * moves[i, 2]
        hz += pos * moves[i, 3]
        rate /= duration
        vx += rate * moves[i, 1]
        vy += rate * moves[i, 2]
        vz += rate * moves[i, 3]
    if done:  # fold finished submovements into the origin
        fx = fy = fz = 0.0
        for i in range(done):
            fx += moves[i, 1]
            fy += moves[i, 2]
            fz += moves[i, 3]
        state[ORIGIN] += fx
        state[ORIGIN + 1] += fy
        state[ORIGIN + 2] += fz
        for i in range(count - done):
            moves[i, :] = moves[i + done, :]
        state[MOVES] = count - done
    hand[0], hand[1], hand[2] = hx, hy, hz

    cursor = int(state[NOISE_K])
    if cursor >= noise.shape[0]:
        raise IndexError("the noise block is used up: Person.force refills it")
    state[NOISE_K] = cursor + 1
    k, b, g = c[STIFFNESS], c[DAMPING], state[DRIVE]
    push = (g * (k * (hx - x[0]) + b * (vx - xd[0])), g * (k * (hy - x[1]) + b * (vy - xd[1])),
            g * (k * (hz - x[2]) + b * (vz - xd[2])))  # fmt: skip
    square = c[SQUARE]
    size = math.sqrt(push[0] ** square + push[1] ** square + push[2] ** square)
    held = state[CEILING] / size if size > state[CEILING] else 1.0
    a1, a2, gain = c[TREMOR_A1], c[TREMOR_A2], c[TREMOR_GAIN]
    for i in range(3):
        j = TREMOR + 2 * i
        y = a1 * state[j] - a2 * state[j + 1] + gain * noise[cursor, i]
        state[j + 1] = state[j]
        state[j] = y
        force[i] = held * push[i] + y


def plan_is_due(t: float, next_plan: float, state: np.ndarray) -> bool:
    """Whether a person of `state` whose next plan is at `next_plan` (s) needs Python at time t
    (s) (`Person.plan_due`); plain enough for numba (app.live.periods compiles it)."""
    return t >= next_plan or state[NOISE_K] == _NOISE_BLOCK or state[K] == 0


@njit("b1(f8, f8[:], f8[:], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[::1], "
      "f8[::1])", cache=True)  # fmt: skip
def person_step(t, x, xd, constants, state, seen, moves, noise, hand, force):
    """One step of a person on a `Circle` when no plan is due (`Person.plan_due(t)` False): at
    time t (s), the EE at x (m) moving at xd (m/s), (3,) each, `see_and_watch` with s_near in
    closed form (as `Circle.nearest`), then `hand_and_push`, the hand into `hand` (m, (3,)) and
    the force into `force` (N, (3,)). Returns True when this step completes a loop: then
    `Person.after_step(True)`. `constants` to `hand` are `Person.compiled_step_args()`."""
    c = constants
    angle = math.atan2(x[1] - c[CY], x[0] - c[CX])
    s_near = ((angle - c[START_ANGLE]) * c[SIGN] / TWO_PI) % 1.0
    loop_done = see_and_watch(t, x, s_near, c, state, seen)
    hand_and_push(t, x, xd, c, state, moves, noise, hand, force)
    return loop_done


class SubmovementOverflow(PbscError, RuntimeError):
    """More submovements under way than a person holds (`move_capacity`)."""


def move_capacity(params: PersonParams) -> int:
    """Rows of a person's submovements: plans are at least `replan_min` apart, and the step of
    each folds every submovement `duration` old, so at most duration / replan_min + 1 are under
    way after it and one more before its fold; one more for the rounding of
    (t - start) / duration at exactly `duration`."""
    return math.ceil(params.duration / params.replan_min) + 3


class Person:
    """One hand of a simulated person tracing `path`; deterministic given `seed`.

    Its per-step state is in preallocated arrays, the same for the person's life (`reset`
    refills them), which the kernels above step: `_constants` and `_state` by the slots above,
    `_seen` the delay ring, `_moves` the submovements under way, `_noise` the tremor's noise
    block, `hand`. The plans (`_plan`), the accommodation (`_accommodate`) and the noise block's
    refills stay in Python: they draw from the person's numpy random stream, in its order.
    """

    def __init__(self, params: PersonParams, path: Path, seed: int, dt: float = DT) -> None:
        """`dt` (s) is the period at which `force` will be called."""
        self.params = params
        self.path = path
        self.seed = int(seed)
        self._length = 2.0 * math.pi * path.characteristic_size
        samples = np.array([path.point(s) for s in np.linspace(0.0, 1.0, 64, endpoint=False)])
        self._centre = samples.mean(axis=0)
        """Centre about which the person scales their copy of the path (the circle's), m."""
        self.on_circle = isinstance(path, Circle)
        """Whether the person steps in `person_step` (their path is a `Circle`)."""
        constants = np.full(CONSTANTS, math.nan)
        if isinstance(path, Circle):
            constants[[CX, CY, CZ]] = path.center
            constants[[SIGN, START_ANGLE]] = (-1.0 if path.clockwise else 1.0, path.start_angle)
        constants[[CENTRE_X, CENTRE_Y]] = self._centre[:2]
        constants[[STIFFNESS, DAMPING, DURATION]] = (params.stiffness, params.damping,
                                                     params.duration)  # fmt: skip
        constants[[TREMOR_A1, TREMOR_A2, TREMOR_GAIN]] = _tremor_coefficients(
            params.tremor, params.tremor_hz, dt
        )
        constants[SQUARE] = 2.0
        self._constants = constants
        self._state = np.zeros(STATE)
        self._seen = np.zeros((round(params.delay / dt) + 1, 3))
        self._moves = np.zeros((move_capacity(params), 4))
        self._noise = np.zeros((_NOISE_BLOCK, 3))
        self.hand = np.zeros(3)
        """The hand (the arm's equilibrium point) after the last `force` call, m."""
        self._step_args = (constants, self._state, self._seen, self._moves, self._noise,
                           self.hand)  # fmt: skip
        self.reset()

    @property
    def drive(self) -> float:
        """The drive g now (1 for a confident person)."""
        return float(self._state[DRIVE])

    @property
    def ceiling(self) -> float:
        """The push's largest norm now (N): `force_ceiling` scaled by the drive's surges (inf
        without a ceiling)."""
        return float(self._state[CEILING])

    def reset(self) -> None:
        """Back to the start of a trial: the hand on the forearm at rest, the random stream
        re-seeded, the traits as given."""
        p = self.params
        self._rng = np.random.default_rng(self.seed)
        self._next_plan = 0.0
        self._end = (0.0, 0.0, 0.0)
        """Where the hand will be once every submovement under way is done, m."""
        self._phase = 0.0
        """Path parameter of the person's intent at the last plan."""
        self._planned_t = 0.0
        self._expected_trail = 0.0
        """Arc (m) by which the person expects the EE seen to trail their intent."""
        self._radial_aim = 0.0
        """Offset (m) of the hand's targets outward from the person's own copy of the path."""
        self._radius_scale = 1.0 + p.radius_bias
        self._speed = p.speed
        self._stalled = False
        """The robot felt stopped at the last plan too (a surge needs two in a row)."""
        self._state[:] = 0.0
        self._state[DRIVE] = 1.0 - p.timidity
        self._state[CEILING] = math.inf if p.force_ceiling is None else p.force_ceiling
        self._seen[:] = 0.0
        self._moves[:] = 0.0
        self._rng.standard_normal(out=self._noise)

    def force(self, t: float, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
        """The person's force on the forearm (N, (3,)) at time t (s), given the EE position x
        (m) and velocity xd (m/s) of this step, float64 arrays (3,)."""
        force = np.empty(3)  # a new array per call: a caller may keep the force
        if self.on_circle and not self.plan_due(t):
            if person_step(t, x, xd, *self._step_args, force):
                self._accommodate()
            return force
        state = self._state
        if state[K] == 0:
            self._start(t, x)
        if see_and_watch(t, x, self.path.nearest(x)[0], self._constants, state, self._seen):
            self._accommodate()
        if t >= self._next_plan:
            felt = math.sqrt(float(xd[0]) ** 2 + float(xd[1]) ** 2 + float(xd[2]) ** 2)
            self._plan(t, state[SEEN : SEEN + 3], felt)
        if state[NOISE_K] == _NOISE_BLOCK:
            self._rng.standard_normal(out=self._noise)
            state[NOISE_K] = 0.0
        hand_and_push(t, x, xd, self._constants, state, self._moves, self._noise, self.hand,
                      force)  # fmt: skip
        return force

    def plan_due(self, t: float) -> bool:
        """Whether the step at time t (s) needs Python: the first step of a trial, a
        submovement to plan, or a fresh noise block to draw. When False, on a `Circle`,

            loop_done = person_step(t, x, xd, *person.compiled_step_args(), force)
            person.after_step(loop_done)

        leaves the person exactly as `force(t, x, xd)` would, with the same force (in `force`,
        N, (3,)) and `hand`."""
        return bool(plan_is_due(t, self._next_plan, self._state))

    @property
    def next_plan(self) -> float:
        """The time (s) of the person's next plan (`plan_due`)."""
        return self._next_plan

    def compiled_step_args(self) -> tuple[np.ndarray, ...]:
        """The arguments of `person_step` after (t, x, xd) and before `force`: (constants,
        state, seen, moves, noise, hand), the person's own arrays, the same for its life (so a
        caller may keep them; `reset` refills them). Only on a `Circle`."""
        if not self.on_circle:
            raise ParameterError(
                f"person_step steps a person on a Circle, not on a {type(self.path).__name__}"
            )
        return self._step_args

    def after_step(self, loop_done: bool) -> None:
        """What follows a `person_step` in Python: the accommodation after a loop."""
        if loop_done:
            self._accommodate()

    def _start(self, t: float, x: np.ndarray) -> None:
        state = self._state
        state[ORIGIN : ORIGIN + 3] = x
        self._end = (float(x[0]), float(x[1]), float(x[2]))
        self._phase = self.path.nearest(x)[0]
        self._next_plan = self._planned_t = t
        state[LOOP_S] = self._phase
        state[LOOP_NEXT] = 1.0
        state[LOOP_T] = t

    def _plan(self, t: float, seen: np.ndarray, felt_speed: float) -> None:
        """One submovement from the sight `delay` s old (m, (3,)) and the speed felt now."""
        p = self.params
        rng = self._rng
        self._adjust_drive(felt_speed)
        interval = float(rng.uniform(p.replan_min, p.replan_max))
        pace = self._speed * max(0.2, 1.0 + p.speed_noise * float(rng.standard_normal()))
        s_seen = self.path.nearest(seen)[0]
        length = self._length
        phase = self._phase + pace * (t - self._planned_t) / length
        # timing: the arc by which the EE seen trails the intent of `delay` s ago, against the
        # trail the person has learned to expect (a forward model of the arm and the robot);
        # a share `phase_correction` of the unexpected part is given up toward what is seen
        trail = phase - self._speed * p.delay / length - s_seen
        trail = (trail - round(trail)) * length
        surprise = trail - self._expected_trail
        self._expected_trail += min(1.0, (t - self._planned_t) / p.forward_tau) * surprise
        phase -= p.phase_correction * surprise / length
        lead = phase - s_seen
        lead = (lead - round(lead)) * length
        if lead > p.max_lead:  # they wait for the robot rather than run away from it
            phase -= (lead - p.max_lead) / length
        self._phase = phase
        self._planned_t = t
        target = self._own_point(phase + pace * p.duration / length)
        # shape: the EE seen outside the person's own copy of the path makes them aim further
        # inside, a share `correction` of that error more at each submovement
        own_here = self._own_point(s_seen)
        r_own = math.hypot(own_here[0] - self._centre[0], own_here[1] - self._centre[1])
        r_seen = math.hypot(seen[0] - self._centre[0], seen[1] - self._centre[1])
        self._radial_aim += p.correction * (r_own - r_seen)
        rel = (target[0] - self._centre[0], target[1] - self._centre[1])
        r_target = math.hypot(*rel)
        scale = max(0.0, r_target + self._radial_aim) / r_target if r_target > 0 else 1.0
        gx = self._centre[0] + rel[0] * scale
        gy = self._centre[1] + rel[1] * scale
        gz = target[2]
        ex, ey, ez = self._end
        amplitude = math.sqrt((gx - ex) ** 2 + (gy - ey) ** 2 + (gz - ez) ** 2)
        if p.aim_noise > 0.0 and amplitude > 0.0:
            noise = rng.standard_normal(2) * (p.aim_noise * amplitude)
            gx += float(noise[0])
            gy += float(noise[1])
        count = int(self._state[MOVES])
        if count == len(self._moves):
            raise SubmovementOverflow(
                f"{count} submovements under way at t = {t!r} s fill the person's "
                f"{len(self._moves)} rows (move_capacity)"
            )
        self._moves[count] = (t, gx - ex, gy - ey, gz - ez)
        self._state[MOVES] = count + 1
        self._end = (gx, gy, gz)
        self._next_plan = t + interval

    def _own_point(self, s: float) -> np.ndarray:
        """The point of the person's own copy of the path at parameter s (scaled about its
        centre in the horizontal plane)."""
        point = self.path.point(s % 1.0)
        c = self._centre
        k = self._radius_scale
        return np.array((c[0] + k * (point[0] - c[0]), c[1] + k * (point[1] - c[1]), point[2]))

    def _adjust_drive(self, felt_speed: float) -> None:
        """Timid surges while the robot feels stopped, letting go when it feels too fast."""
        p = self.params
        stalled = felt_speed < _STALL * self._speed
        drive = self.drive
        if p.timidity > 0.0 and stalled and self._stalled:
            drive = min(_MAX_DRIVE, drive * math.exp(p.surge_gain))
        elif felt_speed > p.comfort_ratio * self._speed:
            drive *= 1.0 - p.let_go
        # letting go returns a surge to the person's own level, no lower
        drive = max(drive, 1.0 - p.timidity)
        self._state[DRIVE] = drive
        if p.force_ceiling is not None:
            self._state[CEILING] = p.force_ceiling * drive / (1.0 - p.timidity)
        self._stalled = stalled

    def _accommodate(self) -> None:
        """After a loop: own radius and pace a share of the way toward the loop's."""
        p = self.params
        if p.accommodation == 0.0:
            return
        radius = self.path.characteristic_size
        scale = float(self._state[LOOP_MEAN_RADIUS]) / radius
        self._radius_scale += p.accommodation * (scale - self._radius_scale)
        duration = float(self._state[LOOP_DURATION])
        speed = self._length / duration if duration > 0.0 else 0.0
        self._speed += p.accommodation * (speed - self._speed)
        self._speed = min(max(self._speed, 0.02), 0.25)


def default_person(path: Path, hand: str = "dominant", seed: int = 0) -> Person:
    """A typical person's `hand` ("dominant" or "non-dominant") on `path` (the live app's
    autopilot)."""
    if hand not in HANDS:
        raise ParameterError(f"hand must be one of {', '.join(HANDS)}, got {hand!r}")
    params = PersonParams()
    if hand == "non-dominant":
        params = non_dominant(params, 0.5)
    return Person(params, path, seed)


def non_dominant(dominant: PersonParams, asymmetry: float) -> PersonParams:
    """The other hand of a person whose dominant hand is `dominant`: noisier, slower to see and
    correct; `asymmetry` in [0, 1] scales how much worse (0: equally good with both hands).
    Each derived value is kept inside its field's range."""
    if not (math.isfinite(asymmetry) and 0.0 <= asymmetry <= 1.0):
        raise ParameterError(f"asymmetry = {asymmetry!r} is out of range [0, 1]")
    d, k = dominant, asymmetry

    def within(name: str, value: float) -> float:
        low, high = PersonParams.__dataclass_fields__[name].metadata["range"]
        return min(max(value, low), high)

    return d.replace(
        aim_noise=within("aim_noise", d.aim_noise * (1.0 + k)),
        speed_noise=within("speed_noise", d.speed_noise * (1.0 + 0.5 * k)),
        delay=within("delay", d.delay + 0.02 * k),
        correction=within("correction", d.correction * (1.0 - 0.3 * k)),
        tremor=within("tremor", d.tremor * (1.0 + 0.5 * k)),
        speed=within("speed", d.speed * (1.0 - 0.1 * k)),
    )
