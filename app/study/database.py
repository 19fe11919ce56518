"""The study's report from the live app's database (`pbsc study --db FILE`): one record per
volunteer, hand and mode, with its metrics recomputed from the recorded samples.

The rows come from app.recording.reader; this file only chooses among them.
"""

from __future__ import annotations

import json
import pathlib

from app.loop.trial import HANDS
from app.recording.reader import Reader, ReadError, metric_params
from app.study.order_effects import ProtocolData, from_database
from app.study.trials import TrialRecord, record_from_rows
from controller import path_from_dict
from controller.errors import PbscError
from controller.params import MODES

DesignCell = tuple[str, str, str]
"""(volunteer id, hand, mode): one cell of the study's design."""


class DatabaseError(PbscError, ValueError):
    """The live app's SQLite file cannot be read as expected; the message names file and table."""


def load_db(file: str | pathlib.Path) -> tuple[list[TrialRecord], list[str]]:
    """One record per (volunteer id, hand, mode) group of the live app's SQLite file, and the
    list of what is missing or unusable.

    A group's record is its last trial (highest id) whose status is 'completed' and whose
    recomputed metrics have all their loops; groups without one are named in the list, as are
    volunteers' (hand, mode) cells that were never recorded.
    """
    file = pathlib.Path(file)
    if not file.is_file():
        raise DatabaseError(f"{file}: no such file")
    try:
        with Reader(file) as db:
            return _records(db, file)
    except ReadError as e:
        raise DatabaseError(str(e)) from None


def load_protocol(file: str | pathlib.Path) -> ProtocolData | None:
    """The protocol's participants, order and answers in the live app's SQLite file, None if
    it has no participants (app.study.order_effects)."""
    try:
        with Reader(pathlib.Path(file)) as db:
            return from_database(db)
    except ReadError as e:
        raise DatabaseError(str(e)) from None


def _records(db: Reader, file: pathlib.Path) -> tuple[list[TrialRecord], list[str]]:
    trials = db.trials()
    problems: list[str] = []
    chosen: dict[DesignCell, TrialRecord] = {}
    tried: dict[DesignCell, list[str]] = {}
    volunteers: list[str] = []
    for trial in trials:
        vid, hand, mode, status = trial.volunteer_id, trial.hand, trial.mode, trial.status
        label = f"trial #{trial.id} ({vid}, {hand}, {mode})"
        if vid not in volunteers:
            volunteers.append(vid)
        if hand not in HANDS or mode not in MODES:
            problems.append(f"{label}: unknown hand or mode, left out")
            continue
        key = (vid, hand, mode)
        try:
            if trial.path_json is None:
                raise ValueError("path_json is NULL")
            path = path_from_dict(json.loads(trial.path_json))
            params = metric_params(trial)
        except (TypeError, ValueError) as e:
            tried.setdefault(key, []).append(f"#{trial.id} unreadable ({e})")
            continue
        rows = db.samples(trial.id)
        if len(rows) < 2:
            tried.setdefault(key, []).append(f"#{trial.id} {status} without samples")
            continue
        record_status = "complete" if status == "completed" else status
        record = record_from_rows(vid, hand, mode, record_status, rows, path, params)
        if record.complete:
            chosen[key] = record
        else:
            tried.setdefault(key, []).append(
                f"#{trial.id} {status}, {record.metrics.loops_completed} of {params.loops} loops"
            )
    for vid in volunteers:
        for hand in HANDS:
            for mode in MODES:
                key = (vid, hand, mode)
                if key in chosen:
                    continue
                if key in tried:
                    problems.append(
                        f"{vid} {hand} {mode}: no completed trial ({'; '.join(tried[key])})"
                    )
                else:
                    problems.append(f"{vid} {hand} {mode}: not recorded")
    if not trials:
        problems.append(f"{file}: no trials recorded")
    return list(chosen.values()), problems
