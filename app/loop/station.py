"""One FR3 with the law: the data flow of one 1 kHz control step.

input force (mouse handle through the forearm spring | simulated volunteer) -> plant (MuJoCo)
-> measured force + EE position -> law -> v_s -> Cartesian velocity interface -> plant.

The live sessions, the study and the benchmark all step a `Station`, so each runs the same loop.
The law is the compiled one where it applies (app/loop/compiled.py: standalone, shared and
impedance with IC force_field, on a circle), controller/'s otherwise; either gives the same
`Command`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from app.loop.compiled import CompiledLaw, station_law, write_row
from app.loop.samples import COLUMN, FACTOR_COLUMNS, SAMPLE_SCALARS, SAMPLE_VECTORS, vector_columns
from controller import Command, LawParams, Path
from controller.paths import study_circle

if TYPE_CHECKING:  # a type only: importing the station does not load MuJoCo
    from robot.seam import Arm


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
        self.law = station_law(mode, self.params, self.path)
        self.t = 0.0
        self.state = robot.sense()
        self._last_x = self.state.x
        self.last: Command | None = None

    @property
    def mode(self) -> str:
        return self.law.mode

    def configure(
        self, mode: str | None = None, params: LawParams | None = None, path: Path | None = None
    ) -> None:
        """Switch mode, parameters and/or path; the new law starts from rest."""
        self.params = params or self.params
        self.path = path or self.path
        self.law = station_law(mode or self.mode, self.params, self.path)

    def reset(self) -> None:
        """Robot home, law at rest, clock at zero."""
        self.robot.reset()
        self.law.reset()
        self.t = 0.0
        self.state = self.robot.sense()
        self._last_x = self.state.x
        self.last = None

    def step(self, f_person: np.ndarray) -> Command:
        """One control period under the person's force f_person (N) on the forearm."""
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
        self.last = command
        return command

    def record(
        self, command: Command, f_person: np.ndarray, handle: np.ndarray, out: np.ndarray
    ) -> None:
        """Write this step's recorded row, in SAMPLE_COLUMNS order, into `out` (a row of a
        preallocated block: the 1 kHz loops allocate nothing here); `command` is the one the
        last `step` returned."""
        state = self.state
        law = self.law
        if isinstance(law, CompiledLaw):
            write_row(out, self.t, state.x, handle, state.f, f_person, law.values, state.q,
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


_NO_FORCE = np.zeros(3)
_VECTOR_SLICES = tuple(vector_columns(name) for name in SAMPLE_VECTORS)
_SCALARS = slice(COLUMN[SAMPLE_SCALARS[0]], COLUMN[SAMPLE_SCALARS[-1]] + 1)
_FACTORS = slice(COLUMN[FACTOR_COLUMNS[0]], COLUMN[FACTOR_COLUMNS[-1]] + 1)
_JOINTS = slice(COLUMN["q1"], COLUMN["q7"] + 1)
