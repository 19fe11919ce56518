"""Cartesian velocity interface like libfranka's, at 1 kHz: EE linear velocity in, joint
targets out. Pinocchio only, no simulator, so the same code could drive a real FR3.

Per step (`step`):

1. a non-finite command is replaced by zero and flagged;
2. libfranka's first-order low-pass (`lowpassFilter`, default 100 Hz) on the command;
3. libfranka's `limitRate` on the translational and rotational velocity: jerk, then
   acceleration, then velocity (through a velocity-dependent "safe" acceleration), each a
   bound on the vector's norm, against the last commanded velocity and acceleration;
4. the angular velocity is orientation-error feedback holding the orientation at `reset`;
5. damped least squares on the 6x7 Jacobian at the joint target, the damping growing as the
   manipulability falls below a threshold, plus a null-space posture task toward HOME_Q;
6. joint velocities clipped so the target stays `limit_margin` inside the position limits,
   then scaled uniformly to the velocity limits;
7. `q_target += qd * dt`; `(q_target, qd)` go to the joint servos.
"""

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dpotrf, dpotrs

from robot.kinematics import Kinematics
from robot.model import HOME_Q

DT = 0.001
"""Control period (s): libfranka runs its interfaces at 1 kHz."""


class ParameterError(ValueError):
    """A parameter is outside its allowed range."""


def check_range(name: str, value: float, low: float, high: float, *, low_open: bool = False):
    """Raise `ParameterError` naming `name`, `value` and the range unless low <= value <= high
    (low < value if `low_open`)."""
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ParameterError(f"{name}={value!r} is outside {bracket}{low}, {high}]")


@dataclass(frozen=True)
class InterfaceParams:
    """Parameters of the Cartesian velocity interface (defaults: FR3 / libfranka values)."""

    max_velocity: float = 3.0 - 1e-3
    """Translational velocity limit (m/s), in (0, 2.999]."""
    max_acceleration: float = 9.0 - 1e-3
    """Translational acceleration limit (m/s^2), in (0, 8.999]."""
    max_jerk: float = 4500.0 - 1e-3
    """Translational jerk limit (m/s^3), in (0, 4499.999]."""
    max_rotational_velocity: float = 2.5 - 1e-3
    """Rotational velocity limit (rad/s), in (0, 2.499]."""
    max_rotational_acceleration: float = 17.0 - 1e-3
    """Rotational acceleration limit (rad/s^2), in (0, 16.999]."""
    max_rotational_jerk: float = 8500.0 - 1e-3
    """Rotational jerk limit (rad/s^3), in (0, 8499.999]."""
    cutoff_frequency: float | None = 100.0
    """Cut-off of the command low-pass (Hz), in (0, 500], or None for no filter."""
    orientation_gain: float = 5.0
    """Orientation-hold feedback gain (1/s): angular velocity per rad of error, in [0, 50]."""
    damping: float = 0.05
    """Largest DLS damping lambda (m or rad), reached at zero manipulability, in [0, 1]."""
    manipulability_threshold: float = 0.02
    """Manipulability sqrt(det(J J^T)) below which damping sets in, in (0, 1]."""
    posture_gain: float = 1.0
    """Null-space posture gain toward HOME_Q (1/s), in [0, 20]."""
    limit_margin: float = 0.02
    """Distance (rad) the joint target keeps from each position limit, in [0, 0.2]."""

    def __post_init__(self) -> None:
        for name, high in (
            ("max_velocity", 3.0 - 1e-3),
            ("max_acceleration", 9.0 - 1e-3),
            ("max_jerk", 4500.0 - 1e-3),
            ("max_rotational_velocity", 2.5 - 1e-3),
            ("max_rotational_acceleration", 17.0 - 1e-3),
            ("max_rotational_jerk", 8500.0 - 1e-3),
            ("manipulability_threshold", 1.0),
        ):
            check_range(name, getattr(self, name), 0.0, high, low_open=True)
        if self.cutoff_frequency is not None:
            check_range("cutoff_frequency", self.cutoff_frequency, 0.0, 500.0, low_open=True)
        check_range("orientation_gain", self.orientation_gain, 0.0, 50.0)
        check_range("damping", self.damping, 0.0, 1.0)
        check_range("posture_gain", self.posture_gain, 0.0, 20.0)
        check_range("limit_margin", self.limit_margin, 0.0, 0.2)


class RateLimiter:
    """libfranka's `limitRate` for a 3-vector velocity at period DT (norm bounds).

    The jerk and acceleration bounds are projections onto balls, which never increase the
    step they clip, so each bound survives the next; the velocity bound works through a
    "safe" acceleration that shrinks to zero as the speed nears its limit at no more than the
    jerk limit, as in libfranka.
    """

    def __init__(self, max_velocity: float, max_acceleration: float, max_jerk: float) -> None:
        """Limits in units/s, units/s^2, units/s^3."""
        self.max_velocity = max_velocity
        self.max_acceleration = max_acceleration
        self.max_jerk = max_jerk
        self.velocity = np.zeros(3)
        """Last limited velocity."""
        self.acceleration = np.zeros(3)
        """Last limited acceleration (finite difference of `velocity`)."""

    def reset(self) -> None:
        """Start from rest."""
        self.velocity[:] = 0.0
        self.acceleration[:] = 0.0

    def limit(self, d0: float, d1: float, d2: float) -> np.ndarray:
        """Limit the desired velocity (d0, d1, d2) against the last velocity and
        acceleration; return the limited velocity (the internal `velocity` buffer)."""
        # Plain floats: for 3-vectors they are several times faster than numpy calls.
        v0, v1, v2 = self.velocity.tolist()
        a0, a1, a2 = self.acceleration.tolist()
        # jerk = ((desired - v) / DT - a) / DT, clipped to the jerk ball
        j0 = ((d0 - v0) / DT - a0) / DT
        j1 = ((d1 - v1) / DT - a1) / DT
        j2 = ((d2 - v2) / DT - a2) / DT
        norm = math.sqrt(j0 * j0 + j1 * j1 + j2 * j2)
        if norm > self.max_jerk:
            s = self.max_jerk / norm
            j0, j1, j2 = j0 * s, j1 * s, j2 * s
        a0, a1, a2 = a0 + j0 * DT, a1 + j1 * DT, a2 + j2 * DT
        # Accelerating toward the velocity limit is capped by the safe acceleration, which
        # falls to zero at the limit no faster than the jerk limit allows; slowing down is not.
        if a0 * v0 + a1 * v1 + a2 * v2 > 0.0:
            speed = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            cap = (self.max_jerk / self.max_acceleration) * (self.max_velocity - speed)
            cap = min(self.max_acceleration, max(0.0, cap))
        else:
            cap = self.max_acceleration
        norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if norm > cap:
            s = cap / norm
            a0, a1, a2 = a0 * s, a1 * s, a2 * s
        acc = self.acceleration
        acc[0], acc[1], acc[2] = a0, a1, a2
        vel = self.velocity
        vel[0], vel[1], vel[2] = v0 + a0 * DT, v1 + a1 * DT, v2 + a2 * DT
        return vel


class CartesianVelocityInterface:
    """EE linear velocity commands to joint position/velocity targets, like libfranka's
    Cartesian velocity control (orientation held), at period DT."""

    def __init__(self, kinematics: Kinematics, params: InterfaceParams = InterfaceParams()):
        """`kinematics` is used exclusively by the interface (it is updated at the target)."""
        self.params = params
        self.kinematics = kinematics
        p = params
        self.translation = RateLimiter(p.max_velocity, p.max_acceleration, p.max_jerk)
        """Rate limiter of the commanded EE linear velocity (m/s)."""
        self.rotation = RateLimiter(
            p.max_rotational_velocity, p.max_rotational_acceleration, p.max_rotational_jerk
        )
        """Rate limiter of the commanded EE angular velocity (rad/s)."""
        if p.cutoff_frequency is None:
            self._filter_gain = 1.0
        else:
            self._filter_gain = DT / (DT + 1.0 / (2.0 * math.pi * p.cutoff_frequency))
        margin = p.limit_margin
        self._lower = kinematics.lower + margin
        self._upper = kinematics.upper - margin
        self._inv_qd_max = 1.0 / kinematics.velocity_limit
        self._home = np.clip(HOME_Q, self._lower, self._upper)
        self._low = self._lower.copy()
        self._high = self._upper.copy()
        self.q_target = np.zeros(7)
        """Joint position target (rad, (7,))."""
        self.qd_target = np.zeros(7)
        """Joint velocity target (rad/s, (7,))."""
        self.rotation_reference = np.eye(3)
        """EE orientation held (world from EE)."""
        self.invalid_input = False
        """True when the last command was non-finite (replaced by zero)."""
        self._filtered = (0.0, 0.0, 0.0)
        self._twist = np.zeros(6)
        self._posture = np.zeros(7)
        self._damped = np.zeros((6, 6))
        self._ratio = np.zeros(7)
        self._next = np.zeros(7)

    def reset(self, q: np.ndarray) -> None:
        """Start at rest at joint configuration `q` (rad, (7,)) and hold the orientation
        found there."""
        self.q_target[:] = q
        self.qd_target[:] = 0.0
        # The target keeps `limit_margin` from the limits, or stays no nearer than it starts.
        np.minimum(self._lower, self.q_target, out=self._low)
        np.maximum(self._upper, self.q_target, out=self._high)
        self._filtered = (0.0, 0.0, 0.0)
        self.translation.reset()
        self.rotation.reset()
        self.invalid_input = False
        self.kinematics.update(self.q_target)
        self.rotation_reference[:] = self.kinematics.rotation

    def hold(self) -> None:
        """Stop at once: zero velocity, the joint target stays where it is."""
        self.qd_target[:] = 0.0
        self._filtered = (0.0, 0.0, 0.0)
        self.translation.reset()
        self.rotation.reset()

    @property
    def commanded_velocity(self) -> np.ndarray:
        """The rate-limited EE linear velocity of the last step (m/s, (3,))."""
        return self.translation.velocity

    def step(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one period with desired EE linear velocity `v` (m/s, (3,), world axes).

        Returns the joint targets `(q_target, qd_target)` (rad, rad/s; internal buffers).
        A non-finite `v` counts as zero and sets `invalid_input`.
        """
        p = self.params
        v0, v1, v2 = np.asarray(v, dtype=float).tolist()
        self.invalid_input = not (math.isfinite(v0) and math.isfinite(v1) and math.isfinite(v2))
        if self.invalid_input:
            v0 = v1 = v2 = 0.0
        # the low-pass in plain floats, as the rate limits
        f0, f1, f2 = self._filtered
        gain = self._filter_gain
        f0, f1, f2 = f0 + gain * (v0 - f0), f1 + gain * (v1 - f1), f2 + gain * (v2 - f2)
        self._filtered = (f0, f1, f2)
        twist = self._twist
        twist[:3] = self.translation.limit(f0, f1, f2)

        kin = self.kinematics
        kin.update(self.q_target)
        e0, e1, e2 = pin.log3(self.rotation_reference @ kin.rotation.T).tolist()
        k = p.orientation_gain
        twist[3:] = self.rotation.limit(k * e0, k * e1, k * e2)

        jac = kin.jacobian
        # matmul, not dot: numpy's dot calls BLAS, which releases the GIL (robot/plant.py)
        jjt = np.matmul(jac, jac.T, out=self._damped)
        # Cholesky J J^T = U^T U: the manipulability sqrt(det(J J^T)) is the product of U's
        # diagonal, and the same factor solves the system (LAPACK directly: numpy's det and
        # solve cost 4x more on a 6x6).
        factor, info = dpotrf(jjt)
        w = math.prod(factor.diagonal().tolist()) if info == 0 else 0.0
        if w < p.manipulability_threshold:
            lam = p.damping * (1.0 - w / p.manipulability_threshold)
            jjt.flat[::7] += lam * lam
            factor, info = dpotrf(jjt)
        # qd = z + J^T (J J^T + lambda^2 I)^-1 (xi - J z): DLS task plus null-space posture z
        posture = np.subtract(self._home, self.q_target, out=self._posture)
        posture *= p.posture_gain
        qd = self.qd_target
        qd[:] = jac.T @ dpotrs(factor, twist - jac @ posture)[0]
        qd += posture

        # Uniform scaling keeps the Cartesian direction; clipping the next target into the
        # position band afterwards only shortens single joints' steps, so both limits hold.
        ratio = np.abs(qd, out=self._ratio)
        ratio *= self._inv_qd_max
        scale = max(ratio.tolist())
        if scale > 1.0:
            qd *= 1.0 / scale
        q = self.q_target
        new = np.multiply(qd, DT, out=self._next)
        new += q
        np.minimum(new, self._high, out=new)
        np.maximum(new, self._low, out=new)
        np.subtract(new, q, out=qd)
        qd *= 1.0 / DT
        q[:] = new
        return self.q_target, qd
