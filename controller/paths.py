"""Paths P(s), s in [0, 1), for the reactive follower (Sec. 2.4).

s grows in the direction of travel. The circle is solved analytically; polylines (open or closed)
by exact segment/sphere intersection. Every path answers the same questions: the nearest point
(s_near, d), the point and unit tangent at s, the goal s_c on the sphere of radius rho around x,
and, for a recorded trajectory, the distance to the path and the unwrapped progress in loops.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from controller.params import ParameterError

TWO_PI = 2.0 * math.pi


class Path(ABC):
    """A 3-D path parameterised by s in [0, 1) (closed) or [0, 1] (open)."""

    closed: bool
    characteristic_size: float
    """Length (m) that normalises the tracking error in RMSPE (the circle's radius)."""
    clockwise: bool
    """Traversed clockwise seen from above (+z up): what a person is told to trace."""

    @abstractmethod
    def nearest(self, x: np.ndarray) -> tuple[float, float]:
        """s_near = argmin_s |x - P(s)| and d = |x - P(s_near)| (m)."""

    @abstractmethod
    def point(self, s: float) -> np.ndarray:
        """P(s), (3,) in m."""

    @abstractmethod
    def tangent(self, s: float) -> np.ndarray:
        """Unit tangent at s, in the direction of travel, (3,)."""

    @abstractmethod
    def goal(self, x: np.ndarray, s_near: float, rho: float) -> float:
        """s_c: the first s ahead of s_near with |x - P(s)| = rho.

        On a closed path the search covers one period; where the sphere encloses the whole
        path, s_c is the farthest point (the paper's argmin of | |x - P(s)| - rho |). On an open
        path with no such point, s_c = 1 (the path's end).
        """

    @abstractmethod
    def distance(self, xs: np.ndarray) -> np.ndarray:
        """Distance (m) of each point of xs (N, 3) to the path, (N,)."""

    @abstractmethod
    def progress(self, xs: np.ndarray) -> np.ndarray:
        """Unwrapped progress along the path in loops, starting at 0 at xs[0], (N,)."""

    @abstractmethod
    def as_dict(self) -> dict[str, Any]:
        """The JSON form accepted by `path_from_dict`."""


class Circle(Path):
    """Circle of `radius` (m) around `center` in the horizontal plane z = center[2].

    Traversed clockwise seen from above (+z up) by default, starting at angle `start_angle`
    (rad, from +x): P(s) = c + R (cos th, sin th, 0), th = start_angle -/+ 2 pi s.
    """

    closed = True

    def __init__(
        self,
        center: tuple[float, float, float] | np.ndarray,
        radius: float,
        clockwise: bool = True,
        start_angle: float = 0.0,
    ) -> None:
        center = np.asarray(center, dtype=float)
        if center.shape != (3,) or not np.all(np.isfinite(center)):
            raise ParameterError(f"path.center must be 3 finite numbers, got {center.tolist()}")
        if not (math.isfinite(radius) and radius > 0.0):
            raise ParameterError(f"path.radius = {radius!r} must be > 0")
        self.center = center
        self.radius = float(radius)
        self.clockwise = bool(clockwise)
        self.start_angle = float(start_angle)
        self.characteristic_size = self.radius
        self._sign = -1.0 if clockwise else 1.0
        self._cx, self._cy, self._cz = (float(c) for c in center)

    def _angle(self, s: float) -> float:
        return self.start_angle + self._sign * TWO_PI * s

    def _s_of_angle(self, theta: float) -> float:
        return ((theta - self.start_angle) * self._sign / TWO_PI) % 1.0

    def nearest(self, x: np.ndarray) -> tuple[float, float]:
        dx, dy, dz = x[0] - self._cx, x[1] - self._cy, x[2] - self._cz
        r = math.hypot(dx, dy)
        return self._s_of_angle(math.atan2(dy, dx)), math.hypot(r - self.radius, dz)

    def point(self, s: float) -> np.ndarray:
        th = self._angle(s)
        return np.array(
            (self._cx + self.radius * math.cos(th), self._cy + self.radius * math.sin(th), self._cz)
        )

    def tangent(self, s: float) -> np.ndarray:
        th = self._angle(s)
        return np.array((-self._sign * math.sin(th), self._sign * math.cos(th), 0.0))

    def goal(self, x: np.ndarray, s_near: float, rho: float) -> float:
        # |x - P|^2 = r^2 + R^2 + dz^2 - 2 r R cos(phi), phi the angle from x's bearing to P.
        dx, dy, dz = x[0] - self._cx, x[1] - self._cy, x[2] - self._cz
        r = math.hypot(dx, dy)
        R = self.radius
        if r * R == 0.0:
            return (s_near + 0.5) % 1.0
        cos_phi = (r * r + R * R + dz * dz - rho * rho) / (2.0 * r * R)
        phi = math.acos(max(-1.0, min(1.0, cos_phi)))
        return (s_near + phi / TWO_PI) % 1.0

    def distance(self, xs: np.ndarray) -> np.ndarray:
        rel = xs - self.center
        return np.hypot(np.hypot(rel[:, 0], rel[:, 1]) - self.radius, rel[:, 2])

    def planar_radius(self, xs: np.ndarray) -> np.ndarray:
        """Planar distance r of each point from the centre (m), as RMSPE uses it."""
        rel = xs - self.center
        return np.hypot(rel[:, 0], rel[:, 1])

    def progress(self, xs: np.ndarray) -> np.ndarray:
        rel = xs - self.center
        theta = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
        return self._sign * (theta - theta[0]) / TWO_PI

    def as_dict(self) -> dict[str, Any]:
        return {
            "type": "circle",
            "center": self.center.tolist(),
            "radius": self.radius,
            "clockwise": self.clockwise,
            "start_angle": self.start_angle,
        }


class Polyline(Path):
    """Straight segments through `points` (N, 3), in order; closed joins the last to the first.

    s is the arc length over the total length. The characteristic size for RMSPE is the radius
    of the circle of the same length, L / (2 pi).
    """

    def __init__(self, points: np.ndarray | list, closed: bool = True) -> None:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2 or not np.all(np.isfinite(pts)):
            raise ParameterError("path.points must be at least 2 points of 3 finite numbers")
        self.points = pts
        self.closed = bool(closed)
        ends = np.roll(pts, -1, axis=0) if self.closed else pts[1:]
        self._a = pts if self.closed else pts[:-1]
        self._ab = ends - self._a
        self._len = np.linalg.norm(self._ab, axis=1)
        if np.any(self._len <= 1e-12):
            raise ParameterError("path.points has two consecutive equal points")
        self._total = float(self._len.sum())
        self._s0 = np.concatenate(([0.0], np.cumsum(self._len)[:-1])) / self._total
        self._unit = self._ab / self._len[:, None]
        self.characteristic_size = self._total / TWO_PI
        x, y = pts[:, 0], pts[:, 1]
        self.clockwise = float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) < 0.0
        """Its points turn clockwise seen from above (shoelace area < 0; a figure-eight's two
        lobes turn opposite ways: the sign of the larger)."""

    def _locate(self, s: float) -> tuple[int, float]:
        """Segment index and local t in [0, 1] of s."""
        s = s % 1.0 if self.closed else min(max(s, 0.0), 1.0)
        i = int(np.searchsorted(self._s0, s, side="right") - 1)
        i = min(max(i, 0), len(self._len) - 1)
        return i, min((s - self._s0[i]) * self._total / self._len[i], 1.0)

    def _s(self, i: int, t: float) -> float:
        return float(self._s0[i] + t * self._len[i] / self._total)

    def _project(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local t in [0, 1] and squared distance of x to every segment."""
        t = np.clip(np.einsum("ij,ij->i", x - self._a, self._ab) / self._len**2, 0.0, 1.0)
        foot = self._a + t[:, None] * self._ab
        return t, np.einsum("ij,ij->i", x - foot, x - foot)

    def nearest(self, x: np.ndarray) -> tuple[float, float]:
        t, d2 = self._project(x)
        i = int(np.argmin(d2))
        s = self._s(i, float(t[i]))
        return (s % 1.0 if self.closed else s), math.sqrt(d2[i])

    def point(self, s: float) -> np.ndarray:
        i, t = self._locate(s)
        return self._a[i] + t * self._ab[i]

    def tangent(self, s: float) -> np.ndarray:
        i, t = self._locate(s)
        if t >= 1.0 and (self.closed or i < len(self._len) - 1):
            i = (i + 1) % len(self._len)
        return self._unit[i].copy()

    def _first_crossing(self, x: np.ndarray, i: int, t_lo: float, t_hi: float, rho: float):
        """Smallest t in [t_lo, t_hi] on segment i with |x - P| = rho, or None."""
        # |a + t ab - x|^2 = rho^2  ->  L^2 t^2 + 2 (ab . (a - x)) t + |a - x|^2 - rho^2 = 0
        ax = self._a[i] - x
        qa = self._len[i] ** 2
        qb = 2.0 * float(self._ab[i] @ ax)
        qc = float(ax @ ax) - rho * rho
        disc = qb * qb - 4.0 * qa * qc
        if disc < 0.0:
            return None
        root = math.sqrt(disc)
        for t in sorted(((-qb - root) / (2.0 * qa), (-qb + root) / (2.0 * qa))):
            if t_lo <= t <= t_hi:
                return t
        return None

    def goal(self, x: np.ndarray, s_near: float, rho: float) -> float:
        n = len(self._len)
        i0, t0 = self._locate(s_near)
        for k in range(n + 1 if self.closed else n - i0):
            i = (i0 + k) % n
            t_lo = t0 if k == 0 else 0.0
            t_hi = t0 if k == n else 1.0
            t = self._first_crossing(x, i, t_lo, t_hi, rho)
            if t is not None:
                return self._s(i, t) % 1.0 if self.closed else self._s(i, t)
        if not self.closed:
            return 1.0
        far = int(np.argmax(np.linalg.norm(self._a - x, axis=1)))
        return self._s(far, 0.0)

    def distance(self, xs: np.ndarray) -> np.ndarray:
        return np.array([math.sqrt(self._project(x)[1].min()) for x in xs])

    def progress(self, xs: np.ndarray) -> np.ndarray:
        s = np.array([self.nearest(x)[0] for x in xs])
        if self.closed:
            return np.unwrap(s, period=1.0) - s[0]
        return s - s[0]

    def as_dict(self) -> dict[str, Any]:
        return {"type": "polyline", "points": self.points.tolist(), "closed": self.closed}


STUDY_RADIUS = 0.05
"""Radius of the study's circle (m): the paper's 5 cm reference circle."""


def study_circle(start: np.ndarray) -> Circle:
    """The study's path: a STUDY_RADIUS circle in the horizontal plane, traversed clockwise,
    through `start` (m, (3,); the EE's home position), at angle 0 from its centre."""
    start = np.asarray(start, dtype=float)
    return Circle(start - np.array([STUDY_RADIUS, 0.0, 0.0]), STUDY_RADIUS, clockwise=True)


def path_from_dict(spec: dict[str, Any]) -> Path:
    """A path from its JSON form (see `Circle.as_dict`, `Polyline.as_dict`)."""
    if not isinstance(spec, dict):
        raise ParameterError(f"path must be an object, got {spec!r}")
    kind = spec.get("type")
    keys = {
        "circle": {"type", "center", "radius", "clockwise", "start_angle"},
        "polyline": {"type", "points", "closed"},
    }
    if kind not in keys:
        raise ParameterError(f"path.type must be 'circle' or 'polyline', got {kind!r}")
    unknown = set(spec) - keys[kind]
    if unknown:
        raise ParameterError(f"unknown path key {sorted(unknown)[0]!r} for a {kind}")
    try:
        if kind == "circle":
            return Circle(
                spec["center"],
                float(spec["radius"]),
                bool(spec.get("clockwise", True)),
                float(spec.get("start_angle", 0.0)),
            )
        return Polyline(spec["points"], bool(spec.get("closed", True)))
    except KeyError as missing:
        raise ParameterError(f"path.{missing.args[0]} is missing for a {kind}") from None
    except (TypeError, ValueError) as bad:
        if isinstance(bad, ParameterError):
            raise
        raise ParameterError(f"path: {bad}") from None
