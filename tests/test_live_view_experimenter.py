"""The experimenter's Study panel text (app/live/view/experimenter.py): where the protocol is in
words that fit each step (the end says "done", not a trial), and the order table with its
columns apart, in Chromium as well."""

from __future__ import annotations

import pytest

from app.live.protocol.run import ExperimenterView, ParticipantView, StepState
from app.live.view.experimenter import ORDER_COLUMNS, _describe
from app.loop.conditions import LABELS, assign

LABELLED = assign(1, seed=0)


def _view(step: str, position: int, paused: bool = False, rest_left: float = 0.0):
    """The experimenter's view of participant 1 at `step`, trial `position` (the trials before
    it run, once, complete)."""
    c = LABELLED.conditions[min(position, 6) - 1]
    participant = ParticipantView(
        1, step, min(position, 6), 6, c.label, c.hand, "clockwise", "", rest_left, paused, 4,
        None, LABELS,
    )  # fmt: skip
    order = tuple(
        StepState(s.position, s.hand, s.mode, s.label,
                  ((10 + s.position, "complete", False),) if s.position < position else ())
        for s in LABELLED.conditions
    )  # fmt: skip
    return ExperimenterView("abc", participant, c.mode, LABELLED.labels, order)


def test_the_panel_says_where_the_protocol_is_in_words_of_its_step():
    ready = _describe(_view("ready", 2))
    c = LABELLED.conditions[1]
    assert f"Now: trial 2 of 6, {c.hand}, <b>{c.mode}</b> (label {c.label})" in ready
    assert "step <b>ready</b>" in ready
    rest = _describe(_view("rest", 3, rest_left=12.2))
    assert "Next: trial 3 of 6" in rest and "rest 12 s" in rest
    assert "<b>paused</b>" in _describe(_view("ready", 3, paused=True))
    final = _describe(_view("final", 7))
    assert "All 6 trials done · the end questionnaire is open" in final and "Now:" not in final
    done = _describe(_view("done", 7))
    assert "Protocol <b>done</b>" in done
    assert "Now:" not in done and "trial 6 of 6" not in done and "step" not in done
    assert "Protocol <b>aborted</b>" in _describe(_view("aborted", 4))
    # Every row of the order, with its mode and its trials.
    for s in LABELLED.conditions:
        assert f">{s.mode}</td>" in done
    assert done.count("<tr>") == 7 and "#15 complete" in done


@pytest.mark.browser
def test_the_order_tables_columns_stand_apart_in_chromium(browser):
    page = browser.new_page()
    page.set_content(f"<body style='font: 14px sans-serif'>{_describe(_view('rest', 4))}</body>")
    rows = page.evaluate(
        """() => [...document.querySelectorAll('tr')].map(tr => [...tr.children].map(td => {
             const range = document.createRange(); range.selectNodeContents(td);
             const r = range.getBoundingClientRect(); return [r.left, r.right]; }))"""
    )
    assert len(rows) == 7 and all(len(row) == len(ORDER_COLUMNS) for row in rows)
    for row in rows:
        for (_, right), (left, _) in zip(row, row[1:], strict=False):
            assert left - right >= 12, f"columns {row} run together"
    page.close()
