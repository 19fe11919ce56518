"""The report's section on the counterbalanced protocol: order effects (mode x position in the
sequence, learning across trials and whether it favours a mode) and the questionnaire (a
Friedman test over modes for the comfort ratings and for raw NASA-TLX, and the rank counts).

Its input, `ProtocolData`, comes from the live app's database (`from_database`: participants,
their protocol trials and answers, read through app.recording.reader) or from the simulated
population run in the protocol's order (`simulated`: the same order and labels, no answers).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from app.loop.conditions import CONDITIONS, LABELS, assign, assignment_from_json
from app.recording.reader import Reader
from app.study.blocks import Block, Heading, Paragraph, Table, fmt
from app.study.trials import TrialRecord
from controller.params import MODES

ORDER_METRIC = "eta_exec"
"""The metric whose order effects are reported: the executed motion's performance."""
MIN_FRIEDMAN = 2
"""Participants with every mode answered that a Friedman test needs here."""


@dataclass(frozen=True, slots=True)
class ProtocolStep:
    """One trial of a participant's sequence."""

    volunteer: str
    """The volunteer id the trial is recorded under (P001 for participant 1)."""
    position: int
    """1 to CONDITIONS."""
    hand: str
    mode: str
    label: str


@dataclass(frozen=True, slots=True)
class ModeAnswer:
    """One questionnaire item, with the mode its label stood for."""

    volunteer: str
    item: str
    """'comfort', 'rank' or 'tlx_<scale>'."""
    mode: str
    value: float | None
    """None when skipped."""


@dataclass(frozen=True, slots=True)
class ProtocolData:
    """The protocol's steps and answers, and whether there was a questionnaire."""

    steps: tuple[ProtocolStep, ...]
    """The step of each (volunteer, hand, mode) that the report's records use."""
    answers: tuple[ModeAnswer, ...]
    questionnaire: bool
    """False for simulated volunteers, who answer none."""


@dataclass(frozen=True, slots=True)
class Friedman:
    """A Friedman test over the three modes."""

    what: str
    n: int
    """Participants with a value for every mode."""
    statistic: float | None
    p: float | None
    means: dict[str, float | None]
    """Each mode's mean over those participants."""


def volunteer_of(participant: int) -> str:
    """The volunteer id a participant's trials are recorded under."""
    return f"P{participant:03d}"


def from_database(db: Reader) -> ProtocolData | None:
    """The protocol's data in a database, None if it has no participants."""
    participants = db.participants()
    if not participants:
        return None
    labels = {
        p.id: assignment_from_json(p.id, p.seed, p.assignment_json).labels for p in participants
    }
    chosen: dict[tuple[str, str, str], ProtocolStep] = {}
    for t in db.protocol_trials():
        if not t.repeated:
            step = ProtocolStep(volunteer_of(t.participant_id), t.position, t.hand, t.mode, t.label)
            chosen[(step.volunteer, t.hand, t.mode)] = step
    trial_mode = {t.trial_id: t.mode for t in db.protocol_trials()}
    answers = []
    for a in db.answers():
        mode = labels[a.participant_id][a.label] if a.label else trial_mode.get(a.trial_id or 0)
        if mode is not None and a.participant_id in labels:
            answers.append(ModeAnswer(volunteer_of(a.participant_id), a.item, mode, a.value))
    return ProtocolData(tuple(chosen.values()), tuple(answers), questionnaire=True)


def simulated_protocol(volunteers: Sequence[str], seed: int) -> ProtocolData:
    """The protocol's order and labels for simulated volunteers: the i-th is participant i+1."""
    steps = tuple(
        ProtocolStep(volunteer, c.position, c.hand, c.mode, c.label)
        for i, volunteer in enumerate(volunteers)
        for c in assign(i + 1, seed).conditions
    )
    return ProtocolData(steps, (), questionnaire=False)


def _number(value: Any) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def order_table(records: Sequence[TrialRecord], data: ProtocolData) -> dict[str, Any]:
    """Mean ORDER_METRIC per mode and position (complete trials), each mode's mean position,
    and the learning slope across positions (linear regression) with its p."""
    where = {(s.volunteer, s.hand, s.mode): s.position for s in data.steps}
    points = [
        (where[(r.volunteer, r.hand, r.mode)], r.mode, getattr(r.metrics, ORDER_METRIC))
        for r in records
        if r.complete and (r.volunteer, r.hand, r.mode) in where
    ]
    cells = {
        mode: {
            position: [v for p, m, v in points if m == mode and p == position]
            for position in range(1, CONDITIONS + 1)
        }
        for mode in MODES
    }
    means = {
        mode: {str(p): (_number(np.mean(v)) if v else None) for p, v in by.items()}
        for mode, by in cells.items()
    }
    counts = {mode: {str(p): len(v) for p, v in by.items()} for mode, by in cells.items()}
    positions = {
        mode: _number(np.mean([p for p, m, _ in points if m == mode]))
        if any(m == mode for _, m, _ in points) else None
        for mode in MODES
    }  # fmt: skip
    slope = p_value = None
    if len({p for p, _, _ in points}) > 1:
        fit = stats.linregress([p for p, _, _ in points], [v for _, _, v in points])
        slope, p_value = _number(fit.slope), _number(fit.pvalue)
    return {"metric": ORDER_METRIC, "means": means, "counts": counts,
            "mean_position": positions, "slope": slope, "slope_p": p_value}  # fmt: skip


def _per_person(data: ProtocolData, items: Sequence[str]) -> dict[str, dict[str, float]]:
    """Each volunteer's mean over `items` per mode (skipped items left out)."""
    values: dict[str, dict[str, list[float]]] = {}
    for r in data.answers:
        if r.item in items and r.value is not None:
            values.setdefault(r.volunteer, {}).setdefault(r.mode, []).append(r.value)
    return {v: {m: float(np.mean(x)) for m, x in by.items()} for v, by in values.items()}


def friedman(data: ProtocolData, what: str, items: Sequence[str]) -> Friedman:
    """A Friedman test over modes of each participant's mean of `items` per mode."""
    people = [by for by in _per_person(data, items).values() if set(by) == set(MODES)]
    means: dict[str, float | None] = {
        m: (float(np.mean([by[m] for by in people])) if people else None) for m in MODES
    }
    if len(people) < MIN_FRIEDMAN:
        return Friedman(what, len(people), None, None, means)
    columns = [[by[m] for by in people] for m in MODES]
    if all(len(set(row)) == 1 for row in zip(*columns, strict=True)):
        return Friedman(what, len(people), 0.0, 1.0, means)  # every participant tied
    result = stats.friedmanchisquare(*columns)
    return Friedman(what, len(people), _number(result.statistic), _number(result.pvalue), means)


def rank_counts(data: ProtocolData) -> dict[str, dict[str, int]]:
    """How often each mode was ranked 1, 2, 3 by comfort, or skipped."""
    counts: dict[str, dict[str, int]] = {m: {"1": 0, "2": 0, "3": 0, "skipped": 0} for m in MODES}
    for r in data.answers:
        if r.item == "rank":
            counts[r.mode]["skipped" if r.value is None else str(int(r.value))] += 1
    return counts


def analyse(records: Sequence[TrialRecord], data: ProtocolData) -> dict[str, Any]:
    """The section's numbers (JSON-ready; summary.json's "protocol")."""
    tlx = [f"tlx_{key}" for key in ("mental", "physical", "temporal", "performance", "effort",
                                     "frustration")]  # fmt: skip
    tests = [friedman(data, "comfort (1-7)", ["comfort"]), friedman(data, "raw TLX (0-100)", tlx)]
    return {
        "questionnaire": data.questionnaire,
        "participants": len({s.volunteer for s in data.steps}),
        "answers": len(data.answers),
        "order": order_table(records, data),
        "friedman": [
            {"what": t.what, "n": t.n, "statistic": t.statistic, "p": t.p, "means": t.means}
            for t in tests
        ],
        "ranks": rank_counts(data),
        "steps": [[s.volunteer, s.position, s.hand, s.label, s.mode] for s in data.steps],
    }


def blocks(section: dict[str, Any]) -> list[Block]:
    """The report's blocks of the section."""
    order = section["order"]
    out: list[Block] = [
        Heading("Protocol: order and blinding"),
        Paragraph(
            f"{section['participants']} participants, each with the 6 conditions in a balanced "
            "Latin square order (hands blocked, the hand order alternated), the modes shown "
            f"only as {', '.join(LABELS)} with a fresh permutation per participant."
        ),
        Table(("participant", "position", "hand", "label", "mode"),
              tuple(tuple(str(c) for c in s) for s in section["steps"])),
        Heading(f"Order effects: mean {order['metric']} by mode and position"),
        Table(("mode", *(str(p) for p in range(1, CONDITIONS + 1)), "mean position"),
              tuple((m, *(f"{fmt(order['means'][m][str(p)])} (n={order['counts'][m][str(p)]})"
                          for p in range(1, CONDITIONS + 1)), fmt(order["mean_position"][m]))
                    for m in MODES)),
        Paragraph(
            f"Learning across trials: {order['metric']} changes by {fmt(order['slope'])} per "
            f"position (linear regression, p = {fmt(order['slope_p'])}). With every mode at the "
            "same mean position (3.5 in a balanced design) learning raises or lowers all modes "
            "alike; a mode whose mean position differs is biased by it."
        ),
    ]  # fmt: skip
    out.append(Heading("Questionnaire"))
    if not section["questionnaire"]:
        out.append(Paragraph("The simulated volunteers answer no questionnaire: none is reported."))
        return out
    out += [
        Paragraph(
            f"{section['answers']} answers. Friedman tests over modes (scipy.stats."
            "friedmanchisquare) of each participant's mean per mode, over the participants "
            "who answered for every mode; skipped items are left out."
        ),
        Table(("answers", "n", "Friedman chi^2", "p", *MODES),
              tuple((t["what"], str(t["n"]), fmt(t["statistic"]), fmt(t["p"]),
                     *(fmt(t["means"][m]) for m in MODES)) for t in section["friedman"])),
        Heading("Comfort ranking (1 = most comfortable): counts"),
        Table(("mode", "1", "2", "3", "skipped"),
              tuple((m, *(str(section["ranks"][m][k]) for k in ("1", "2", "3", "skipped")))
                    for m in MODES)),
    ]  # fmt: skip
    return out
