"""Human command from the measured force: the admittance of eq. (2), M dv/dt + B v = f.

Discretised exactly for a force held over each period (zero-order hold), per axis:
a = exp(-B dt / M);  v[k] = a v[k-1] + (1 - a) f[k] / B;  v[-1] = 0.
Its step response reaches 1 - 1/e of f/B after one time constant M/B.
"""

from __future__ import annotations

import math

from controller.vec import Vec


class Admittance:
    """Virtual mass M (kg) and damping B (N s/m), equal on every axis; period dt (s).

    A force whose norm is below `deadband` (N) is seen as zero.
    """

    def __init__(self, mass: float, damping: float, dt: float, deadband: float = 0.0) -> None:
        self.a = math.exp(-damping * dt / mass)
        self.gain = (1.0 - self.a) / damping
        self.deadband = deadband
        self.v: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        self.v = (0.0, 0.0, 0.0)

    def step(self, f: Vec) -> tuple[float, float, float]:
        """Advance one period under force f (N); returns the velocity v (m/s)."""
        a, g = self.a, self.gain
        vx, vy, vz = self.v
        fx, fy, fz = f
        if self.deadband and math.sqrt(fx * fx + fy * fy + fz * fz) < self.deadband:
            g = 0.0
        self.v = (a * vx + g * fx, a * vy + g * fy, a * vz + g * fz)
        return self.v
