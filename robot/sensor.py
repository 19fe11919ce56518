"""Model of the force measurement: what the person applies, as Franka's estimated external
wrench would report it, through a first-order low-pass, plus a bias that drifts as a random
walk, Gaussian noise, and the real arm's dead-band (docs/robot.md cites the figures)."""

import math

import numpy as np
from numba import njit

from controller.params import DT
from robot.params import SensorParams

NOISE_BLOCK = 1000
"""Samples of noise drawn at once (one second at 1 kHz)."""


@njit("f8[::1](f8[::1], f8)", cache=True)
def apply_deadband(force, deadband):
    """Zero `force` ((3,), N) in place when its norm is below `deadband` (N); returns it. The
    one dead-band of the real arm's path (`robot.franka.person_force`) and of the model."""
    if math.sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2]) < deadband:
        force[:] = 0.0
    return force


# Slots of a sensor's constants, and of its cursors into the blocks.
ALPHA, NOISE_STD, DEADBAND, DRIFTS = range(4)
NEXT_WALK, NEXT_NOISE = range(2)


@njit(
    "void(f8[::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], i8[::1], f8[::1], f8[::1])",
    cache=True,
)
def measure(force, state, bias, constants, walk, noise, cursors, drift, reading):
    """One sample of `ForceSensor`'s model with the true external force (N, (3,)) into
    `reading` ((3,)); the filter `state`, the walk's last value `drift` and the `cursors`
    advance. The walk and noise blocks must not be used up (`ForceSensor.prepare`)."""
    alpha = constants[ALPHA]
    for i in range(3):
        if alpha == 1.0:
            state[i] = force[i]
        else:
            state[i] += alpha * (force[i] - state[i])
        reading[i] = state[i] + bias[i]
    if constants[DRIFTS] != 0.0:
        row = walk[cursors[NEXT_WALK]]
        cursors[NEXT_WALK] += 1
        for i in range(3):
            drift[i] = row[i]
            reading[i] += row[i]
    noise_std = constants[NOISE_STD]
    if noise_std > 0.0:
        row = noise[cursors[NEXT_NOISE]]
        cursors[NEXT_NOISE] += 1
        for i in range(3):
            reading[i] += noise_std * row[i]
    if constants[DEADBAND] > 0.0:
        apply_deadband(reading, constants[DEADBAND])


def walk_due(constants: np.ndarray, cursors: np.ndarray) -> bool:
    """Whether the sensor of `constants` and `cursors` (a `ForceSensor`'s) needs its next second
    of bias walk drawn (`ForceSensor.prepare`) before its next reading; plain enough for numba
    (app.live.periods compiles it)."""
    return constants[DRIFTS] != 0.0 and cursors[NEXT_WALK] == NOISE_BLOCK


def noise_due(constants: np.ndarray, cursors: np.ndarray) -> bool:
    """As `walk_due`, for its next second of noise."""
    return constants[NOISE_STD] > 0.0 and cursors[NEXT_NOISE] == NOISE_BLOCK


class ForceSensor:
    """Sampled at DT: y_k = y_{k-1} + alpha (f_k - y_{k-1}), alpha = 1 - exp(-2 pi f_c DT)
    (exact discretisation of a first-order lag under zero-order hold); a bias random walk
    d_k = d_{k-1} + drift sqrt(DT) w_k from d_0 = 0 (w_k standard normal per axis, a Wiener
    process sampled exactly); reading = y + bias + d + noise, zero when its norm is below
    `deadband`. Each sample is one `measure` kernel call; the random draws come a second at a
    time from numpy's generators (`prepare`), each a stream of its own.
    """

    def __init__(self, params: SensorParams = SensorParams()) -> None:  # noqa: B008 (frozen, immutable)
        self.constants = np.zeros(4)
        """The `measure` kernel's constants (ALPHA, NOISE_STD, DEADBAND, DRIFTS)."""
        self.bias = np.zeros(3)
        self.state = np.zeros(3)
        """The low-pass's output (N, (3,))."""
        self.walk = np.zeros((NOISE_BLOCK, 3))
        """A second of the bias random walk (N), from the cursor NEXT_WALK on."""
        self.noise = np.zeros((NOISE_BLOCK, 3))
        """A second of standard normal noise, from the cursor NEXT_NOISE on."""
        self.cursors = np.zeros(2, dtype=np.int64)
        self.drift = np.zeros(3)
        """The bias random walk's value at the last reading (N, (3,))."""
        self.configure(params)

    def configure(self, params: SensorParams) -> None:
        """The model of `params` from now on, reset; the arrays stay the same objects."""
        self.params = params
        alpha = (
            1.0
            if params.bandwidth_hz is None
            else 1.0 - math.exp(-2.0 * math.pi * params.bandwidth_hz * DT)
        )
        drifts = 1.0 if params.drift > 0.0 else 0.0
        self.constants[:] = alpha, params.noise_std, params.deadband, drifts
        self.bias[:] = params.bias
        self._step = params.drift * math.sqrt(DT)
        self.reset()

    def reset(self) -> None:
        """Filter at rest (zero force), drift back to zero, generators re-seeded."""
        self.state[:] = 0.0
        seeds = np.random.SeedSequence(self.params.seed)
        self._rng = np.random.default_rng(seeds)
        # the drift's own stream: the noise's stays the same whatever the drift
        self._drift_rng = np.random.default_rng(seeds.spawn(1)[0])
        self.drift[:] = 0.0
        self.cursors[:] = NOISE_BLOCK  # drawn at the first `prepare`

    def prepare(self) -> None:
        """Draw the next second of the walk or of the noise once the last is used up (before
        each `measure` call): one draw a second, not one per sample, since each releases the
        GIL (robot/plant.py); the same streams as one draw of 3 per sample."""
        if walk_due(self.constants, self.cursors):
            steps = self._drift_rng.standard_normal((NOISE_BLOCK, 3)) * self._step
            self.walk[:] = self.drift + np.cumsum(steps, axis=0)
            self.cursors[NEXT_WALK] = 0
        if noise_due(self.constants, self.cursors):
            self.noise[:] = self._rng.standard_normal((NOISE_BLOCK, 3))
            self.cursors[NEXT_NOISE] = 0

    def measure(self, force: np.ndarray) -> np.ndarray:
        """Advance one sample with the true external force (N, (3,)); return a new reading."""
        self.prepare()
        reading = np.empty(3)
        measure(np.ascontiguousarray(force, dtype=float), self.state, self.bias, self.constants,
                self.walk, self.noise, self.cursors, self.drift, reading)  # fmt: skip
        return reading
