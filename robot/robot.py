"""The simulated robot as the app and the study see it: plant + kinematics + interface +
reflex, one implementation of the robot seam (`robot.seam.Arm`).

Order per 1 ms control step: `apply_person_force(f)`; `s = sense()`; `v = law(s.x, s.f)`;
`command(v)`. `sense` and `command` are each one compiled kernel (`sense`, `command`, which
is `steer` then the plant's step), which a compiled period calls in turn (app/loop/tick.py) on
`sense_args` and `command_args`.
"""

import math

import numpy as np
from numba import njit

from controller.params import DT
from robot import interface, plant, safety, sensor
from robot.interface import CartesianVelocityInterface
from robot.kernels import sources_digest
from robot.kinematics import Kinematics, chain_kinematics
from robot.model import HOME_Q, resolve_model
from robot.params import InterfaceParams, ReflexParams, SensorParams
from robot.plant import Plant
from robot.safety import OK, Reflex
from robot.seam import RobotState

SENSE = (
    "b1(f8[::1], f8[::1], f8[:, :, ::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1],"
    " f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], i8[::1],"
    " f8[::1], f8[::1], f8[::1], f8[::1])"
)
STEER = (
    "b1(f8[::1], f8[::1], f8[:, :, ::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1],"
    " f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1],"
    " f8[::1], f8[:, ::1], f8[::1], f8)"
)
COMMAND = (
    "b1(f8[::1], f8[::1], f8[:, :, ::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1],"
    " f8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1],"
    " f8[::1], f8[:, ::1], f8[::1], f8, i8, i8, f8[::1], f8[::1], f8[::1], f8[::1], f8[::1],"
    " f8[::1])"
)


def _kernels(salt: int):
    """`sense` and `steer`, keyed on the kernels they compile in (robot/kernels.py)."""

    def sense(qpos, qvel, chain_rotation, chain_translation, x, rotation, jacobian, xd, q, qd,
              force, filtered, bias, constants, walk, noise, cursors, drift, f, limits,
              reflex):  # fmt: skip
        """`Robot.sense`: q and qd from the plant's qpos and qvel, x and xd from the kinematics
        at q (`chain_kinematics`), f the sensor's reading of the person's `force`
        (`robot.sensor.measure` on filtered to drift), the reflex's check of f and xd
        (`robot.safety.check`); returns ok."""
        assert salt
        q[:] = qpos
        qd[:] = qvel
        chain_kinematics(q, chain_rotation, chain_translation, x, rotation, jacobian)
        for i in range(3):
            xd[i] = 0.0
            for j in range(q.shape[0]):
                xd[i] += jacobian[i, j] * qd[j]
        sensor.measure(force, filtered, bias, constants, walk, noise, cursors, drift, f)
        return safety.check(f, xd, limits, reflex)

    def steer(v, reflex, chain_rotation, chain_translation, position, rotation, jacobian,
              reference, scratch, error, limits, gains, bounds, state, q_target, qd_target,
              factor, twist, dt):  # fmt: skip
        """The joint targets of `Robot.command`: the interface's step toward `v`
        (`robot.interface.advance`, from chain_rotation to dt) while the `reflex` is ok, else
        a hold (`robot.interface.hold`); returns whether v was invalid."""
        assert salt
        if reflex[OK] != 0.0:
            return interface.advance(
                v, chain_rotation, chain_translation, position, rotation, jacobian, reference,
                scratch, error, limits, gains, bounds, state, q_target, qd_target, factor, twist,
                dt,
            )  # fmt: skip
        interface.hold(qd_target, state)
        return False

    return njit(SENSE, cache=True)(sense), njit(STEER, cache=True)(steer)


_SALT = sources_digest(
    "robot.kinematics", "robot.sensor", "robot.safety", "robot.interface", "robot.plant"
)  # fmt: skip
sense, steer = _kernels(_SALT)


def _command_kernel(salt: int):
    """`command`, keyed as `sense` and `steer` (it calls `steer`: a module global, which numba's
    cache keys on, where a closure over a kernel is compiled again at every import)."""

    def command(v, reflex, chain_rotation, chain_translation, position, rotation, jacobian,
                reference, scratch, error, limits, gains, bounds, state, q_target, qd_target,
                factor, twist, dt, model, data, ctrl, lead, force, site, com, xfrc):  # fmt: skip
        """`Robot.command` on a plant that steps in a kernel: `steer` (its arguments to dt),
        then the plant's step to the joint targets (`robot.plant.advance`, from model on);
        returns whether v was invalid."""
        assert salt
        invalid = steer(
            v, reflex, chain_rotation, chain_translation, position, rotation, jacobian,
            reference, scratch, error, limits, gains, bounds, state, q_target, qd_target, factor,
            twist, dt,
        )  # fmt: skip
        plant.advance(model, data, ctrl, lead, q_target, qd_target, force, site, com, xfrc)
        return invalid

    return njit(COMMAND, cache=True)(command)


command = _command_kernel(_SALT)


class Robot:
    """A simulated FR3 under Cartesian velocity control, holding a person's forearm."""

    def __init__(
        self,
        model: str = "bundled",
        sensor: SensorParams = SensorParams(),  # noqa: B008 (frozen, immutable)
        reflex: ReflexParams = ReflexParams(),  # noqa: B008 (frozen, immutable)
        interface: InterfaceParams = InterfaceParams(),  # noqa: B008 (frozen, immutable)
    ) -> None:
        """`model` as for `resolve_model`: "bundled", "menagerie" or an MJCF path."""
        path = resolve_model(model)
        self.plant = Plant(path, sensor)
        self.kinematics = Kinematics(path)
        """The FR3's kinematics (pinocchio); `sense` computes with its `chain`."""
        self.interface = CartesianVelocityInterface(Kinematics(path), interface)
        self.reflex = Reflex(reflex)
        self.kinematics.update(HOME_Q)
        self.ee_home = self.kinematics.position.copy()
        """`ee` position at HOME_Q (m, (3,))."""
        self._zero = np.zeros(7)
        self.measured = RobotState(np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(7),
                                   np.zeros(7), True, "")  # fmt: skip
        """The last sensing's measurements, updated in place by each (`sense` or a compiled
        period's); `sense` returns copies."""
        p, s, m = self.plant, self.plant.sensor, self.measured
        self.sense_args = (
            p.joint_qpos,
            p.joint_qvel,
            *self.kinematics.chain,
            m.x,
            np.zeros((3, 3)),
            np.zeros((6, 7)),
            m.xd,
            m.q,
            m.qd,
            p.person_force,
            s.state,
            s.bias,
            s.constants,
            s.walk,
            s.noise,
            s.cursors,
            s.drift,
            m.f,
            self.reflex.limits,
            self.reflex.state,
        )
        """The arguments of the `sense` kernel for this robot."""
        self.command_args = (self.reflex.state, *self.interface.advance_args, DT,
                             *p.advance_args, p.person_force, *p.site_args)  # fmt: skip
        """The arguments of the `command` kernel after `v`, for this robot (`plant.direct`)."""
        self.steer_args = self.command_args[: len(self.interface.advance_args) + 2]
        """The arguments of `steer` after `v`: the reflex's state, the interface's, the period."""
        self.reset()

    def reset(self, q: np.ndarray = HOME_Q) -> None:
        """At rest at `q` (rad, (7,)), orientation held from there, no force, reflex cleared."""
        self.plant.reset(q)
        self.interface.reset(q)
        self.reflex.recover()

    def set_sensor(self, sensor: SensorParams) -> None:
        """Measure the force through `sensor` from now on (a study gives each trial its own,
        seeded, on the thread's one robot)."""
        self.plant.set_sensor(sensor)

    def apply_person_force(self, f: np.ndarray) -> None:
        """Set the person's force at the EE for this step (N, (3,)); a non-finite force is
        not applied and trips the reflex."""
        f = np.asarray(f, dtype=float)
        if all(map(math.isfinite, f.tolist())):
            self.plant.set_person_force(f)
        else:
            self.plant.set_person_force(self._zero[:3])
            self.reflex.trip(f"non-finite person force {np.array2string(f)}")

    def sense(self) -> RobotState:
        """Measure once per step (advances the force sensor) and run the reflex check."""
        self.plant.sensor.prepare()
        m = self.measured
        m.safety_ok = sense(*self.sense_args)
        m.safety_message = self.reflex.message
        return RobotState(m.x.copy(), m.xd.copy(), m.f.copy(), m.q.copy(), m.qd.copy(),
                          m.safety_ok, m.safety_message)  # fmt: skip

    def command(self, v: np.ndarray) -> None:
        """Apply the desired EE linear velocity (m/s, (3,)) for one 1 ms plant step; in the
        error state the robot holds its joint target at zero velocity instead."""
        v = np.ascontiguousarray(v, dtype=float)
        if v.shape != (3,):  # the kernels do not check their indices
            raise ValueError(f"v must be a 3-vector (m/s), got shape {v.shape}")
        if self.plant.direct:
            self.interface.invalid_input = command(v, *self.command_args)
        else:
            self.interface.invalid_input = steer(v, *self.steer_args)
            self.plant.step(self.interface.q_target, self.interface.qd_target)

    def recover(self) -> None:
        """Leave the error state; the interface restarts at rest from the measured q, still
        holding the orientation it held before."""
        reference = self.interface.rotation_reference.copy()
        self.interface.reset(self.plant.q)
        self.interface.rotation_reference[:] = reference
        self.reflex.recover()

    def stop(self, reason: str) -> None:
        """Hold still at once (zero velocity, the joint target where it is) and latch the
        error state with `reason` until `recover()`."""
        self.reflex.trip(reason)
        self.interface.hold()

    def close(self) -> None:
        """Nothing to release: the simulation lives in this process."""
