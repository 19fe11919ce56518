"""Paths live: a session's path is chosen between trials through REST (built-in shapes or a
user's points, refused with the reason when bad), stored with each trial and used by its
metrics; a square traced by the autopilot completes its loops."""

from __future__ import annotations

import httpx
import numpy as np
import pytest
from conftest import poll_json

from app.loop.shapes import PATH_REACH, SHAPES, points_path, shaped_path
from app.loop.trial import TRIAL_LOOPS
from controller import ParameterError, Polyline

HOME = np.array([0.5545, 0.0, 0.5245])


@pytest.mark.parametrize("shape", SHAPES)
def test_every_shape_starts_at_home_and_is_clockwise_from_above(shape):
    path = shaped_path(shape, HOME)
    assert np.allclose(path.point(0.0), HOME)
    assert path.tangent(0.0)[1] < -0.99  # toward -y: clockwise seen from +z, as the circle
    points = np.array([path.point(s) for s in np.linspace(0, 1, 200)])
    assert np.linalg.norm(points - HOME, axis=1).max() <= PATH_REACH
    assert np.ptp(points[:, 2]) == 0.0


@pytest.mark.parametrize(
    ("points", "three_d", "said"),
    [
        ([[0.5, 0.0, 0.5], [0.52, 0.0, 0.5]], False, "has 2 distinct points; at least 3"),
        ([[0.5, 0.0, 0.52], [0.52, 0.0, 0.52], [0.5, 0.02, 0.52], [0.5, 0.0, 0.52]], False, None),
        ([[0.5, 0.0, 0.52], [0.9, 0.0, 0.52], [0.5, 0.02, 0.52]], False, "path.points[1]"),
        ([[0.5, 0.0, 0.52], [0.52, 0.0, 0.53], [0.5, 0.02, 0.52]], False, "span 0.0100 m"),
        ([[0.5, 0.0, 0.52], [0.52, 0.0, 0.53], [0.5, 0.02, 0.52]], True, None),
    ],
)
def test_user_points_are_checked(points, three_d, said):
    if said is None:
        assert isinstance(points_path(points, HOME, three_d), Polyline)
    else:
        with pytest.raises(ParameterError, match=said.replace("[", r"\[").replace(".", r"\.")):
            points_path(points, HOME, three_d)


def test_bad_paths_are_refused_with_the_reason(demo):
    with httpx.Client(base_url=demo.base, timeout=10) as http:
        sid = http.post("/api/sessions", json={}).json()["id"]
        url = f"/api/sessions/{sid}/path"
        far = {"points": [[0.5, 0.0, 0.52], [0.9, 0.0, 0.52], [0.5, 0.02, 0.52]]}
        refusals = [
            ({"shape": "triangle"}, "shape"),
            ({}, "give either shape or points"),
            ({"shape": "square", "points": far["points"]}, "give either shape or points"),
            ({"points": [[0.5, 0.0, 0.52], [0.52, 0.0, 0.52]]}, "at least 3"),
            (far, "the arm's reach is 0.15 m"),
            ({"points": [[0.5, 0.0, 0.52], [0.52, 0, 0.6], [0.5, 0.02, 0.52]]}, "three_d"),
        ]
        for body, said in refusals:
            response = http.post(url, json=body)
            assert response.status_code == 422 and said in response.json()["detail"], body
        assert http.get(f"/api/sessions/{sid}/state").json()["path"]["type"] == "circle"
        http.post(f"/api/sessions/{sid}/trial", json={"action": "start"})
        during = http.post(url, json={"shape": "square"})
        assert during.status_code == 409 and "change the path" in during.json()["detail"]
        http.delete(f"/api/sessions/{sid}")


@pytest.mark.slow
def test_a_trial_on_a_square_through_rest_completes_its_loops_with_metrics(demo):
    with httpx.Client(base_url=demo.base, timeout=10) as http:
        sid = http.post("/api/sessions", json={"autopilot": True}).json()["id"]
        state = http.post(f"/api/sessions/{sid}/path", json={"shape": "square"}).json()
        assert state["path"]["type"] == "polyline" and len(state["path"]["points"]) == 5
        trial_id = http.post(
            f"/api/sessions/{sid}/trial", json={"action": "start", "volunteer_id": "sq"}
        ).json()["trial_id"]
        state = poll_json(
            http, f"/api/sessions/{sid}/state", lambda s: s["trial_status"] != "running", 240.0,
            "the square's trial to end",
        )  # fmt: skip
        assert state["trial_status"] == "completed", state
        trial = poll_json(
            http, f"/api/trials/{trial_id}", lambda t: t["metrics"] is not None, 30.0,
            "the square's trial's metrics",
        )  # fmt: skip
        assert trial["path"] == state["path"]
        metrics = trial["metrics"]
        assert metrics["complete"] and metrics["loops_completed"] == TRIAL_LOOPS
        assert 0.0 < metrics["rmspe"] < 50.0
        http.delete(f"/api/sessions/{sid}")


def test_a_polyline_knows_which_way_it_turns():
    from controller.paths import Polyline

    # down, left, up: clockwise seen from above (x right, y up)
    square = [[0, 0, 0], [0, -1, 0], [-1, -1, 0], [-1, 0, 0]]
    assert Polyline(square).clockwise
    assert not Polyline(square[::-1]).clockwise
