"""The study's protocol: the counterbalanced order and labels (by hand), and participants and
their protocol over REST against a real `pbsc demo` server, every bad input a clear 4xx that
loses nothing recorded. The full protocol in a browser is
tests/test_live_protocol_run_browser.py."""

from __future__ import annotations

import io
import sqlite3
import time
import zipfile
from collections import Counter
from contextlib import closing

import pytest

from app.loop.conditions import (
    GROUP,
    HANDS,
    LABELS,
    assign,
    assignment_from_json,
    balanced_latin_square,
)
from app.tools.harness import DemoOptions
from controller.params import MODES


def test_the_latin_square_of_three_modes_is_balanced_for_position_and_carry_over():
    square = balanced_latin_square(3)
    assert len(square) == 6
    for position in range(3):
        assert Counter(row[position] for row in square) == {0: 2, 1: 2, 2: 2}
    pairs = Counter((row[i], row[i + 1]) for row in square for i in range(2))
    assert set(pairs.values()) == {2} and len(pairs) == 6  # each ordered pair twice
    four = balanced_latin_square(4)
    assert len(four) == 4
    assert len(Counter((r[i], r[i + 1]) for r in four for i in range(3))) == 12


def test_every_twelve_participants_balance_modes_positions_and_hand_order():
    assignments = [assign(p, seed=5) for p in range(1, GROUP + 1)]
    assert len({(a.row, a.first_hand) for a in assignments}) == GROUP
    for position in range(1, 7):
        modes = Counter(a.conditions[position - 1].mode for a in assignments)
        assert modes == dict.fromkeys(MODES, 4)
    assert Counter(a.first_hand for a in assignments) == dict.fromkeys(HANDS, 6)
    for a in assignments:
        assert sorted((c.hand, c.mode) for c in a.conditions) == sorted(
            (h, m) for h in HANDS for m in MODES
        )
        assert [c.hand for c in a.conditions[:3]] == [a.first_hand] * 3
        assert [c.mode for c in a.conditions[:3]] == [c.mode for c in a.conditions[3:]]
        assert sorted(a.labels) == list(LABELS) and sorted(a.labels.values()) == sorted(MODES)
        assert all(a.labels[c.label] == c.mode for c in a.conditions)
    assert assign(3, seed=5) == assign(3, seed=5)
    assert len({tuple(assign(p, seed=s).labels.values()) for p in (1, 2) for s in range(6)}) > 1
    stored = assign(7, seed=5)
    assert assignment_from_json(7, 5, stored.as_json()) == stored


DEMO_OPTIONS = DemoOptions(max_sessions=3)
"""The module's `demo` (conftest)."""


def _count(db_path, table: str) -> int:
    with closing(sqlite3.connect(db_path)) as db:
        return db.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0]


def test_a_protocol_over_rest_with_every_bad_input_refused(demo):
    import httpx

    http = httpx.Client(base_url=demo.base, timeout=10)
    first = http.post("/api/participants", json={"loops": 2, "rest": 0.5})
    assert first.status_code == 201, first.text
    pid = first.json()["id"]
    assert http.post("/api/participants", json={}).json()["id"] == pid + 1
    assert "name" not in first.json()
    order = first.json()["assignment"]["order"]
    assert order == [[c.hand, c.mode, c.label] for c in assign(pid, 0).conditions]
    sid = http.post("/api/sessions", json={"mode": "shared"}).json()["id"]
    protocol = f"/api/sessions/{sid}/protocol"
    assert http.get(protocol).status_code == 404
    began = http.post(f"/api/participants/{pid}/protocol", json={"session_id": sid})
    assert began.status_code == 201, began.text
    again = http.post(f"/api/participants/{pid + 1}/protocol", json={"session_id": sid})
    assert again.status_code == 409 and "abort it first" in again.json()["detail"]

    view = http.get(f"{protocol}/participant").json()
    hand = order[0][0]
    assert view["text"] == f"trial 1 of 6 - use your {hand} hand - trace clockwise"
    assert not any(mode in str(view) for mode in MODES)

    out_of_order = http.post(f"{protocol}/start", json={"position": 3})
    assert out_of_order.status_code == 409
    assert out_of_order.json()["detail"] == "position: trial 1 is next, not 3"
    early = http.post(f"{protocol}/rating", json={"position": 1, "comfort": 5})
    assert early.status_code == 409 and "trial 1 is waiting to start" in early.json()["detail"]
    assert http.post(f"{protocol}/start", json={"position": 1}).status_code == 200
    state = http.get(f"/api/sessions/{sid}/state").json()
    assert state["mode"] == order[0][1] and state["trial_status"] == "running"
    assert http.post(f"{protocol}/pause").status_code == 409
    trial = state["trial_id"]
    http.post(f"/api/sessions/{sid}/trial", json={"action": "stop"})  # ends short: incomplete
    time.sleep(0.1)
    steps = http.get(protocol).json()["order"]
    assert steps[0]["trials"] == [[trial, "incomplete", False]]
    assert steps[0]["mode"] == order[0][1]

    for bad, detail in ((8, "comfort = 8 is out of range [1, 7]"),
                        (0, "comfort = 0 is out of range [1, 7]")):  # fmt: skip
        refused = http.post(f"{protocol}/rating", json={"position": 1, "comfort": bad})
        assert refused.status_code == 422 and refused.json()["detail"] == detail
    typed = http.post(f"{protocol}/rating", json={"position": 1, "comfort": "five"})
    assert typed.status_code == 422 and "comfort" in typed.json()["detail"]
    assert http.post(f"{protocol}/rating", json={"position": 1, "comfort": 2}).status_code == 200
    second = http.post(f"{protocol}/rating", json={"position": 1, "comfort": 6})
    assert second.status_code == 409
    assert second.json()["detail"] == "position: trial 1 has been rated already"

    # The experimenter repeats the failed trial: kept, marked; the step runs again.
    assert http.post(f"{protocol}/pause").status_code == 200
    assert "paused" in http.post(f"{protocol}/start", json={"position": 2}).json()["detail"]
    assert http.post(f"{protocol}/repeat").status_code == 200
    assert http.post(f"{protocol}/resume").status_code == 200
    assert http.get(f"{protocol}/participant").json()["position"] == 1
    assert http.post(f"{protocol}/start", json={"position": 1}).status_code == 200
    steps = http.get(protocol).json()["order"]
    assert steps[0]["trials"][0] == [trial, "incomplete", True]

    details = http.get(f"/api/participants/{pid}").json()
    assert [a["value"] for a in details["answers"]] == [2.0]
    archive = zipfile.ZipFile(io.BytesIO(http.get(f"/api/participants/{pid}/export").content))
    assert {"participant.json", "answers.csv", f"samples/trial-{trial}.csv"} <= set(
        archive.namelist()
    )

    # Withdrawal: a confirmation, then everything of theirs goes, logged; 410 afterwards.
    unconfirmed = http.delete(f"/api/participants/{pid}", params={"confirm": pid + 1})
    assert unconfirmed.status_code == 422 and "confirm" in unconfirmed.json()["detail"]
    trials_before = _count(demo.db, "trials")
    gone = http.delete(f"/api/participants/{pid}", params={"confirm": pid})
    assert gone.status_code == 200, gone.text
    assert gone.json()["trials"] == 2 and gone.json()["answers"] == 1
    assert _count(demo.db, "trials") == trials_before - 2
    assert _count(demo.db, "withdrawals") == 1
    for response in (
        http.get(f"/api/participants/{pid}"),
        http.post(f"/api/participants/{pid}/protocol", json={"session_id": sid}),
        http.delete(f"/api/participants/{pid}", params={"confirm": pid}),
    ):
        assert response.status_code == 410, response.text
        assert (
            response.json()["detail"] == f"participant {pid} was withdrawn: their data is deleted"
        )
    assert http.get(f"/api/sessions/{sid}/state").json()["trial_status"] != "running"
    assert http.get("/api/participants/999").status_code == 404
    assert http.post("/api/participants", json={"loops": 1}).status_code == 422
    assert http.post("/api/participants", json={}).json()["id"] == pid + 2  # ids never reused
    http.close()


def test_the_end_questionnaire_needs_every_item_answered_or_skipped():
    from app.live.protocol.run import InvalidAnswer, _final_items

    tlx = {label: dict.fromkeys(("mental", "physical", "temporal", "performance", "effort",
                                 "frustration"), 50.0) for label in LABELS}  # fmt: skip
    ranking = {"A": 1, "B": None, "C": 2}
    items = _final_items(ranking, tlx)
    assert len(items) == 3 + 18 and ("rank", "B", None) in items
    with pytest.raises(InvalidAnswer, match="ranking: each rank once"):
        _final_items({"A": 1, "B": 1, "C": 2}, tlx)
    with pytest.raises(InvalidAnswer, match=r"ranking.C = 4 is out of range \[1, 3\]"):
        _final_items({"A": 1, "B": 2, "C": 4}, tlx)
    with pytest.raises(InvalidAnswer, match="ranking: give a rank"):
        _final_items({"A": 1, "B": 2}, tlx)
    short = {**tlx, "B": {k: v for k, v in tlx["B"].items() if k != "effort"}}
    with pytest.raises(InvalidAnswer, match="tlx.B: give each of"):
        _final_items(ranking, short)
    high = {**tlx, "C": {**tlx["C"], "mental": 101.0}}
    with pytest.raises(InvalidAnswer, match=r"tlx.C.mental = 101.0 is out of range \[0, 100\]"):
        _final_items(ranking, high)
