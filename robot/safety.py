"""Safety reflex like Franka's: a measured force or EE speed above its threshold (or a
non-finite measurement) stops the robot and latches an error until `recover()`."""

import math

import numpy as np
from numba import njit

from robot.params import ReflexParams

# Slots of a reflex's state: ok (1 or 0), what tripped it (CAUSES), the value that did, and the
# vector measured.
OK, CAUSE, VALUE, MEASURED = 0, 1, 2, 3
REFLEX_STATE = 6
# Causes: none, one the caller named (`Reflex.trip`), or those `check` finds.
NONE, NAMED, NONFINITE_FORCE, NONFINITE_SPEED, FORCE, SPEED = range(6)


@njit("b1(f8[::1], f8[::1], f8[::1], f8[::1])", cache=True)
def check(force, velocity, limits, state):
    """The reflex's check of a measured force (N, (3,)) and EE velocity (m/s, (3,)) against
    `limits` (force, speed): trips `state` at the first violation (later ones keep it);
    returns whether it is ok."""
    if state[OK] == 0.0:
        return False
    f = math.sqrt(force[0] * force[0] + force[1] * force[1] + force[2] * force[2])
    s = math.sqrt(velocity[0] * velocity[0] + velocity[1] * velocity[1]
                  + velocity[2] * velocity[2])  # fmt: skip
    if not math.isfinite(f):
        cause, value, vector = NONFINITE_FORCE, f, force
    elif not math.isfinite(s):
        cause, value, vector = NONFINITE_SPEED, s, velocity
    elif f > limits[0]:
        cause, value, vector = FORCE, f, force
    elif s > limits[1]:
        cause, value, vector = SPEED, s, velocity
    else:
        return True
    state[OK], state[CAUSE], state[VALUE] = 0.0, cause, value
    state[MEASURED : MEASURED + 3] = vector
    return False


class Reflex:
    """Latching error state. `ok` is False from the first violation until `recover()`."""

    def __init__(self, params: ReflexParams = ReflexParams()) -> None:  # noqa: B008 (frozen, immutable)
        self.params = params
        self.limits = np.array([params.force_limit, params.speed_limit])
        """The `check` kernel's limits (N, m/s)."""
        self.state = np.zeros(REFLEX_STATE)
        """The `check` kernel's state (OK, CAUSE, VALUE, MEASURED)."""
        self._named = ""
        self.recover()

    @property
    def ok(self) -> bool:
        """False while in the error state."""
        return bool(self.state[OK])

    @property
    def message(self) -> str:
        """What tripped the reflex and the value ("" when ok)."""
        cause, value = int(self.state[CAUSE]), self.state[VALUE]
        p = self.params
        if cause == NONE:
            return ""
        if cause == NAMED:
            return self._named
        if cause == FORCE:
            return f"force reflex: |f| = {value:.1f} N > {p.force_limit:g} N"
        if cause == SPEED:
            return f"speed reflex: |xd| = {value:.3f} m/s > {p.speed_limit:g} m/s"
        what = "force" if cause == NONFINITE_FORCE else "EE velocity"
        return f"non-finite {what} measurement {np.array2string(self.state[MEASURED:])}"

    @message.setter
    def message(self, message: str) -> None:
        self.state[CAUSE] = NAMED
        self._named = message

    def check(self, force: np.ndarray, velocity: np.ndarray) -> bool:
        """Check a measured force (N, (3,)) and EE velocity (m/s, (3,)); return `ok`.

        The first violation is kept: later ones do not overwrite the message.
        """
        force, velocity = (np.ascontiguousarray(v, dtype=float) for v in (force, velocity))
        return check(force, velocity, self.limits, self.state)

    def trip(self, message: str) -> None:
        """Enter the error state with `message` (unless already in it)."""
        if self.ok:
            self.state[OK] = 0.0
            self.message = message

    def recover(self) -> None:
        """Leave the error state."""
        self.state[:] = 0.0
        self.state[OK] = 1.0
