"""The layout of a *lane*: a session's next control periods as app.live.periods's compiled `run`
steps them, offered by `Session.begin_periods` (app.live.session) and run by the scheduler
(app.live.scheduler). Apart from the kernel so that a session can make one without loading it
(the real arm's loop process never loads the compiled period).

A lane is `LANE` int64s. TABLE, INTS: the addresses of the session's `Tick`'s table and ints
(app.loop.tick); CLOCK: of its clock vector (`CLOCK_FIELDS` float64, below); HIST, BOOK: of its
`LoopStats`'s (app.live.stats); BUFFER (BUFFER_ROWS x 3), RING and EVERY: its `Trail`'s
(app.live.trail); COUNTER: its trial's `LoopCounter.state` and BLOCK (BLOCK_ROWS x COLUMNS): its
row block (app.loop.trial; both 0 outside a trial); AUTOPILOT: 1 if the force is the bound
person's step, 0 if the tick's given force; PERIODS: how many periods it allows at most.
"""

(TABLE, INTS, CLOCK, HIST, BOOK, BUFFER, RING, COUNTER, BLOCK, BUFFER_ROWS, EVERY, BLOCK_ROWS,
 COLUMNS, AUTOPILOT, PERIODS, LANE) = range(16)  # fmt: skip
T, DT, PERSON_T0, TRIAL_T0, NEXT_PLAN, DONE_AT, FILLED, CLOCK_FIELDS = range(8)
"""A session's clock vector, read and written by `run`: its station's time and period, the
person's and the trial's start times, the person's next plan (s), the progress at which the
trial is done (loops), the rows filled in its block."""
NEXT_DEADLINE, PREVIOUS, TURN, OUT = range(4)
"""What `run` reports (its `out`): the next period's deadline, the last period's start (s), and
the turn (the lane that went first in the last period)."""
