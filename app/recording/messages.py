"""What the server's `Recorder` and its writer process say to each other, one record per kind.

Items go from the server to the writer (pickled down a pipe, in the order they were queued):
`Begin`, `Rows`, `End`, `Flush`, `Close`. Replies come back up another pipe: `Ready`, `Status`,
`Answer`. The writer commits at once after an `End`, a `Flush` or a `Close` (someone is waiting
for it) and otherwise at least every COMMIT_PERIOD (app.recording.writer).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from app.recording.schema import TrialRow
from controller import Path


@dataclass(frozen=True, slots=True)
class Begin:
    """A trial has started: insert its 'running' row and start keeping its rows."""

    trial: TrialRow


@dataclass(frozen=True, slots=True)
class Rows:
    """A block of a trial's samples, following the ones before it."""

    trial_id: int
    rows: np.ndarray
    """(N, len(SAMPLE_COLUMNS)) in SAMPLE_COLUMNS order, in recording order."""


@dataclass(frozen=True, slots=True)
class End:
    """A trial has ended: compute its metrics from its rows, store them with its status."""

    trial_id: int
    status: str
    """'completed' or 'stopped'."""
    ended_at: float
    """Unix time (s) of the end."""
    path: Path
    """The path the metrics are computed on."""
    token: int | None
    """The `Answer` carrying the metrics back has this token; None: no answer wanted."""


@dataclass(frozen=True, slots=True)
class Flush:
    """Answer (payload None) once everything before this item is committed."""

    token: int


@dataclass(frozen=True, slots=True)
class Close:
    """Commit everything before this item, close the database and end the process."""


Item = Begin | Rows | End | Flush | Close
"""What the server sends the writer."""
URGENT = (End, Flush, Close)
"""Items committed as soon as they arrive: the server waits for them (or for their answer)."""


@dataclass(frozen=True, slots=True)
class Ready:
    """The writer process is up and reading items."""


@dataclass(frozen=True, slots=True)
class Status:
    """Whether the database is being written, and why not."""

    ok: bool
    message: str
    """'recording to <file>', or 'not recording: <what>: <error>'."""

    @classmethod
    def failure(cls, what: str, error: Exception) -> Status:
        """Recording has stopped: `what` failed ("cannot write <file>") with `error`."""
        return cls(False, f"not recording: {what}: {error}")


@dataclass(frozen=True, slots=True)
class Answer:
    """The reply to the item that carried `token`: a flush done, or an ended trial's metrics."""

    token: int
    payload: dict[str, Any] | None
    """The metrics (JSON-ready, non-finite as None), or None (a flush, or no metrics)."""
    status: str | None = None
    """An ended trial's status as stored: its `End`'s, or 'incomplete' if rows of it could not
    be written (app.recording.writer); None for a flush."""


Reply = Ready | Status | Answer
"""What the writer sends the server."""
