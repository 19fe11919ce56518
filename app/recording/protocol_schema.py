"""The study's tables, next to the trials and samples of app.recording.schema: participants,
their protocol trials, their answers, and the log of withdrawals.

    participants(id INTEGER PRIMARY KEY, created_at REAL, seed INTEGER, loops INTEGER,
                 rest REAL, assignment_json TEXT, status TEXT)
    protocol_trials(trial_id INTEGER PRIMARY KEY, participant_id INTEGER, position INTEGER,
                    hand TEXT, mode TEXT, label TEXT, outcome TEXT, repeated INTEGER)
    answers(id INTEGER PRIMARY KEY, participant_id INTEGER, trial_id INTEGER, item TEXT,
            label TEXT, value REAL, skipped INTEGER, answered_at REAL)
    withdrawals(id INTEGER PRIMARY KEY, participant_id INTEGER, withdrawn_at REAL,
                trials INTEGER, samples INTEGER, answers INTEGER)

They are created by the first participant (app.recording.participants), not when a database is
opened: a database without participants keeps exactly the layout of app.recording.schema, and
one written before these tables existed opens unchanged. No name is stored anywhere: a
participant is their numerical id.
"""

from __future__ import annotations

from typing import NamedTuple

PARTICIPANT_STATUSES = ("enrolled", "in progress", "done", "aborted")
"""A participant's protocol: not started, started, every step answered, ended by the
experimenter."""
OUTCOMES = ("running", "complete", "incomplete")
"""A protocol trial: running, ended with all its loops, ended without (stopped, interrupted)."""


class ParticipantRow(NamedTuple):
    """One row of the participants table, in column order."""

    id: int
    """The participant's numerical id, from 1, never reused (not even after a withdrawal)."""
    created_at: float
    """Unix time (s) of the creation."""
    seed: int
    """The study seed their order and labels were drawn from (app.loop.conditions)."""
    loops: int
    """Loops per trial of their protocol (the first is training)."""
    rest: float
    """Rest between two trials (s)."""
    assignment_json: str
    """Their order and labels: Assignment.as_json()."""
    status: str
    """One of PARTICIPANT_STATUSES."""


class ProtocolTrialRow(NamedTuple):
    """One row of protocol_trials: a trial of the trials table run as a step of a protocol."""

    trial_id: int
    """The trial (trials.id)."""
    participant_id: int
    position: int
    """The step, 1 to 6; a repeated step has several trials at the same position."""
    hand: str
    mode: str
    label: str
    """The mode's neutral label, the only name the participant saw."""
    outcome: str
    """One of OUTCOMES."""
    repeated: int
    """1 once the experimenter repeated this step after it (the trial is kept, marked failed)."""


class AnswerRow(NamedTuple):
    """One questionnaire item, answered or explicitly skipped."""

    id: int
    participant_id: int
    trial_id: int | None
    """The trial a comfort rating is about; None for the end questionnaire."""
    item: str
    """'comfort' (1-7), 'rank' (1 = most comfortable), or 'tlx_<scale>' (0-100)."""
    label: str | None
    """The label (A, B, C) a ranking or TLX item is about; None for a comfort rating."""
    value: float | None
    """The answer; None when skipped."""
    skipped: int
    """1 if the participant chose to skip the item."""
    answered_at: float
    """Unix time (s)."""


class WithdrawalRow(NamedTuple):
    """One withdrawal: what was deleted, never who (there is no name to keep)."""

    id: int
    participant_id: int
    withdrawn_at: float
    """Unix time (s)."""
    trials: int
    """Trials deleted (with their samples)."""
    samples: int
    """Sample rows deleted."""
    answers: int
    """Answers deleted."""


STUDY_SCHEMA = """
CREATE TABLE IF NOT EXISTS participants(
    id INTEGER PRIMARY KEY, created_at REAL, seed INTEGER, loops INTEGER, rest REAL,
    assignment_json TEXT, status TEXT);
CREATE TABLE IF NOT EXISTS protocol_trials(
    trial_id INTEGER PRIMARY KEY, participant_id INTEGER, position INTEGER, hand TEXT,
    mode TEXT, label TEXT, outcome TEXT, repeated INTEGER);
CREATE TABLE IF NOT EXISTS answers(
    id INTEGER PRIMARY KEY, participant_id INTEGER, trial_id INTEGER, item TEXT, label TEXT,
    value REAL, skipped INTEGER, answered_at REAL);
CREATE UNIQUE INDEX IF NOT EXISTS one_answer_per_item
    ON answers(participant_id, IFNULL(trial_id, 0), item, IFNULL(label, ''));
CREATE TABLE IF NOT EXISTS withdrawals(
    id INTEGER PRIMARY KEY, participant_id INTEGER, withdrawn_at REAL, trials INTEGER,
    samples INTEGER, answers INTEGER);
"""
"""Creates the study's tables where they do not exist yet (a script); the unique index makes a
second answer to the same item fail in the database too, not only in the protocol."""

STUDY_TABLES = ("participants", "protocol_trials", "answers", "withdrawals")
HAS_TABLE = "SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?"
NEXT_PARTICIPANT = (
    "SELECT MAX(COALESCE((SELECT MAX(id) FROM participants), 0),"
    " COALESCE((SELECT MAX(participant_id) FROM withdrawals), 0)) + 1"
)
"""The next participant id: past every id ever given, withdrawn ones included."""
INSERT_PARTICIPANT = "INSERT INTO participants VALUES (?, ?, ?, ?, ?, ?, ?)"
SET_PARTICIPANT_STATUS = "UPDATE participants SET status = ? WHERE id = ?"
SELECT_PARTICIPANTS = "SELECT * FROM participants ORDER BY id"
SELECT_PARTICIPANT = "SELECT * FROM participants WHERE id = ?"
INSERT_PROTOCOL_TRIAL = "INSERT INTO protocol_trials VALUES (?, ?, ?, ?, ?, ?, ?, ?)"
SET_OUTCOME = "UPDATE protocol_trials SET outcome = ? WHERE trial_id = ?"
MARK_REPEATED = "UPDATE protocol_trials SET repeated = 1 WHERE trial_id = ?"
SELECT_PROTOCOL_TRIALS = "SELECT * FROM protocol_trials ORDER BY trial_id"
SELECT_PROTOCOL_LOOPS = (
    "SELECT t.trial_id, p.loops FROM protocol_trials t JOIN participants p"
    " ON p.id = t.participant_id"
)
"""(trial id, the loops per trial of its participant) of every protocol trial."""
SELECT_PROTOCOL_TRIALS_OF = (
    "SELECT * FROM protocol_trials WHERE participant_id = ? ORDER BY trial_id"
)
INSERT_ANSWER = "INSERT INTO answers VALUES (NULL, ?, ?, ?, ?, ?, ?, ?)"
"""Parameters: participant id, trial id or None, item, label or None, value or None, skipped,
answered_at."""
SELECT_ANSWERS = "SELECT * FROM answers ORDER BY id"
SELECT_ANSWERS_OF = "SELECT * FROM answers WHERE participant_id = ? ORDER BY id"
SELECT_WITHDRAWAL = "SELECT * FROM withdrawals WHERE participant_id = ?"
SELECT_WITHDRAWALS = "SELECT * FROM withdrawals ORDER BY id"
INSERT_WITHDRAWAL = "INSERT INTO withdrawals VALUES (NULL, ?, ?, ?, ?, ?)"
