"""The layout of a *lane*: a session's next control periods as app.live.periods's compiled `run`
steps them, offered by `Session.begin_periods` (app.live.session) and run by the scheduler
(app.live.scheduler). Apart from the kernel so that a session can make one without loading it
(the real arm's loop process never loads the compiled period).

A lane is `LANE` int64s. TABLE, INTS: the addresses of the session's `Tick`'s table and ints
(app.loop.tick); CLOCK: of its clock vector (`CLOCK_FIELDS` float64, below); HIST, BOOK: of its
`LoopStats`'s (app.live.stats); BUFFER (BUFFER_ROWS x 3), RING and EVERY: its `Trail`'s
(app.live.trail); COUNTER: its trial's `LoopCounter.state` and BLOCK (BLOCK_ROWS x COLUMNS): its
row block (app.loop.trial; both 0 outside a trial); AUTOPILOT: 1 if the force is the bound
person's step, 0 if the tick's given force; PERIODS: how many periods it allows at most; SLOT:
the address of its snapshot's slot (app.live.slot), where `run` writes the numbers that move
every PUBLISH_PERIOD, or 0 (none: the batch ends for each snapshot, which Python builds);
WAITING: of the int64 that counts the threads waiting for its lock (a batch ends for them).
"""

(TABLE, INTS, CLOCK, HIST, BOOK, BUFFER, RING, COUNTER, BLOCK, BUFFER_ROWS, EVERY, BLOCK_ROWS,
 COLUMNS, AUTOPILOT, PERIODS, SLOT, WAITING, LANE) = range(18)  # fmt: skip
(T, DT, PERSON_T0, TRIAL_T0, NEXT_PLAN, DONE_AT, FILLED, STEPS, LOOP_START, NEXT_PUBLISH,
 PUBLISH_EVERY, CLOCK_FIELDS) = range(12)  # fmt: skip
"""A session's clock vector, read and written by `run`: its station's time and period, the
person's and the trial's start times, the person's next plan (s), the progress at which the
trial is done (loops), the rows filled in its block, the steps run; and for the slot's numbers
(wall time, s): the loop's start, the next snapshot's time and the time between two
(PUBLISH_PERIOD, app.live.session)."""
NEXT_DEADLINE, PREVIOUS, TURN, OUT = range(4)
"""What `run` reports (its `out`): the next period's deadline, the last period's start (s), and
the turn (the lane that went first in the last period)."""
