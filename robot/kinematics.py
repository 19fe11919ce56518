"""FR3 kinematics with pinocchio, built from the same MJCF the plant simulates.

Pinocchio names MJCF sites as operational frames of the same name, so the EE frame is the
`ee` site. Velocity limits come from the FR3 datasheet (`reference/fr3.md`), not the MJCF.
"""

import math
import pathlib

import numpy as np
import pinocchio as pin
from numba import njit

from robot.model import EE_SITE, JOINT_NAMES, ModelError

VELOCITY_LIMITS: np.ndarray = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
"""FR3 joint velocity limits (rad/s), joints 1..7 (datasheet)."""
VELOCITY_LIMITS.flags.writeable = False


@njit("void(f8[::1], f8[:, :, ::1], f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1])", cache=True)
def chain_kinematics(q, chain_rotation, chain_translation, position, rotation, jacobian):
    """The EE placement and its LOCAL_WORLD_ALIGNED Jacobian at `q` (rad, (7,)) of a serial
    chain of revolute joints about their z axes, as pinocchio computes them, in place.

    chain_rotation (8, 3, 3) and chain_translation (8, 3): rows 0-6 each joint's placement in
    its parent's frame, row 7 the EE frame's in the last joint's (`Kinematics.chain`).
    Writes position (3,), rotation (3, 3) (world from EE) and jacobian (6, 7) (rows 0-2 linear,
    3-5 angular); `rotation` is the running orientation, so it must not alias the inputs.
    """
    n = q.shape[0]
    # each joint's origin and axis go in its column (rows 0-2, 3-5) until the EE is known
    r = rotation
    r[:, :] = 0.0
    r[0, 0] = r[1, 1] = r[2, 2] = 1.0
    p0 = p1 = p2 = 0.0
    for i in range(n + 1):
        # placement: p += R t, R = R R_i; then (joints only) R = R Rz(q_i)
        t = chain_translation[i]
        p0, p1, p2 = (p0 + r[0, 0] * t[0] + r[0, 1] * t[1] + r[0, 2] * t[2],
                      p1 + r[1, 0] * t[0] + r[1, 1] * t[1] + r[1, 2] * t[2],
                      p2 + r[2, 0] * t[0] + r[2, 1] * t[1] + r[2, 2] * t[2])  # fmt: skip
        r[:, :] = r @ chain_rotation[i]
        if i == n:
            break
        c, s = math.cos(q[i]), math.sin(q[i])
        for k in range(3):
            x, y = r[k, 0], r[k, 1]
            r[k, 0], r[k, 1] = c * x + s * y, c * y - s * x
            jacobian[3 + k, i] = r[k, 2]
        jacobian[0, i], jacobian[1, i], jacobian[2, i] = p0, p1, p2
    position[0], position[1], position[2] = p0, p1, p2
    for i in range(n):
        # linear column: axis x (EE - origin)
        l0, l1, l2 = p0 - jacobian[0, i], p1 - jacobian[1, i], p2 - jacobian[2, i]
        a0, a1, a2 = jacobian[3, i], jacobian[4, i], jacobian[5, i]
        jacobian[0, i] = a1 * l2 - a2 * l1
        jacobian[1, i] = a2 * l0 - a0 * l2
        jacobian[2, i] = a0 * l1 - a1 * l0


@njit("void(f8[:, ::1], f8[::1])", cache=True)
def log3(rotation, out):
    """The rotation vector (rad, (3,)) of `rotation` (3, 3), exp([out]x) = rotation, into
    `out`, as pinocchio's `log3`: theta / (2 sin theta) vee(R - R^T), theta from atan2, by a
    series near 0 and from the symmetric part within 1e-3 of pi."""
    r = rotation
    cos_theta = min(1.0, max(-1.0, 0.5 * (r[0, 0] + r[1, 1] + r[2, 2] - 1.0)))
    v0, v1, v2 = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    twice_sin = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    theta = math.atan2(0.5 * twice_sin, cos_theta)  # precise at every angle, as acos is not
    if theta < 1e-4:
        k = 0.5 * (1.0 + theta * theta / 6.0)
        out[0], out[1], out[2] = k * v0, k * v1, k * v2
    elif theta < math.pi - 1e-3:
        k = theta / twice_sin
        out[0], out[1], out[2] = k * v0, k * v1, k * v2
    else:
        # R = cos I + (1 - cos) a a^T + sin [a]x: the axis from the diagonal, its signs from
        # the largest component and the symmetric part, the sense from vee(R - R^T)
        scale = 1.0 / (1.0 - cos_theta)
        a = np.empty(3)
        for k in range(3):
            a[k] = math.sqrt(max(0.0, (r[k, k] - cos_theta) * scale))
        big = np.argmax(a)
        for k in range(3):
            if k != big and (r[big, k] + r[k, big]) < 0.0:
                a[k] = -a[k]
        if a[0] * v0 + a[1] * v1 + a[2] * v2 < 0.0:
            a = -a
        out[0], out[1], out[2] = theta * a[0], theta * a[1], theta * a[2]


class Kinematics:
    """EE pose and Jacobian of the `ee` frame at one configuration.

    Call `update(q)` (pinocchio's forward kinematics and Jacobian in one pass), then read
    `position`, `rotation`, `jacobian` and `linear_jacobian`; the accessors return views of
    internal buffers, valid until the next `update`. The 1 kHz loop computes the same with
    `chain_kinematics` on `chain`, inside its compiled step; pinocchio is the reference it is
    tested against.
    """

    def __init__(self, mjcf_path: str | pathlib.Path) -> None:
        """Build the pinocchio model from `mjcf_path` (an MJCF with the FR3 joints and `ee`)."""
        try:
            self.model = pin.buildModelFromMJCF(str(mjcf_path))
        except Exception as e:
            raise ModelError(f"pinocchio cannot build {mjcf_path}: {e}") from e
        names = tuple(self.model.names[1:])
        if names != JOINT_NAMES:
            raise ModelError(f"{mjcf_path}: pinocchio joints {names} are not {JOINT_NAMES}")
        if not self.model.existFrame(EE_SITE):
            raise ModelError(f"{mjcf_path}: no {EE_SITE!r} frame")
        self.data = self.model.createData()
        self._frame = self.model.getFrameId(EE_SITE)
        self._placement = self.data.oMf[self._frame]
        self._jacobian = np.zeros((6, self.model.nv))
        self.lower = self.model.lowerPositionLimit.copy()
        """Joint position lower limits (rad)."""
        self.upper = self.model.upperPositionLimit.copy()
        """Joint position upper limits (rad)."""
        self.velocity_limit = VELOCITY_LIMITS.copy()
        """Joint velocity limits (rad/s), from the datasheet."""
        chain = _chain(self.model, self._frame)
        if chain is None:
            raise ModelError(f"{mjcf_path}: the joints are not a serial chain about their z axes")
        self.chain = chain
        """(chain_rotation, chain_translation) of `chain_kinematics` for this model."""

    def update(self, q: np.ndarray) -> None:
        """Compute the EE placement and its LOCAL_WORLD_ALIGNED Jacobian at `q` (rad, (7,))."""
        self._jacobian[:] = pin.computeFrameJacobian(
            self.model, self.data, q, self._frame, pin.LOCAL_WORLD_ALIGNED
        )

    @property
    def position(self) -> np.ndarray:
        """EE position in the world (m, (3,)) at the last `update`."""
        return self._placement.translation

    @property
    def rotation(self) -> np.ndarray:
        """EE orientation, world from EE frame ((3, 3)) at the last `update`."""
        return self._placement.rotation

    @property
    def jacobian(self) -> np.ndarray:
        """(6, 7) Jacobian: rows 0-2 linear velocity (m/s), 3-5 angular velocity (rad/s)
        of the EE point in world axes, per joint velocity (rad/s)."""
        return self._jacobian

    @property
    def linear_jacobian(self) -> np.ndarray:
        """(3, 7) linear part of `jacobian` (m/s per rad/s)."""
        return self._jacobian[:3]


def _chain(model: pin.Model, frame: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The joint and EE placements `chain_kinematics` takes, if `model` is its kind of chain."""
    serial = list(model.parents) == [0, *range(model.njoints - 1)]
    about_z = all(model.joints[i].shortname() == "JointModelRZ" for i in range(1, model.njoints))
    if not (serial and about_z and model.frames[frame].parentJoint == model.njoints - 1):
        return None
    placements = [*(model.jointPlacements[i] for i in range(1, model.njoints)),
                  model.frames[frame].placement]  # fmt: skip
    rotations = np.ascontiguousarray([m.rotation for m in placements])
    translations = np.ascontiguousarray([m.translation for m in placements])
    return rotations, translations
