"""The paper's offline pipeline: the user study with simulated volunteers (`pbsc study`), sweeps
of it over the law's constants and the person's traits (`pbsc sweep`), their statistics and
reports. One module a job:

    trials.py         the trial model: TrialSpec, TrialRecord, seeds, running one trial
    population.py     the population file and the named populations of simulated volunteers
    engine.py         where trials run: serially, on joblib processes, or on a Dask cluster
    grid.py           a sweep's GRID.json, its cells, and the trial specs of one cell
    database.py       the study's records from the live app's SQLite file (`pbsc study --db`)
    statistics.py     the trials as a table, repeated-measures ANOVA, the paper's tests
    blocks.py         a report's typed blocks and their Markdown and HTML renderers
    order_effects.py  the report's section on the counterbalanced protocol's order effects
    report.py         the study's report: trials.csv, summary.json, the figures, report.md/.html
    command.py        `pbsc study`: its options, and the run from volunteers (or a database)
                      to the report
    sweep_store.py    a sweep's folder: every trial on disk as it finishes, resuming
    sweep_report.py   a sweep's summary row per cell and its report
    sweep.py          `pbsc sweep`: its options, and the run of a grid to its report

What it may import: controller/, robot/, app/loop/ and app/recording/ (the live app's database
through `app.recording.reader`); never app/live/ or app/tools/.
"""
