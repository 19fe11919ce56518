"""The order and the blinding of a participant's six conditions (2 hands x 3 modes), the same
for people in the browser (app.live.protocol.run) and for simulated volunteers (`pbsc study
--protocol latin`).

Modes follow a balanced Latin square (Williams 1949): for an odd number of modes it takes the
square and its mirror, 2 x 3 = 6 rows for 3 modes, so that over every 6 participants each mode
is at each position equally often and follows each other mode equally often (first-order
carry-over balanced). Hands are blocked: three trials with one hand, then three with the
other, the mode order repeated in the second block; which hand comes first alternates between
the two halves of each group of 12 participants. Blocking keeps one switch of hands per person
(re-gripping the forearm costs time and a fresh grip changes the feel); with the hand order
counterbalanced, hand and block position are not confounded over 12 participants. docs/protocol.md
says the same for the experimenter.

Which of the 12 sequences a participant gets is a seeded shuffle within each group of 12, and
the neutral labels A, B, C get a fresh seeded permutation of the modes per participant: both
are a function of (seed, participant id), computed once and stored with the participant.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from controller.params import MODES

Hand = Literal["dominant", "non-dominant"]
"""The hand a trial is traced with."""
HANDS: tuple[Hand, ...] = get_args(Hand)

LABELS = ("A", "B", "C")
"""The neutral names a participant sees for the modes."""
CONDITIONS = len(HANDS) * len(MODES)
"""Trials of a participant's protocol: each hand in each mode once."""
GROUP = 2 * 2 * len(MODES)
"""Participants over which the design is fully balanced: 6 square rows x 2 hand orders."""


def balanced_latin_square(n: int) -> list[list[int]]:
    """Williams' balanced Latin square of `n` treatments: n rows for even n, 2n (the square
    and its mirror) for odd n; row r is the order of the treatments 0..n-1."""
    if n < 1:
        raise ValueError(f"n = {n!r} treatments; at least 1")
    first = [0]
    low, high = 1, n - 1
    while len(first) < n:
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [[(t + r) % n for t in first] for r in range(n)]
    return rows if n % 2 == 0 else rows + [row[::-1] for row in rows]


SQUARE = balanced_latin_square(len(MODES))
"""The mode orders (indices into MODES), one per row."""


@dataclass(frozen=True, slots=True)
class Condition:
    """One trial of the protocol."""

    position: int
    """Its place in the participant's sequence, 1 to CONDITIONS."""
    hand: Hand
    """The hand to trace with."""
    mode: str
    """The law's mode (controller.params.MODES): shown to the experimenter only."""
    label: str
    """The mode's neutral label (LABELS) for this participant: what the participant sees."""


@dataclass(frozen=True, slots=True)
class Assignment:
    """A participant's sequence and labels, a function of (seed, participant id)."""

    participant: int
    """The participant's numerical id, from 1."""
    seed: int
    """The study seed the assignment was drawn from."""
    row: int
    """The row of SQUARE whose mode order both hand blocks follow."""
    first_hand: Hand
    """The hand of the first block."""
    labels: dict[str, str]
    """Label (A, B, C) -> mode."""
    conditions: tuple[Condition, ...]
    """The CONDITIONS trials in order."""

    def label_of(self, mode: str) -> str:
        return next(label for label, m in self.labels.items() if m == mode)

    def as_json(self) -> str:
        return json.dumps(
            {"row": self.row, "first_hand": self.first_hand, "labels": self.labels,
             "order": [[c.hand, c.mode, c.label] for c in self.conditions]}
        )  # fmt: skip


def assign(participant: int, seed: int) -> Assignment:
    """The order and labels of participant `participant` (>= 1) under study seed `seed`."""
    if not (isinstance(participant, int) and participant >= 1):
        raise ValueError(f"participant = {participant!r}; a numerical id from 1")
    group, slot = divmod(participant - 1, GROUP)
    shuffle = np.random.default_rng([seed, group]).permutation(GROUP)
    sequence = int(shuffle[slot])
    row, hand_order = divmod(sequence, 2)
    first_hand = HANDS[hand_order]
    hands = (first_hand, HANDS[1 - hand_order])
    permutations = list(itertools.permutations(MODES))
    pick = np.random.default_rng([seed, group, slot, 1]).integers(len(permutations))
    labels: dict[str, str] = dict(zip(LABELS, permutations[int(pick)], strict=True))
    label_of = {mode: label for label, mode in labels.items()}
    modes = [MODES[i] for i in SQUARE[row]]
    conditions = tuple(
        Condition(position, hand, mode, label_of[mode])
        for position, (hand, mode) in enumerate(((h, m) for h in hands for m in modes), start=1)
    )
    return Assignment(participant, seed, row, first_hand, labels, conditions)


def assignment_from_json(participant: int, seed: int, text: str) -> Assignment:
    """The assignment stored as `Assignment.as_json()` (the stored one rules, not a fresh
    draw: a participant's order never changes once given)."""
    data = json.loads(text)
    conditions = tuple(
        Condition(position, hand, mode, label)
        for position, (hand, mode, label) in enumerate(data["order"], start=1)
    )
    return Assignment(
        participant, seed, data["row"], data["first_hand"], data["labels"], conditions
    )
