"""The study's report from the live app's database (`pbsc study --db FILE`): one record per
volunteer, hand and mode, with its metrics recomputed from the recorded samples.

The rows come from app.recording.reader; this file only chooses among them.
"""

from __future__ import annotations

import json
import pathlib
from collections import Counter
from dataclasses import dataclass

from app.loop.conditions import HANDS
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


SELECTIONS = ("protocol", "all")
"""`select` values besides a list of volunteer ids: the participants' protocol trials, or every
trial."""


@dataclass(frozen=True, slots=True)
class DatabaseStudy:
    """What `load_db` read: the records analysed, and what it left out and why."""

    records: list[TrialRecord]
    problems: list[str]
    """Selected cells without a usable trial, and unusable trials."""
    selection: str
    """What was analysed, in words ("the participants' protocol trials")."""
    left_out: list[str]
    """The trials not selected, per volunteer ("12 trials of V01, outside the protocol")."""
    loops: int | None
    """The loops per trial of the selected trials, None if they differ."""


def load_db(file: str | pathlib.Path, select: str | None = None) -> DatabaseStudy:
    """One record per (volunteer id, hand, mode) group of the selected trials of the live app's
    SQLite file, with what is missing or unusable and what was left out.

    `select`: "protocol" (the participants' protocol trials; the default when the file has
    any), "all" (every trial; the default otherwise), or volunteer ids separated by commas. A
    group's record is its last trial (highest id) whose status is 'completed' and whose
    recomputed metrics have all their loops; groups without one are named in the problems, as
    are selected volunteers' (hand, mode) cells that were never recorded.
    """
    file = pathlib.Path(file)
    if not file.is_file():
        raise DatabaseError(f"{file}: no such file")
    try:
        with Reader(file) as db:
            return _records(db, file, select)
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


def _select(db: Reader, file: pathlib.Path, select: str | None) -> tuple[set[int], str, str]:
    """(ids of the selected trials, what they are in words, why the others are left out)."""
    trials = db.trials()
    protocol = {t.trial_id for t in db.protocol_trials()}
    select = select or ("protocol" if protocol else "all")
    if select == "protocol":
        if not protocol:
            raise DatabaseError(f"--select protocol: {file} has no protocol trials")
        return protocol, "the participants' protocol trials", "outside the protocol"
    if select == "all":
        return {t.id for t in trials}, "every trial", ""
    wanted = [v.strip() for v in select.split(",") if v.strip()]
    unknown = sorted(set(wanted) - {t.volunteer_id for t in trials})
    if not wanted or unknown:
        raise DatabaseError(
            f"--select {select!r}: no trials of volunteer {', '.join(unknown)} in {file}"
            if unknown else f"--select {select!r}: give protocol, all or volunteer ids"
        )  # fmt: skip
    chosen = {t.id for t in trials if t.volunteer_id in wanted}
    return chosen, f"the trials of {', '.join(wanted)}", "not selected"


def _records(db: Reader, file: pathlib.Path, select: str | None) -> DatabaseStudy:
    everything = db.trials()
    selected, selection, why = _select(db, file, select)
    trials = [t for t in everything if t.id in selected]
    others = Counter(t.volunteer_id for t in everything if t.id not in selected)
    left_out = [f"{n} trial{'s' * (n != 1)} of {vid}, {why}" for vid, n in others.items()]
    loops = {t.loops for t in trials}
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
    if not everything:
        problems.append(f"{file}: no trials recorded")
    return DatabaseStudy(
        list(chosen.values()), problems, selection, left_out,
        loops.pop() if len(loops) == 1 else None,
    )  # fmt: skip
