"""Two experimenters at once (app/live/rest/participants.py over app/live/protocol/): two REST
clients press Begin, Start or Repeat on the same participant at the same moment. Exactly one
wins; the other gets a 409 that says why, and nothing of the winner's is lost."""

from __future__ import annotations

import threading
from collections.abc import Callable

import httpx
import pytest
from conftest import poll_json

pytestmark = pytest.mark.slow  # a trial run to its end by the simulated volunteer


def race(base: str, requests: list[Callable[[httpx.Client], httpx.Response]]) -> list:
    """The responses of `requests`, each sent by a client of its own in a thread of its own,
    released at one moment."""
    barrier = threading.Barrier(len(requests))
    responses: list = [None] * len(requests)

    def send(i: int) -> None:
        with httpx.Client(base_url=base, timeout=30) as client:
            barrier.wait()
            responses[i] = requests[i](client)

    threads = [threading.Thread(target=send, args=(i,)) for i in range(len(requests))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return responses


def one_wins(responses: list, status: int) -> httpx.Response:
    """The winner of a race; the loser's 409 must say why."""
    statuses = sorted(r.status_code for r in responses)
    assert statuses == sorted([status, 409]), [r.text for r in responses]
    loser = next(r for r in responses if r.status_code == 409)
    assert loser.json()["detail"], loser.text
    return next(r for r in responses if r.status_code == status)


def trials_at(http: httpx.Client, session: str, position: int) -> list[list]:
    """[outcome, repeated] of each trial run at `position` of the session's protocol."""
    order = http.get(f"/api/sessions/{session}/protocol").json()["order"]
    return [[outcome, bool(repeated)] for _, outcome, repeated in order[position - 1]["trials"]]


def test_begin_start_and_repeat_pressed_twice_at_once_one_wins(app_in_thread):
    base = app_in_thread.base
    with httpx.Client(base_url=base, timeout=30) as http:
        pid = http.post("/api/participants", json={"loops": 2, "rest": 0.0}).json()["id"]
        a, b = (http.post("/api/sessions", json={"autopilot": True}).json()["id"] for _ in "ab")

        # Begin on two sessions at once: the participant's protocol runs on one of them.
        won = one_wins(race(base, [
            lambda c, s=s: c.post(f"/api/participants/{pid}/protocol", json={"session_id": s})
            for s in (a, b)
        ]), 201)  # fmt: skip
        session = won.json()["session_id"]
        assert {a, b} - {session}
        assert http.get(f"/api/sessions/{session}/protocol").status_code == 200

        # Start trial 1 twice at once: one trial runs.
        start = f"/api/sessions/{session}/protocol/start"
        one_wins(race(base, [lambda c: c.post(start, json={"position": 1})] * 2), 200)
        assert trials_at(http, session, 1) == [["running", False]]

        poll_json(
            http, f"/api/sessions/{session}/protocol/participant",
            lambda v: v["step"] == "rating", timeout=180, what="trial 1 driven to its end",
        )  # fmt: skip

        # Repeat the ended trial twice at once: it is marked repeated once, its step is ready.
        repeat = f"/api/sessions/{session}/protocol/repeat"
        one_wins(race(base, [lambda c: c.post(repeat)] * 2), 200)
        assert trials_at(http, session, 1) == [["complete", True]]
        assert http.get(f"/api/sessions/{session}/protocol/participant").json()["step"] == "ready"
