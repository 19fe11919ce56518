"""FR3 kinematics with pinocchio, built from the same MJCF the plant simulates.

Pinocchio names MJCF sites as operational frames of the same name, so the EE frame is the
`ee` site. Velocity limits come from the FR3 datasheet (`reference/fr3.md`), not the MJCF.
"""

import pathlib

import numpy as np
import pinocchio as pin

from robot.model import EE_SITE, JOINT_NAMES, ModelError

VELOCITY_LIMITS: np.ndarray = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
"""FR3 joint velocity limits (rad/s), joints 1..7 (datasheet)."""
VELOCITY_LIMITS.flags.writeable = False


class Kinematics:
    """EE pose and Jacobian of the `ee` frame at one configuration.

    Call `update(q)` once per control step (forward kinematics and the Jacobian in one pass),
    then read `position`, `rotation`, `jacobian` and `linear_jacobian`; the accessors return
    views of internal buffers, valid until the next `update`.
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
