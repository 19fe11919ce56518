"""The one trial loop: a station stepped under a person's force, every step recorded, loops
counted, until the trial's loops are done. Live sessions and the study both run trials through
`Trial`, so a trial ends the same way wherever it runs.

A trial is `TRIAL_LOOPS` loops of the path from where the EE is when it starts; the first loop is
training (controller.metrics discards it).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # a type only: the recording's reader imports this module, and the station
    # loads numba's compiled law
    from app.loop.person import Person
    from app.loop.station import Station

TRIAL_LOOPS = 4
"""Loops of a trial (the first is training, see controller.metrics)."""
LOOP_MARGIN = 1e-3
"""Extra progress (loops) past the trial's loops before it ends, so that the metrics, which count
loops from the recorded positions, see all of them complete."""


LOOPS, S, COUNTER = range(3)
"""A `LoopCounter`'s state (`LoopCounter.state`): the loops so far, the last s_near."""


def count_loops(state: np.ndarray, s_near: float) -> float:
    """The loops of `state` (a `LoopCounter`'s) after a step to `s_near`; plain enough for numba
    (app.live.periods compiles it). The state's numbers are taken out as floats: in Python, the
    live tick's path, `round` of a numpy float is slow."""
    ds = s_near - float(state[S])
    loops = float(state[LOOPS]) + (ds - round(ds))
    state[LOOPS], state[S] = loops, s_near
    return loops


class LoopCounter:
    """Unwrapped progress along a closed path, in loops, from successive s_near (one per step:
    a step moves far less than half a loop)."""

    def __init__(self, s_start: float = 0.0) -> None:
        self.state = np.zeros(COUNTER)
        """LOOPS, S (`count_loops`)."""
        self.state[S] = s_start

    @property
    def loops(self) -> float:
        """Loops travelled (unwrapped, may be negative)."""
        return float(self.state[LOOPS])

    def update(self, s_near: float) -> float:
        return float(count_loops(self.state, s_near))


class Trial:
    """One trial on `station`, from its current state: `step` runs one control period and
    writes its recorded row; `done` turns True once `loops` loops are complete."""

    def __init__(self, station: Station, loops: int = TRIAL_LOOPS) -> None:
        self.station = station
        self.loops = loops
        self.t0 = station.t
        """Station time (s) at the trial's start; recorded rows count t from it."""
        self.steps = 0
        self.done = False
        self.counter = LoopCounter(station.path.nearest(station.state.x)[0])

    @property
    def progress(self) -> float:
        """Loops travelled since the start (unwrapped, may be negative)."""
        return self.counter.loops

    def step(self, f_person: np.ndarray, handle: np.ndarray, row: np.ndarray) -> None:
        """One control period under the person's force `f_person` (N) with the hand at `handle`
        (m); the period's sample is written into `row` (SAMPLE_COLUMNS order, t from the trial's
        start)."""
        self.station.step_recorded(f_person, handle, row, self.t0)
        self._count()

    def step_person(self, person: Person, t: float, row: np.ndarray) -> np.ndarray:
        """One control period under `person`'s force at their time t (s), recorded as `step`'s
        with the hand at `person.hand`; returns the force (N, (3,))."""
        f = self.station.step_person(person, t, row, self.t0)
        self._count()
        return f

    @property
    def loops_done_at(self) -> float:
        """The progress (loops) at which the trial is done."""
        return self.loops + LOOP_MARGIN

    def counted(self, periods: int) -> None:
        """`periods` more periods stepped, their progress already in `counter` (by `step`, or
        by app.live.periods, which steps many in one compiled call)."""
        self.steps += periods
        self.done = self.counter.loops >= self.loops_done_at

    def _count(self) -> None:
        self.counter.update(self.station.s_near)
        self.counted(1)
