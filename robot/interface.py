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

The kinematics at the joint target, the orientation error and steps 1-7 are one function
compiled by numba (`advance`; steps 1-7 alone are `_step`): written with numpy on 3- to
7-element arrays they were some 30 calls, each costing more than its arithmetic, a large share
of the 1 kHz loop's time (figures in docs/robot.md).
The compiled code keeps the GIL (robot/plant.py says why that matters). It is compiled when
this module is first imported in a checkout and loaded from numba's cache in `__pycache__`
after that, both too slow for a first step inside the loop.
"""

import math

import numpy as np
from numba import njit

from controller.params import DT
from robot.kernels import sources_digest
from robot.kinematics import Kinematics, chain_kinematics, log3
from robot.model import HOME_Q
from robot.params import InterfaceParams


# Signatures given, so each function compiles (or loads from numba's cache) when this module is
# imported, not at its first call: that is inside the 1 kHz loop, and even loading from the
# cache would stall it (docs/robot.md). The period is an argument, not the global DT: numba
# freezes globals into the compiled code, and its cache would not see a change of DT in
# controller/params.py.
# The layouts are those passed: row-major, except a caller's command vector, which may be strided.
@njit("void(f8[:], f8[:], f8, f8, f8, f8, f8, f8, f8)", cache=True)
def limit_rate(velocity, acceleration, d0, d1, d2, max_velocity, max_acceleration, max_jerk, dt):
    """libfranka's `limitRate` for a 3-vector at period `dt` (s) (norm bounds): move `velocity`
    ((3,), units/s) toward the desired (d0, d1, d2) within the limits, from the last
    `velocity` and `acceleration` ((3,), units/s^2), both updated in place.

    The jerk and acceleration bounds are projections onto balls, which never increase the step
    they clip, so each bound survives the next; the velocity bound works through a "safe"
    acceleration that shrinks to zero as the speed nears its limit at no more than the jerk
    limit, as in libfranka.
    """
    v0, v1, v2 = velocity[0], velocity[1], velocity[2]
    a0, a1, a2 = acceleration[0], acceleration[1], acceleration[2]
    # jerk = ((desired - v) / dt - a) / dt, clipped to the jerk ball
    j0 = ((d0 - v0) / dt - a0) / dt
    j1 = ((d1 - v1) / dt - a1) / dt
    j2 = ((d2 - v2) / dt - a2) / dt
    norm = math.sqrt(j0 * j0 + j1 * j1 + j2 * j2)
    if norm > max_jerk:
        s = max_jerk / norm
        j0, j1, j2 = j0 * s, j1 * s, j2 * s
    a0, a1, a2 = a0 + j0 * dt, a1 + j1 * dt, a2 + j2 * dt
    # Accelerating toward the velocity limit is capped by the safe acceleration, which falls
    # to zero at the limit no faster than the jerk limit allows; slowing down is not.
    if a0 * v0 + a1 * v1 + a2 * v2 > 0.0:
        speed = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
        cap = (max_jerk / max_acceleration) * (max_velocity - speed)
        cap = min(max_acceleration, max(0.0, cap))
    else:
        cap = max_acceleration
    norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    if norm > cap:
        s = cap / norm
        a0, a1, a2 = a0 * s, a1 * s, a2 * s
    acceleration[0], acceleration[1], acceleration[2] = a0, a1, a2
    velocity[0], velocity[1], velocity[2] = v0 + a0 * dt, v1 + a1 * dt, v2 + a2 * dt


@njit("f8(f8[:, :], f8, f8[:, :])", cache=True)
def _cholesky(jac, lam2, factor):
    """Lower Cholesky factor of J J^T + lam2 I into `factor` ((6, 6), lower triangle); the
    product of its diagonal, sqrt(det), or 0 where the matrix is not positive definite."""
    n = jac.shape[0]
    product = 1.0
    for j in range(n):
        for i in range(j, n):
            a = lam2 if i == j else 0.0
            for k in range(jac.shape[1]):
                a += jac[i, k] * jac[j, k]
            for k in range(j):
                a -= factor[i, k] * factor[j, k]
            if i == j:
                if not a > 0.0:
                    return 0.0
                factor[j, j] = math.sqrt(a)
                product *= factor[j, j]
            else:
                factor[i, j] = a / factor[j, j]
    return product


@njit("void(f8[:, :], f8[:])", cache=True)
def _solve(factor, b):
    """y with L L^T y = b, in place of b (L the lower `factor`)."""
    n = b.shape[0]
    for i in range(n):
        for k in range(i):
            b[i] -= factor[i, k] * b[k]
        b[i] /= factor[i, i]
    for i in range(n - 1, -1, -1):
        for k in range(i + 1, n):
            b[i] -= factor[k, i] * b[k]
        b[i] /= factor[i, i]


# Rows of the interface's `_state` and of its `_bounds` (see `CartesianVelocityInterface`).
FILTERED, VELOCITY, ACCELERATION, ANGULAR_VELOCITY, ANGULAR_ACCELERATION = range(5)
HOME, LOW, HIGH, INV_QD_MAX = range(4)


@njit(
    "b1(f8[:], f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1],"
    " f8[::1], f8[:, ::1], f8[::1], f8)",
    cache=True,
)
def _step(v, jac, error, limits, gains, bounds, state, q, qd, factor, twist, dt):
    """Steps 1-7 of the module docstring for one period `dt` (s); returns whether `v` was
    invalid.

    v (3,) m/s; jac (6, 7) at q; error (3,) rad, log3(R_ref R^T) at q;
    limits (6,) translational then rotational velocity, acceleration, jerk; gains (5,) filter,
    orientation, damping, manipulability threshold, posture; bounds (4, 7) and state (5, 3)
    by the rows above. Updates state, q and qd (rad, rad/s) in place; factor (6, 6) and
    twist (6,) are scratch (the 6- and 7-element temporaries of the expressions are
    numba's, on its own heap).
    """
    v0, v1, v2 = v[0], v[1], v[2]
    invalid = not (math.isfinite(v0) and math.isfinite(v1) and math.isfinite(v2))
    if invalid:
        v0 = v1 = v2 = 0.0
    filtered, g = state[FILTERED], gains[0]
    filtered[0] += g * (v0 - filtered[0])
    filtered[1] += g * (v1 - filtered[1])
    filtered[2] += g * (v2 - filtered[2])
    velocity = state[VELOCITY]
    limit_rate(velocity, state[ACCELERATION], filtered[0], filtered[1], filtered[2],
               limits[0], limits[1], limits[2], dt)  # fmt: skip
    k = gains[1]
    angular = state[ANGULAR_VELOCITY]
    limit_rate(angular, state[ANGULAR_ACCELERATION], k * error[0], k * error[1], k * error[2],
               limits[3], limits[4], limits[5], dt)  # fmt: skip
    twist[:3] = velocity
    twist[3:] = angular

    # qd = z + J^T (J J^T + lambda^2 I)^-1 (xi - J z): DLS task plus null-space posture z;
    # the manipulability sqrt(det(J J^T)) is the product of the Cholesky factor's diagonal.
    damping, threshold = gains[2], gains[3]
    w = _cholesky(jac, 0.0, factor)
    if w < threshold:
        lam = damping * (1.0 - w / threshold)
        if _cholesky(jac, lam * lam, factor) == 0.0:
            # singular and undamped (damping = 0): no solution to follow, so hold still
            qd[:] = 0.0
            return invalid
    posture = gains[4] * (bounds[HOME] - q)
    twist -= jac @ posture
    _solve(factor, twist)
    qd[:] = jac.T @ twist + posture

    # Uniform scaling keeps the Cartesian direction; clipping the next target into the
    # position band afterwards only shortens single joints' steps, so both limits hold.
    scale = np.max(np.abs(qd) * bounds[INV_QD_MAX])
    if scale > 1.0:
        qd /= scale
    for i in range(q.shape[0]):
        new = min(max(q[i] + qd[i] * dt, bounds[LOW, i]), bounds[HIGH, i])
        qd[i] = (new - q[i]) / dt
        q[i] = new
    return invalid


@njit("void(f8[::1], f8[:, ::1])", cache=True)
def hold(qd_target, state):
    """Stop at once: zero joint velocity target and commanded velocities (the rate limits
    restart from rest); the joint target stays where it is."""
    qd_target[:] = 0.0
    state[:, :] = 0.0


ADVANCE = (
    "b1(f8[::1], f8[:, :, ::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1],"
    " f8[:, ::1], f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[::1], f8[::1],"
    " f8[:, ::1], f8[::1], f8)"
)


def _advance_kernel(salt: int):
    """`advance`, keyed on the kinematics it compiles in (robot/kernels.py)."""

    def advance(v, chain_rotation, chain_translation, position, rotation, jacobian,
                reference, scratch, error, limits, gains, bounds, state, q, qd, factor, twist,
                dt):  # fmt: skip
        """`CartesianVelocityInterface.step`: the EE pose and Jacobian at the joint target q
        (`chain_kinematics` into position, rotation, jacobian), the orientation error
        log3(reference R^T) (scratch (3, 3), error (3,)), then `_step` with the rest of its
        arguments; returns whether `v` was invalid."""
        assert salt
        chain_kinematics(q, chain_rotation, chain_translation, position, rotation, jacobian)
        for i in range(3):
            for j in range(3):
                scratch[i, j] = (reference[i, 0] * rotation[j, 0] + reference[i, 1] * rotation[j, 1]
                                 + reference[i, 2] * rotation[j, 2])  # fmt: skip
        log3(scratch, error)
        return _step(v, jacobian, error, limits, gains, bounds, state, q, qd, factor, twist, dt)

    return njit(ADVANCE, cache=True)(advance)


advance = _advance_kernel(sources_digest("robot.kinematics"))


class CartesianVelocityInterface:
    """EE linear velocity commands to joint position/velocity targets, like libfranka's
    Cartesian velocity control (orientation held), at period DT."""

    def __init__(
        self,
        kinematics: Kinematics,
        params: InterfaceParams = InterfaceParams(),  # noqa: B008 (frozen, immutable)
    ) -> None:
        """`kinematics` is used exclusively by the interface (it is updated at the target)."""
        self.params = params
        self.kinematics = kinematics
        p = params
        self._limits = np.array([
            p.max_velocity, p.max_acceleration, p.max_jerk,
            p.max_rotational_velocity, p.max_rotational_acceleration, p.max_rotational_jerk,
        ])  # fmt: skip
        if p.cutoff_frequency is None:
            filter_gain = 1.0
        else:
            filter_gain = DT / (DT + 1.0 / (2.0 * math.pi * p.cutoff_frequency))
        self._gains = np.array([
            filter_gain, p.orientation_gain, p.damping, p.manipulability_threshold,
            p.posture_gain,
        ])  # fmt: skip
        margin = p.limit_margin
        self._lower = kinematics.lower + margin
        self._upper = kinematics.upper - margin
        self._bounds = np.empty((4, 7))
        self._bounds[HOME] = np.clip(HOME_Q, self._lower, self._upper)
        self._bounds[INV_QD_MAX] = 1.0 / kinematics.velocity_limit
        self._state = np.zeros((5, 3))
        self.q_target = np.zeros(7)
        """Joint position target (rad, (7,))."""
        self.qd_target = np.zeros(7)
        """Joint velocity target (rad/s, (7,))."""
        self.rotation_reference = np.eye(3)
        """EE orientation held (world from EE)."""
        self.invalid_input = False
        """True when the last command was non-finite (replaced by zero)."""
        self._factor = np.zeros((6, 6))
        self._twist = np.zeros(6)
        self._pose = np.zeros(3), np.zeros((3, 3)), np.zeros((6, 7)), np.zeros((3, 3))
        self.advance_args = (*kinematics.chain, *self._pose[:3], self.rotation_reference,
                             self._pose[3], np.zeros(3), self._limits, self._gains, self._bounds,
                             self._state, self.q_target, self.qd_target, self._factor,
                             self._twist)  # fmt: skip
        """The arguments of `advance` after `v` and before the period, for this interface."""

    def reset(self, q: np.ndarray) -> None:
        """Start at rest at joint configuration `q` (rad, (7,)) and hold the orientation
        found there."""
        self.q_target[:] = q
        self.qd_target[:] = 0.0
        # The target keeps `limit_margin` from the limits, or stays no nearer than it starts.
        np.minimum(self._lower, self.q_target, out=self._bounds[LOW])
        np.maximum(self._upper, self.q_target, out=self._bounds[HIGH])
        self._state[:] = 0.0
        self.invalid_input = False
        self.kinematics.update(self.q_target)
        self.rotation_reference[:] = self.kinematics.rotation

    def hold(self) -> None:
        """Stop at once: zero velocity, the joint target stays where it is (`hold`)."""
        hold(self.qd_target, self._state)

    @property
    def commanded_velocity(self) -> np.ndarray:
        """The rate-limited EE linear velocity of the last step (m/s, (3,))."""
        return self._state[VELOCITY]

    @property
    def commanded_angular_velocity(self) -> np.ndarray:
        """The rate-limited EE angular velocity of the last step (rad/s, (3,))."""
        return self._state[ANGULAR_VELOCITY]

    def step(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance one period with desired EE linear velocity `v` (m/s, (3,), world axes).

        Returns the joint targets `(q_target, qd_target)` (rad, rad/s; internal buffers).
        A non-finite `v` counts as zero and sets `invalid_input`.
        """
        v = np.asarray(v, dtype=float)
        if v.shape != (3,):  # the compiled step does not check its indices
            raise ValueError(f"v must be a 3-vector (m/s), got shape {v.shape}")
        self.invalid_input = advance(np.ascontiguousarray(v), *self.advance_args, DT)
        return self.q_target, self.qd_target
