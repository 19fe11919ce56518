"""One control period of a `Station` on the simulated FR3, compiled: the person's force, the
robot's sensing, the law, the Cartesian interface, the plant's step and the sample row, in one
numba call (`step_period`).

Per period, in the order of `Station.step` and `Trial.step`:

1. the person's force: given (the mouse's spring, a set force, a person's step that Python
   made), or the simulated person's own step (`app.loop.person.person_step`) when no plan of
   theirs is due;
2. applied at the EE unless it is not finite: then nothing is applied and the reflex trips
   (`robot.robot.Robot.apply_person_force`);
3. `robot.robot.sense`: q, qd, x, xd, the sensor's reading and the reflex's check;
4. the law (`app.loop.compiled._step`) on x and the reading, or, while the reflex is tripped,
   on the last position it was given and no force (as `Station.step`);
5. `robot.robot.command`: the interface toward v_s (or a hold) and the plant's step;
6. the sample row (`app.loop.compiled.write_row`), when the period is recorded.

The kernel reaches the arrays of the robot, the law and the person through a table of their
addresses and shapes (`Tick.table`), not as arguments: numba checks each array argument of a
call from Python, 0.1-0.2 us apiece, and a period has some 60 of them (docs/live.md). The
table holds addresses only: `Tick` keeps every array it lists alive, and each owner keeps its
arrays for its life (the robot's, the law's and the person's are filled in place, never
replaced), so an address stays valid as long as the `Tick`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import carray, njit, types
from numba.extending import intrinsic

from app.loop import compiled
from app.loop.compiled import LAW_VALUES, S_NEAR, V_S, CompiledLaw, command
from app.loop.person import Person, person_step
from controller import Command
from robot import robot as simulated
from robot.kernels import sources_digest
from robot.robot import Robot
from robot.safety import CAUSE, NAMED, OK

# Rows of the table: the arrays of `robot.robot.sense` (QPOS to REFLEX) and of
# `robot.robot.command` after them (POSITION to XFRC), the law's, the person's, and the tick's
# own INPUTS and LAST_X.
(QPOS, QVEL, CHAIN_ROTATION, CHAIN_TRANSLATION, X, SENSE_ROTATION, SENSE_JACOBIAN, XD, Q, QD,
 PERSON_FORCE, FILTERED, BIAS, SENSOR_CONSTANTS, WALK, NOISE, CURSORS, DRIFT, F, REFLEX_LIMITS,
 REFLEX, POSITION, ROTATION, JACOBIAN, REFERENCE, SCRATCH, ERROR, LIMITS, GAINS, BOUNDS,
 INTERFACE_STATE, Q_TARGET, QD_TARGET, FACTOR, TWIST, CTRL, LEAD, SITE, COM, XFRC,
 LAW_CONSTANTS, LAW_STATE, VALUES, PERSON_CONSTANTS, PERSON_STATE, SEEN, MOVES, PERSON_NOISE,
 HAND, INPUTS, LAST_X, SLOTS) = range(52)  # fmt: skip
SENSE_SLOTS = tuple(range(QPOS, REFLEX + 1))
"""The slots of `Robot.sense_args`, in its order."""
COMMAND_SLOTS = (REFLEX, CHAIN_ROTATION, CHAIN_TRANSLATION, POSITION, ROTATION, JACOBIAN,
                 REFERENCE, SCRATCH, ERROR, LIMITS, GAINS, BOUNDS, INTERFACE_STATE, Q_TARGET,
                 QD_TARGET, FACTOR, TWIST)  # fmt: skip
"""The slots of `Robot.command_args` up to the period, in its order."""
PLANT_SLOTS = (CTRL, LEAD, PERSON_FORCE, SITE, COM, XFRC)
"""The slots of `Robot.command_args` after the model's and data's addresses."""
PERSON_SLOTS = (PERSON_CONSTANTS, PERSON_STATE, SEEN, MOVES, PERSON_NOISE, HAND)
"""The slots of `Person.compiled_step_args()`, in its order."""
# Columns of the table: each array's address and its shape (unused dimensions 1).
ADDRESS, SHAPE = 0, 1
# The tick's inputs: the person's force (N), the hand (m), the person's time and the row's
# time (s), the period (s).
F_PERSON, HANDLE, T_PERSON, T_ROW, PERIOD, INPUT_COUNT = 0, 3, 6, 7, 8, 9
# Its integer arguments: the model's and data's addresses, the law's mode, the force's source,
# whether the row is written; and what it reports: the reflex ok, the reflex tripped by a
# non-finite person's force, a loop of the person done, an invalid command.
MODEL, DATA, MODE, SOURCE, RECORD, SAFETY_OK, NONFINITE, LOOP_DONE, INVALID, INTS = range(10)
GIVEN, PERSON = range(2)
"""Sources of the person's force: the INPUTS' F_PERSON (`Tick.given`), or the person's own
step (`Tick.person_step`)."""


@intrinsic
def _f8_at(typingctx, address):
    """The address (int64) as a pointer to float64."""

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))

    return types.CPointer(types.float64)(types.int64), codegen


@intrinsic
def _i8_at(typingctx, address):
    """The address (int64) as a pointer to int64."""

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.int64)))

    return types.CPointer(types.int64)(types.int64), codegen


# called with the address only (numba passes the typing context)
f8_pointer: Any = _f8_at
i8_pointer: Any = _i8_at


@njit(cache=True)
def a1(table, slot):
    """The 1-D array of `table`'s `slot` (a2, a3: 2-D, 3-D), in a kernel."""
    return carray(f8_pointer(table[slot, ADDRESS]), (table[slot, SHAPE],))


@njit(cache=True)
def a2(table, slot):
    return carray(f8_pointer(table[slot, ADDRESS]), (table[slot, SHAPE], table[slot, SHAPE + 1]))


@njit(cache=True)
def a3(table, slot):
    shape = (table[slot, SHAPE], table[slot, SHAPE + 1], table[slot, SHAPE + 2])
    return carray(f8_pointer(table[slot, ADDRESS]), shape)


def _kernel(salt: int):
    """`step_period`, keyed on the kernels it compiles in (robot/kernels.py)."""

    def tick(table, ints, row):
        """One period (the module docstring's steps) on the arrays of `table`, with `ints`
        (MODEL to RECORD in, SAFETY_OK to INVALID out); the row into `row` if RECORD."""
        assert salt
        inputs, x, xd, f = a1(table, INPUTS), a1(table, X), a1(table, XD), a1(table, F)
        f_person, handle = inputs[F_PERSON : F_PERSON + 3], inputs[HANDLE : HANDLE + 3]
        reflex = a1(table, REFLEX)
        ints[LOOP_DONE] = 0
        if ints[SOURCE] == PERSON:
            hand = a1(table, HAND)
            ints[LOOP_DONE] = person_step(
                inputs[T_PERSON], x, xd, a1(table, PERSON_CONSTANTS), a1(table, PERSON_STATE),
                a2(table, SEEN), a2(table, MOVES), a2(table, PERSON_NOISE), hand, f_person,
            )  # fmt: skip
            handle[:] = hand
        applied = a1(table, PERSON_FORCE)
        finite = True
        for i in range(3):
            finite = finite and np.isfinite(f_person[i])
        ints[NONFINITE] = 0
        if finite:
            applied[:] = f_person
        else:
            applied[:] = 0.0
            if reflex[OK] != 0.0:  # Reflex.trip: the message is Python's
                reflex[OK], reflex[CAUSE] = 0.0, NAMED
                ints[NONFINITE] = 1
        ok = simulated.sense(
            a1(table, QPOS), a1(table, QVEL), a3(table, CHAIN_ROTATION),
            a2(table, CHAIN_TRANSLATION), x, a2(table, SENSE_ROTATION),
            a2(table, SENSE_JACOBIAN), xd, a1(table, Q), a1(table, QD), applied,
            a1(table, FILTERED), a1(table, BIAS), a1(table, SENSOR_CONSTANTS), a2(table, WALK),
            a2(table, NOISE), carray(i8_pointer(table[CURSORS, ADDRESS]), (2,)),
            a1(table, DRIFT), f, a1(table, REFLEX_LIMITS), reflex,
        )  # fmt: skip
        ints[SAFETY_OK] = ok
        last_x, values = a1(table, LAST_X), a1(table, VALUES)
        if ok:
            last_x[:] = x
            compiled._step(last_x, f, a1(table, LAW_CONSTANTS), a1(table, LAW_STATE),
                           ints[MODE], values)  # fmt: skip
        else:
            compiled._step(last_x, np.zeros(3), a1(table, LAW_CONSTANTS), a1(table, LAW_STATE),
                           ints[MODE], values)  # fmt: skip
        ints[INVALID] = simulated.command(
            values[V_S : V_S + 3], reflex, a3(table, CHAIN_ROTATION),
            a2(table, CHAIN_TRANSLATION), a1(table, POSITION), a2(table, ROTATION),
            a2(table, JACOBIAN), a2(table, REFERENCE), a2(table, SCRATCH), a1(table, ERROR),
            a1(table, LIMITS), a1(table, GAINS), a2(table, BOUNDS), a2(table, INTERFACE_STATE),
            a1(table, Q_TARGET), a1(table, QD_TARGET), a2(table, FACTOR), a1(table, TWIST),
            inputs[PERIOD], ints[MODEL], ints[DATA], a1(table, CTRL), a1(table, LEAD), applied,
            a1(table, SITE), a1(table, COM), a1(table, XFRC),
        )  # fmt: skip
        if ints[RECORD]:
            compiled.write_row(row, inputs[T_ROW], x, handle, f, f_person, values, a1(table, Q),
                               ok)  # fmt: skip

    return njit("void(i8[:, ::1], i8[::1], f8[::1])", cache=True)(tick)


step_period = _kernel(sources_digest("app.loop.compiled", "app.loop.person", "robot.robot",
                                     "robot.kinematics", "robot.sensor", "robot.safety",
                                     "robot.interface", "robot.plant"))  # fmt: skip


def compiles(robot: object, law: object) -> bool:
    """Whether a `Tick` steps `robot` under `law`: a simulated FR3 whose plant steps in a kernel,
    and a compiled law."""
    return isinstance(robot, Robot) and robot.plant.direct and isinstance(law, CompiledLaw)


class Tick:
    """The compiled period of one `robot` under one compiled `law`, and the person it may
    step (`bind_person`)."""

    def __init__(self, robot: Robot, law: CompiledLaw, period: float) -> None:
        self.robot = robot
        self.inputs = np.zeros(INPUT_COUNT)
        """F_PERSON, HANDLE, T_PERSON, T_ROW, PERIOD."""
        self.inputs[PERIOD] = period
        self.values = np.zeros(LAW_VALUES)
        """The last period's law values (SAMPLE_COLUMNS order, v_hx on)."""
        self.last_x = robot.measured.x.copy()
        """The position the law was last given (m)."""
        self.ints = np.zeros(INTS, dtype=np.int64)
        self.table = np.zeros((SLOTS, 4), dtype=np.int64)
        """Each slot's array: its address and shape."""
        self._arrays: list[np.ndarray | None] = [None] * SLOTS
        m, d, *plant = robot.command_args[len(COMMAND_SLOTS) + 1 :]
        self.ints[MODEL], self.ints[DATA], self.ints[MODE] = m, d, law.mode_code
        for slots, arrays in (
            (SENSE_SLOTS, robot.sense_args),
            (COMMAND_SLOTS, robot.command_args[: len(COMMAND_SLOTS)]),
            (PLANT_SLOTS, plant),
            ((LAW_CONSTANTS, LAW_STATE, VALUES, INPUTS, LAST_X),
             (law.constants, law.state, self.values, self.inputs, self.last_x)),
        ):  # fmt: skip
            for slot, array in zip(slots, arrays, strict=True):
                self._bind(slot, array)
        self._scratch_row = np.zeros(0)
        self.person: Person | None = None

    def bind_person(self, person: Person | None) -> None:
        """Step `person` (on a `Circle`) in `person_step` from now on, or nobody."""
        self.person = person
        if person is not None:
            for slot, array in zip(PERSON_SLOTS, person.compiled_step_args(), strict=True):
                self._bind(slot, array)

    def given(self, f_person: np.ndarray, handle: np.ndarray | None = None,
              row: np.ndarray | None = None, t_row: float = 0.0) -> bool:  # fmt: skip
        """One period under the person's force `f_person` (N, (3,)), writing the sample row
        (at time t_row, s, with the hand at `handle`, m) into `row` if given; returns whether
        the reflex is ok."""
        inputs = self.inputs
        inputs[F_PERSON : F_PERSON + 3] = f_person
        if row is not None:
            inputs[HANDLE : HANDLE + 3] = handle
            inputs[T_ROW] = t_row
        return self._run(GIVEN, row)

    def person_step(self, t: float, row: np.ndarray | None = None, t_row: float = 0.0) -> bool:
        """One period under the bound person's step at their time t (s), whose plan must not
        be due (`Person.plan_due`); the row as `given`'s."""
        self.inputs[T_PERSON] = t
        self.inputs[T_ROW] = t_row
        return self._run(PERSON, row)

    @property
    def f_person(self) -> np.ndarray:
        """The last period's person's force (N, (3,), a view: live)."""
        return self.inputs[F_PERSON : F_PERSON + 3]

    def _run(self, source: int, row: np.ndarray | None) -> bool:
        ints = self.ints
        ints[SOURCE] = source
        ints[RECORD] = row is not None
        self.robot.plant.sensor.prepare()
        step_period(self.table, ints, self._scratch_row if row is None else row)
        return self.finish()

    def finish(self) -> bool:
        """What follows the kernel in Python, after `given`'s or `person_step`'s or after
        periods stepped by app.live.periods (whose last sets the flags): the reflex's message
        for a non-finite force, the person's accommodation after a loop; returns whether the
        reflex is ok."""
        ints = self.ints
        if ints[NONFINITE]:
            f = self.inputs[F_PERSON : F_PERSON + 3]
            self.robot.reflex.message = f"non-finite person force {np.array2string(f)}"
        if ints[LOOP_DONE]:
            assert self.person is not None
            self.person.after_step(True)
        return bool(ints[SAFETY_OK])

    @property
    def s_near(self) -> float:
        """The last period's s_near."""
        return float(self.values[S_NEAR])

    def command(self) -> Command:
        """The last period's `Command` (a copy of its values)."""
        return command(self.values.copy())

    def _bind(self, slot: int, array: np.ndarray) -> None:
        if not (array.flags.c_contiguous and array.flags.writeable and array.ndim <= 3):
            raise ValueError(f"slot {slot}: a tick steps C-contiguous writeable arrays only")
        if array.dtype != (np.int64 if slot == CURSORS else np.float64):
            raise ValueError(f"slot {slot}: dtype {array.dtype}")
        self._arrays[slot] = array
        shape = (*array.shape, 1, 1, 1)[:3]
        self.table[slot] = (array.ctypes.data, *shape)
