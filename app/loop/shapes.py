"""The paths a live session can trace, chosen between trials: the study's circle, a square, a
figure-eight, or a user's closed polyline of points (a JSON file uploaded in the GUI, or a REST
body, both `{"points": [[x, y, z], ...], "three_d": false}`).

Every shape starts at the EE's home position and is traversed clockwise seen from above, as the
study's circle, so a trial can start from home on any of them. A user's points are checked here:
at least MIN_POINTS distinct points, each within PATH_REACH of the EE's home, all in one
horizontal plane unless 3-D is asked for. The square and the figure-eight are closed polylines
(controller.paths.Polyline), solved exactly by the follower; the metrics of a polyline normalise
the tracking error by its length over 2 pi (controller.paths.Polyline).
"""

from __future__ import annotations

import math
from typing import Any, Literal, get_args

import numpy as np

from controller import ParameterError, Path, Polyline
from controller.paths import Circle, study_circle

Shape = Literal["circle", "square", "figure-eight"]
"""The built-in paths."""
SHAPES: tuple[Shape, ...] = get_args(Shape)
SQUARE_SIDE = 0.08
"""Side of the square (m): about the circle's length (0.32 m against 0.31 m)."""
EIGHT_SIZE = (0.12, 0.06)
"""Extent of the figure-eight (m) along x (its two lobes) and y."""
EIGHT_POINTS = 48
"""Vertices of the figure-eight's polyline."""
MIN_POINTS = 3
PATH_REACH = 0.15
"""Largest distance (m) of a path's point from the EE's home: the region where the arm keeps
the gripper pointing down well inside its joint limits (the handle reaches 0.3 m from the
path's centre, so it can pull the EE to any such point)."""
PLANE_TOLERANCE = 1e-6
"""Largest height difference (m) between the points of a path said to be horizontal."""


def shaped_path(shape: str, home: np.ndarray) -> Path:
    """The built-in `shape` (one of SHAPES) through the EE's home position `home` (m, (3,))."""
    home = np.asarray(home, dtype=float)
    if shape == "circle":
        return study_circle(home)
    if shape == "square":
        h = SQUARE_SIDE / 2.0
        corners = [(0.0, 0.0), (0.0, -h), (-2 * h, -h), (-2 * h, h), (0.0, h)]
        return Polyline([home + (dx, dy, 0.0) for dx, dy in corners], closed=True)
    if shape == "figure-eight":
        a, b = EIGHT_SIZE[0] / 2.0, EIGHT_SIZE[1] / 2.0
        t = np.linspace(0.0, 2.0 * math.pi, EIGHT_POINTS, endpoint=False)
        # A lemniscate of Gerono from home, the tip of its first lobe (clockwise); it crosses
        # itself at its centre, so its second lobe turns the other way.
        xy = np.stack([a * (np.cos(t) - 1.0), -b * np.sin(2.0 * t)], axis=1)
        return Polyline(home + np.column_stack([xy, np.zeros(len(t))]), closed=True)
    raise ParameterError(f"path.shape must be one of {', '.join(SHAPES)}, got {shape!r}")


def points_path(points: Any, home: np.ndarray, three_d: bool = False) -> Polyline:
    """A closed polyline through the user's `points` (world m, [[x, y, z], ...]; a last point
    equal to the first is dropped), checked against the EE's home `home` (m, (3,))."""
    pts = np.asarray(points, dtype=float) if _is_points(points) else None
    if pts is None or pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ParameterError("path.points must be a list of [x, y, z] points of finite numbers (m)")
    if len(pts) > 1 and np.array_equal(pts[0], pts[-1]):
        pts = pts[:-1]
    if len(pts) < MIN_POINTS:
        raise ParameterError(f"path.points has {len(pts)} distinct points; at least {MIN_POINTS}")
    far = np.linalg.norm(pts - np.asarray(home, dtype=float), axis=1)
    worst = int(np.argmax(far))
    if far[worst] > PATH_REACH:
        raise ParameterError(
            f"path.points[{worst}] = {pts[worst].tolist()} is {far[worst]:.3f} m from the EE's "
            f"home {np.round(home, 4).tolist()}; the arm's reach is {PATH_REACH} m from it"
        )
    height = float(np.ptp(pts[:, 2]))
    if not three_d and height > PLANE_TOLERANCE:
        raise ParameterError(
            f"path.points span {height:.4f} m in height; a path is horizontal unless "
            "three_d is true"
        )
    return Polyline(pts, closed=True)


def spec_path(spec: Any, home: np.ndarray) -> Path:
    """A path from its JSON request: `{"shape": NAME}` or `{"points": [...], "three_d": bool}`."""
    if not isinstance(spec, dict) or ("shape" in spec) == ("points" in spec):
        raise ParameterError('path: give either "shape" (a name) or "points" (a list)')
    unknown = set(spec) - {"shape", "points", "three_d"}
    if unknown:
        raise ParameterError(f"path: unknown field(s) {', '.join(sorted(unknown))}")
    if "shape" in spec:
        return shaped_path(spec["shape"], home)
    three_d = spec.get("three_d", False)
    if not isinstance(three_d, bool):
        raise ParameterError(f"path.three_d must be true or false, got {three_d!r}")
    return points_path(spec["points"], home, three_d)


def path_center(path: Path) -> np.ndarray:
    """The middle of the path's bounding box (m, (3,)); a circle's centre."""
    if isinstance(path, Circle):
        return path.center
    points = np.array([path.point(s) for s in np.linspace(0.0, 1.0, 257)])
    return 0.5 * (points.min(axis=0) + points.max(axis=0))


def _is_points(points: Any) -> bool:
    """Whether `points` is a list of lists of numbers (JSON's shape of it), not bools."""
    return isinstance(points, list) and all(
        isinstance(p, list)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in p)
        for p in points
    )
