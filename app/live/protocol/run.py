"""One participant's protocol on one live session: six trials in their counterbalanced order
(app.loop.conditions), a comfort rating after each, a rest between them, and the end
questionnaire; the experimenter can pause, repeat the last trial, or abort.

    ready --start--> running --(trial ends)--> rating --answer--> rest --(countdown)--> ready
                                                 |                       ... after trial 6:
                                                 +-------answer--------> final --answer--> done
    pause / resume: between trials (the rest countdown stops); repeat: the last ended trial is
    kept, marked repeated, and its step runs again; abort: a running trial is stopped (kept,
    incomplete) and the protocol ends.

A trial that ends with fewer than its loops (stopped, or its session closed), or while its rows
cannot be written (a full disk), is marked 'incomplete' and stays in the database; none starts
while recording fails. The participant's view (`ParticipantView`) names the
modes only by their labels; the experimenter's (`ExperimenterView`) adds the true modes. State
changes that depend on time or on the session (a trial has ended, the rest is over) are applied
by `refresh`, which every view calls: nothing runs in the background.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from app.live.session_api import SessionHandle
from app.loop.conditions import CONDITIONS, LABELS, Assignment, Condition
from app.recording.participants import ParticipantStore, ParticipantStoreError
from app.recording.protocol_schema import ParticipantRow, ProtocolTrialRow
from app.recording.recorder import RecordingUnavailable
from controller.errors import PbscError

STEPS = ("ready", "running", "rating", "rest", "final", "done", "aborted")
"""Where a protocol is (see the module's diagram)."""
COMFORT_RANGE = (1, 7)
"""The comfort rating after each trial: 1 (very uncomfortable) to 7 (very comfortable)."""
TLX_SCALES = (
    ("mental", "Mental demand", "very low", "very high"),
    ("physical", "Physical demand", "very low", "very high"),
    ("temporal", "Temporal demand", "very low", "very high"),
    ("performance", "Performance", "perfect", "failure"),
    ("effort", "Effort", "very low", "very high"),
    ("frustration", "Frustration", "very low", "very high"),
)
"""NASA-TLX raw (Hart 2006): key, title, the meaning of 0 and of 100."""
TLX_RANGE = (0.0, 100.0)


class ProtocolError(PbscError, ValueError):
    """A step the protocol refuses in its current state; the message says why."""


class TrialOutOfOrder(ProtocolError):
    """A trial started at another position than the next one."""


class InvalidAnswer(PbscError, ValueError):
    """An answer out of its range or missing; the message names the item, the value and the
    range."""


@dataclass(frozen=True, slots=True)
class ParticipantView:
    """What the participant's page shows: no mode name, only labels."""

    participant: int
    """The participant's numerical id."""
    step: str
    """One of STEPS."""
    position: int
    """The current trial, 1 to `of` (`of` once every trial is done)."""
    of: int
    """Trials in the protocol."""
    label: str
    """The current trial's mode label (A, B, C)."""
    hand: str
    """The current trial's hand: dominant | non-dominant."""
    direction: str
    """'clockwise' or 'counter-clockwise', the path's."""
    text: str
    """The instruction line: "trial 3 of 6 - use your non-dominant hand - trace clockwise"."""
    rest_left: float
    """Seconds of rest left before the next trial (0 outside a rest)."""
    paused: bool
    """Held by the experimenter."""
    loops: int
    """Loops of each trial (the first is training)."""
    question: str | None
    """'comfort' (after a trial), 'final' (at the end) or None."""
    labels: tuple[str, ...]
    """The labels of the end questionnaire."""


@dataclass(frozen=True, slots=True)
class StepState:
    """One condition of the order, as the experimenter sees it."""

    position: int
    hand: str
    mode: str
    """The true mode."""
    label: str
    trials: tuple[tuple[int, str, bool], ...]
    """(trial id, outcome, repeated) of each trial run at this position."""


@dataclass(frozen=True, slots=True)
class ExperimenterView:
    """The participant's view with the true modes and every trial so far."""

    session_id: str
    participant: ParticipantView
    mode: str
    """The current trial's true mode."""
    labels: dict[str, str]
    """Label -> mode."""
    order: tuple[StepState, ...]


class ProtocolRun:
    """The protocol of participant `row` on `session`, from the first step they have not done
    (a protocol left by a closed session resumes there)."""

    def __init__(
        self,
        store: ParticipantStore,
        session: SessionHandle,
        row: ParticipantRow,
        assignment: Assignment,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.store = store
        self.session = session
        self.row = row
        self.assignment = assignment
        self._clock = clock
        self._lock = threading.Lock()
        self._trials = {t.trial_id: t for t in store.trials_of(row.id)}
        for stale in [t for t in self._trials.values() if t.outcome == "running"]:
            # Its server stopped during the trial (the trials table says 'interrupted').
            store.set_outcome(stale.trial_id, "incomplete")
            self._trials[stale.trial_id] = stale._replace(outcome="incomplete")
        done = {t.position for t in self._trials.values() if not t.repeated}
        self.position = 1 + len(done)
        self.step = "final" if self.position > CONDITIONS else "ready"
        self._running: int | None = None
        self._last: int | None = max(self._trials, default=None)
        self._paused = False
        self._rest_left = 0.0
        self._rest_until = 0.0

    @property
    def condition(self) -> Condition:
        return self.assignment.conditions[min(self.position, CONDITIONS) - 1]

    @property
    def finished(self) -> bool:
        return self.step in ("done", "aborted")

    # The participant ------------------------------------------------------------------------

    def start(self, position: int) -> int:
        """Start the trial at `position` (the next one); returns its trial id."""
        with self._lock:
            self._refresh()
            if position != self.position:
                raise TrialOutOfOrder(
                    f"position: trial {self.position} is next, not {position}"
                    if self.position <= CONDITIONS
                    else f"position: every trial is done; {position} cannot start"
                )
            self._require("ready", "start a trial")
            snap = self.session.snapshot()
            if not snap.recording:  # a participant's trial is run to be recorded
                raise RecordingUnavailable(f"cannot start a trial: {snap.recording_message}")
            c = self.condition
            self.session.set_mode(c.mode)
            trial_id = self.session.start_trial(self.volunteer, c.hand, self.row.loops)
            row = ProtocolTrialRow(
                trial_id, self.row.id, c.position, c.hand, c.mode, c.label, "running", 0
            )
            try:
                self.store.add_trial(row)
            except ParticipantStoreError:  # not a protocol trial: it ends here, stopped
                self.session.stop_trial()
                raise
            self._trials[trial_id] = row
            self._running = self._last = trial_id
            self.step = "running"
            if self.row.status == "enrolled":
                self._set_status("in progress")
            return trial_id

    def rate(self, position: int, comfort: int | None) -> None:
        """The comfort rating of the trial at `position` (None: skipped)."""
        with self._lock:
            self._refresh()
            if position < self.position and self.step != "rating":
                raise ProtocolError(f"position: trial {position} has been rated already")
            self._require("rating", "take a comfort rating")
            if position != self.position:
                raise ProtocolError(
                    f"position: the rating asked is for trial {self.position}, not {position}"
                )
            low, high = COMFORT_RANGE
            if comfort is not None and not (
                isinstance(comfort, int) and not isinstance(comfort, bool)
                and low <= comfort <= high
            ):  # fmt: skip
                raise InvalidAnswer(f"comfort = {comfort!r} is out of range [{low}, {high}]")
            self.store.answer(self.row.id, self._last, [("comfort", None, _value(comfort))])
            self.position += 1
            if self.position > CONDITIONS:
                self.step = "final"
            else:
                self.step = "rest"
                self._rest_left = self.row.rest
                self._rest_until = self._clock() + self.row.rest

    def finish(
        self,
        ranking: dict[str, int | None],
        tlx: dict[str, dict[str, float | None]],
    ) -> None:
        """The end questionnaire: each label's comfort rank (1 = most comfortable) and its
        NASA-TLX raw items (0-100), each answered or None (skipped), every one present."""
        with self._lock:
            self._refresh()
            self._require("final", "take the end questionnaire")
            items = _final_items(ranking, tlx)
            self.store.answer(self.row.id, None, items)
            self.step = "done"
            self._set_status("done")

    # The experimenter -----------------------------------------------------------------------

    def pause(self) -> None:
        """Hold the protocol between trials (the rest countdown stops)."""
        with self._lock:
            self._refresh()
            self._refuse_running("pause")
            self._refuse_finished("pause")
            if not self._paused and self.step == "rest":
                self._rest_left = max(0.0, self._rest_until - self._clock())
            self._paused = True

    def resume(self) -> None:
        with self._lock:
            self._refuse_finished("resume")
            if self._paused and self.step == "rest":
                self._rest_until = self._clock() + self._rest_left
            self._paused = False
            self._refresh()

    def repeat(self) -> None:
        """Run the last ended trial's step again; that trial is kept, marked repeated."""
        with self._lock:
            self._refresh()
            self._refuse_running("repeat a trial")
            self._refuse_finished("repeat a trial")
            last = self._last
            if last is None or self._trials[last].repeated:
                raise ProtocolError("no ended trial to repeat")
            self.store.mark_repeated(last)
            self._trials[last] = self._trials[last]._replace(repeated=1)
            self.position = self._trials[last].position
            self.step = "ready"

    def abort(self) -> None:
        """End the protocol; a running trial is stopped and kept, marked incomplete."""
        with self._lock:
            self._refuse_finished("abort")
            if self.step == "running":
                self.session.stop_trial()
                self._refresh()
            self.step = "aborted"
            self._set_status("aborted")

    # Views ----------------------------------------------------------------------------------

    @property
    def volunteer(self) -> str:
        """The volunteer id the trials are recorded under (trials.volunteer_id)."""
        return f"P{self.row.id:03d}"

    def view(self) -> ParticipantView:
        with self._lock:
            self._refresh()
            return self._view()

    def experimenter_view(self) -> ExperimenterView:
        with self._lock:
            self._refresh()
            steps = tuple(
                StepState(c.position, c.hand, c.mode, c.label, tuple(
                    (t.trial_id, t.outcome, bool(t.repeated))
                    for t in self._trials.values() if t.position == c.position
                ))
                for c in self.assignment.conditions
            )  # fmt: skip
            return ExperimenterView(
                self.session.id, self._view(), self.condition.mode, self.assignment.labels, steps
            )

    # Under the lock -------------------------------------------------------------------------

    def _view(self) -> ParticipantView:
        c = self.condition
        direction = "clockwise" if self.session.path.clockwise else "counter-clockwise"
        position = min(self.position, CONDITIONS)
        text = {
            "final": "all trials done - please answer the last questions",
            "done": "done - thank you!",
            "aborted": "the session has ended - thank you",
        }.get(self.step, f"trial {position} of {CONDITIONS} - use your {c.hand} hand - "
                         f"trace {direction}")  # fmt: skip
        question = {"rating": "comfort", "final": "final"}.get(self.step)
        rest = self._rest_left if self._paused else max(0.0, self._rest_until - self._clock())
        return ParticipantView(
            self.row.id, self.step, position, CONDITIONS, c.label, c.hand, direction, text,
            rest if self.step == "rest" else 0.0, self._paused, self.row.loops, question,
            LABELS,
        )  # fmt: skip

    def _refresh(self) -> None:
        """Apply what happened since: the running trial ended, the rest is over."""
        if self.step == "running" and self._running is not None:
            snap = self.session.snapshot()
            if snap.closed or snap.trial_id != self._running or snap.trial_status != "running":
                ended = (
                    snap.trial_id == self._running and snap.trial_status == "completed"
                    and snap.recording  # else rows of it may be lost (its stored status says)
                )  # fmt: skip
                outcome = "complete" if ended else "incomplete"
                self.store.set_outcome(self._running, outcome)
                self._trials[self._running] = self._trials[self._running]._replace(outcome=outcome)
                self._running = None
                self.step = "rating"
        if self.step == "rest" and not self._paused and self._clock() >= self._rest_until:
            self.step = "ready"

    def _require(self, step: str, what: str) -> None:
        if self.step == step and not (self._paused and step == "ready"):
            return
        why = {
            "running": f"trial {self.position} is running",
            "rating": f"the comfort question of trial {self.position} is open",
            "rest": "the rest before the next trial is not over",
            "final": "the end questionnaire is open",
            "done": "the protocol is done",
            "aborted": "the protocol was aborted",
            "ready": f"trial {self.position} is waiting to start",
        }[self.step]
        if self._paused:
            why = "the experimenter has paused the protocol"
        raise ProtocolError(f"cannot {what}: {why}")

    def _refuse_running(self, what: str) -> None:
        if self.step == "running":
            raise ProtocolError(
                f"cannot {what} while trial {self.position} is running: stop it (it is kept, "
                "marked incomplete) or let it finish"
            )

    def _refuse_finished(self, what: str) -> None:
        if self.finished:
            raise ProtocolError(f"cannot {what}: the protocol is {self.step}")

    def _set_status(self, status: str) -> None:
        self.store.set_status(self.row.id, status)
        self.row = self.row._replace(status=status)


def _value(answer: float | None) -> float | None:
    return None if answer is None else float(answer)


def _final_items(
    ranking: dict[str, int | None], tlx: dict[str, dict[str, float | None]]
) -> list[tuple[str, str | None, float | None]]:
    """The end questionnaire's rows, checked: every label ranked or skipped, the given ranks
    distinct and in [1, 3], every TLX item of every label in TLX_RANGE or skipped."""
    labels = set(LABELS)
    if set(ranking) != labels:
        raise InvalidAnswer(
            f"ranking: give a rank (or null to skip) for each of {', '.join(LABELS)}, "
            f"got {', '.join(sorted(ranking)) or 'none'}"
        )
    ranks = [r for r in ranking.values() if r is not None]
    for label, rank in ranking.items():
        if rank is not None and not (
            isinstance(rank, int) and not isinstance(rank, bool) and 1 <= rank <= len(LABELS)
        ):
            raise InvalidAnswer(f"ranking.{label} = {rank!r} is out of range [1, {len(LABELS)}]")
    if len(set(ranks)) != len(ranks):
        raise InvalidAnswer(f"ranking: each rank once, got {sorted(ranks)}")
    if set(tlx) != labels:
        raise InvalidAnswer(f"tlx: give the items of each of {', '.join(LABELS)}")
    keys = [key for key, *_ in TLX_SCALES]
    low, high = TLX_RANGE
    items: list[tuple[str, str | None, float | None]] = [
        ("rank", label, _value(ranking[label])) for label in LABELS
    ]
    for label in LABELS:
        scales = tlx[label]
        if set(scales) != set(keys):
            raise InvalidAnswer(
                f"tlx.{label}: give each of {', '.join(keys)} (a number or null to skip)"
            )
        for key in keys:
            value = scales[key]
            if value is not None and not (
                isinstance(value, int | float) and not isinstance(value, bool)
                and math.isfinite(value) and low <= value <= high
            ):  # fmt: skip
                raise InvalidAnswer(f"tlx.{label}.{key} = {value!r} is out of range [0, 100]")
            items.append((f"tlx_{key}", label, _value(value)))
    return items
