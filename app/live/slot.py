"""A snapshot's numbers as one vector, a *slot*: its layout. app.live.transport.shared keeps one
slot per session in shared memory, written by Python's publish (`SnapshotWriter`) and, between
two of those, by the compiled periods (app.live.periods's `write_numbers`), which write the
fields of `MOVING` straight from the session's arrays.

A slot is a header of HEADER int64 (the sequence counter, the texts' version, the session's
tag) and SLOT_FLOATS float64: the scalars of `NUMBER_FIELDS` in their order, then each vector,
then the trail's length and its points (TRAIL_LENGTH x 3, oldest first).
"""

from __future__ import annotations

import itertools

from app.live.trail import TRAIL_LENGTH
from app.loop.samples import FACTOR_COLUMNS

NUMBER_FIELDS: dict[str, int] = {
    "autopilot": 1, "trial_id": 1, "loops": 1, "loop_count": 1, "trial_loops": 1,
    "trial_time": 1, "t": 1, "handle_active": 1, "rho": 1, "s_near": 1, "eta_h": 1, "eta_r": 1,
    "eta_s": 1, "eta_exec": 1, "disagreement": 1, "safety_ok": 1, "rtf": 1, "overruns": 1,
    "dropped": 1, "late_max_ms": 1, "late_p50_ms": 1, "late_p99_ms": 1, "late_peak_ms": 1,
    "steps": 1, "wall_time": 1, "recording": 1, "closed": 1,
    "q": 7, "x": 3, "handle": 3, "f_person": 3, "f": 3, "v_h": 3, "v_r": 3, "v_s": 3, "x_d": 3,
    "factors": len(FACTOR_COLUMNS), "trail": 1 + 3 * TRAIL_LENGTH,
}  # fmt: skip
"""The snapshot's numeric fields and the floats each takes in a slot, scalars first (None as
NaN, booleans as 0 or 1; `factors` in FACTOR_COLUMNS order; `trail` its length, then its
points)."""
MOVING = ("loops", "loop_count", "trial_time", "t", "rho", "s_near", "eta_h", "eta_r", "eta_s",
          "eta_exec", "disagreement", "safety_ok", "overruns", "steps", "wall_time", "q", "x",
          "handle", "f_person", "f", "v_h", "v_r", "v_s", "x_d", "factors", "trail")  # fmt: skip
"""The fields the compiled periods write (loops, loop_count and trial_time only in a trial),
as `Session._publish` computes them. The others change with a command, a trial's end or its
metrics, each followed by a publish in Python, which writes them all; the statistics (rtf, the
lateness figures, dropped) and the recorder's state are published with those and at each end
of the statistics' window (RTF_WINDOW, app.live.stats)."""
SLOT_FLOATS = sum(NUMBER_FIELDS.values())
HEADER = 3
"""int64 at the head of a slot: the sequence counter, the texts' version, the session's tag."""
SLOT_BYTES = 8 * (HEADER + SLOT_FLOATS)
HEAD_WORDS = HEADER + SLOT_FLOATS - NUMBER_FIELDS["trail"]
"""Words of a slot before its trail: every field but the trail (`SnapshotReader.fields`)."""
AT = dict(zip(NUMBER_FIELDS, itertools.accumulate(NUMBER_FIELDS.values(), initial=0), strict=False))
"""Where each numeric field starts in a slot's numbers (the sums' last, the total, left out)."""
