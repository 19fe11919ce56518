"""One FR3 with the law: the data flow of one 1 kHz control step.

input force (mouse handle through the forearm spring | simulated volunteer) -> plant (MuJoCo)
-> measured force + EE position -> law -> v_s -> Cartesian velocity interface -> plant.

The live sessions, the study and the benchmark all step a `Station`, so each runs the same loop.
The law is the compiled one where it applies (app/loop/compiled.py: standalone, shared and
impedance with IC force_field, on a circle), controller/'s otherwise; either gives the same
`Command`. On the simulated FR3 under a compiled law, a whole period is one compiled call
(app/loop/tick.py); on the real arm and elsewhere the period is stepped here, call by call.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.loop.compiled import CompiledLaw, station_law, write_row
from app.loop.samples import COLUMN, FACTOR_COLUMNS, SAMPLE_SCALARS, SAMPLE_VECTORS, vector_columns
from controller import Command, LawParams, Path
from controller.law import Law
from controller.paths import study_circle

if TYPE_CHECKING:  # types only: importing the station does not load MuJoCo
    from app.loop.person import Person
    from app.loop.tick import Tick
    from robot.seam import Arm, RobotState


@dataclass(frozen=True, slots=True)
class ForearmSpring:
    """The virtual forearm: a spring from the hand handle to the EE, f = K (handle - x),
    with its norm capped at `max_force`. K in N/m, max_force in N."""

    stiffness: float = 200.0
    max_force: float = 40.0

    def force(self, handle: np.ndarray, x: np.ndarray) -> np.ndarray:
        f = self.stiffness * (handle - x)
        n = math.sqrt(float(f @ f))
        return f * (self.max_force / n) if n > self.max_force else f


class Station:
    """The robot, the law of the current mode and the clock of one control loop."""

    def __init__(
        self,
        robot: Arm,
        mode: str = "shared",
        params: LawParams | None = None,
        path: Path | None = None,
    ) -> None:
        self.robot = robot
        self.params = params or LawParams()
        self.path = path or study_circle(robot.ee_home)
        self.t = 0.0
        self.tick: Tick | None = None
        """The compiled period, where the robot and the law have one (app/loop/tick.py)."""
        self.state: RobotState
        """The last period's measurements. Under a compiled period its arrays are the robot's
        own, updated in place by every period (as `Kinematics`' are by each update): copy what
        is kept across periods."""
        self._person: Person | None = None
        self._last_x = robot.ee_home.copy()
        self._configure(station_law(mode, self.params, self.path))
        self.reset()

    @property
    def mode(self) -> str:
        return self.law.mode

    @property
    def last(self) -> Command | None:
        """The last period's `Command` (None before the first since the last reset; after a
        change of law, the new law's at rest where it is compiled)."""
        if not self._stepped:
            return None
        return self._last if self.tick is None else self.tick.command()

    @property
    def s_near(self) -> float:
        """The last period's s_near (the follower's nearest path parameter)."""
        if self.tick is not None:
            return self.tick.s_near
        assert self._last is not None
        return self._last.s_near

    def configure(
        self, mode: str | None = None, params: LawParams | None = None, path: Path | None = None
    ) -> None:
        """Switch mode, parameters and/or path; the new law starts from rest."""
        self.params = params or self.params
        self.path = path or self.path
        self._configure(station_law(mode or self.mode, self.params, self.path))

    def reset(self) -> None:
        """Robot home, law at rest, clock at zero."""
        self.robot.reset()
        self.law.reset()
        self.t = 0.0
        self._sense()
        self._last_x = self.state.x.copy()
        if self.tick is not None:
            self.tick.last_x[:] = self._last_x
        self._last: Command | None = None
        self._stepped = False

    def step(self, f_person: np.ndarray) -> Command:
        """One control period under the person's force f_person (N) on the forearm."""
        if self.tick is None:
            return self._step(f_person)
        self._ran(self.tick.given(f_person))
        return self.tick.command()

    def step_person(
        self, person: Person, t: float, row: np.ndarray | None = None, t0: float = 0.0
    ) -> np.ndarray:
        """One control period under `person`'s force at their time t (s), its sample row into
        `row` if given (as `step_recorded`'s, the hand `person.hand`); returns that force (N,
        (3,))."""
        tick = self.tick
        if tick is not None and tick.person is person and not person.plan_due(t):
            self._ran(tick.person_step(t, row, (self.t + self.params.dt) - t0))
            return tick.f_person
        f = person.force(t, self.state.x, self.state.xd)
        if row is None:
            self.step(f)
        else:
            self.step_recorded(f, person.hand, row, t0)
        return f

    def step_recorded(
        self, f_person: np.ndarray, handle: np.ndarray, row: np.ndarray, t0: float
    ) -> None:
        """One control period as `step`, and its sample row into `row` (a row of a
        preallocated block, SAMPLE_COLUMNS order, t from `t0`, s) with the hand at `handle`."""
        if self.tick is None:
            command = self._step(f_person)
            self.record(command, f_person, handle, row)
            row[0] = self.t - t0
            return
        self._ran(self.tick.given(f_person, handle, row, (self.t + self.params.dt) - t0))

    def bind_person(self, person: Person | None) -> None:
        """The person `step_person` steps inside the compiled period (one on a `Circle`), or
        nobody."""
        self._person = person if person is not None and person.on_circle else None
        if self.tick is not None:
            self.tick.bind_person(self._person)

    def record(
        self, command: Command, f_person: np.ndarray, handle: np.ndarray, out: np.ndarray
    ) -> None:
        """Write this step's recorded row, in SAMPLE_COLUMNS order, into `out` (a row of a
        preallocated block: the 1 kHz loops allocate nothing here); `command` is the one the
        last `step` returned."""
        state = self.state
        law = self.law
        if isinstance(law, CompiledLaw):
            values = law.values if self.tick is None else self.tick.values
            write_row(out, self.t, state.x, handle, state.f, f_person, values, state.q,
                      state.safety_ok)  # fmt: skip
            return
        out[0] = self.t
        for columns, vector in zip(_VECTOR_SLICES, (
            state.x, handle, state.f, f_person, command.v_h, command.v_r, command.v_s,
            command.x_d, command.f_field,
        ), strict=True):  # fmt: skip
            out[columns] = vector
        out[_SCALARS] = (
            command.s_near,
            command.eta_h,
            command.eta_r,
            command.eta_s,
            command.eta_exec,
        )
        out[_FACTORS] = (
            command.factors_h + command.factors_r + command.factors_s + command.factors_exec
        )
        out[_JOINTS] = state.q
        out[-1] = state.safety_ok

    def _configure(self, law: Law | CompiledLaw) -> None:
        """Step `law` from now on, in a compiled period where it has one (bound to the same
        person, starting from the last position the law was given)."""
        if self.tick is not None:
            self._last_x = self.tick.last_x.copy()
        self.law = law
        self.tick = _compiled_period(self.robot, law, self.params.dt)
        if self.tick is not None:
            self.tick.bind_person(self._person)
            self.tick.last_x[:] = self._last_x
            self.state = self.robot.measured  # type: ignore[attr-defined]

    def _sense(self) -> None:
        """Sense once (advancing the sensor); the state is the robot's live `measured` where
        a compiled period updates it in place."""
        state = self.robot.sense()
        if self.tick is None:
            self.state = state

    def ran_periods(self, t: float) -> None:
        """After compiled periods stepped outside the station (app.live.periods): the clock at
        `t` (s) and the last period's safety state and follow-ups (`Tick.finish`)."""
        assert self.tick is not None
        self._ran(self.tick.finish(), t)

    def _ran(self, ok: bool, t: float | None = None) -> None:
        """After a compiled period: the safety state, the clock (one period on, or `t`)."""
        state = self.state
        if not ok or not state.safety_ok:
            state.safety_ok, state.safety_message = ok, self.robot.reflex.message
        self.t = self.t + self.params.dt if t is None else t
        self._stepped = True

    def _step(self, f_person: np.ndarray) -> Command:
        """One period call by call (no compiled period)."""
        robot = self.robot
        robot.apply_person_force(f_person)
        state = self.state = robot.sense()
        if state.safety_ok:
            x, f = state.x, state.f
        else:
            # A tripped reflex (a non-finite measurement among its causes) holds the robot; the
            # law sees no force at the last position it was given, so it stays finite and
            # comes to rest, ready for a recover.
            x, f = self._last_x, _NO_FORCE
        self._last_x = x
        command = self.law.step(x, f)
        robot.command(command.v_s)
        self.t += self.params.dt
        self._last = command
        self._stepped = True
        return command


def _compiled_period(robot: Arm, law: Law | CompiledLaw, dt: float) -> Tick | None:
    """The compiled period of `robot` under `law`, if they have one. A simulated robot exists
    only once robot.robot is imported: the real arm's processes never load app/loop/tick.py,
    nor MuJoCo with it."""
    if "robot.robot" not in sys.modules:
        return None
    from app.loop import tick

    return tick.Tick(robot, law, dt) if tick.compiles(robot, law) else None  # type: ignore[arg-type]


_NO_FORCE = np.zeros(3)
_VECTOR_SLICES = tuple(vector_columns(name) for name in SAMPLE_VECTORS)
_SCALARS = slice(COLUMN[SAMPLE_SCALARS[0]], COLUMN[SAMPLE_SCALARS[-1]] + 1)
_FACTORS = slice(COLUMN[FACTOR_COLUMNS[0]], COLUMN[FACTOR_COLUMNS[-1]] + 1)
_JOINTS = slice(COLUMN["q1"], COLUMN["q7"] + 1)
