"""The reactive path follower, Sec. 2.4.

A sphere S of radius rho around the EE position x: rho = lambda d if d >= rho_min, else rho_min,
with d the distance to the nearest path point P(s_near). The goal x_d = P(s_c) is where S meets
the path ahead of s_near (see `Path.goal`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.paths import Path


@dataclass(slots=True)
class FollowerResult:
    s_near: float
    d: float
    """Distance from x to the path (m)."""
    rho: float
    """Radius of the sphere S (m)."""
    s_c: float
    x_d: np.ndarray
    """The goal P(s_c), (3,) m."""
    tangent: np.ndarray
    """Unit tangent at s_near in the direction of travel, (3,)."""


def follow(path: Path, x: np.ndarray, dilation: float, rho_min: float) -> FollowerResult:
    """The goal for EE position x (m) on `path`, with lambda = dilation and rho_min (m)."""
    s_near, d = path.nearest(x)
    rho = dilation * d if d >= rho_min else rho_min
    s_c = path.goal(x, s_near, rho)
    return FollowerResult(s_near, d, rho, s_c, path.point(s_c), path.tangent(s_near))
